"""Metrics and flags that mean what they say: accumulators safe after divergence, unknown
(NaN) is not violated (0), the theorem's gain inequality, the sampled loop gain."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from boundjax.engine import examples, gains, pairs
from boundjax.engine.controllers import BoundController, Tanh
from boundjax.engine.plants import AffinePlant
from boundjax.engine.pytree import replace
from boundjax.engine.signals import Sines
from boundjax.engine.simulate import Scenario, Sim, simulate, simulate_batch, stack


def test_every_accumulator_stays_finite_after_a_blow_up():
    scn, sim = examples.example2("tanh", n_steps=300)
    bad = replace(scn, controller=replace(scn.controller, gain=1e12))  # inf within a sample
    m, _ = simulate(bad, sim)
    assert bool(m.diverged)
    for field in ("mae", "me", "rmse", "energy", "tv_u", "peak_u", "max_abs_e"):
        assert np.isfinite(float(getattr(m, field))), field


def _sqrt_f(x, t, p):  # NaN for x < 0: f is unknown there, the state is finite
    return jnp.sqrt(x[0]) * p["a"]


def _unit_g(x, t, p):
    return 1.0 + 0.0 * x[0]


def test_a_non_finite_f_makes_the_flags_unknown_not_violated():
    plant = AffinePlant({"a": 0.1}, _sqrt_f, _unit_g, order=1)
    c = BoundController(alpha=1.0, g_low=0.5, fbar=10.0, gbar=2.0, eps=1.0, delta1=1.0, order=1)
    scn = Scenario(plant, c, Sines(0.0, offset=5.0), np.array([5.5]), 0.01)  # x stays > 0
    sim = Sim(50, dtype="float64")
    ok, _ = simulate(scn, sim)
    assert float(ok.holds_fbar) == 1.0 and float(ok.holds_g_low) == 1.0
    neg, _ = simulate(replace(scn, x0=np.array([-0.5])), sim)  # f = sqrt(-0.5): NaN
    assert math.isnan(float(neg.holds_fbar)) and math.isnan(float(neg.holds_g_low))
    assert float(neg.holds_delta1) == 1.0  # the reference is known whatever the state


def test_the_gain_flag_checks_the_theorems_inequality_with_the_stated_bounds():
    paper, sim = examples.example1("tanh", gain="paper", n_steps=20)  # K = 5 < 6 needed
    theorem, _ = examples.example1("tanh", gain="theorem", n_steps=20)  # K from the bounds
    m, _ = simulate(paper, sim)
    assert float(m.holds_gain) == 0.0 and float(simulate(theorem, sim)[0].holds_gain) == 1.0
    assert [float(m.holds_fbar), float(m.holds_eps)] == [1.0, 1.0]  # the bounds alone hold
    six = replace(paper, controller=replace(paper.controller, gain=6.0))
    batch = simulate_batch(stack([paper, six]), sim)[0]
    assert np.asarray(batch.holds_gain).tolist() == [0.0, 1.0]
    ex2, sim2 = examples.example2("tanh", n_steps=20)  # a lumped gain, fbar not stated
    assert math.isnan(float(simulate(ex2, sim2)[0].holds_gain))


@pytest.mark.parametrize("q, sensitive", [(20.0, 0.0), (50.0, 1.0)])
def test_the_per_row_loop_gain_matches_the_closed_form(q, sensitive):
    scn, sim = examples.example2("tanh", q=q, n_steps=20)
    m, _ = simulate(scn, sim)
    want = gains.loop_gain(scn.plant, scn.controller, scn.Ts)
    assert float(m.loop_gain) == pytest.approx(want.value, rel=1e-12)
    assert float(m.loop_gain) == pytest.approx(1e-3 * 1.4634146 * 10 / 0.375 * q, rel=1e-6)
    assert float(m.precision_sensitive) == sensitive


def test_sign_switching_has_an_infinite_loop_gain():
    scn, sim = examples.example2("sign", n_steps=20)
    m, _ = simulate(scn, sim)
    assert math.isinf(float(m.loop_gain)) and float(m.precision_sensitive) == 1.0
    assert float(Tanh(4.0).slope()) == 4.0


@pytest.mark.parametrize("integrator, mode", [("rk4", "sampled"), ("rk4", "continuous")])
def test_flags_see_the_integrator_stages_not_only_the_samples(integrator, mode):
    """d = 10 sin(pi t / Ts) is zero at every t_k and +-10 at the RK4 midpoints."""
    scn, _ = examples.example1("tanh", gain="theorem", n_steps=20)
    Ts = float(scn.Ts)
    spiky = replace(scn, disturbance=Sines(10.0, math.pi / Ts, 0.0))
    sim = Sim(20, mode=mode, integrator=integrator, dtype="float64")
    m, _ = simulate(spiky, sim)
    assert float(m.max_abs_d) == pytest.approx(10.0, rel=1e-9)
    assert float(m.holds_eps) == 0.0  # eps = 1 is violated where the plant is evaluated
    euler, _ = simulate(spiky, Sim(20, integrator="euler", dtype="float64"))
    assert float(euler.max_abs_d) < 1e-9 and float(euler.holds_eps) == 1.0  # Euler: only t_k


def test_sample_flags_are_an_explicit_choice():
    scn, _ = examples.example1("tanh", gain="theorem", n_steps=20)
    spiky = replace(scn, disturbance=Sines(10.0, math.pi / float(scn.Ts), 0.0))
    m, _ = simulate(spiky, Sim(20, flags="samples", dtype="float64"))
    assert float(m.max_abs_d) < 1e-9 and float(m.holds_eps) == 1.0  # what "samples" means
    with pytest.raises(ValueError, match="Sim.flags"):
        Sim(20, flags="midpoints")


def _growing_f(x, t, p):  # f and g grow with t: a frozen trajectory's later evaluations
    return p["a"] * t + 0.0 * x[0]  # would raise the maxima if they were counted


def _growing_g(x, t, p):
    return 1.0 + p["b"] * t + 0.0 * x[0]


@pytest.mark.parametrize(
    "integrator, flags", [("rk4", "stages"), ("rk4", "samples"), ("euler", "stages")]
)
def test_the_plant_extremes_stop_at_divergence(integrator, flags):
    plant = AffinePlant({"a": 1e3, "b": 10.0}, _growing_f, _growing_g, order=1)
    c = BoundController(alpha=1.0, g_low=0.5, fbar=10.0, gbar=2.0, eps=1.0, delta1=1.0, order=1)
    scn = Scenario(plant, c, Sines(0.0), np.array([0.0]), 0.01, x_max=1.0)
    m, _ = simulate(scn, Sim(100, integrator=integrator, flags=flags, dtype="float64"))
    assert bool(m.diverged) and float(m.diverge_time) < 0.5  # of a 1 s horizon
    # the last counted sample is t_n-1 = diverge_time - Ts; RK4's stages reach diverge_time
    staged = integrator == "rk4" and flags == "stages"
    t_last = float(m.diverge_time) - (0.0 if staged else 0.01)
    assert float(m.max_abs_f) == pytest.approx(1e3 * t_last, rel=1e-12)
    assert float(m.max_g) == pytest.approx(1.0 + 10.0 * t_last, rel=1e-12)
    assert float(m.min_g) == 1.0 and float(m.max_abs_x2) == 0.0


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_magnitude_maximum_is_the_ieee_maximum_of_magnitudes_and_minus_inf(dtype):
    """NumPy's maximum bit for bit: NaN where either is NaN (of either sign, through |v|),
    -inf below everything, subnormals in order (XLA:CPU's own float maximum takes them for
    zero: its only difference from jnp.maximum); a pair part by part; and jnp.maximum's
    derivative (the tuning job differentiates the peak |u|)."""
    rng = np.random.default_rng(0)
    tiny = np.finfo(dtype).smallest_subnormal
    special = [0.0, tiny, 2 * tiny, 1.0, np.inf, -np.inf, np.nan, -np.nan]
    raw = np.concatenate([special, rng.standard_normal(24) * 10.0 ** rng.integers(-30, 30, 24)])
    v = np.where(np.isneginf(raw), -np.inf, np.abs(raw)).astype(dtype)  # magnitudes, or -inf
    a, b = np.meshgrid(v, v)
    want = np.maximum(a, b)
    got = np.asarray(pairs.magnitude_maximum(jnp.asarray(a), jnp.asarray(b)))
    bits = f"int{8 * a.dtype.itemsize}"
    nan = np.isnan(want)
    np.testing.assert_array_equal(np.isnan(got), nan)
    np.testing.assert_array_equal(got.view(bits)[~nan], want.view(bits)[~nan])
    normal = (np.abs(a) != tiny) & (np.abs(a) != 2 * tiny) & (b != tiny) & (b != 2 * tiny)
    xla = np.asarray(jnp.maximum(jnp.asarray(a), jnp.asarray(b)))
    np.testing.assert_array_equal(got[normal & ~nan], xla[normal & ~nan])
    z = pairs.magnitude_maximum((jnp.asarray(a), jnp.asarray(b)), (b, a))
    re, im = (np.asarray(p) for p in z)
    np.testing.assert_array_equal(re.view(bits)[~nan], want.view(bits)[~nan])
    np.testing.assert_array_equal(im.view(bits)[~nan], want.view(bits)[~nan])
    x, y = jnp.asarray(v[:6]), jnp.asarray(v[[1, 1, 3, 0, 5, 3]])  # a tie, -inf, inf
    tx, ty = jnp.arange(1.0, 7.0, dtype=dtype), -jnp.arange(1.0, 7.0, dtype=dtype)
    np.testing.assert_array_equal(
        jax.jvp(pairs.magnitude_maximum, (x, y), (tx, ty))[1],
        jax.jvp(jnp.maximum, (x, y), (tx, ty))[1],
    )
