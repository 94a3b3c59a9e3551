"""Tuning: gradients against finite differences, forward == reverse, masking, outputs,
the divergence penalty, failures and warnings."""

import copy
import dataclasses
import json
import logging
import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from boundjax import cli
from boundjax.config import sweep as spec
from boundjax.config import tune as tunecfg
from boundjax.engine import objective
from boundjax.engine.simulate import rollout_batch
from boundjax.jobs import tune
from boundjax.report import tune as tune_report

# Cart-pole, tanh(q s) with q = 5: L = Ts g (K / g_low) q = 0.39, a smooth loop.
SPEC = {
    "sweep": {"name": "tiny_tune", "seed": 4, "samples": 3},
    "sim": {"n_steps": 100, "integrator": "euler", "dtype": "float64"},
    "scenario": {"Ts": 0.002, "x0": [0.2, 0.0], "x_max": 50.0, "transient": 0.05},
    "plant": {"type": "cartpole"},
    "controllers": {
        "proposal": {
            "alpha": 5.0,
            "beta": 8.0,
            "g_low": 0.375,
            "gain": 10.0,
            "switching": "tanh",
            "q": 5.0,
        }
    },
    "reference": {"amplitude": 0.1},
    "disturbance": {"amplitude": 0.5, "omega": 2.0},
    "axes": {
        "random": {
            "theta0": {"uniform": [0.1, 0.3]},
            "disturbance.phase": {"uniform": [0.0, 6.28]},
            "plant.m": {"uniform": [0.08, 0.12]},
        }
    },
    "tune": {
        "params": ["q", "alpha", "beta"],
        "iterations": 3,
        "objective": {
            "tracking": "rmse",
            "chattering": "tv_u",
            "w_chattering": 1e-3,
            "w_effort": 1e-4,
            "w_peak": 1e-2,
            "peak_limit": 20.0,
            "peak_scale": 5.0,
        },
        "landscape": {"q": [1.0, 100.0], "points": 3},
    },
}
FD_RTOL = 1e-4


def _spec(raw=None, **tune_changes):
    raw = copy.deepcopy(SPEC if raw is None else raw)
    for key, value in tune_changes.items():
        section, _, name = key.rpartition("__")
        (raw["tune"].setdefault(section, {}) if section else raw["tune"])[name] = value
    return spec.parse(raw, extra=("tune",))


@pytest.fixture(scope="module")
def prob():
    s = _spec()
    return tune.problem(s, tunecfg.parse(s))


def _values(prob):
    return np.exp(np.asarray(prob.theta0))


def _central_differences(prob, h=1e-5):
    """dJ/dlog p by central differences in the log parameters."""
    theta = np.asarray(prob.theta0)
    # One theta per call: the compilation is shared with the final evaluation of ``run``.
    J = lambda th: tune.evaluate(prob, np.exp(th)[None]).objective[0]  # noqa: E731
    return np.array([(J(theta + h * e) - J(theta - h * e)) / (2 * h) for e in np.eye(theta.size)])


def _matches(grad, fd) -> bool:
    return bool(np.all(np.abs(grad - fd) <= FD_RTOL * np.abs(fd)))


def test_gradient_matches_central_differences_and_a_wrong_one_does_not(prob):
    grad = tune.evaluate(prob, _values(prob)[None], kind="forward").grad[0]
    fd = _central_differences(prob)
    assert np.all(np.abs(fd) > 1e-6), fd  # every parameter matters in this case
    assert _matches(grad, fd), (grad, fd, np.abs(grad - fd) / np.abs(fd))
    flipped = grad * np.array([1.0, -1.0, 1.0])
    scaled = grad * np.array([1.0, 1.0, 1.0 + 1e-3])
    assert not _matches(flipped, fd)
    assert not _matches(scaled, fd)


def test_forward_and_reverse_mode_agree(prob):
    values = _values(prob)[None]
    fwd = tune.evaluate(prob, values, kind="forward")
    rev = tune.evaluate(prob, values, kind="reverse")
    np.testing.assert_allclose(rev.grad, fwd.grad, rtol=1e-9, atol=0)
    np.testing.assert_allclose(rev.objective, fwd.objective, rtol=1e-12)


