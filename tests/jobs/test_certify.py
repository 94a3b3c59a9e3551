"""Certificates: sample sizes, interval coverage (Clopper-Pearson and the sequential rule
under optional stopping), the requirement parser, and a planted violation region that a
too small sample misses and the worst-case search finds (and ``boundjax sweep`` replays)."""

import copy
import math

import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from scipy.stats import binom

from boundjax.config import certify as cfg
from boundjax.config import sweep as specmod
from boundjax.engine import probability as prob
from boundjax.jobs import certify, worstcase

# --- sample sizes -------------------------------------------------------------------------


def test_sample_sizes_match_hand_computed_values():
    # ln(2/0.001) / (2 * 0.01^2) = 7.6009 / 0.0002 = 38004.5 -> 38005
    assert prob.chernoff_samples(0.01, 0.001) == 38005
    # ln(2/0.05) / (2 * 0.05^2) = 3.6889 / 0.005 = 737.8 -> 738
    assert prob.chernoff_samples(0.05, 0.05) == 738
    # ln(1e6) / ln(1/0.99) = 13.8155 / 0.0100503 = 1374.6 -> 1375
    assert prob.worst_case_samples(0.01, 1e-6) == 1375
    # ln(100) / ln(1/0.9) = 4.6052 / 0.1053605 = 43.7 -> 44
    assert prob.worst_case_samples(0.1, 0.01) == 44
    # the smallest such n: (1 - eps)^n <= delta < (1 - eps)^(n - 1)
    for eps, delta in ((0.01, 1e-6), (0.1, 0.01), (0.005, 1e-4)):
        n = prob.worst_case_samples(eps, delta)
        assert (1 - eps) ** n <= delta < (1 - eps) ** (n - 1)
    with pytest.raises(ValueError, match="epsilon"):
        prob.chernoff_samples(0.0, 0.1)


# --- Clopper-Pearson ----------------------------------------------------------------------


def _exact_coverage(n, delta, ps, interval):
    ks = np.arange(n + 1)
    lo, hi = interval(ks, n)
    return np.array([binom.pmf(ks, n, p)[(lo <= p) & (p <= hi)].sum() for p in ps])


def test_clopper_pearson_covers_every_p_exactly():
    delta, ps = 0.1, np.linspace(0.001, 0.999, 300)
    for n in (20, 57):
        cp = _exact_coverage(n, delta, ps, lambda k, n: prob.clopper_pearson(k, n, delta))
        assert cp.min() >= 1 - delta - 1e-12
        upper = lambda k, n: prob.clopper_pearson(k, n, delta, side="upper")  # noqa: E731
        assert _exact_coverage(n, delta, ps, upper).min() >= 1 - delta - 1e-12

    # the Wald interval p_hat +- z sqrt(p_hat (1 - p_hat) / n) does not: the check can fail
    def wald(k, n):
        p = k / n
        h = 1.6449 * np.sqrt(p * (1 - p) / n)
        return p - h, p + h

    assert _exact_coverage(20, delta, ps, wald).min() < 1 - delta
    # closed forms at k = 0 and k = n
    n = 40
    assert prob.clopper_pearson(0, n, delta)[1] == pytest.approx(1 - (delta / 2) ** (1 / n))
    assert prob.clopper_pearson(n, n, delta)[0] == pytest.approx((delta / 2) ** (1 / n))


def test_clopper_pearson_covers_on_bernoulli_rows():
    rng = np.random.default_rng(0)
    p, n, reps, delta = 0.05, 100, 4000, 0.1
    k = (rng.random((reps, n)) < p).sum(axis=1)
    lo, hi = prob.clopper_pearson(k, np.full(reps, n), delta)
    covered = np.mean((lo <= p) & (p <= hi))
    assert covered >= 1 - delta - 3 * math.sqrt(delta * (1 - delta) / reps)
    # and not by being wide: (0, 1) would cover too; at k = 5 of 100 the 90 % interval
    # is [0.0197, 0.1023] (Beta(0.05; 5, 96), Beta(0.95; 6, 95))
    assert np.mean(hi - lo) < 0.1 and np.all(hi < 0.25)


# --- the sequential rule ------------------------------------------------------------------


