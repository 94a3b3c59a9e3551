"""The adaptive fuzzy controller (engine.afc) and the paper's comparison (jobs.comparison).

Hand references are plain NumPy; horizons are a few dozen samples so the suite compiles a
handful of small rollouts.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from boundjax.engine import examples
from boundjax.engine.afc import AFC, W_G0
from boundjax.engine.plants import CartPole
from boundjax.engine.pytree import replace
from boundjax.engine.signals import derivatives
from boundjax.engine.simulate import Sim, simulate, simulate_batch, stack
from boundjax.engine.statistics import statistics
from boundjax.jobs import comparison
from boundjax.report import comparison as comparison_report

TS = 0.01
SAMPLED = Sim(30, mode="sampled", integrator="rk4", trace_every=1)
CONTINUOUS = Sim(30, mode="continuous", integrator="rk4", substeps=2, trace_every=1)

K = np.array([15.0, 8.0])
P = np.array([[15.0, 5.0], [5.0, 5.0]])
B = np.array([0.0, 1.0])
C1, SIGMA1 = np.array([-math.pi / 6, 0.0, math.pi / 6]), 0.1779
C2, SIGMA2 = np.array([-0.2, 0.0, 0.2]), 0.06795


def afc_scenario(afc=None, theta0=0.3, noise=False):
    scn, _ = examples.example2("tanh", alpha=0.01, beta=10.0, Ts=TS, theta0=theta0, noise=noise)
    return replace(scn, controller=AFC() if afc is None else afc)


# --- NumPy references ----------------------------------------------------------------------


def np_bases(x):
    mu1 = np.exp(-((x[0] - C1) ** 2) / (2 * SIGMA1**2))
    mu2 = np.exp(-((x[1] - C2) ** 2) / (2 * SIGMA2**2))
    return np.outer(mu1, mu2).ravel(), mu1  # zeta (3 x 3 rules, x1-major), eta


def np_ref(t):
    return 0.1 * np.sin(t), 0.1 * np.cos(t), -0.1 * np.sin(t)


def np_law(x, t, w_f, w_g):
    """Eq. (29), classical e = x_d - x: a fixed fuzzy feedback-linearizing law."""
    xd, xd1, xd2 = np_ref(t)
    zeta, eta = np_bases(x)
    e = np.array([xd - x[0], xd1 - x[1]])
    return (-w_f @ zeta + xd2 + K @ e) / (w_g @ eta), e, zeta, eta


# --- the controller on its own ---------------------------------------------------------------


def test_bases_match_eqs_31_to_34():
    afc = AFC()
    x = jnp.array([0.2, -0.05])
    zeta, eta = np_bases(np.asarray(x))
    np.testing.assert_allclose(afc.zeta(x), zeta, rtol=1e-14)
    np.testing.assert_allclose(afc.eta(x), eta, rtol=1e-14)
    printed = np.asarray(AFC(basis="printed").zeta(x))  # eq. (33) as printed: (p, p) listed twice
    assert printed.shape == (10,)
    np.testing.assert_allclose(printed[[7, 9]], zeta[8], rtol=1e-14)
    np.testing.assert_allclose(printed[8], zeta[7], rtol=1e-14)


def test_default_g_hat_at_zero_is_true_g():
    afc = AFC()
    g0 = float(CartPole().g(jnp.zeros(2), 0.0))
    assert float(afc.g_hat(afc.init(jnp.zeros(2))[1], jnp.zeros(2))) == pytest.approx(g0, 1e-5)
    assert W_G0 == pytest.approx(g0 / np_bases(np.zeros(2))[1].sum(), 1e-5)


def test_first_sampled_update_follows_eq_30_by_hand():
    afc = AFC()
    x0, t = np.array([0.3, 0.0]), 0.0
    state0 = afc.init(jnp.asarray(x0))
    ref = derivatives(afc_scenario().reference, t)
    u, (w_f1, w_g1) = afc.step(state0, jnp.asarray(x0), ref, t, TS)
    u_np, e, zeta, eta = np_law(x0, t, np.zeros(9), np.full(3, W_G0))
    ePb = e @ P @ B
    assert ePb == pytest.approx(-1.0)  # 5 (-0.3) + 5 (0.1 - 0): adaptation must raise w_f
    np.testing.assert_allclose(u, u_np, rtol=1e-13)
    np.testing.assert_allclose(w_f1 - state0[0], -TS * 100.0 * ePb * zeta, rtol=1e-13)
    np.testing.assert_allclose(w_g1, state0[1] - TS * 1.0 * ePb * eta * u_np, rtol=1e-14)
    # The first sample of a sampled rollout applies the same u.
    _, trace = simulate(afc_scenario(), SAMPLED)
    np.testing.assert_allclose(trace.u[0], u_np, rtol=1e-13)


def test_paper_error_sign_flips_feedback_and_adaptation():
    x, ref = jnp.array([0.3, 0.0]), (0.0, 0.1, 0.0)
    classical, paper = AFC(), AFC(error_sign="paper")
    np.testing.assert_allclose(paper.error(x, ref), -classical.error(x, ref))
    state = classical.init(x)
    u_c = classical.control(state, x, ref, 0.0)
    u_p = paper.control(state, x, ref, 0.0)
    g_hat = classical.g_hat(state[1], x)
    np.testing.assert_allclose(u_c + u_p, 0.0, atol=1e-14)  # f_hat = x_d'' = 0 here
    assert float(u_c * g_hat) == pytest.approx(15 * -0.3 + 8 * 0.1)
    dw_c, dw_p = classical.adapt(state, x, ref, 0.0, u_c), paper.adapt(state, x, ref, 0.0, u_c)
    np.testing.assert_allclose(dw_p[0], -dw_c[0])


def test_g_hat_guards():
    x, ref = jnp.array([0.3, 0.0]), (0.0, 0.0, 0.0)
    state = (jnp.zeros(9), jnp.zeros(3))  # g_hat = 0
    num = 15 * -0.3
    assert float(AFC(g_min=0.05).control(state, x, ref, 0.0)) == pytest.approx(num / 0.05)
    assert not np.isfinite(float(AFC(g_hat_mode="none").control(state, x, ref, 0.0)))
    # Projection: a rate pushing w_g below the floor is zeroed; step clips at the floor.
    proj = AFC(g_hat_mode="projection", w_g_min=0.5, gamma2=1e3)
    low = (jnp.zeros(9), jnp.array([0.5, 0.4, 2.0]))
    u = proj.control(low, x, ref, 0.0)
    ePb = float(jnp.dot(proj.error(x, ref), P @ B))
    free = -1e3 * ePb * np.asarray(proj.eta(x)) * float(u)
    assert np.all(free[:2] < 0)  # the unprojected law would push w_g_0, w_g_1 down
    _, dw_g = proj.adapt(low, x, ref, 0.0, u)
    np.testing.assert_allclose(dw_g, [0.0, 0.0, free[2]], rtol=1e-13)
    _, (_, w_g1) = proj.step(low, x, ref, 0.0, 1.0)
    assert float(jnp.min(w_g1)) >= 0.5


def test_options_are_validated():
    for bad in ({"basis": "ful"}, {"error_sign": "wang"}, {"g_hat_mode": "clip"}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            AFC(**bad)


# --- the AFC in the rollout ------------------------------------------------------------------


def test_fixed_weights_equal_the_fuzzy_feedback_linearizing_law():
    w_f0 = np.random.default_rng(0).normal(size=9)
    w_g0 = np.array([1.2, 1.5, 1.3])
    afc = AFC(gamma1=0.0, gamma2=0.0, w_f0=w_f0, w_g0=w_g0)
    _, trace = simulate(afc_scenario(afc), SAMPLED)
    x, t = np.asarray(trace.x), np.asarray(trace.t)
    assert np.ptp(x[:, 0]) > 0.01  # the states visited differ
    for k in (0, 7, 19, 29):
        np.testing.assert_allclose(trace.u[k], np_law(x[k], t[k], w_f0, w_g0)[0], rtol=1e-12)


def _assert_trees_close(a, b, **tol):
    for la, lb in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(la), np.asarray(lb), **tol)


@pytest.mark.parametrize("sim", [SAMPLED, CONTINUOUS], ids=["sampled", "continuous"])
@pytest.mark.slow
def test_batch_equals_loop_of_singles(sim):
    scns = [
        afc_scenario(theta0=0.3),
        afc_scenario(theta0=-0.2, noise=True),
        afc_scenario(AFC(gamma1=50.0, k=np.array([10.0, 6.0])), theta0=0.1),
    ]
    batched = simulate_batch(stack(scns), sim)
    for i, scn in enumerate(scns):
        row = jax.tree.map(lambda a, i=i: a[i], batched)
        _assert_trees_close(row, simulate(scn, sim), rtol=1e-12, atol=1e-14)
    assert np.ptp(np.asarray(batched[0].mae)) > 1e-3  # the rows really differ


@pytest.mark.slow
def test_blown_up_rows_are_flagged_and_the_rest_untouched():
    afc = AFC(g_hat_mode="none")  # g_hat(1.4) ~ 8e-6: u ~ 1e6, the pole flies off
    scns = [
        afc_scenario(afc, theta0=0.3),
        afc_scenario(afc, theta0=1.4),
        afc_scenario(afc, theta0=-0.2),
    ]
    metrics, trace = simulate_batch(stack(scns), SAMPLED)
    np.testing.assert_array_equal(metrics.diverged, [False, True, False])
    assert float(metrics.diverge_time[1]) <= 0.3
    assert np.all(np.isfinite(np.asarray(trace.x[1])))  # frozen at its last good state
    for i in (0, 2):
        row = jax.tree.map(lambda a, i=i: a[i], (metrics, trace))
        _assert_trees_close(row, simulate(scns[i], SAMPLED), rtol=1e-12, atol=1e-14)


def test_afc_and_bound_controller_share_the_rollout():
    bound, _ = examples.example2("tanh", alpha=0.01, beta=10.0, Ts=TS)
    m_b, tr_b = simulate(bound, SAMPLED)
    m_a, tr_a = simulate(afc_scenario(), SAMPLED)
    assert jax.tree.structure(m_a) == jax.tree.structure(m_b)
    assert jax.tree.structure(tr_a) == jax.tree.structure(tr_b)
    for la, lb in zip(jax.tree.leaves((m_a, tr_a)), jax.tree.leaves((m_b, tr_b)), strict=True):
        assert la.shape == lb.shape and la.dtype == lb.dtype
    assert np.isnan(float(m_a.holds_eps)) and float(m_b.holds_eps) == 1.0  # AFC: no bounds
    assert all(np.isnan(v) for v in AFC().bounds().values())
    np.testing.assert_allclose(tr_a.s, tr_a.e)  # AFC surface: e = x1 - x_d


# --- the comparison --------------------------------------------------------------------------


def test_comparison_statistics_match_the_online_metrics():
    metrics, trace = simulate(afc_scenario(), SAMPLED)
    e = np.asarray(trace.e)
    paper, standard = (statistics(e, d) for d in ("paper", "standard"))
    assert paper.MAE == pytest.approx(float(metrics.mae), rel=1e-12)
    assert paper.ME == pytest.approx(float(metrics.me), rel=1e-12)
    assert paper.RMSE == pytest.approx(float(metrics.rmse_paper), rel=1e-12)
    assert standard.RMSE == pytest.approx(float(metrics.rmse), rel=1e-12)
    assert (paper.MAX, paper.MIN) == (float(metrics.max_e), float(metrics.min_e))
    assert (standard.MAE, standard.ME) == (paper.MAE, paper.ME)
    # the paper's N as normaliser: the sums of eq. (27) over N = 1000 instead of 30 samples
    n1000 = statistics(e, "paper", n=1000)
    assert n1000.MAE == pytest.approx(float(metrics.mae) * 30 / 1000, rel=1e-12)
    assert n1000.RMSE == pytest.approx(float(metrics.rmse_paper) * 30 / 1000, rel=1e-12)
    with pytest.raises(ValueError, match="definition"):
        statistics(e, "mean")
    with pytest.raises(ValueError, match="standard"):
        statistics(e, "standard", n=1000)


@pytest.mark.slow
def test_comparison_run_writes_tables_and_figures(tmp_path):
    res = comparison.run()
    assert isinstance(res.table2, pd.DataFrame) and set(res.runs) == {
        (m, c) for m in comparison.SIM_MODES for c in comparison.CONTROLLERS
    }
    assert res.loop_gain.value == pytest.approx(0.01 * res.loop_gain.g * 10 / 0.375 * 50)
    text = comparison_report.write(res, tmp_path)
    stats = ["MAE", "ME", "RMSE", "MAX", "MIN"]
    cols = [
        "method",
        "mode",
        "integrator",
        "signal",
        "definition",
        *stats,
        *(f"paper_{k}" for k in stats),
    ]
    for name, noise in (("table2.csv", False), ("table3.csv", True)):
        df = pd.read_csv(tmp_path / name)
        assert set(cols) <= set(df.columns)
        assert set(df.method) == {"Proposal", "AFC"}
        assert set(df["mode"]) == {"sampled", "continuous"}
        assert {"theta", "e"} <= set(df.signal) and set(df.definition) == {"paper", "standard"}
        for method, paper in comparison.PAPER[noise].items():
            rows = df[df.method == method]
            np.testing.assert_allclose(
                rows[["paper_MAE", "paper_MIN"]].to_numpy(),
                np.tile([paper[0], paper[4]], (len(rows), 1)),
            )
        # the hypothesis: the printed tables are statistics of theta with RMSE = sqrt(sum)/N
        best = df.loc[df.groupby("method")["rel_dist"].idxmin()]
        assert set(best.signal) <= {"theta", "y"} and set(best.definition) == {"paper"}
        e_paper = df[(df.signal == "e") & (df.definition == "paper")]
        np.testing.assert_allclose(e_paper.MAX, 0.3)  # e(0) = theta0 - x_d(0)
    for fig in ("fig13_theta.png", "fig14_error.png", "fig15_u.png"):
        assert (tmp_path / fig).stat().st_size > 10_000
        assert f"![]({fig})" in text
    assert "statistics of theta with the paper RMSE" in text
