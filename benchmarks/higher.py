"""Trajectory-steps per second of boundjax on plants beyond the paper's, against peers.

    python benchmarks/higher.py                     # both plants, 10^5 rows x 2000 steps
    python benchmarks/higher.py --plants arm --rows 20000 --steps 500 --dtypes float64

The workloads (``--plants``), sampled, one RK4 step per sample:

  motor  the DC motor position loop (order 3, ``engine.library.DCMotor``) under the
         order-n bounds-based law, s = (d/dt + beta)^2 e, u = -(alpha |s| + K) / g_low
         tanh(q s), the rows of ``peers_higher.draw_motor`` (every motor constant within
         +-20 %, x_d and d sines)
  arm    the two-link arm (two inputs, ``engine.library.TwoLinkArm``) under the
         unit-vector law, u = -(alpha ||s|| + K) / g_low tanh(q ||s||) s / ||s||, the rows
         of ``peers_higher.draw_arm`` (every link constant within +-10 %, per joint x_d
         and d sines)

In one process, interleaved repeats (best of ``--repeats``, compile apart):

  engine       boundjax's kernel through ``engine.batching.BatchRunner`` (as ``sweep``
               runs it), the library's plant, computing the peers' columns (``Sim.columns``
               = mae, rmse, max_abs_e, peak_u; diverged and n_samples always): the peers'
               work
  engine_all   the same, computing every column (``sweep``'s default: 35 of the motor,
               52 of the arm, the assumption extremes at every RK4 stage among them)
  engine_file  the motor with the plant class from a user's file (``sweeps/plants/motor.py``,
               loaded by ``config.plantfile`` as a spec's ``type = "python"`` is), the
               peers' columns
  numpy        NumPy, vectorized over the batch (``peers_higher.run_numpy_*``)
  numba        Numba, prange over rows (``peers_higher.run_numba_*``, straightforward)

Every implementation's metrics are checked against the engine's on the same rows before
anything is timed. Prints a table: rate, compile time, ratio to the best peer.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

import numpy as np
import peers_higher as P
import workload as W

FILE_PLANT = Path(__file__).resolve().parents[1] / "sweeps" / "plants" / "motor.py"


def motor_scenario(p: dict, file_plant: bool = False):
    """The batched ``Scenario`` of ``draw_motor``'s rows (every leaf ``[B]``)."""
    import jax

    from boundjax.config import plantfile
    from boundjax.engine import library
    from boundjax.engine.controllers import BoundController, Tanh
    from boundjax.engine.signals import Sines
    from boundjax.engine.simulate import Scenario

    if file_plant:
        cls = plantfile.load("plants/motor.py:DCMotor", FILE_PLANT.read_text())
    else:
        cls = library.DCMotor
    plant = cls(J=p["J"], b=p["b"], K=p["Km"], R=p["R"], L=p["L"])
    ctrl = BoundController(
        alpha=p["alpha"], beta=p["beta"], g_low=p["g_low"], gain=p["K"],
        switching=Tanh(p["q"]), order=3,
    )  # fmt: skip
    scn = Scenario(
        plant=plant, controller=ctrl,
        reference=Sines(p["xd_amp"], p["xd_omega"], p["xd_phase"], p["xd_offset"]),
        x0=np.stack([p["x0_0"], p["x0_1"], p["x0_2"]], axis=-1), Ts=p["Ts"],
        disturbance=Sines(p["d_amp"], p["d_omega"], p["d_phase"], p["d_offset"]),
        x_max=p["x_max"],
    )  # fmt: skip
    B = len(p["Ts"])
    return jax.tree.map(lambda a: a if np.ndim(a) else np.full(B, a, p["Ts"].dtype), scn)


