"""The higher-order peers (benchmarks/peers_higher.py) compute the metrics of the NumPy
references (tests/_reference.py) on the library's plants, and agree with each other,
divergence included; float64, a few rows."""

import sys
from pathlib import Path

import jax
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import peers_higher as PH  # noqa: E402

from boundjax.engine import library  # noqa: E402
from tests import _reference as ref  # noqa: E402

B, STEPS, RTOL = 6, 300, 1e-9


def sine(p, pre, t):
    return p[f"{pre}_offset"] + p[f"{pre}_amp"] * np.sin(p[f"{pre}_omega"] * t + p[f"{pre}_phase"])


def batched_fg(plant):
    """The library plant's (f, g) over a batch: ``x [B, n] -> ([B...], [B...])``."""
    fg = jax.jit(jax.vmap(lambda pl, x, t: pl.fg(x, t) if hasattr(pl, "fg") else
                          (pl.f(x, t), pl.g(x, t)), in_axes=(0, 0, None)))  # fmt: skip
    return lambda x, t: tuple(np.asarray(v) for v in fg(plant, x, t))


def motor_reference(p):
    fg = batched_fg(library.DCMotor(J=p["J"], b=p["b"], K=p["Km"], R=p["R"], L=p["L"]))
    beta = p["beta"]

    def xd(t):
        A, w = p["xd_amp"], p["xd_omega"]
        z = w * t + p["xd_phase"]
        return np.stack(
            [p["xd_offset"] + A * np.sin(z), A * w * np.cos(z), -A * w * w * np.sin(z)], 1
        )

    return ref.bound_loop_n(
        lambda x, t: fg(x, t)[0], lambda x, t: fg(x, t)[1], 3,
        np.stack([p["x0_0"], p["x0_1"], p["x0_2"]], 1), p["Ts"][0], STEPS, p["alpha"], p["K"],
        p["g_low"], np.stack([beta * beta, 2 * beta, np.ones(B)], 1),
        lambda s: np.tanh(p["q"] * s), xd, lambda t: sine(p, "d", t),
    )  # fmt: skip


def arm_reference(p):
    fields = ("m1", "m2", "l1", "lc1", "lc2", "I1", "I2", "a")
    fg = batched_fg(library.TwoLinkArm(l2=np.ones(B), **{k: p[k] for k in fields}))

    def xd(t):
        rows = []
        for j in (1, 2):
            A, w = p[f"xd{j}_amp"], p[f"xd{j}_omega"]
            z = w * t + p[f"xd{j}_phase"]
            rows.append(np.stack([p[f"xd{j}_offset"] + A * np.sin(z), A * w * np.cos(z)], 1))
        return np.stack(rows, 2)  # [B, order, m]

    return ref.unit_vector_loop(
        lambda x, t: fg(x, t)[0], lambda x, t: fg(x, t)[1], 2, 2,
        np.stack([p[f"x0_{i}"] for i in range(4)], 1), p["Ts"][0], STEPS, p["alpha"], p["K"],
        p["g_low"], np.stack([p["beta"], np.ones(B)], 1), lambda r: np.tanh(p["q"] * r), xd,
        lambda t: np.stack([sine(p, "d1", t), sine(p, "d2", t)], 1),
    )  # fmt: skip


CASES = {
    "motor": (PH.draw_motor, PH.run_numpy_motor, PH.run_numba_motor, motor_reference),
    "arm": (PH.draw_arm, PH.run_numpy_arm, PH.run_numba_arm, arm_reference),
}


@pytest.mark.parametrize("plant", list(CASES))
def test_numpy_peer_matches_reference(plant):
    draw, run_np, _, reference = CASES[plant]
    p = draw(B, "float64")
    got, want = run_np(p, STEPS), reference(p)
    assert not got["diverged"].any()
    np.testing.assert_array_equal(got["n_samples"], STEPS)
    for k in PH.METRICS:
        np.testing.assert_allclose(got[k], want[k], rtol=RTOL, atol=0, err_msg=k)


@pytest.mark.parametrize("plant", list(CASES))
def test_numba_peer_matches_numpy_peer_with_divergence(plant):
    """Half the rows get a tight x_max: the same rows diverge at the same sample, and the
    frozen rows' metrics count the samples before it only."""
    pytest.importorskip("numba")
    draw, run_np, run_nb, _ = CASES[plant]
    p = draw(2 * B, "float64")
    p["x_max"] = np.where(np.arange(2 * B) % 2 == 0, 1e3, 0.8)
    want = run_np(p, STEPS)
    assert 0 < want["diverged"].sum() < 2 * B
    assert want["n_samples"][want["diverged"]].max() < STEPS
    got = run_nb(p, STEPS)
    np.testing.assert_array_equal(got["diverged"], want["diverged"])
    np.testing.assert_array_equal(got["n_samples"], want["n_samples"])
    for k in PH.METRICS:
        np.testing.assert_allclose(got[k], want[k], rtol=RTOL, atol=0, err_msg=k)


@pytest.mark.parametrize("plant", list(CASES))
def test_minimal_kernels_match_numpy_peer_with_divergence(plant):
    """The floor benchmark's JAX kernels (benchmarks/minimal_higher.py) compute the peers'
    metrics: the NumPy peer's, divergence included."""
    import minimal_higher as MH

    draw, run_np, _, _ = CASES[plant]
    p = draw(2 * B, "float64")
    p["x_max"] = np.where(np.arange(2 * B) % 2 == 0, 1e3, 0.8)
    want = run_np(p, STEPS)
    assert 0 < want["diverged"].sum() < 2 * B
    packed = PH.pack(p, PH.PLANTS[plant][3])
    kernel = jax.jit(lambda P: MH.KERNELS[plant](tuple(P), STEPS))
    got = dict(zip((*PH.METRICS, "diverged"), jax.device_get(kernel(packed)), strict=True))
    np.testing.assert_array_equal(got["diverged"], want["diverged"])
    for k in PH.METRICS:
        np.testing.assert_allclose(got[k], want[k], rtol=1e-9, atol=0, err_msg=k)


def test_step_ops_counts_one_sample_of_the_motor():
    """benchmarks/step_ops.py reads one sample's operations per row: the motor's step has
    exactly its two sin/cos range reductions (the reference and d) and no division."""
    import higher as H
    import step_ops as SO
    import workload as W

    from boundjax.engine.simulate import Sim

    p = PH.draw_motor(64, "float64")
    ops = SO.count(W.Boundjax(H.motor_scenario(p), Sim(97)).runner.compiled.as_text(), 97)
    reductions = sum(v for (_, op), v in ops.items() if op == "round-nearest-even")
    assert reductions == 2
    assert sum(v for (_, op), v in ops.items() if op == "divide") == 0
    assert {part for part, _ in ops} >= {"signals", "integrate", "metrics", "observed"}