def _looks(rows, looks, delta_per_look):
    ks = np.stack([rows[:, :n].sum(axis=1) for n in looks], axis=1)
    ns = np.broadcast_to(np.array(looks), ks.shape)
    return prob.clopper_pearson(ks, ns, delta_per_look)


def test_sequential_rule_covers_under_optional_stopping():
    rng = np.random.default_rng(1)
    p, delta, reps = 0.1, 0.1, 2000
    looks = prob.schedule(25, 1600)
    assert looks == (25, 50, 100, 200, 400, 800, 1600)
    rows = rng.random((reps, looks[-1])) < p
    lo, hi = _looks(rows, looks, delta / len(looks))
    each = (lo <= p) & (p <= hi)  # [reps, looks]
    # The strongest optional stopping: an adversary who stops at any look it likes (the
    # first that misses) is answered by a covering interval unless every look... covers.
    tol = 3 * math.sqrt(delta * (1 - delta) / reps)
    assert each.all(axis=1).mean() >= 1 - delta - tol
    # Naive: every look at level delta, no correction: the adversary wins too often.
    nlo, nhi = _looks(rows, looks, delta)
    assert ((nlo <= p) & (p <= nhi)).all(axis=1).mean() < 1 - delta - tol
    # The rule as the job runs it: stop at the first look narrower than 0.08.
    stops = [prob.sequential(r, delta, 25, 0.08)[-1] for r in rows[:500]]
    cover = np.mean([s.lo <= p <= s.hi for s in stops])
    assert cover >= 1 - delta - 3 * math.sqrt(delta * (1 - delta) / 500)
    assert all(s.width <= 0.08 or s.n == looks[-1] for s in stops)
    assert {s.n for s in stops} < set(looks)  # it stopped early, at a look


def test_fixed_sequence_margin_stops_at_the_first_failure():
    radii, n = [0.5, 1.0, 1.5, 2.0], [500, 500, 500, 500]
    margin, his = prob.fixed_sequence_margin(radii, [0, 0, 9, 0], n, eps=0.02, delta=0.01)
    assert margin == 1.0  # 9 of 500 at r = 1.5: hi > 0.02; r = 2 is never reached
    assert his[0] == pytest.approx(1 - 0.01 ** (1 / 500))
    assert prob.fixed_sequence_margin(radii, [5, 0, 0, 0], n, 0.005, 0.01)[0] == 0.0


# --- the requirement and the [certify] table ----------------------------------------------

PLANTED = {
    "sweep": {"name": "planted", "seed": 11, "chunk_size": 64},
    "sim": {"n_steps": 20, "integrator": "rk4"},
    "scenario": {"Ts": 0.01, "x0": [0.0], "band": 0.05},
    "plant": {"type": "first_order"},
    "controllers": {"c": {"alpha": 5.0, "g_low": 1.0, "gain": 6.0, "switching": "tanh", "q": 20.0}},
    "reference": {"amplitude": 0.0},
    "disturbance": {"amplitude": 0.2, "omega": 1.0},
    "axes": {
        "random": {
            "scenario.x0.0": {"uniform": [-1.0, 1.0]},
            "disturbance.amplitude": {"uniform": [0.0, 0.5]},
        }
    },
    # max |e| >= |e(0)| = |x0|: the rows with |x0| > 0.98 (2 % of the box) violate
    "certify": {
        "require": "max_abs_e <= 0.98 and diverged == false",
        "method": "worst_case",
        "epsilon": 0.3,
        "delta": 0.1,
        "radii": [0.5, 0.9, 1.0],
        "curve_samples": 40,
        "search": {"starts": 3, "budget": 256, "batch": 32},
    },
}


def _spec(**certify_keys):
    raw = copy.deepcopy(PLANTED)
    raw["certify"].update(certify_keys)
    return cfg.parse(specmod.parse(raw, ("certify",)))


@pytest.mark.parametrize(
    "given, names",
    [
        ("mea <= 0.1", "'mea'"),
        ("mae <= fast", "'fast'"),
        ("diverged <= 1", "diverged == true|false"),
        ("mae ~ 1", "METRIC OP VALUE"),
        ("success and", "METRIC OP VALUE"),
        (5, "certify.require = 5"),
        ([], "certify.require = []"),
    ],
)
def test_requirement_parser_rejects_bad_input_by_name(given, names):
    with pytest.raises(cfg.v.SpecError, match="certify.require") as err:
        cfg.parse_requirement("certify.require", given)
    assert names in str(err.value)


