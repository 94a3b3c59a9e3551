"""Plants with several inputs: the unit-vector and componentwise laws against independent
NumPy loops, their theorems along runs where the bounds hold, the gain designs by hand."""

import dataclasses

import _reference as R
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from boundjax.engine import library, mimo
from boundjax.engine.controllers import Sat, Sign, Tanh, required_gain
from boundjax.engine.plants import plant_class
from boundjax.engine.signals import ChannelSines, Custom, Sines, stepped
from boundjax.engine.simulate import Scenario, Sim, simulate, simulate_batch

jax.config.update("jax_enable_x64", True)

G_CONST = np.array([[2.0, 0.3], [0.2, 1.5]])


@plant_class
@dataclasses.dataclass(frozen=True)
class Coupled:
    """y'' = F + G (u + d): F = [-y1', 0.5 sin y2], a constant diagonally dominant G."""

    k: float = 1.0
    order = 2
    inputs = 2

    def f(self, x, t):
        return jnp.stack([-self.k * x[2], 0.5 * jnp.sin(x[1])])

    def g(self, x, t):
        return jnp.asarray(G_CONST) + 0.0 * x[0]


def _sines(amp, omega, offset=(0.0, 0.0)):
    return ChannelSines(np.array(amp), np.array(omega), np.zeros(2), np.array(offset))


def _xd(amp, omega, offset):
    a, w, o = (np.asarray(v) for v in (amp, omega, offset))
    return lambda t: np.array([a * np.sin(w * t) + o, a * w * np.cos(w * t)])


def _arm_reference(x0, n, alpha, K, g_low, beta, sigma):
    """The arm's loop in NumPy from Lagrange's equations (``_reference.arm_lagrange``):
    q'' = M^-1 (u + d - C q' - grav)."""
    xd = _xd([0.4, 0.3], [1.0, 2.0], [0.2, -0.1])
    d = lambda t: np.array([0.5 * np.sin(3.0 * t), 0.5 * np.sin(1.0 * t)])  # noqa: E731
    F, G = R.arm_lagrange()
    return R.unit_vector_loop(F, G, 2, 2, x0, 0.01, n, alpha, K, g_low, [beta, 1.0], sigma, xd, d)


def _arm_scenario(ctrl, x0):
    return Scenario(
        plant=library.TwoLinkArm(), controller=ctrl,
        reference=_sines([0.4, 0.3], [1.0, 2.0], [0.2, -0.1]), x0=np.asarray(x0), Ts=0.01,
        disturbance=_sines([0.5, 0.5], [3.0, 1.0]), noise=_sines([0.0, 0.0], [1.0, 1.0]),
    )  # fmt: skip


@pytest.mark.parametrize(
    "switching, sigma",
    [(Tanh(2.0), lambda r: np.tanh(2.0 * r)), (Sat(0.5), lambda r: np.clip(r / 0.5, -1, 1))],
)
def test_unit_vector_law_on_the_arm_equals_a_numpy_loop_from_its_lagrangian(switching, sigma):
    """A sampled loop gain below 2 (Ts ||G|| (K / g_low) sigma'(0) = 1.3): no chattering
    to amplify rounding differences between the two loops."""
    ctrl = mimo.UnitVectorController(
        alpha=1.0, beta=5.0, g_low=0.15, gain=5.0, switching=switching, inputs=2
    )
    x0 = [0.3, -0.2, 0.0, 0.1]
    met, tr = simulate(_arm_scenario(ctrl, x0), Sim(300, trace_every=1))
    ref = _arm_reference(x0, 300, 1.0, 5.0, 0.15, 5.0, sigma)
    assert float(met.loop_gain) < 2.0
    cols = met.columns()
    for k in ("mae", "max_abs_e", "rmse", "peak_u"):
        np.testing.assert_allclose(float(cols[k]), ref[k][0], rtol=1e-9, err_msg=k)
    en = np.linalg.norm(ref["e"][:, 0], axis=-1)
    np.testing.assert_allclose(np.asarray(tr.e), ref["e"][:, 0], rtol=1e-8, atol=1e-12)
    # per channel: the channel's own e and u
    e0 = np.abs(ref["e"][:, 0, 0])
    np.testing.assert_allclose(float(cols["mae_0"]), e0.mean(), rtol=1e-9)
    np.testing.assert_allclose(
        float(cols["max_abs_e_1"]), np.abs(ref["e"][:, 0, 1]).max(), rtol=1e-9
    )
    np.testing.assert_allclose(float(cols["max_abs_e"]), en.max(), rtol=1e-9)
    u = ref["u"][:, 0]
    tv = np.abs(np.diff(u, axis=0)).sum()
    np.testing.assert_allclose(float(cols["tv_u"]), tv, rtol=1e-9)  # summed over inputs
    np.testing.assert_allclose(float(cols["energy"]), (u * u).sum() * 0.01, rtol=1e-9)


