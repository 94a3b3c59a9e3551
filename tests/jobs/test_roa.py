"""Region-of-attraction maps (boundjax.jobs.roa, boundjax.report.roa) and plant bounds
(boundjax.engine.analysis). The [roa] table's validation: tests/test_config_roa.py."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from scipy.optimize import brentq

from boundjax.config import roa as roa_config
from boundjax.engine import analysis as bounds
from boundjax.engine import metrics as M
from boundjax.engine.plants import CartPole
from boundjax.jobs import roa
from boundjax.report import roa as roa_report

# --- a sampled-data loop whose region is known by hand -----------------------------------

N_STEPS, X0, BAND, G_LOW = 20, 0.5, 0.05, 1.0
PHIS = (1.0, 2.0)  # two controllers on identical rows: boundary layers phi
WINDOW = 10.5 * math.pi  # w = 10.5 Ts: no sample sits on the window's start

LINEAR = f"""
[sweep]
name = "linear_roa"
chunk_size = 64

[sim]
n_steps = {N_STEPS}
mode = "sampled"
integrator = "euler"

[scenario]
Ts = {math.pi!r}
x0 = [{X0}]
band = {BAND}

[plant]
type = "first_order"
f0 = 0.0
f1 = 0.0
f2 = 0.0

[controllers.narrow]
alpha = 0.0
g_low = {G_LOW}
gain = 1.0
switching = "sat"
phi = {PHIS[0]}

[controllers.wide]
alpha = 0.0
g_low = {G_LOW}
gain = 1.0
switching = "sat"
phi = {PHIS[1]}

[reference]
amplitude = 0.0

[axes.grid]
"plant.g0" = {{linspace = [0.2, 1.0, 9]}}
"controller.gain" = {{linspace = [0.0, 4.0, 41]}}

