"""The simulator against independent references: matrix exponentials, NumPy loops, FD."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _reference import example1_euler, expm, zoh

from boundjax.engine import examples
from boundjax.engine.controllers import BoundController, Sat, Tanh
from boundjax.engine.plants import AffinePlant
from boundjax.engine.pytree import replace
from boundjax.engine.signals import Sines
from boundjax.engine.simulate import Scenario, Sim, rollout_one, simulate, simulate_batch, stack

K_SPRING, C_DAMP, OMEGA_D, AMP_D = 4.0, 0.5, 3.0, 0.7


def _linear_f(x, t, p):
    return -p["k"] * x[0] - p["c"] * x[1]


def _unit_g(x, t, p):
    return 1.0 + 0.0 * x[0]


LINEAR = AffinePlant({"k": K_SPRING, "c": C_DAMP}, _linear_f, _unit_g, order=2)
# alpha = 0 and |s| < phi: u = -(K / (g_low phi)) (x2 + beta x1), a linear feedback.
LINEAR_FEEDBACK = BoundController(
    alpha=0.0, beta=2.0, g_low=1.0, gain=3.0, switching=Sat(1.0), order=2
)
ZERO_INPUT = replace(LINEAR_FEEDBACK, gain=0.0)
X0 = np.array([1.0, -0.5])


def _linear_scenario(controller, Ts, disturbance=None):
    disturbance = Sines(0.0) if disturbance is None else disturbance
    return Scenario(
        plant=LINEAR,
        controller=controller,
        reference=Sines(0.0),
        x0=X0,
        Ts=Ts,
        disturbance=disturbance,
    )


def _final_state(scn, sim):
    """x at the last trace sample, t = (n_steps - 1) Ts."""
    return np.asarray(simulate(scn, sim)[1].x[-1])


@pytest.mark.parametrize("method, order", [("euler", 1), ("rk4", 4)])
@pytest.mark.slow
def test_integrator_order_with_time_varying_disturbance(method, order):
    # x'' = -k x - c x' + A sin(w t): exact by augmenting z = [x1, x2, sin wt, cos wt].
    # RK4 stays 4th order only if d(t) is evaluated at its stages.
    A = np.array(
        [[0, 1, 0, 0], [-K_SPRING, -C_DAMP, AMP_D, 0], [0, 0, 0, OMEGA_D], [0, 0, -OMEGA_D, 0]],
        float,
    )
    T = 2.0
    errors = []
    for n in (40, 80, 160):
        Ts = T / n
        scn = _linear_scenario(ZERO_INPUT, Ts, Sines(AMP_D, OMEGA_D))
        x = _final_state(scn, Sim(n + 1, integrator=method, trace_every=1))
        exact = (expm(A * T) @ np.r_[X0, 0.0, 1.0])[:2]
        errors.append(np.abs(x - exact).max())
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(np.abs(rates - order) < 0.15), (errors, rates)


def test_sampled_mode_is_an_exact_zero_order_hold():
    # A linear loop under ZOH: x_{k+1} = Phi x_k + Gamma u_k with u_k = -Kfb x_k.
    Ts, n = 0.05, 60
    A = np.array([[0, 1], [-K_SPRING, -C_DAMP]], float)
    Phi, Gamma = zoh(A, np.array([0.0, 1.0]), Ts)
    ctrl = LINEAR_FEEDBACK
    kfb = 3.0 * np.array([2.0, 1.0])  # K / (g_low phi) [beta, 1]; |s| < phi = 1: linear
    scn = replace(_linear_scenario(ctrl, Ts), x0=np.array([0.2, -0.1]))
    x = np.array([0.2, -0.1])
    xs = []
    for _ in range(n):
        xs.append(x)
        x = Phi @ x + Gamma * (-kfb @ x)
    trace = simulate(scn, Sim(n, integrator="rk4", substeps=8, trace_every=1))[1]
    np.testing.assert_allclose(np.asarray(trace.x), np.array(xs), atol=1e-9)


def test_continuous_mode_matches_the_closed_loop_exponential():
    # Control re-evaluated at every stage: the closed loop is x' = (A - B Kfb) x exactly.
    Ts, n = 0.05, 41
    ctrl = LINEAR_FEEDBACK
    kfb = 3.0 * np.array([2.0, 1.0])
    Acl = np.array([[0, 1], [-K_SPRING, -C_DAMP]]) - np.outer([0, 1], kfb)
    x0 = np.array([0.2, -0.1])
    scn = replace(_linear_scenario(ctrl, Ts), x0=x0)
    x = _final_state(scn, Sim(n, mode="continuous", substeps=4, trace_every=1))
    np.testing.assert_allclose(x, expm(Acl * (n - 1) * Ts) @ x0, atol=1e-8)


def test_example1_matches_a_plain_numpy_loop():
    n = 3000
    t, x, e, u = example1_euler(n)
    scn, sim = examples.example1("sign", n_steps=n, trace_every=1)
    scn = replace(scn, transient=0.5)
    m, tr = simulate(scn, sim)
    np.testing.assert_allclose(np.asarray(tr.x)[:, 0], x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(tr.u), u, rtol=0, atol=1e-7)
    late = t >= 0.5
    ul = u[late]
    assert float(m.sign_changes) == np.sum(ul[1:] * ul[:-1] < 0)
    np.testing.assert_allclose(float(m.tv_u), np.abs(np.diff(ul)).sum(), rtol=1e-9)
    np.testing.assert_allclose(float(m.mae), np.abs(e).mean(), rtol=1e-12)
    np.testing.assert_allclose(float(m.rmse_paper), np.sqrt((e**2).sum()) / n, rtol=1e-12)
    np.testing.assert_allclose(float(m.rmse), np.sqrt((e**2).mean()), rtol=1e-12)
    assert float(m.max_e) == pytest.approx(e.max()) and float(m.min_e) == pytest.approx(e.min())
    band = float(scn.band)
    inside = np.abs(e) <= band
    assert float(m.entry_time) == pytest.approx(t[np.argmax(inside)])
    last_out = np.nonzero(~inside)[0].max()
    assert float(m.settling_time) == pytest.approx(t[last_out] + 1e-3)
    np.testing.assert_allclose(float(m.energy), (u**2).sum() * 1e-3, rtol=1e-12)


def _ex2_batch(n_steps=400):
    scn, sim = examples.example2("tanh", n_steps=n_steps, integrator="rk4")
    rows = []
    for alpha, q, theta0 in [(200.0, 50.0, 0.3), (50.0, 20.0, -0.2), (10.0, 5.0, 0.1)]:
        c = replace(scn.controller, alpha=alpha, switching=Tanh(q))
        rows.append(replace(scn, controller=c, x0=np.array([theta0, 0.0]), x_max=50.0))
    return rows, sim


@pytest.mark.slow
def test_vmap_equals_a_loop_of_single_rollouts():
    rows, sim = _ex2_batch()
    batch = simulate_batch(stack(rows), sim)[0]
    for i, row in enumerate(rows):
        single = simulate(row, sim)[0]
        for name, v in vars(single).items():
            np.testing.assert_allclose(
                np.asarray(getattr(batch, name))[i],
                np.asarray(v),
                rtol=1e-12,
                atol=1e-12,
                err_msg=name,
            )


def test_diverging_row_is_flagged_and_others_unaffected():
    rows, sim = _ex2_batch()
    bad = replace(rows[1], controller=replace(rows[1].controller, gain=1e6))  # blows up at once
    batch = simulate_batch(stack([rows[0], bad, rows[2]]), sim)[0]
    assert list(np.asarray(batch.diverged)) == [False, True, False]
    assert np.isfinite(float(batch.diverge_time[1])) and np.isinf(float(batch.settling_time[1]))
    assert np.all(np.isfinite(np.asarray(batch.mae)))  # frozen, not NaN-poisoned
    for i in (0, 2):
        np.testing.assert_allclose(
            float(batch.mae[i]), float(simulate(rows[i], sim)[0].mae), rtol=1e-12
        )


def test_new_numbers_do_not_recompile():
    rows, sim = _ex2_batch(n_steps=50)
    simulate(rows[0], sim)
    before = rollout_one._cache_size()
    for row in rows[1:]:
        simulate(replace(row, Ts=2e-3, band=0.1), sim)
    assert rollout_one._cache_size() == before


def _ex2_objective(params, n_steps=300):
    q, alpha, beta = params
    scn, sim = examples.example2("tanh", n_steps=n_steps, integrator="rk4", theta0=0.2)
    c = replace(scn.controller, alpha=alpha, beta=beta, switching=Tanh(q))
    from boundjax.engine.simulate import rollout

    m = rollout(sim, replace(scn, controller=c))[0]
    return m.rmse + 1e-6 * m.tv_u


def test_grad_matches_central_finite_differences():
    p = jnp.array([20.0, 50.0, 10.0])
    f = jax.jit(_ex2_objective)
    grad = np.asarray(jax.jit(jax.grad(_ex2_objective))(p))
    for i in range(3):
        h = 1e-5 * float(p[i])
        fd = (float(f(p.at[i].add(h))) - float(f(p.at[i].add(-h)))) / (2 * h)
        assert grad[i] == pytest.approx(fd, rel=1e-5), (i, grad[i], fd)
    assert np.all(grad != 0)


def test_lyapunov_decreases_at_the_theorem_rate_until_the_sampling_band():
    # Example 1 with the bounds of eq. (6) (K = 6), where Assumptions 2.1-2.4 hold:
    # V' <= -2 alpha V, so V(t_k) <= V(0) exp(-2 alpha t_k) until e reaches the band that
    # one sample of |e'| can cross; inside it, |e| stays below Ts max|e'|.
    Ts, alpha = 1e-4, 20.0
    scn, sim = examples.example1(
        "sign", gain="theorem", Ts=Ts, n_steps=20_000, integrator="rk4", trace_every=1
    )
    m, tr = simulate(scn, sim)
    assert all(
        float(getattr(m, f"holds_{k}")) == 1.0 for k in ("fbar", "g_low", "gbar", "eps", "delta1")
    )
    t, V, e = (np.asarray(a) for a in (tr.t, tr.V, tr.e))
    max_rate = 3 + 1 + 2 * (alpha * abs(e).max() + 6.0) + 2 * 1.0  # bound on |e'|
    band = Ts * max_rate
    k_in = np.argmax(np.abs(e) <= band)
    assert k_in > 0
    assert np.all(V[: k_in + 1] <= V[0] * np.exp(-2 * alpha * t[: k_in + 1]) * (1 + 1e-9))
    assert np.all(np.diff(V[: k_in + 1]) < 0)
    assert np.abs(e[k_in:]).max() <= band


def test_tanh_removes_chattering():
    tv = {}
    for sw in ("sign", "tanh"):
        scn, sim = examples.example1(sw, n_steps=3000)
        tv[sw] = float(simulate(replace(scn, transient=0.2), sim)[0].tv_u)
    assert tv["tanh"] < 1e-2 * tv["sign"], tv


def test_float32_agrees_with_float64_on_a_smooth_case():
    out = {}
    for dtype in ("float32", "float64"):
        scn, sim = examples.example2("tanh", n_steps=500, integrator="rk4", dtype=dtype)
        m = simulate(scn, sim)[0]
        assert m.mae.dtype == jnp.dtype(dtype)
        out[dtype] = float(m.mae)
    assert out["float32"] == pytest.approx(out["float64"], rel=1e-3)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(n_steps=0), "n_steps"),
        (dict(n_steps=10, mode="discrete"), "mode"),
        (dict(n_steps=10, integrator="rk45"), "integrator"),
        (dict(n_steps=10, substeps=0), "substeps"),
        (dict(n_steps=10, trace_every=3), "trace_every"),
        (dict(n_steps=10, dtype="float16"), "dtype"),
    ],
)
def test_bad_structure_is_rejected_by_name(kwargs, field):
    with pytest.raises(ValueError, match=f"Sim.{field}"):
        Sim(**kwargs)


def test_unknown_field_is_rejected_by_name():
    scn, _ = examples.example1(n_steps=10)
    with pytest.raises(ValueError, match="alhpa"):
        replace(scn.controller, alhpa=1.0)
    with pytest.raises(ValueError, match="switching"):
        examples.example1("tanhh", n_steps=10)


def test_reference_derivatives_come_from_autodiff():
    from boundjax.engine.signals import Custom, Sum, derivatives

    def cubic(t, p):
        return p * t**3

    sig = Sum((Sines(2.0, 3.0, 0.5, offset=1.0), Custom(0.5, cubic)))
    t = 0.7
    xd, xd1, xd2 = (float(v) for v in derivatives(sig, t))
    assert xd == pytest.approx(1 + 2 * math.sin(3 * t + 0.5) + 0.5 * t**3)
    assert xd1 == pytest.approx(6 * math.cos(3 * t + 0.5) + 1.5 * t**2)
    assert xd2 == pytest.approx(-18 * math.sin(3 * t + 0.5) + 3 * t)


@pytest.mark.slow
def test_checkpointed_step_gives_the_same_gradient_with_fewer_residuals():
    # Sim(checkpoint=True) rematerialises the sample body in reverse mode: same numbers,
    # residuals O(steps x carry) instead of O(steps x body).
    scn, sim = examples.example2("tanh", n_steps=300, integrator="rk4", theta0=0.2)
    from boundjax.engine.simulate import rollout

    def loss(q, sim):
        c = replace(scn.controller, switching=Tanh(q))
        return rollout(sim, replace(scn, controller=c))[0].rmse

    grads, residuals = [], []
    for ck in (False, True):
        s = replace(sim, checkpoint=ck)
        grads.append(float(jax.grad(loss)(20.0, s)))
        _, vjp = jax.vjp(lambda q, s=s: loss(q, s), 20.0)
        residuals.append(sum(a.nbytes for a in jax.tree.leaves(vjp)))
    assert grads[1] == pytest.approx(grads[0], rel=1e-12)
    assert residuals[1] < residuals[0] / 3
