"""A row is a function of its row: in float64 its metrics are bit for bit the same in a
large chunk, a small chunk, alone (a replay) and in the trace pass, on the rows where a
difference shows (Example 2 at r = 3: the chattering sampled proposal, loop gain 19.5,
and the diverging AFC), with the multi-output fusion off (the processes that
differentiate) and on (sweep). Each check runs in a process of its own: XLA's flags are
read once per process."""

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from boundjax.config import certify as cfg
from boundjax.config import sweep as specmod
from boundjax.engine import batching

ROOT = Path(__file__).resolve().parents[2]
FIELDS = ("max_abs_e", "peak_u", "settling_time", "e_final", "mae", "diverged")


def _bits(metrics):
    return np.stack([np.asarray(getattr(metrics, f), float) for f in FIELDS])


def _same(a, b):
    return (a == b) | (np.isnan(a) & np.isnan(b))


def check(controller: str, n_steps: int, big_rows: int, alone_rows: int) -> np.ndarray:
    """Run 24 rows of Example 2 at r = 3 four ways; assert they agree bit for bit."""
    cs = cfg.load(ROOT / "sweeps" / "certify_example2.toml")
    spec = cs.scaled_spec(3.0, 24, 7)
    spec = specmod.parse(dict(spec.raw, sim={**spec.raw["sim"], "n_steps": n_steps}), ("certify",))
    scn = specmod.batch(spec, controller, specmod.scenario_table(spec))
    shared = specmod.shared_leaves(spec, controller)

    def runner(rows, sim=spec.sim):
        example = batching.pad(jax.tree.map(lambda a: np.asarray(a)[:1], scn), rows)
        return batching.BatchRunner(sim, example, shared=shared)

    big = _bits(runner(big_rows)(scn)[0])  # a sweep's chunk
    small = _bits(runner(24)(scn)[0])
    alone = runner(1)
    rows = [jax.tree.map(lambda a, i=i: np.asarray(a)[i : i + 1], scn) for i in range(alone_rows)]
    one = np.concatenate([_bits(alone(row)[0]) for row in rows], axis=1)
    traced, trace = runner(24, dataclasses.replace(spec.sim, trace_every=1))(scn)
    assert _same(small, big).all(), f"a small chunk: {(~_same(small, big)).sum()} values differ"
    assert _same(one, big[:, :alone_rows]).all(), "alone: values differ"
    assert _same(_bits(traced), big).all(), "the trace pass: values differ"
    # the trace is the row's own: its last error is the row's e_final (where it did not
    # diverge: a diverged row's trace holds its state frozen in bounds)
    calm = big[FIELDS.index("diverged")] == 0
    assert _same(np.asarray(trace.e)[:, -1], big[FIELDS.index("e_final")])[calm].all()
    return big


def _in_a_process(*args, fusion: bool):
    # XLA_FLAGS from scratch: this process's (conftest's) would keep the fusion on
    env = {**os.environ, "PYTHONPATH": str(ROOT), "ROWS_FUSION": str(int(fusion)), "XLA_FLAGS": ""}
    cmd = [sys.executable, __file__, *map(str, args)]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=1200)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


@pytest.mark.slow
def test_a_chattering_rows_metrics_do_not_depend_on_how_it_is_run():
    # a 1024-row chunk in lax.map sub-chunks against 24 rows in one: 21 of 144 values
    # differed where the loop of one sub-chunk was compiled away
    _in_a_process("proposal", 600, 1024, 2, fusion=False)


@pytest.mark.slow
@pytest.mark.parametrize("fusion", [False, True])
@pytest.mark.parametrize("controller", ["proposal", "afc"])
def test_a_rows_metrics_do_not_depend_on_how_it_is_run_over_the_whole_horizon(controller, fusion):
    out = _in_a_process(controller, 2000, 4096, 6, fusion=fusion)
    if controller == "afc":  # rows of the kind where a difference shows
        assert "peak_u above 50: True" in out


if __name__ == "__main__":
    fusion = os.environ.get("ROWS_FUSION", "1") == "1"
    os.environ["XLA_FLAGS"] = batching.host_flags(os.environ.get("XLA_FLAGS", ""), fusion=fusion)
    jax.config.update("jax_enable_x64", True)
    name, n, big, alone = sys.argv[1], *map(int, sys.argv[2:5])
    got = check(name, n, big, alone)
    print(f"peak_u above 50: {bool((got[FIELDS.index('peak_u')] > 50).any())}")
