"""The benchmark baselines (benchmarks/workload.py) compute the same metrics as boundjax.

If they did not, the throughput ratios in benchmarks/ would compare different work. One
small float64 batch of the reference workload (16 rows, 300 steps); half the rows get a
tight x_max so that divergence and the frozen state are compared too. A deliberately wrong
baseline (d held at t_k instead of evaluated at the RK4 stages) must not match, so the
tolerance is shown to be tight enough to catch a modelling slip.
"""

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import workload as W  # noqa: E402

from boundjax.engine.simulate import simulate_batch  # noqa: E402

B, STEPS, RTOL = 16, 300, 1e-9


@pytest.fixture(scope="module")
def case():
    spec, _, scn = W.draw(B, STEPS, "float64")
    x_max = np.where(np.arange(B) % 2 == 0, 100.0, 0.35)  # |theta'0| up to 0.5: some diverge
    scn = dataclasses.replace(scn, x_max=x_max)
    metrics, _ = simulate_batch(scn, spec.sim)
    return W.params(scn, "float64"), W.metrics_dict(metrics, B)


def assert_same(got: dict, want: dict):
    assert np.array_equal(got["diverged"], want["diverged"])
    np.testing.assert_array_equal(got["n_samples"], want["n_samples"])
    for k in W.METRICS:
        np.testing.assert_allclose(got[k], want[k], rtol=RTOL, atol=0, err_msg=k)


def test_case_is_not_degenerate(case):
    _, bj = case
    assert 0 < bj["diverged"].sum() < B  # both kinds of row are compared
    assert np.all(bj["n_samples"][~bj["diverged"]] == STEPS)
    assert np.all(bj["mae"] > 0) and np.ptp(bj["mae"]) > 0


def test_numpy_baseline_matches_boundjax(case):
    p, bj = case
    assert_same(W.run_numpy(p, STEPS), bj)


def test_perturbed_baseline_does_not_match(case):
    p, bj = case
    wrong = W.run_numpy(p, STEPS, d_at_stages=False)
    live = ~bj["diverged"]
    rel = np.abs(wrong["mae"][live] - bj["mae"][live]) / bj["mae"][live]
    assert rel.max() > 1e3 * RTOL
    with pytest.raises(AssertionError):
        assert_same(wrong, bj)


def test_numba_baseline_matches_boundjax(case):
    pytest.importorskip("numba")
    p, bj = case
    assert_same(W.run_numba(p, STEPS), bj)


@pytest.mark.slow
def test_hand_tuned_numba_matches_boundjax(case):
    """The strong peer (benchmarks/tuned.py): polynomial sin/cos/tanh, hoisted invariants,
    one division per stage: same trajectories, so the same metrics to 1e-9, extra ones
    (chattering, energy, assumption maxima) included."""
    pytest.importorskip("numba")
    import tuned as T

    spec, _, scn = W.draw(B, STEPS, "float64")
    scn = dataclasses.replace(scn, x_max=np.where(np.arange(B) % 2 == 0, 100.0, 0.35))
    metrics, _ = simulate_batch(scn, spec.sim)
    got = T.run_tuned(T.params(scn, "float64"), STEPS)
    assert_same(got, W.metrics_dict(metrics, B))
    for k in T.EXTRA:
        want = np.asarray(getattr(metrics, k))
        np.testing.assert_allclose(got[k], want, rtol=RTOL, atol=1e-12, err_msg=k)


@pytest.mark.slow
def test_hand_tuned_numba_with_a_reference_per_row_matches_boundjax():
    """Where rows have their own reference, the tuned kernel evaluates x_d per row (the
    reference workload shares one, which it evaluates once per step)."""
    pytest.importorskip("numba")
    import tuned as T

    spec, _, scn = W.draw(B, STEPS, "float64")
    omega = 0.5 + 0.1 * np.arange(B)
    scn = dataclasses.replace(scn, reference=dataclasses.replace(scn.reference, omega=omega))
    p = T.params(scn, "float64")
    assert np.ptp(p["xd_omega"]) > 0  # the kernel's per-row branch
    metrics, _ = simulate_batch(scn, spec.sim)
    assert_same(T.run_tuned(p, STEPS), W.metrics_dict(metrics, B))
