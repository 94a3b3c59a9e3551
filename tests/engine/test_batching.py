"""BatchRunner: shared (unbatched) leaves, stage inputs of the integrator."""

import os
import re
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from boundjax.engine import examples
from boundjax.engine.afc import AFC
from boundjax.engine.batching import (
    HOISTED,
    MASKED_INTERLEAVE,
    REGION_ANALYSIS,
    BatchRunner,
    constant_leaves,
    hoisting,
    host_flags,
    map_chunks,
    runs_hoisted,
    same_rows,
    sub_chunks,
    sub_rows_for,
    tail_folding,
    with_backend_options,
)
from boundjax.engine.integrators import integrate, rk4_step_carried
from boundjax.engine.pytree import replace
from boundjax.engine.signals import Sines
from boundjax.engine.simulate import simulate_batch, stack

jax.config.update("jax_enable_x64", True)


def _batch(n=7, n_steps=300):
    """Example 2 (cart-pole, tanh) with x0, q and the disturbance phase varying by row."""
    scn, sim = examples.example2(switching="tanh", n_steps=n_steps, integrator="rk4")
    rows = []
    for i in range(n):
        ctrl = replace(scn.controller, switching=replace(scn.controller.switching, q=20.0 + 5 * i))
        rows.append(
            replace(
                scn,
                x0=np.array([0.05 * i - 0.1, 0.0]),
                controller=ctrl,
                disturbance=replace(scn.disturbance, phase=0.3 * i),
            )
        )
    return stack(rows), sim


@pytest.mark.slow
def test_shared_leaves_give_the_rows_of_the_fully_batched_run():
    batch, sim = _batch()
    shared = constant_leaves(batch)
    assert sum(jax.tree.leaves(shared)) > 10 and not shared.x0  # most leaves are constant
    got, _ = BatchRunner(sim, batch, shared=shared)(batch)
    want, _ = simulate_batch(batch, sim)
    for name in ("mae", "rmse", "max_abs_e", "tv_u", "max_abs_f", "min_g", "n_samples"):
        np.testing.assert_allclose(
            getattr(got, name), np.asarray(getattr(want, name)), rtol=1e-11, err_msg=name
        )


@pytest.mark.slow
def test_a_rows_metrics_do_not_depend_on_the_batch_it_runs_in():
    """Bit for bit: XLA:CPU compiles a loop over 1 or 2 rows differently from its SIMD loop
    (tiny batches once gave mae 2e-8 and tv_u 3e-3 apart in float64), so every device's
    rows are padded to whole SIMD widths and a sweep's rows do not depend on its chunk size
    or device count."""
    batch, sim = _batch(n=40, n_steps=200)
    shared = constant_leaves(batch)
    want, _ = BatchRunner(sim, batch, shared=shared)(batch)
    for idx in ([0], [1, 2], [3, 4, 5], list(range(21))):
        part = jax.tree.map(lambda a, idx=idx: np.asarray(a)[idx], batch)
        got, _ = BatchRunner(sim, part, shared=shared)(part)
        for name in ("mae", "tv_u", "sign_changes", "max_abs_f"):
            np.testing.assert_array_equal(
                getattr(got, name), getattr(want, name)[idx], err_msg=f"{name}, rows {idx}"
            )


@pytest.mark.slow
def test_a_scenario_with_a_none_field_runs_shared():
    """The AFC's w_f0 = None is an empty subtree, not a leaf: the shared mask, the runner's
    in_axes and its flat leaves must agree on that (a sweep of the AFC once failed here)."""
    batch, sim = _batch(n=3, n_steps=100)
    batch = replace(batch, controller=stack([AFC()] * 3))
    assert batch.controller.w_f0 is None
    got, _ = BatchRunner(sim, batch, shared=constant_leaves(batch))(batch)
    want, _ = simulate_batch(batch, sim)
    np.testing.assert_allclose(got.mae, np.asarray(want.mae), rtol=1e-11)


@pytest.mark.slow
def test_a_shared_leaf_is_placed_again_when_its_value_changes():
    """The runner keeps each shared leaf on the devices between batches; a batch with
    another value (every row the same) must not run on the old one."""
    batch, sim = _batch(n=3, n_steps=50)
    shared = constant_leaves(batch)
    heavier = replace(batch, plant=replace(batch.plant, m=np.full(3, 0.2)))
    runner = BatchRunner(sim, batch, shared=shared)
    first, _ = runner(batch)
    got, _ = runner(heavier)
    want, _ = BatchRunner(sim, heavier, shared=shared)(heavier)
    np.testing.assert_array_equal(got.mae, want.mae)
    assert not np.array_equal(got.mae, first.mae)
    np.testing.assert_array_equal(runner(batch)[0].mae, first.mae)  # and back