@pytest.mark.parametrize(
    "keys, field",
    [
        ({"require": "success"}, "certify.window"),  # success needs a window
        ({"window": 0.1}, "certify.window"),  # a window without success
        ({"require": "success", "window": 5.0}, "certify.window"),  # beyond T = 0.2 s
        ({"method": "bogus"}, "certify.method"),
        ({"epsilon": 0.0}, "certify.epsilon"),
        ({"delta": 1.0}, "certify.delta"),
        ({"method": "sequential"}, "certify.width"),
        ({"curve_samples": 3}, "certify.curve_samples"),  # < worst_case_samples = 7
        ({"radii": [1.0, 0.5]}, "certify.radii"),
        ({"fixed": ["plant.g0"]}, "certify.fixed"),
        ({"search": {"stpes": 3}}, "certify.search.stpes"),
        ({"controllers": ["d"]}, "certify.controllers"),
        ({"alhpa": 1}, "certify.alhpa"),
    ],
)
def test_certify_table_rejects_bad_input_by_name(keys, field):
    with pytest.raises(cfg.v.SpecError, match=field.replace(".", r"\.")):
        _spec(**keys)


def test_a_radius_that_leaves_a_fields_range_is_rejected_by_name():
    raw = copy.deepcopy(PLANTED)
    raw["axes"]["random"]["plant.g0"] = {"uniform": [1.5, 2.5]}  # nominal 2: g0 < 0 at r = 5
    raw["certify"]["radii"] = [1.0, 5.0]
    with pytest.raises(cfg.v.SpecError, match=r"certify\.radii: at r = 5.*plant\.g0"):
        cfg.parse(specmod.parse(raw, ("certify",)))


def test_certificate_rows_must_be_independent_random_draws():
    raw = copy.deepcopy(PLANTED)
    raw["sweep"]["design"] = "lhs"
    with pytest.raises(cfg.v.SpecError, match="sweep.design"):
        cfg.parse(specmod.parse(raw, ("certify",)))
    raw = copy.deepcopy(PLANTED)
    raw["axes"]["grid"] = {"controller.alpha": [1.0, 2.0]}
    with pytest.raises(cfg.v.SpecError, match="axes"):
        cfg.parse(specmod.parse(raw, ("certify",)))


def test_requirement_evaluation_treats_unknown_as_violated():
    cs = _spec(require="success and peak_u <= 50", window=0.05)  # T = 0.2 s
    cols = {
        "settling_time": np.array([0.1, 0.18, np.inf, 0.1, 0.1]),
        "diverged": np.array([False, False, False, True, False]),
        "peak_u": np.array([10.0, 10.0, 10.0, 10.0, np.nan]),
        "e_final": np.zeros(5),
    }
    assert cs.violated(cols).tolist() == [False, True, True, True, True]
    assert cs.score(cols)[0] < cs.score(cols)[1] and cs.score(cols)[2] > 0


# --- the planted violation ----------------------------------------------------------------


@pytest.fixture(scope="module")
def planted(tmp_path_factory):
    cs = _spec(radii=[])  # the search starts from the certificate's 7 rows only
    return cs, certify.run(cs, tmp_path_factory.mktemp("planted"), progress=False)


def test_a_too_small_sample_misses_the_planted_region(planted):
    cs, res = planted
    (cert,) = res.certificates
    assert cs.samples == prob.worst_case_samples(0.3, 0.1) == 7
    assert cert.n == 7 and cert.violations == 0 and cert.certified
    assert (np.abs(res.frame["scenario.x0.0"]) <= 0.98).all()


def test_the_search_finds_the_planted_region_and_the_replay_reproduces_it(planted):
    cs, res = planted
    (w,) = res.search
    assert w.method == "cross_entropy" and w.simulations == 256
    assert w.sampled_margin < 0 < w.found_margin  # from below the bound to a violation
    assert abs(w.found["scenario.x0.0"]) > 0.98
    assert w.found_violates and w.replay_violates
    assert w.replay_metrics == w.found_metrics and w.reproduced  # bit for bit
    assert w.first_violation is not None and w.worse in ("search", "neither")
    replay = specmod.load(w.replay_spec)  # what `boundjax sweep` reads
    assert replay.n_rows == 1 and replay.controllers == ("c",)