def arm_scenario(p: dict):
    """The batched ``Scenario`` of ``draw_arm``'s rows (every leaf ``[B]`` or ``[B, 2]``)."""
    import jax

    from boundjax.engine import library
    from boundjax.engine.controllers import Tanh
    from boundjax.engine.mimo import UnitVectorController
    from boundjax.engine.signals import ChannelSines
    from boundjax.engine.simulate import Scenario

    def pair(name):
        return np.stack([p[f"{name.format(j)}"] for j in (1, 2)], axis=-1)

    def sines(kind):
        return ChannelSines(*(pair(kind + "{}_" + k) for k in ("amp", "omega", "phase", "offset")))

    plant = library.TwoLinkArm(
        **{k: p[k] for k in ("m1", "m2", "l1", "lc1", "lc2", "I1", "I2", "a")}
    )
    ctrl = UnitVectorController(
        alpha=p["alpha"], beta=p["beta"], g_low=p["g_low"], gain=p["K"],
        switching=Tanh(p["q"]), order=2, inputs=2,
    )  # fmt: skip
    scn = Scenario(
        plant=plant, controller=ctrl, reference=sines("xd"),
        x0=np.stack([p[f"x0_{i}"] for i in range(4)], axis=-1), Ts=p["Ts"],
        disturbance=sines("d"), noise=ChannelSines(*(np.zeros_like(pair("d{}_amp")),) * 4),
        x_max=p["x_max"],
    )  # fmt: skip
    B = len(p["Ts"])
    return jax.tree.map(lambda a: a if np.ndim(a) else np.full(B, a, p["Ts"].dtype), scn)


def engine(
    p: dict, steps: int, dtype: str, file_plant: bool = False, plant: str = "motor",
    columns: tuple = P.METRICS,
):  # fmt: skip
    """A zero-argument call running the engine on ``p``'s rows, and its compile time;
    ``columns``: ``Sim.columns`` (() for every column)."""
    import jax

    from boundjax.engine.simulate import Sim

    scn = arm_scenario(p) if plant == "arm" else motor_scenario(p, file_plant)
    bj = W.Boundjax(scn, Sim(steps, integrator="rk4", dtype=dtype, columns=columns))

    def call() -> dict:
        metrics = jax.device_get(bj.runner.run_placed(bj.scn)[0])
        return {k: np.asarray(getattr(metrics, k))[: bj.B] for k in (*P.METRICS, "diverged")}

    return call, bj.compile_s


def calls(p: dict, steps: int, dtype: str, impls, plant: str = "motor") -> tuple:
    """``({impl: call}, {impl: compile_s})`` on the same rows."""
    draw, run_numpy, run_numba, params = P.PLANTS[plant]
    out, comp = {}, {}
    for name in impls:
        if name.startswith("engine"):
            if name == "engine_file" and plant != "motor":
                continue  # the shipped user file is the motor's
            columns = () if name == "engine_all" else P.METRICS
            out[name], comp[name] = engine(p, steps, dtype, name == "engine_file", plant, columns)
        elif name == "numpy":
            out[name] = lambda: run_numpy(p, steps)
        else:
            packed = P.pack(p, params)
            t0 = time.perf_counter()
            run_numba(P.pack(draw(2, dtype), params), 2)
            comp[name] = time.perf_counter() - t0
            out[name] = lambda packed=packed: run_numba(packed, steps)
    return out, comp


def main(argv=None) -> list:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--plants", nargs="+", default=["motor", "arm"], choices=list(P.PLANTS))
    ap.add_argument("--rows", type=int, default=100_000)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--dtypes", nargs="+", default=["float32", "float64"])
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--repeats", type=int, default=3)
    impls = ["engine", "engine_all", "engine_file", "numpy", "numba"]
    ap.add_argument("--impls", nargs="+", default=impls, choices=impls)
    args = ap.parse_args(argv)
    W.setup_jax(args.devices)

    rows = []
    for plant in args.plants:
        draw = P.PLANTS[plant][0]
        for dtype in args.dtypes:
            small = draw(256, dtype, seed=1)
            check, _ = calls(small, 300, dtype, args.impls, plant)
            ref = check["engine"]()
            for name, call in check.items():
                if name != "engine":
                    P.agree(call(), ref, dtype, f"{plant}: {name} vs engine")
            p = draw(args.rows, dtype)
            timed, comp = calls(p, args.steps, dtype, args.impls, plant)
            best = W.interleaved_best(timed, args.repeats)
            rate = {k: args.rows * args.steps / v for k, v in best.items()}
            peers = [rate[k] for k in ("numpy", "numba") if k in rate]
            for name in timed:
                rows.append({
                    "plant": plant, "dtype": dtype, "impl": name, "rows": args.rows,
                    "steps": args.steps, "best_s": best[name],
                    "Mtraj_steps_per_s": rate[name] / 1e6,
                    "vs_best_peer": rate[name] / max(peers) if peers else math.nan,
                    "compile_s": comp.get(name, math.nan),
                })  # fmt: skip
    what = f"{', '.join(args.plants)}: {args.rows} rows x {args.steps} steps"
    W.print_timed(what, rows, args.repeats)
    return rows


if __name__ == "__main__":
    main()