def test_a_shared_leaf_that_varies_is_refused_by_name():
    batch, sim = _batch(n=3, n_steps=20)
    runner = BatchRunner(sim, batch, shared=constant_leaves(batch))
    m = np.asarray(batch.plant.m).copy()
    m[1] = 0.2
    with pytest.raises(ValueError, match=r"scenario\.plant\.m varies between rows"):
        runner(replace(batch, plant=replace(batch.plant, m=m)))


def test_same_rows_counts_nan_as_equal():
    assert same_rows(np.array([np.nan, np.nan])) and not same_rows(np.array([1.0, np.nan]))


def test_the_carried_rk4_step_is_exactly_the_textbook_step():
    """``rk4_step_carried`` (d read at t + h/2 and t + h from ``inputs``, the plant's
    shared values prepared one stage ahead) steps bit for bit as ``rk4_step`` with a
    right-hand side evaluating everything itself, sees the same stage extremes (to an ulp:
    the compiler may contract a multiply-add into an FMA in one loop and not the other),
    and hands back the values prepared at the new state."""
    d = Sines(0.7, 3.0, 0.4)

    def prepare(z, t):
        return jnp.sin(z[0]) * (1.0 + 0.1 * jnp.cos(t))

    def slope(z, p, w):
        k = (z[1], -p + w)
        return k, (jnp.abs(p), jnp.abs(z[1]))

    def rhs(z, t):
        return slope(z, prepare(z, t), d(t))

    z, t, h = (jnp.float64(0.3), jnp.float64(-0.2)), jnp.float64(1.7), jnp.float64(0.01)
    k1, seen0 = rhs(z, t)
    mid, end = d(t + 0.5 * h), d(t + 1.0 * h)
    z1, seen, p1 = rk4_step_carried(slope, prepare, z, t, h, k1, (mid, end), seen0)
    want, want_seen = integrate(rhs, z, t, h, 1, "rk4", k1=k1, observed=seen0)
    assert [float(a) for a in z1] == [float(a) for a in want]
    np.testing.assert_allclose(seen, want_seen, rtol=2e-16, atol=0)
    assert float(p1) == float(prepare(want, t + h))
    bare, _, _ = rk4_step_carried(
        lambda z, p, w: slope(z, p, w)[0], prepare, z, t, h, k1, (mid, end)
    )
    assert [float(a) for a in bare] == [float(a) for a in want]


def test_sub_chunks_are_cache_sized_on_a_cpu_and_whole_on_an_accelerator():
    assert sub_chunks(50_000, sub_rows_for("float32", "cpu", hoisted=True)) == (98, 512)  # 2 KiB
    assert sub_chunks(50_000, sub_rows_for("float64", "cpu", hoisted=True)) == (196, 256)
    assert sub_chunks(50_000, sub_rows_for("float32", "cpu", hoisted=False)) == (7, 7152)  # 32 KiB
    assert sub_chunks(50_000, sub_rows_for("float64", "cpu", hoisted=False)) == (13, 3856)
    assert sub_chunks(50_000, sub_rows_for("float32", "gpu")) == (1, 50_000)
    assert sub_chunks(3, sub_rows_for("float32", "gpu")) == (1, 16)  # whole SIMD widths


def test_map_chunks_returns_every_output_of_every_row_whatever_its_dtype_and_shape():
    """The sub-chunks' outputs travel as one slab per dtype; a padded last chunk, trailing
    axes and several dtypes must come back leaf for leaf (against the block on all rows)."""
    x = jnp.arange(23, dtype=jnp.float64)
    k = jnp.arange(23, dtype=jnp.int32)

    def block(part):
        a, b = part
        return {
            "sum": a + b,
            "big": a > 10,
            "trace": jnp.stack([a, 2 * a, 3 * a], axis=1).reshape(-1, 3, 1),
            "count": b * 2,
            "last": -a,
        }

    got = jax.jit(lambda a, b: map_chunks(block, [a, b], 8))(x, k)
    want = block([x, k])
    assert jax.tree.structure(got) == jax.tree.structure(want)
    for name in want:
        assert got[name].dtype == want[name].dtype and got[name].shape == want[name].shape
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)


@pytest.mark.slow
def test_the_sub_chunks_write_their_outputs_in_one_update_per_dtype():
    """A lax.map whose outputs the multi-output fusion merges into one loop rewrote every
    row of every output at each sub-chunk (float64, 500 steps: 57 M trajectory-steps/s at
    32 768 rows, 42 at 200 704): each update of the stacked outputs must be one array."""
    batch, sim = _batch(n=600, n_steps=20)  # float64: 3 sub-chunks of 256 rows (2 devices: 2)
    text = BatchRunner(sim, batch, shared=constant_leaves(batch)).compiled.as_text()
    updates = [
        line.split(" = ", 1)[1]
        for line in text.splitlines()
        if re.match(r"\s+%[\w.-]*dynamic-update-slice[\w.-]* = ", line)
    ]
    assert updates, "no dynamic-update-slice in the compiled HLO: the test no longer applies"
    merged = [u for u in updates if u.startswith("(")]
    assert not merged, merged