@pytest.mark.slow
def test_scenarios_in_chunks_give_the_gradient_of_all_at_once(monkeypatch):
    """Forward mode in chunks of 3 of 7 scenarios (the last padded), reverse mode in chunks
    of 1 (its memory bound): the objective and gradient of every scenario at once."""
    raw = copy.deepcopy(SPEC)
    raw["sweep"]["samples"] = 7
    s = _spec(raw)
    whole = tune.problem(s, tunecfg.parse(s))
    values = _values(whole)[None]
    want = tune.evaluate(whole, values, kind="forward")
    monkeypatch.setattr(tune, "FORWARD_CHUNK", 3)
    monkeypatch.setattr(tune, "REVERSE_MEMORY_BYTES", 1)
    chunked = tune.problem(s, tunecfg.parse(s))
    assert chunked.static("forward")["chunk"] == 3 and chunked.static("reverse")["chunk"] == 1
    for kind in ("forward", "reverse"):
        got = tune.evaluate(chunked, values, kind=kind)
        np.testing.assert_allclose(got.grad, want.grad, rtol=1e-9, atol=0)
        np.testing.assert_allclose(got.objective, want.objective, rtol=1e-12)


def test_j_and_forward_mode_run_whole_simd_widths_of_scenarios():
    """20 scenarios a device run as one chunk of 32 (padded, cut), 300 as three of 112: the
    loops over the rows are never tail-folded; below the SIMD width the rows are taken as
    they are."""
    raw = copy.deepcopy(SPEC)
    raw["sweep"]["samples"] = 20 * len(jax.devices())
    prob = tune.problem(_spec(raw), tunecfg.parse(_spec(raw)))
    assert prob.static("value")["chunk"] == 32 and prob.static("forward")["chunk"] == 32
    raw["sweep"]["samples"] = 300 * len(jax.devices())  # 3 x 112, not 128 + 128 + 44
    assert tune.problem(_spec(raw), tunecfg.parse(_spec(raw))).static("forward")["chunk"] == 112
    raw["sweep"]["samples"] = 7
    small = tune.problem(_spec(raw), tunecfg.parse(_spec(raw)))
    n_local = small.real.shape[0] // len(jax.devices())
    assert small.static("value")["chunk"] == n_local


def test_non_finite_scenario_gradients_are_masked(prob):
    # e = 0 throughout: RMSE = 0 is finite, d sqrt(x)/dx at 0 is not
    prob = prob.unshared()  # the reference is the same in every row: batch it to edit row 1
    zero = lambda a: jnp.asarray(a).at[1].set(0.0)  # noqa: E731
    ref, dist = prob.scn.reference, prob.scn.disturbance
    scn = dataclasses.replace(
        prob.scn,
        x0=jnp.asarray(prob.scn.x0).at[1].set(0.0),
        reference=dataclasses.replace(ref, amplitude=zero(ref.amplitude)),
        disturbance=dataclasses.replace(dist, amplitude=zero(dist.amplitude)),
    )
    bad = dataclasses.replace(prob, scn=scn)
    # The reference: the clean batch without scenario 1 (excluded like a padding row).
    others = dataclasses.replace(prob, real=jnp.asarray(prob.real).at[1].set(False))
    values = _values(prob)[None]
    masked = tune.evaluate(bad, values, kind="forward")
    ref = tune.evaluate(others, values, kind="forward")
    assert int(masked.n_masked[0]) == 1 and int(ref.n_masked[0]) == 0
    assert np.all(np.isfinite(masked.grad)) and np.all(masked.grad != 0)
    np.testing.assert_allclose(masked.grad, ref.grad, rtol=1e-12)
    # its finite loss still counts in J, as without gradients
    counted = tune.evaluate(bad, values)
    assert int(counted.n_masked[0]) == 0
    np.testing.assert_allclose(masked.objective, counted.objective, rtol=1e-12)
    assert abs(masked.objective[0] - ref.objective[0]) > 1e-3