def test_componentwise_law_equals_a_numpy_loop():
    plant = Coupled()
    K, g_low = np.array([4.0, 3.0]), np.array([2.0, 1.5])
    ctrl = mimo.ComponentwiseController(
        alpha=1.0, beta=3.0, g_low=g_low, gain=K, switching=Tanh(10.0), inputs=2
    )
    scn = Scenario(
        plant=plant, controller=ctrl, reference=_sines([0.4, 0.3], [1.0, 2.0], [0.2, -0.1]),
        x0=np.array([0.3, -0.2, 0.0, 0.1]), Ts=0.01, disturbance=_sines([0.5, 0.5], [3.0, 1.0]),
        noise=_sines([0.0, 0.0], [1.0, 1.0]),
    )  # fmt: skip
    met, _ = simulate(scn, Sim(300))

    def F(x, t):
        return np.stack([-x[:, 2], 0.5 * np.sin(x[:, 1])], axis=-1)

    def G(x, t):
        return np.broadcast_to(G_CONST, (x.shape[0], 2, 2))

    d = lambda t: np.array([0.5 * np.sin(3.0 * t), 0.5 * np.sin(1.0 * t)])  # noqa: E731
    xd = _xd([0.4, 0.3], [1.0, 2.0], [0.2, -0.1])
    ref = R.unit_vector_loop(
        F, G, 2, 2, scn.x0, 0.01, 300, 1.0, K, g_low, [3.0, 1.0], lambda s: np.tanh(10.0 * s),
        xd, d, law="componentwise",
    )  # fmt: skip
    for k in ("mae", "max_abs_e", "peak_u"):
        np.testing.assert_allclose(float(getattr(met, k)), ref[k][0], rtol=1e-9, err_msg=k)


def test_a_batch_of_arms_is_the_rows_run_alone_and_a_diverging_row_is_frozen():
    ctrl = mimo.UnitVectorController(alpha=2.0, beta=5.0, g_low=0.15, gain=30.0,
                                     switching=Tanh(20.0), inputs=2)  # fmt: skip
    rows = [
        _arm_scenario(ctrl, x0) for x0 in ([0.3, -0.2, 0, 0.1], [0.0, 0.5, 0, 0], [50.0, 0, 0, 0])
    ]
    rows[2] = dataclasses.replace(rows[2], x_max=10.0)  # leaves |x| <= 10 at once
    batch = jax.tree.map(lambda *a: np.stack([np.asarray(v, float) for v in a]), *rows)
    met, _ = simulate_batch(batch, Sim(200))
    for i in range(2):
        alone, _ = simulate(rows[i], Sim(200))
        np.testing.assert_allclose(float(met.mae[i]), float(alone.mae), rtol=1e-12)
    assert list(np.asarray(met.diverged)) == [False, False, True]


def _bounded_run(ctrl, n=400):
    scn = Scenario(
        plant=Coupled(), controller=ctrl, reference=_sines([0.3, 0.2], [1.0, 1.5]),
        x0=np.array([0.4, -0.3, 0.0, 0.0]), Ts=1e-4, disturbance=_sines([0.2, 0.1], [2.0, 3.0]),
        noise=_sines([0.0, 0.0], [1.0, 1.0]),
    )  # fmt: skip
    return simulate(scn, Sim(n, mode="continuous", substeps=2, trace_every=1))


def _rates(tr):
    V, t = np.asarray(tr.V), np.asarray(tr.t)
    live = V > 1e-6  # outside the layer where the sampled log chatters
    both = live[:-1] & live[1:]
    return (np.diff(V) / np.diff(t))[both] / V[:-1][both]