@pytest.mark.slow
def test_the_gradient_search_finds_the_planted_region(tmp_path):
    cs = _spec(radii=[], search={"method": "gradient", "starts": 3, "steps": 15,
                                 "learning_rate": 0.1})  # fmt: skip
    frame = certify.run(cs, tmp_path, progress=False, search=False).frame
    w = worstcase.search(cs, frame, "c", tmp_path / "search", progress=False)
    assert w.sampled_margin < 0 < w.found_margin and abs(w.found["scenario.x0.0"]) > 0.98
    assert w.found_violates and w.replay_violates and w.reproduced
    # random sampling with as many simulations, in the same box; the report says which won
    assert w.simulations == 3 * 16 + 2 * w.fallback and set(w.random_metrics) == set(
        w.found_metrics
    )
    assert -1.0 <= w.random_found["scenario.x0.0"] <= 1.0
    assert w.worse in ("search", "random sampling", "neither")
    from boundjax.report import certify as report

    assert f"In {w.simulations} simulations each" in report.search_sentence(w)


@pytest.mark.slow
def test_enough_rows_find_the_planted_region(tmp_path):
    cs = _spec(epsilon=0.01, delta=0.01, radii=[], search=None)
    assert cs.samples == 459
    res = certify.run(cs, tmp_path, progress=False)
    (cert,) = res.certificates
    assert cert.violations > 0 and not cert.certified
    bad = res.frame[res.frame["violated"]]
    assert (np.abs(bad["scenario.x0.0"]) > 0.98).all()
    assert (np.abs(res.frame[~res.frame["violated"]]["scenario.x0.0"]) <= 0.98).all()
    # written: the certificate (strict JSON) and the counterexamples
    written = certify.read(tmp_path)
    assert written["certificates"]["c"]["violations"] == cert.violations
    assert "No certificate" in written["certificates"]["c"]["statement"]
    # the counterexamples replayed as `boundjax sweep` runs them: the same rows, bit for bit
    replay = written["counterexample_replays"]["c"]
    assert replay["rows"] == min(16, cert.violations) and replay["reproduced"] is True
    assert specmod.load(replay["spec"]).n_rows == replay["rows"]


@pytest.mark.slow
def test_the_degradation_curve_reuses_nested_rows(tmp_path):
    cs = _spec(search=None)
    res = certify.run(cs, tmp_path, progress=False)
    t = res.curve.table
    assert (t["n"] >= cs.curve_samples).all()
    assert t.loc[t["radius"] < 0.98, "k"].eq(0).all()  # no row inside B_0.9 can violate
    assert res.curve.nested and res.curve.reused[0] > 0 and res.curve.reused[-1] == 0
    assert res.curve.computed < cs.curve_samples * len(cs.radii)
    assert res.curve.margins["c"] == 1.0


# --- every method decides by its own rule -------------------------------------------------


def _frame(n, k):
    return pd.DataFrame({"controller": ["c"] * n, "violated": [True] * k + [False] * (n - k)})


@pytest.mark.parametrize("method", ["chernoff", "worst_case"])
def test_a_planted_violation_rate_above_epsilon_is_not_certified(method):
    cs = _spec(method=method, radii=[])  # epsilon = 0.3, delta = 0.1
    n = cs.samples
    bad = certify.certificate(cs, _frame(n, math.ceil(0.45 * n)), "c")
    assert not bad.certified and bad.hi > cs.epsilon
    assert bad.statement.count("No certificate") == 1
    assert "meets the requirement" not in bad.statement
    good = certify.certificate(cs, _frame(n, 0), "c")
    assert good.certified and "No certificate" not in good.statement
    assert "meets the requirement" in good.statement