def test_a_non_finite_state_is_a_diverged_row_at_the_penalty(prob):
    scn = dataclasses.replace(prob.scn, x0=jnp.asarray(prob.scn.x0).at[1, 0].set(jnp.nan))
    bad = dataclasses.replace(prob, scn=scn)
    others = dataclasses.replace(prob, real=jnp.asarray(prob.real).at[1].set(False))
    values = _values(prob)[None]
    st, ref = tune.evaluate(bad, values, "forward"), tune.evaluate(others, values, "forward")
    n, penalty = prob.n_rows, float(prob.objective.divergence_loss)
    assert int(st.n_diverged[0]) == 1 and int(st.n_masked[0]) == 0 and int(st.n_live[0]) == 2
    # mean: J = (sum of the others + penalty) / n; the penalty carries no gradient
    np.testing.assert_allclose(st.objective, (ref.objective * (n - 1) + penalty) / n, rtol=1e-12)
    np.testing.assert_allclose(st.grad, ref.grad * (n - 1) / n, rtol=1e-12)
    np.testing.assert_allclose(st.terms, ref.terms, rtol=1e-12)  # terms: live rows only


def test_aggregates_mean_cvar_and_smoothed_max():
    losses = jnp.array([1.0, 2.0, 3.0, 4.0, 100.0])
    valid = jnp.array([True, True, True, True, False])
    jitted = jax.jit(objective.aggregate)
    agg = lambda **kw: float(jitted(objective.Objective(**kw), losses, valid))  # noqa: E731
    assert agg(aggregate="mean") == pytest.approx(2.5)
    assert agg(aggregate="cvar", cvar_alpha=0.5) == pytest.approx(3.5)  # worst two of four
    assert agg(aggregate="cvar", cvar_alpha=0.3) == pytest.approx((4 * 0.25 + 3 * 0.05) / 0.3)
    assert agg(aggregate="cvar", cvar_alpha=1.0) == pytest.approx(2.5)
    assert agg(aggregate="smooth_max", temperature=1e-3) == pytest.approx(4.0, abs=2e-3)
    assert agg(aggregate="smooth_max", temperature=1e3) == pytest.approx(2.5, rel=1e-3)
    w = jax.grad(objective.aggregate, argnums=1)(
        objective.Objective(aggregate="cvar"), losses, valid
    )
    np.testing.assert_allclose(w, [0, 0, 0, 1, 0])  # 10 % of 4 rows: the worst one only


@pytest.mark.slow
def test_run_writes_history_result_figures_and_report(tmp_path):
    s = _spec()
    result = tune.run(s, tmp_path, progress=False)
    tune_report.write(result, tmp_path)
    history = pd.read_csv(tmp_path / "history.csv")
    for col in (
        "iteration",
        "objective",
        *objective.TERMS,
        "q",
        "alpha",
        "beta",
        "grad_norm",
        "n_masked",
        "wall_s",
    ):
        assert col in history.columns, col
    assert list(history["iteration"]) == [0, 1, 2, 3]
    assert history["objective"].iloc[-1] < history["objective"].iloc[0]  # it descends
    saved = json.loads((tmp_path / "result.json").read_text())
    for key in ("params", "objective", "n_simulations", "wall_s", "mode", "grad_over_forward"):
        assert key in saved, key
    assert set(saved["params"]) == {"q", "alpha", "beta"}
    assert (
        saved["n_simulations"] == 4 * 3 and result.optimization.best.objective == saved["objective"]
    )
    assert saved["objective"] == pytest.approx(history["objective"].min())
    assert math.isclose(
        saved["loop_gain"]["q_max"], 2 * 0.375 / (0.002 * 10.0 * 1.4634), rel_tol=1e-3
    )
    for fig in ("history", "tradeoff", "landscape"):
        assert (tmp_path / "figures" / f"{fig}.png").stat().st_size > 0
    report = (tmp_path / "report.md").read_text()
    assert "q_max" in report and f"{saved['objective']:.4g}" in report