def test_unit_vector_theorem_lyapunov_decrease_where_the_bounds_hold():
    alpha, box = 2.0, 2.0  # ||y'|| <= 2 along the run (checked), so ||F|| <= sqrt(4 + 0.25)
    low = float(np.linalg.eigvalsh(0.5 * (G_CONST + G_CONST.T))[0])
    ctrl = mimo.UnitVectorController(
        alpha=alpha, beta=1.0, g_low=low, gbar=float(np.linalg.norm(G_CONST, 2)), fbar=2.07,
        eps=0.23, delta1=0.4, delta2=0.7, nu=box, switching=Sign(), inputs=2,
    )  # fmt: skip
    met, tr = _bounded_run(ctrl)
    for flag in ("holds_fbar", "holds_g_low", "holds_gbar", "holds_eps", "holds_nu", "holds_gain"):
        assert float(getattr(met, flag)) == 1.0, flag
    np.testing.assert_allclose(float(met.min_g), low, rtol=1e-12)
    rate = _rates(tr)
    assert rate.size > 50 and np.all(rate <= -2 * alpha * 0.95)


def test_componentwise_theorem_lyapunov_decrease_where_the_bounds_hold():
    alpha = 2.0
    ctrl = mimo.ComponentwiseController(
        alpha=alpha, beta=1.0, g_low=np.array([2.0, 1.5]), gbar=G_CONST, fbar=np.array([2.0, 0.5]),
        eps=0.2, delta1=0.3, delta2=0.7, nu=2.0, switching=Sign(), inputs=2,
    )  # fmt: skip
    met, tr = _bounded_run(ctrl)
    for flag in ("holds_fbar", "holds_g_low", "holds_gbar", "holds_eps", "holds_nu", "holds_gain"):
        assert float(getattr(met, flag)) == 1.0, flag
    M = mimo.coupling(G_CONST, np.array([2.0, 1.5]))
    mu = float(np.linalg.eigvalsh(0.5 * (M + M.T))[-1])
    rate = _rates(tr)
    assert rate.size > 50 and np.all(rate <= -2 * alpha * (1 - mu) * 0.95)


def test_unit_vector_gain_is_the_siso_theorem_on_norms():
    ctrl = mimo.UnitVectorController(
        alpha=1.0, beta=2.0, g_low=0.5, fbar=3.0, gbar=2.0, eps=0.25, delta1=0.5, delta2=0.7,
        nu=1.5, inputs=2,
    )  # fmt: skip
    want = 3.0 + 0.7 + 2.0 * (1.5 + 0.5) + 2.0 * 0.25  # eq. (18)'s form
    assert float(ctrl.stated_gain()) == pytest.approx(want)
    assert float(ctrl.stated_gain()) == required_gain(
        2, beta=2.0, fbar=3.0, gbar=2.0, eps=0.25, delta=(0.5, 0.7), nu=(1.5,)
    )


def test_componentwise_gain_solves_the_coupled_inequality_by_hand():
    g_low, gbar = np.array([2.0, 1.0]), np.array([[3.0, 0.5], [0.4, 2.0]])
    K = np.asarray(
        mimo.componentwise_gain(
            2, beta=1.0, fbar=np.array([1.0, 2.0]), g_low=g_low, gbar=gbar, eps=0.1,
            delta=(0.5, 0.5), nu=(1.0,),
        )
    )  # fmt: skip
    # b_i = fbar_i + delta2 + beta (nu + delta1) + (sum_j gbar_ij) eps
    b = np.array([1.0 + 0.5 + 1.5 + 3.5 * 0.1, 2.0 + 0.5 + 1.5 + 2.4 * 0.1])
    M = np.array([[0.0, 0.5 / 1.0], [0.4 / 2.0, 0.0]])
    np.testing.assert_allclose(K, np.linalg.solve(np.eye(2) - M, b), rtol=1e-12)
    np.testing.assert_allclose((np.eye(2) - M) @ K, b, rtol=1e-12)
    assert float(mimo.spectral_radius(M)) == pytest.approx(np.sqrt(0.5 * 0.2))