def test_chernoff_decides_by_the_clopper_pearson_upper_end_and_joins_by_the_union_bound():
    cs = _spec(method="chernoff", radii=[])
    n = cs.samples
    assert n == 17  # ln(2/0.1) / (2 0.3^2) = 16.64
    # k = 0: hi = 1 - (delta/2)^(1/n) = 1 - 0.05^(1/17) = 0.16157 <= 0.3
    assert certify.certificate(cs, _frame(n, 0), "c").hi == pytest.approx(0.161566, abs=1e-6)
    # hi crosses 0.3 between k = 1 and 2: Beta(0.95; 2, 16) = 0.2501, Beta(0.95; 3, 15) = 0.3262
    assert certify.certificate(cs, _frame(n, 1), "c").certified
    assert not certify.certificate(cs, _frame(n, 2), "c").certified
    # one level per statement, and the joined statement at 1 - 2 delta
    s = certify.certificate(cs, _frame(n, 0), "c").statement
    assert s.count("With confidence 90 %") == 1 and "confidence 80 % (union bound)" in s


def test_the_sequential_certificate_decides_by_its_look():
    cs = _spec(method="sequential", width=0.2, first=20, most=80, radii=[])
    J = len(cs.looks)
    bad = certify.sequential_certificate(cs, prob.look(40, 80, cs.delta, J), "c", J - 1)
    assert not bad.certified and "No certificate" in bad.statement
    good = certify.sequential_certificate(cs, prob.look(0, 80, cs.delta, J), "c", J - 1)
    assert good.certified and "meets the requirement" in good.statement


@pytest.mark.slow
def test_the_report_and_certificate_json_say_the_same_decision(tmp_path):
    from boundjax.report import certify as report

    # |x0| > 0.5 on half the box: 17 rows, hi > epsilon = 0.3
    cs = _spec(method="chernoff", require="max_abs_e <= 0.5", radii=[], search=None)
    res = certify.run(cs, tmp_path, progress=False)
    (cert,) = res.certificates
    assert cert.violations > 0 and cert.hi > cs.epsilon and not cert.certified
    assert certify.read(tmp_path)["precision_sensitive"] is False  # float64
    written = certify.read(tmp_path)["certificates"]["c"]
    assert written["certified"] is False and "No certificate" in written["statement"]
    text = report.write(res).read_text()
    row = next(line for line in text.splitlines() if line.startswith(f"| c | {cert.n} |"))
    assert row.split("|")[-2].strip() == "no"  # the certificates table's last column
    assert written["statement"] in text


# --- the falsification search -------------------------------------------------------------


def test_a_diverged_or_nan_trajectory_has_the_worst_margin():
    from types import SimpleNamespace

    from boundjax.engine import worstcase as wc

    t = jnp.linspace(0.0, 1.0, 11)
    frozen = SimpleNamespace(t=t, e=jnp.full(11, 0.01), u=jnp.zeros(11), x=jnp.full((11, 1), 0.5))
    kw = dict(horizon=1.0, window=0.2, band=0.05, x_max=1.0, k=200.0)
    for clause in (("success", "==", True), ("diverged", "==", False)):
        calm = wc.margin((clause,), SimpleNamespace(diverged=False), frozen, **kw)
        gone = wc.margin((clause,), SimpleNamespace(diverged=True), frozen, **kw)
        assert float(calm) < 0 and float(gone) == math.inf
    nan = SimpleNamespace(t=t, e=jnp.full(11, jnp.nan), u=jnp.zeros(11), x=frozen.x)
    m = wc.margin((("max_abs_e", "<=", 1.0),), SimpleNamespace(diverged=False), nan, **kw)
    assert float(m) == math.inf


def test_cross_entropy_finds_a_small_corner_faster_than_random_sampling():
    # a violation where z1 > 0.93 and z2 > 0.93 (0.5 % of the box); the score grows toward it
    def evaluate(z):
        score = np.minimum(z[:, 0], z[:, 1]) - 0.93
        return score, score > 0

    from boundjax.engine import worstcase as wc

    ce = [wc.cross_entropy(evaluate, wc.space_filling(16, 2, s), budget=400, batch=16, seed=s,
                           stop=True).first for s in range(9)]  # fmt: skip
    rnd = [wc.random_search(evaluate, 2, budget=400, batch=16, seed=s).first for s in range(9)]
    ce = [400 if f is None else f for f in ce]
    rnd = [400 if f is None else f for f in rnd]
    assert np.median(ce) < np.median(rnd) / 2