@pytest.mark.parametrize(
    "change, field",
    [
        ({"objective__w_trackin": 1.0}, "tune.objective.w_trackin"),
        ({"params": ["q", "gamma"]}, "tune.params"),
        ({"mode": "sideways"}, "tune.mode"),
        ({"optimizer__name": "adamx"}, "tune.optimizer.name"),
        ({"optimizer__schedule": "zigzag"}, "tune.optimizer.schedule"),
        ({"optimizer__kwargs": {"b9": 0.5}}, "tune.optimizer.kwargs"),
        ({"objective__cvar_alpha": 1.5}, "tune.objective.cvar_alpha"),
        ({"start": {"q": -1.0}}, "tune.start.q"),
        ({"objective__aggregate": "median"}, "tune.objective.aggregate"),
        ({"optimizer__learning_rate": math.inf}, "tune.optimizer.learning_rate"),
        ({"optimizer__learning_rate": 0.0}, "tune.optimizer.learning_rate"),
        ({"optimizer__learning_rate": True}, "tune.optimizer.learning_rate"),
        ({"optimizer__clip_norm": math.nan}, "tune.optimizer.clip_norm"),
        ({"optimizer__kwargs": {"b2": math.inf}}, "tune.optimizer.kwargs.b2"),
        (
            {
                "optimizer__schedule": "exponential_decay",
                "optimizer__schedule_kwargs": {"transition_steps": 1, "decay_rate": 1e300},
            },
            "tune.optimizer.schedule_kwargs",
        ),
        ({"iterations": 0}, "tune.iterations"),
        ({"stall_window": 0}, "tune.stall_window"),
        ({"objective__divergence_loss": -1.0}, "tune.objective.divergence_loss"),
        ({"start": {"gamma": 1.0}}, "tune.start.gamma"),
        ({"baselines__search": {"q": [10.0, 1.0]}}, "tune.baselines.search.q"),
        ({"landscape__q": [0.0, 1.0]}, "tune.landscape.q"),
    ],
)
def test_bad_tune_fields_are_named(change, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        tunecfg.parse(_spec(**change))


def test_auto_mode_is_forward_for_few_parameters():
    assert tunecfg.AD_MODES == ("auto", "forward", "reverse")
    assert tune.choose_mode("auto", 3) == "forward"
    assert tune.choose_mode("auto", 20) == "reverse"
    assert tune.choose_mode("reverse", 1) == "reverse"


def test_q_on_a_sign_controller_is_refused_by_name():
    raw = copy.deepcopy(SPEC)
    raw["controllers"]["proposal"]["switching"] = "sign"
    with pytest.raises(ValueError, match=r"tune\.params = 'q'.*tanh switching"):
        tunecfg.parse(_spec(raw))
    cfg = tunecfg.parse(_spec(raw, params=["alpha", "beta"]))
    assert cfg.joint == ("alpha", "beta") and not cfg.has_q


def test_tuned_parameters_land_on_their_resolved_locations():
    cfg = tunecfg.parse(_spec())
    assert cfg.location("q") == ("controller", "switching", "q")
    assert cfg.location("alpha") == ("controller", "alpha")
    scn = _spec().nominal("proposal")
    out = tune.with_params(scn, (cfg.location("q"), cfg.location("beta")), jnp.array([7.0, 3.0]))
    assert type(out.controller.switching) is type(scn.controller.switching)
    assert float(out.controller.switching.q) == 7.0 and float(out.controller.beta) == 3.0
    assert float(out.controller.alpha) == float(scn.controller.alpha)


# Rows that fall (theta0 up to 2.5 rad): x_max = 20 and 50 flag the same ones.
def _falling(x_max: float):
    raw = copy.deepcopy(SPEC)
    raw["scenario"]["x_max"] = x_max
    raw["axes"]["random"]["theta0"] = {"uniform": [0.1, 2.5]}
    raw["sweep"]["samples"] = 6
    s = _spec(raw)
    return s, tune.problem(s, tunecfg.parse(s))


def test_diverged_rows_get_a_penalty_that_does_not_depend_on_x_max():
    (s20, p20), (s50, p50) = _falling(20.0), _falling(50.0)
    m20 = jax.device_get(rollout_batch(s20.sim, p20.unshared().scn)[0])
    m50 = jax.device_get(rollout_batch(s50.sim, p50.unshared().scn)[0])
    div = np.asarray(m20.diverged)[: p20.n_rows]
    assert 0 < div.sum() < len(div)
    np.testing.assert_array_equal(div, np.asarray(m50.diverged)[: p50.n_rows])
    # the accumulated terms of the diverged rows do depend on x_max (the old loss did)
    assert np.all(np.asarray(m20.mae)[: p20.n_rows][div] != np.asarray(m50.mae)[: p50.n_rows][div])
    values = _values(p20)[None]
    st20, st50 = tune.evaluate(p20, values, "forward"), tune.evaluate(p50, values, "forward")
    assert int(st20.n_diverged[0]) == div.sum()
    np.testing.assert_allclose(st20.objective, st50.objective, rtol=1e-12)
    np.testing.assert_allclose(st20.grad, st50.grad, rtol=1e-12)


def _toml(path, x_max: float, learning_rate: float = 0.05):
    path.write_text(
        f"""
[sweep]
name = "cli_tune"
samples = 3
[sim]
n_steps = 100
integrator = "euler"
dtype = "float64"
[scenario]
Ts = 0.002
x0 = [0.2, 0.0]
x_max = {x_max}
[plant]
type = "cartpole"
[controllers.proposal]
alpha = 5.0
beta = 8.0
g_low = 0.375
gain = 10.0
switching = "tanh"
q = 5.0
[reference]
amplitude = 0.1
[axes.random]
theta0 = {{uniform = [0.1, 0.3]}}
[tune]
params = ["q", "alpha", "beta"]
iterations = 2
[tune.optimizer]
learning_rate = {learning_rate}
[tune.landscape]
q = [1.0, 100.0]
points = 3
"""
    )
    return path


def test_every_scenario_diverged_fails_with_a_message_and_a_non_zero_exit(tmp_path, capsys):
    path = _toml(tmp_path / "spec.toml", x_max=0.05)  # every x0 is beyond x_max
    rc = cli.main(["tune", str(path), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 1
    assert "iteration 0: no scenario gives a gradient" in err and "3 of 3 diverged" in err
    assert not (tmp_path / "out" / "result.json").exists()


def test_learning_rate_inf_is_refused_before_anything_runs(tmp_path, capsys):
    path = _toml(tmp_path / "spec.toml", x_max=50.0, learning_rate="inf")
    assert cli.main(["tune", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "tune.optimizer.learning_rate = inf is invalid" in capsys.readouterr().err


def test_parameters_leaving_their_range_fail():
    s = _spec(
        params=["q"], optimizer__learning_rate=1e6, optimizer__name="sgd", optimizer__clip_norm=0.0
    )
    with pytest.raises(tune.TuneError, match=r"iteration 0: the parameters left \(0, inf\)"):
        tune.run(s, progress=False)


def test_warnings_q_above_q_max_and_stall(caplog, tmp_path):
    # q_max = 2 g_low / (Ts g K) = 25.6 here; a tiny learning rate: J cannot improve.
    s = _spec(
        params=["q"],
        start={"q": 40.0},
        bounds={"q": [1.0, 100.0]},  # past q_max on purpose
        iterations=3,
        stall_window=2,
        optimizer__learning_rate=1e-12,
    )
    with caplog.at_level(logging.WARNING, logger="boundjax.tune"):
        res = tune.run(s, progress=False)
    kinds = [w.kind for w in res.warnings]
    assert kinds == ["loop_gain", "stall"], res.warnings
    assert "q = 40 > q_max = 25.625" in res.warnings[0].message
    assert res.warnings[1].iteration == 2
    assert [r.name for r in caplog.records] == ["boundjax.tune"] * 2
    report = tune_report.write(res, tmp_path)
    assert "(loop_gain)" in report.read_text() and "(stall)" in report.read_text()


@pytest.mark.slow
def test_the_report_prints_no_nan_inf_or_negative_zero_and_its_figures_carry_units(tmp_path):
    # q from above q_max (warnings), a landscape into the chattering regime (masked
    # gradients), the baselines (a gap that is zero to the printed digits must not print
    # "-0.000 %").
    s = _spec(
        start={"q": 40.0},
        bounds={"q": [1.0, 100.0]},
        iterations=2,
        landscape__q=[1.0, 1000.0],
        landscape__points=4,
        baselines__grid_points=4,
        baselines__iterations=1,
        baselines__search_batch=2,
    )
    res = tune.run(s, progress=False)
    cmp = tune.compare(s, result=res, progress=False)
    text = tune_report.write(res, tmp_path, cmp).read_text() + tune_report.summary(res, cmp)
    for bad in (r"\bnan\b", r"\binf\b", r"-0\.0+\b", r"device\(s\)"):
        found = re.findall(f".{{0,40}}{bad}.{{0,10}}", text, flags=re.IGNORECASE)
        assert not found, found
    assert "2 devices" in text or "1 device" in text
    figs = tune_report.figures(res, cmp)
    assert set(figs) == {"history", "tradeoff", "landscape", "grid"}
    labels = {
        stem: [ax.get_xlabel() for ax in fig.axes] + [ax.get_ylabel() for ax in fig.axes]
        for stem, fig in figs.items()
    }
    # cart-pole: e in rad, u in N, s = e' + beta e in rad/s, so q in s/rad
    assert "q (s/rad)" in labels["history"] and "alpha (1/s^2)" in labels["history"]
    tradeoff = figs["tradeoff"].axes[0]
    assert tradeoff.get_ylabel().endswith("(rad)"), tradeoff.get_ylabel()  # RMSE of e
    assert tradeoff.get_xlabel().endswith("(N)"), tradeoff.get_xlabel()  # TV of u
    assert "q (s/rad)" in labels["tradeoff"]  # the colour bar
    assert "|dJ/dq| (rad/s)" in labels["landscape"] and "q (s/rad)" in labels["landscape"]
    assert "q (s/rad)" in labels["grid"]
    for stem, fig in figs.items():
        for ax in fig.axes:
            for tick in ax.get_xticklabels() + ax.get_yticklabels():  # plain, no mathtext
                assert "$" not in tick.get_text() and "times" not in tick.get_text(), stem
    plt = pytest.importorskip("matplotlib.pyplot")
    for fig in figs.values():
        plt.close(fig)


def test_a_non_finite_gradient_norm_warns_and_skips_the_update(prob, caplog):
    cfg = tunecfg.parse(_spec())
    monitor = tune.Monitor(prob, cfg, "tune")
    st = tune.evaluate(prob, _values(prob)[None], "forward")
    st = jax.tree.map(lambda a: a[0], st)
    it = tune.Iterate.from_stats(0, st, prob, prob.theta0, 0.0)
    it = dataclasses.replace(it, grad_norm=math.inf)
    with caplog.at_level(logging.WARNING, logger="boundjax.tune"):
        monitor.check(it, st)
    assert [w.kind for w in monitor.warnings] == ["grad_norm"]
    assert "is not finite; the update is skipped" in caplog.text


def test_parameters_stay_in_their_box_and_q_below_q_max_by_default():
    # q_max = 25.625 here; adam's first steps move log q by about the learning rate
    s = _spec(params=["q", "alpha"], start={"q": 25.0}, iterations=3,
              optimizer__learning_rate=1.0, optimizer__schedule="constant")  # fmt: skip
    cfg = tunecfg.parse(s)
    prob = tune.problem(s, cfg)
    assert tune.bounds(prob, cfg)["q"] == (0.0, pytest.approx(25.625))
    res = tune.optimize(prob, cfg, progress=False)
    qs = [it.params["q"] for it in res.history]
    assert max(qs) <= 25.625 and res.bounds["q"][1] == pytest.approx(25.625)
    # an explicit box: projected steps, the start clipped into it
    box = {"q": [1.0, 6.0], "alpha": [4.0, 5.5]}
    s = _spec(params=["q", "alpha"], start={"q": 5.0}, bounds=box, iterations=3,
              optimizer__learning_rate=1.0)  # fmt: skip
    cfg = tunecfg.parse(s)
    res = tune.optimize(tune.problem(s, cfg), cfg, progress=False)
    for it in res.history:
        assert 1.0 <= it.params["q"] <= 6.0 and 4.0 <= it.params["alpha"] <= 5.5


@pytest.mark.parametrize(
    "bounds, field",
    [({"q": [5.0, 1.0]}, "tune.bounds.q"), ({"gain": [1.0, 2.0]}, "tune.bounds.gain"),
     ({"q": 3.0}, "tune.bounds.q")],
)  # fmt: skip
def test_bad_bounds_are_named(bounds, field):
    with pytest.raises(tunecfg.v.SpecError, match=field.replace(".", r"\.")):
        tunecfg.parse(_spec(bounds=bounds))


@pytest.mark.parametrize("name", ["tune_example1", "tune_example2", "tune_comparison"])
def test_every_shipped_tuning_spec_keeps_q_within_its_loop_gain_limit(name):
    from pathlib import Path

    s = spec.load(Path(__file__).resolve().parents[2] / "sweeps" / f"{name}.toml", extra=("tune",))
    cfg = tunecfg.parse(s)
    prob = tune.problem(s, cfg)
    lg = prob.loop_gain(cfg.start)
    lo, hi = tune.log_box(prob, cfg)
    q = prob.names.index("q")
    assert tune.bounds(prob, cfg)["q"] == (0.0, lg.q_max)
    assert float(np.exp(hi[q])) <= lg.q_max  # every projected iterate: L <= 2