def test_an_infeasible_componentwise_design_is_refused_naming_rho():
    ctrl = mimo.ComponentwiseController(
        alpha=1.0, beta=1.0, g_low=np.array([0.2, 0.3]), gbar=np.array([[1.0, 0.5], [0.5, 1.0]]),
        fbar=1.0, eps=0.1, delta1=0.1, delta2=0.1, nu=1.0, inputs=2,
    )  # fmt: skip
    with pytest.raises(ValueError, match=r"rho\(M\) = 2\.041 >= 1"):
        ctrl.check_relations("controllers.cw")
    assert np.all(np.isnan(np.asarray(ctrl.stated_gain())))


def test_g_measures_are_numpy_eigenvalues_and_norms():
    rng = np.random.default_rng(0)
    for m in (2, 3):
        for _ in range(5):
            A = rng.normal(size=(m, m))
            low, norm_sq = mimo.g_measures(tuple(tuple(row) for row in A))
            assert float(low) == pytest.approx(np.linalg.eigvalsh(0.5 * (A + A.T))[0], rel=1e-10)
            assert float(norm_sq) == pytest.approx(np.linalg.norm(A, 2) ** 2, rel=1e-10)


def test_the_arm_over_every_elbow_angle_is_not_diagonally_dominant_enough():
    """G = M(q)^-1 of the Acrobot arm: at q2 = 0 its first row is not diagonally dominant
    (|G12| > G11) yet rho(M) < 1 there; over every q2, rho(M) >= 1 and the componentwise
    design is infeasible."""
    arm = library.TwoLinkArm()
    Gs = np.array([np.asarray(arm.fg(jnp.array([0.0, q2, 0, 0]), 0.0)[1])
                   for q2 in np.linspace(-np.pi, np.pi, 61)])  # fmt: skip
    at0 = Gs[30]
    assert abs(at0[0, 1]) > at0[0, 0]
    assert float(mimo.spectral_radius(mimo.coupling(np.abs(at0), np.diag(at0)))) < 1.0
    g_low, gbar = Gs[:, [0, 1], [0, 1]].min(0), np.abs(Gs).max(0)
    assert float(mimo.spectral_radius(mimo.coupling(gbar, g_low))) >= 1.0


def test_channel_sines_take_channels_apart():
    sig = ChannelSines(np.array([[1.0, 2.0], [0.5, 0.0]]), np.array([[1.0, 2.0], [3.0, 1.0]]),
                       np.zeros((2, 2)), np.array([0.1, -0.1]))  # fmt: skip
    t = 0.7
    want = [0.1 + np.sin(t) + 0.5 * np.sin(3 * t), -0.1 + 2 * np.sin(2 * t)]
    np.testing.assert_allclose(np.asarray(sig(t)), want, rtol=1e-12)
    np.testing.assert_allclose([float(sig.channel(i)(t)) for i in range(2)], want, rtol=1e-12)
    assert isinstance(sig.channel(0), Sines)


def _custom_sine(t, p):
    return p[0] * jnp.sin(p[1] * t)


def test_stepped_signals_are_the_signal_at_t_and_t_plus_dt():
    """One sin/cos per sine gives x(t) and x(t + dt) (the rollouts' d at RK4's t + h/2 and
    t + h) as NumPy's sines do, over long times too; other signals are evaluated twice."""
    sig = Sines(np.array([0.3, 1.2]), np.array([2.5, 0.7]), np.array([0.4, -1.0]), 0.2)
    dt = 0.005
    at = stepped(sig, dt)
    for t in (0.0, 0.37, 123.456, 2.0e4):
        want = [0.2 + np.sum(sig.amplitude * np.sin(sig.omega * tt + sig.phase))
                for tt in (t, t + dt)]  # fmt: skip
        # either way the argument omega t + phase is rounded: a few ulp of it
        atol = 4 * np.finfo(float).eps * (1 + 2.5 * (t + dt)) * 1.5
        np.testing.assert_allclose([float(v) for v in at(t)], want, rtol=0, atol=atol)
    other = Custom(params=(2.0, 3.0), fn=_custom_sine)
    got = [float(v) for v in stepped(other, dt)(1.5)]
    assert got == [float(other(1.5)), float(other(1.5 + dt))]