[roa]
axes = ["plant.g0", "controller.gain"]
window = {WINDOW!r}
early = 1.0
"""


def predicted(g0, K, phi):
    """The hand-derived success set of the linear spec (see ``test_linear_map``)."""
    lam = math.pi * g0 * K / (G_LOW * phi)
    m = 9  # first sample that must be in the band (settling_time <= T - w = 9.5 Ts)
    r = (BAND / X0) ** (1.0 / m)
    return abs(1.0 - lam) <= r


@pytest.fixture(scope="module")
def linear(tmp_path_factory):
    """The linear spec run once as the CLI runs it: the job, then its figures and report."""
    root = tmp_path_factory.mktemp("roa")
    path = root / "linear.toml"
    path.write_text(LINEAR)
    result = roa.run(roa_config.load(path), root / "out", progress=False)
    written = roa_report.write(result, root / "out")
    assert written.path == root / "out" / "report.md"
    return path, root / "out"


def test_linear_map_matches_the_hand_derived_region(linear):
    """x' = f0 + f1 sin^2 x + f2 / (1 + cos^2 t) + g0 / (1 + sin^2 t) (u + d) with
    f0 = f1 = f2 = 0, d = 0, x_d = 0, sampled every Ts = pi s and integrated by Euler: the
    plant is sampled only at t_k = k pi, where sin t_k = 0 and g(t_k) = g0 exactly. With
    alpha = 0 and sigma = Sat(e / phi), inside the boundary layer |e| <= phi

        e_{k+1} = e_k + Ts g0 u_k = (1 - lambda) e_k,   lambda = pi g0 K / (g_low phi),

    so from e_0 = x0 = 0.5 <= phi, e_k = (1 - lambda)^k e_0 (|1 - lambda| < 1 keeps it in
    the layer). With T = 20 Ts and w = 10.5 Ts, success needs settling_time <= T - w =
    9.5 Ts, i.e. |e_k| <= band for all k >= 9: |1 - lambda|^9 x0 <= band, i.e.

        |1 - pi g0 K / (g_low phi)| <= r = (band / x0)^(1/9) = 0.7743,

    a band around the deadbeat gain lambda = 1 inside the classical sampled-data limit
    0 < lambda < 2. Beyond lambda = 2 the layer is unstable and e ends in a limit cycle.
    The map must agree with this everywhere but within one grid cell of its boundary."""
    _, out = linear
    df = roa.read_frame(out)
    assert len(df) == 2 * 9 * 41
    for name, phi in zip(("narrow", "wide"), PHIS, strict=True):
        d = df[df["controller"] == name]
        g0s, Ks = np.unique(d["plant.g0"]), np.unique(d["controller.gain"])
        ok = np.zeros((g0s.size, Ks.size), bool)
        ok[np.searchsorted(g0s, d["plant.g0"]), np.searchsorted(Ks, d["controller.gain"])] = d[
            "success"
        ]
        want = np.array([[predicted(g, k, phi) for k in Ks] for g in g0s])
        assert want.any() and not want.all()  # the boundary crosses the map
        # A mismatch is allowed only where a neighbouring cell's prediction differs.
        pad = np.pad(want, 1, mode="edge")
        near = (
            (pad[1:-1, :-2] != want)
            | (pad[1:-1, 2:] != want)
            | (pad[:-2, 1:-1] != want)
            | (pad[2:, 1:-1] != want)
        )
        bad = (ok != want) & ~near
        assert not bad.any(), f"{name}: {bad.sum()} cells off the predicted region"
        assert (ok != want).sum() <= 2  # the formula is exact: at most a rounding tie


def test_linear_areas_and_failure_classes(linear):
    """The area equals the predicted share of the grid; below the band (lambda < 1 - r)
    |e| decreases monotonically but too slowly: 'never_entered', never 'left_band'."""
    _, out = linear
    df = roa.read_frame(out)
    spec = roa_config.load(linear[0])
    table = roa.areas(df, spec).set_index("controller")
    for name, phi in zip(("narrow", "wide"), PHIS, strict=True):
        d = df[df["controller"] == name]
        want = np.array(
            [predicted(g, k, phi) for g, k in zip(d["plant.g0"], d["controller.gain"], strict=True)]
        )
        assert table.loc[name, "fraction"] == pytest.approx(want.mean(), abs=2 / len(d))
        lam = math.pi * d["plant.g0"] * d["controller.gain"] / (G_LOW * phi)
        slow = d[(lam < 1 - 0.78) & ~d["success"]]
        assert len(slow) and (slow["failure"] == "never_entered").all()
    assert (out / "report.md").exists() and (out / "figures" / "area.png").exists()
    assert list(df["mode"].unique()) == ["sampled"]


@pytest.mark.slow
def test_map_identical_whatever_the_chunk_size(linear, tmp_path):
    path, out = linear
    spec = roa_config.load(path)
    ref = roa.read_frame(out)
    for size in (37, 500):  # 10 chunks of 37 (the last padded) and one of all 369 rows
        df = roa.run(spec, tmp_path / f"c{size}", chunk_size=size, progress=False).frame
        pd.testing.assert_frame_equal(df.reset_index(drop=True), ref, check_dtype=False)


def test_quasi_random_map_matches_the_same_region(tmp_path):
    """The same loop on a Sobol set of (g0, K) instead of a grid: every point farther than
    0.02 (in |1 - lambda|) from the boundary is classified as the formula says."""
    raw = LINEAR.replace('[axes.grid]\n"plant.g0" = {linspace = [0.2, 1.0, 9]}', "[axes.random]")
    raw = raw.replace(
        '"controller.gain" = {linspace = [0.0, 4.0, 41]}',
        ('"plant.g0" = {uniform = [0.2, 1.0]}\n"controller.gain" = {uniform = [0.0, 4.0]}'),
    ).replace('name = "linear_roa"', 'name = "linear_sobol"\nsamples = 128\ndesign = "sobol"')
    path = tmp_path / "sobol.toml"
    path.write_text(raw)
    spec = roa_config.load(path)
    df = roa.run(spec, tmp_path / "out", progress=False).frame
    assert len(df) == 2 * 128
    for name, phi in zip(("narrow", "wide"), PHIS, strict=True):
        d = df[df["controller"] == name]
        lam = math.pi * d["plant.g0"] * d["controller.gain"] / (G_LOW * phi)
        margin = np.abs(np.abs(1 - lam) - (BAND / X0) ** (1 / 9))
        want = np.abs(1 - lam) <= (BAND / X0) ** (1 / 9)
        far = margin > 0.02
        assert far.sum() > 100 and (d["success"][far] == want[far]).all()
    fig = roa_report.map_figure(df[df["controller"] == "narrow"], "plant.g0", "controller.gain")
    assert len(fig.axes[0].collections) == 2  # scattered failures and successes


# --- classification of hand-made trajectories ---------------------------------------------


@jax.jit
def _metrics(e, diverged, Ts=0.01, band=BAND):
    """Metrics of a hand-made error sequence ``e [T]``; ``diverged [T]`` bool marks the
    samples from which the trajectory counts as diverged (as the rollout marks them)."""

    def sample(acc, inp):
        k, ek, div = inp
        acc = M.mark_diverged(acc, div)
        seen = M.seen_so_far(acc, M.seen((0.0, 0.0), 0.0, 1.0, acc.diverged))
        kw = dict(u=0.0, seen=seen, d_abs=0.0, xd1=0.0, xd2=0.0)
        return M.update(acc, t=k * Ts, Ts=Ts, e=ek, band=band, transient=0.0, **kw), None

    ks = jnp.arange(e.shape[0], dtype=float)
    acc, _ = jax.lax.scan(sample, M.init(jnp.float64), (ks, e, diverged))
    nan = {k: math.nan for k in ("fbar", "g_low", "gbar", "eps", "delta1", "delta2", "nu")}
    return M.finalize(acc, Ts, band, nan)


def test_classification_of_hand_made_trajectories():
    T, Ts = 500, 0.01  # 5 s; window 1 s: success iff |e| <= band from t = 4 s on
    k = np.arange(T)
    cases = {
        "converging": (0.5 * 0.98**k, None, "none"),
        "diverging early": (0.1 * 1.05**k, 50, "diverged_early"),
        "diverging late": (0.02 * np.ones(T), 300, "diverged_late"),
        "oscillating": (0.2 * np.sin(2 * np.pi * 0.5 * k * Ts), None, "left_band"),
        "never in": (0.3 + 0.0 * k, None, "never_entered"),
        "too slow": (0.5 * 0.995**k, None, "never_entered"),  # enters at t = 4.6 s
    }
    for name, (e, div, want) in cases.items():
        diverged = k >= (div if div is not None else T)
        m = _metrics(jnp.asarray(e, float), jnp.asarray(diverged))
        success, failure = roa.classify(m, horizon=T * Ts, window=1.0, early=1.0)
        assert failure[0] == want, name
        assert bool(success[0]) == (want == "none"), name
    # the same through a DataFrame of several rows, and a per-row horizon
    frame = pd.DataFrame(
        {"diverged": [False, False], "diverge_time": [np.inf] * 2,
         "entry_time": [0.5, 0.5], "settling_time": [3.0, 3.0]}
    )  # fmt: skip
    success, _ = roa.classify(frame, horizon=np.array([5.0, 3.5]), window=1.0, early=1.0)
    assert success.tolist() == [True, False]


# --- bounds of the cart-pole ---------------------------------------------------------------


def _cartpole_fg(theta, omega, mc=1.0, m=0.1, l=0.5, a=9.8):  # noqa: E741
    """Eq. (28) in NumPy, written out again independently of ``boundjax.plants``."""
    s, c = np.sin(theta), np.cos(theta)
    den = l * (4.0 / 3.0 - m * c**2 / (mc + m))
    f = (a * s - m * l * omega**2 * c * s / (mc + m)) / den
    return f, (c / (mc + m)) / den


def test_bounds_match_a_brute_force_grid_to_1e6():
    """Over theta in [-2, 2], theta' in [-3, 3], max |f| is attained at theta' = +-3 and
    theta = +-1.62 (between the estimator's grid points); min g at the corners. A dense
    grid (theta step 1e-4, the extremal theta' = +-3 included) is the reference."""
    box = [(-2.0, 2.0), (-3.0, 3.0)]
    th = np.linspace(-2.0, 2.0, 40001)
    om = np.linspace(-3.0, 3.0, 61)
    f, g = _cartpole_fg(th[:, None], om[None, :])
    fbar, g_low, gbar = np.abs(f).max(), g.min(), g.max()
    est = bounds.estimate(CartPole(), box)
    assert est.fbar == pytest.approx(fbar, abs=1e-6)
    assert est.g_low == pytest.approx(g_low, abs=1e-6)
    assert est.gbar == pytest.approx(gbar, abs=1e-6)
    assert est.fbar >= fbar - 1e-9  # a polished maximum is not below the grid's
    grid_only = bounds.estimate(CartPole(), box, refine=0)
    assert fbar - grid_only.fbar > 1e-4  # the 101-point grid alone misses it
    assert abs(est.argmax_abs_f[1]) == pytest.approx(3.0)


def test_largest_box_where_g_stays_above_g_low():
    """g >= 0.375 (the paper's g_low) holds for |theta| <= 1.2937 rad, whatever theta'."""
    theta_g = brentq(lambda t: _cartpole_fg(t, 0.0)[1] - 0.375, 1.0, 1.5, xtol=1e-14)
    r = bounds.largest_box(CartPole(), [(-1.5, 1.5), (-2.0, 2.0)], g_low=0.375, axis=0)
    assert r.box[0][1] == pytest.approx(theta_g, abs=1e-6)
    assert r.box[1] == (-2.0, 2.0)  # the other axis is not scaled
    # symmetric scaling of both axes for a stated fbar: the bound is tight on the result
    r = bounds.largest_box(CartPole(), [(-1.5, 1.5), (-3.0, 3.0)], fbar=10.0)
    assert 0 < r.scale < 1 and r.bounds.fbar == pytest.approx(10.0, abs=1e-5)


def test_claim_verdicts():
    def r(radius, cell=0.1):
        inf = math.inf
        return roa.LineRadius(0.0, radius, inf, "none", inf, radius, cell)

    assert roa_report.claim_verdict(r(1.1), r(0.3), 0.3) == "holds"
    assert roa_report.claim_verdict(r(1.1), r(0.0), 0.3) == "holds"  # fails even inside 0.3
    assert roa_report.claim_verdict(r(1.1), r(0.6), 0.3) == "holds in part"
    assert roa_report.claim_verdict(r(1.1), r(1.5), 0.3) == "does not hold"
    assert roa_report.claim_verdict(r(0.3), r(0.0), 0.3) == "does not hold"  # 0.3 is not beyond


def test_no_jax_state_leaks_from_bounds():
    """bounds.estimate computes in float64 inside a scoped enable_x64; the global setting
    (float64 in tests) is what it was."""
    before = jax.config.jax_enable_x64
    bounds.estimate(CartPole(), [(-0.1, 0.1), (-0.1, 0.1)], n=5, refine=1)
    assert jax.config.jax_enable_x64 == before
