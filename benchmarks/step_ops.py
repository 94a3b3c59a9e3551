"""What one sample of the engine's compiled step computes, by part: the operations per row
of the optimized HLO inside the sample loop, grouped by the innermost ``jax.named_scope`` of
each (``simulate._sample`` and ``mimo_rollout.Loop.sample``: signals, control, plant,
integrate, observed, metrics, divergence; "(jvp)" where autodiff of the references made
it), with the sin/cos range reductions (``round-nearest-even``) apart.

    python benchmarks/step_ops.py                       # the motor and the arm, float64
    python benchmarks/step_ops.py --plants arm --dtypes float32 float64
    python benchmarks/step_ops.py --minimal             # minimal_higher.py's kernels
    python benchmarks/step_ops.py --peer-columns        # the engine with the peers' columns

A static count, not a timing: it says where a change removed work (a range reduction
the fusion duplicated, a select per stage) before any benchmark run, on a machine whose
rates drift.
"""

from __future__ import annotations

import argparse
import collections
import re

import higher as H
import peers_higher as P
import workload as W

SCOPES = ("integrate", "plant", "control", "observed", "metrics", "divergence", "signals")
FREE = ("parameter", "get-tuple-element", "tuple", "bitcast", "constant", "broadcast")
INSTRUCTION = re.compile(r"\s*(?:ROOT )?%[\w.\-]+ = (.+?) ([\w\-]+)\(")
ROWS = re.compile(r"\[\d")  # a shape with an axis: over the sub-chunk's rows
CALLED = re.compile(r"(?:calls|to_apply|body)=%?([\w.\-]+)")
TRIPS = re.compile(r'known_trip_count":\{"n":"(\d+)"')
COUNTED = ("ops", "range_reductions", "divisions", "copies")


def count(hlo: str, steps: int) -> collections.Counter:
    """``(part, op) -> count`` per sample and row: the body of the while loop that runs
    ``steps`` times, its fusions and nested loops expanded (a nested loop's body times its
    trips). Scalar operations (on the leaves every row shares, such as a zero noise's
    sine) run once per sub-chunk, not per row: they are left out."""
    computations = {c.split(" ", 1)[0].lstrip("%"): c for c in re.split(r"\n(?=\S)", hlo)}
    out: collections.Counter = collections.Counter()

    def expand(name: str, times: int) -> None:
        for line in computations[name].splitlines()[1:]:
            m = INSTRUCTION.match(line)
            if not m or m.group(2) in FREE:
                continue
            if m.group(2) in ("fusion", "call", "while"):
                trips = TRIPS.search(line) if m.group(2) == "while" else None
                expand(CALLED.search(line).group(1), times * (int(trips.group(1)) if trips else 1))
                continue
            if not ROWS.search(m.group(1)):
                continue
            op = re.search(r'op_name="([^"]*)"', line)
            path = op.group(1) if op else ""
            found = [s for s in path.split("/") if s in SCOPES]
            part = (found[-1] if found else "other") + (" (jvp)" if "jvp(" in path else "")
            out[(part, m.group(2))] += times

    loops = [line for c in computations.values() for line in c.splitlines() if " while(" in line]
    (sample,) = [line for line in loops if (t := TRIPS.search(line)) and int(t.group(1)) == steps]
    expand(CALLED.search(sample.split("while(", 1)[1]).group(1), 1)
    return out


def _program(plant: str, dtype: str, steps: int, minimal: bool, columns: tuple = ()) -> str:
    """The optimized HLO of the engine's batch runner on 512 rows of ``plant`` computing
    ``columns`` (``Sim.columns``; with ``minimal``: of ``minimal_higher``'s kernel)."""
    import minimal as MN
    import minimal_higher as MH

    from boundjax.engine.simulate import Sim

    draw, _, _, params = P.PLANTS[plant]
    p = draw(512, dtype)
    if minimal:
        return MN.build(P.pack(p, params), steps, 256, MH.KERNELS[plant])[0].as_text()
    scn = H.arm_scenario(p) if plant == "arm" else H.motor_scenario(p)
    return W.Boundjax(scn, Sim(steps, dtype=dtype, columns=columns)).runner.compiled.as_text()


def main(argv=None) -> list:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--plants", nargs="+", default=["motor", "arm"], choices=list(P.PLANTS))
    ap.add_argument("--dtypes", nargs="+", default=["float64"])
    ap.add_argument("--minimal", action="store_true", help="minimal_higher.py's kernels instead")
    ap.add_argument(
        "--peer-columns", action="store_true", help="the engine computing the peers' columns only"
    )
    args = ap.parse_args(argv)
    W.setup_jax(devices=1)
    rows, steps = [], 97  # a trip count no other loop of the program has
    for plant in args.plants:
        for dtype in args.dtypes:
            columns = P.METRICS if args.peer_columns else ()
            ops = count(_program(plant, dtype, steps, args.minimal, columns), steps)
            size = collections.Counter()
            for (part, _), v in ops.items():
                size[part] += v
            for part, n in size.most_common():
                rows.append({
                    "plant": plant, "dtype": dtype, "part": part, "ops": n,
                    "range_reductions": ops[(part, "round-nearest-even")],
                    "divisions": ops[(part, "divide")], "copies": ops[(part, "copy")],
                })  # fmt: skip
            mine = [r for r in rows if r["plant"] == plant and r["dtype"] == dtype]
            sums = {k: sum(r[k] for r in mine) for k in COUNTED}
            rows.append({"plant": plant, "dtype": dtype, "part": "total", **sums})
    print(W.md_table(rows, list(rows[0])))
    return rows


if __name__ == "__main__":
    main()