def test_the_backend_options_join_the_users_xla_flags_and_the_hoisting_is_read_from_them():
    key = "xla_cpu_small_while_loop_byte_threshold"
    folding = "-tail-folding-policy=prefer-fold-tail,-enable-masked-interleaved-mem-accesses=1"
    fusion = "xla_cpu_use_multi_output_fusion=true,-vectorize-memory-check-threshold=100000"
    assert with_backend_options("") == (
        f"--xla_backend_extra_options={key}=1000000000,{folding},{fusion}"
    )
    assert with_backend_options("", fusion=False) == (
        f"--xla_backend_extra_options={key}=1000000000,{folding}"
    )
    both = with_backend_options(
        "--xla_force_host_platform_device_count=2 --xla_backend_extra_options=a=1"
    )
    assert both.split() == [
        "--xla_force_host_platform_device_count=2",
        f"--xla_backend_extra_options=a=1,{key}=1000000000,{folding},{fusion}",
    ]
    mine = (
        f"--xla_backend_extra_options={key}=0,-tail-folding-policy=dont-fold-tail,"
        "xla_cpu_use_multi_output_fusion=false"
    )
    assert with_backend_options(mine) == (  # the user's own settings are kept
        f"{mine},-enable-masked-interleaved-mem-accesses=1,-vectorize-memory-check-threshold=100000"
    )
    count = "--xla_force_host_platform_device_count"
    assert host_flags(f"{count}=8 --a", 2).split()[:2] == ["--a", f"{count}=2"]  # replaced
    assert host_flags(f"{count}=8", None).split()[0] == f"{count}=8"  # kept
    assert host_flags("", 2, hoist=False) == f"{count}=2"
    assert "multi_output" not in host_flags("", 2, fusion=False)
    assert hoisting(host_flags("", 2))
    assert hoisting(with_backend_options("--xla_cpu_enable_fast_math=false"))
    assert not hoisting(f"--xla_backend_extra_options={key}=0")
    assert not hoisting(f"--xla_backend_extra_options={key}=65536")
    assert not hoisting("")


def test_the_tail_folding_is_named_as_the_installed_jaxlibs_llvm_names_it():
    """LLVM exits the process on an option it does not know: jaxlib 0.10.1 renamed the
    policy (both names found in the jaxlib binaries)."""
    new, old = "-tail-folding-policy", "-prefer-predicate-over-epilogue"
    assert [key for key, _ in tail_folding("0.10.2")] == [new, MASKED_INTERLEAVE[0]]
    assert tail_folding("0.10.1")[0][0] == new
    assert tail_folding("0.10.0")[0][0] == old and tail_folding("0.4.36")[0][0] == old
    assert tail_folding("0.11.0rc1")[0][0] == new


@pytest.mark.slow
def test_the_suite_runs_the_loops_hoisted_and_without_region_analysis():
    """The tests' XLA_FLAGS are the CLI's (conftest): every loop of the rollout is one
    compiled function, and copy insertion's region analysis is off, which miscompiles
    hoisted loops (the reference workload's float64 MAE 4.4e-5 off the NumPy loop's)."""
    batch, sim = _batch(n=5, n_steps=20)
    runner = BatchRunner(sim, batch)
    assert hoisting() and runs_hoisted(runner.compiled)
    assert REGION_ANALYSIS not in runner.options
    asked = BatchRunner(sim, batch, options={**HOISTED.options, REGION_ANALYSIS: True})
    assert REGION_ANALYSIS not in asked.options  # dropped: it would miscompile
    got, _ = asked(batch)
    want, _ = simulate_batch(batch, sim)  # jit with XLA's defaults (no region analysis)
    np.testing.assert_allclose(got.mae, want.mae, rtol=1e-13, atol=0)


@pytest.mark.slow
def test_flags_set_after_jax_started_fall_back_to_the_thunked_layout_with_a_warning():
    """A Python user who sets the hoisting after JAX's first computation gets the thunked
    layout (its sub-chunks and region analysis), a warning that says why, and the numbers."""
    code = """
import logging, os
import jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
jnp.zeros(1).block_until_ready()  # the backend starts: XLA_FLAGS are read now
from boundjax.engine import batching, examples
from boundjax.engine.simulate import simulate_batch, stack
os.environ["XLA_FLAGS"] = batching.with_backend_options("")
logging.basicConfig()
scn, sim = examples.example2(switching="tanh", n_steps=50, integrator="rk4")
batch = stack([scn] * 3)
runner = batching.BatchRunner(sim, batch)
got, _ = runner(batch)
want, _ = simulate_batch(batch, sim)
assert runner.layout == "cpu, loops thunked", runner.layout
assert batching.REGION_ANALYSIS in runner.options
assert abs(float(got.mae[0]) - float(want.mae[0])) <= 1e-13 * abs(float(want.mae[0]))
print("ok")
"""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr
    assert "XLA:CPU does not hoist" in proc.stderr
