"""``Sim.columns``: a rollout that computes only the metrics it is asked for."""

import dataclasses
from pathlib import Path

import jax
import numpy as np
import pytest

from boundjax.config import sweep as specmod
from boundjax.config.validate import SpecError
from boundjax.engine import metrics as M
from boundjax.engine.simulate import Sim, rollout_batch
from boundjax.jobs import sweep
from boundjax.report import sweep as sweep_report
from boundjax.store import results

SWEEPS = Path(__file__).resolve().parents[2] / "sweeps"

# spec -> the columns asked for: the paper's order, a higher order's own, a channel's
CASES = {
    "example1_robustness": ("mae", "holds_fbar", "peak_u"),
    "motor_robustness": ("max_abs_e", "holds_nu2", "max_abs_x3"),
    "arm_robustness": ("mae_1", "max_abs_e", "holds_g_low"),
}


def small(name: str, columns=None, samples: int = 6, n_steps: int = 150) -> dict:
    raw = specmod.read_toml(SWEEPS / f"{name}.toml")
    raw["sweep"].update(samples=samples, chunk_size=8)
    raw["sweep"].pop("trace_rows", None)
    raw["sim"]["n_steps"] = n_steps
    if columns is not None:
        raw["sim"]["columns"] = list(columns)
    raw["axes"].pop("grid", None)
    raw["axes"].pop("zip", None)
    return raw


@pytest.mark.parametrize("name", list(CASES))
def test_selected_columns_are_every_columns_values(name):
    """The columns asked for (and ``metrics.KEPT``), with the values of the rollout that
    computes every column; no other column."""
    spec = specmod.parse(small(name, CASES[name]))
    scn = specmod.batch(spec, spec.controllers[0], specmod.scenario_table(spec))
    got, _ = rollout_batch(spec.sim, scn)
    want, _ = rollout_batch(dataclasses.replace(spec.sim, columns=()), scn)
    got, want = got.columns(), want.columns()
    assert set(got) == {*CASES[name], *M.KEPT}
    assert len(want) > 30
    for k, v in got.items():
        np.testing.assert_allclose(np.asarray(v, float), np.asarray(want[k], float), rtol=1e-12,
                                   err_msg=k)  # fmt: skip


@pytest.mark.parametrize("name", list(CASES))
def test_the_names_a_spec_accepts_are_the_rollouts_columns(name):
    """``metrics.names`` (from the order and the inputs, what a spec is checked against)
    lists the columns the traced rollout returns (which holds ``higher`` and
    ``channels`` in the sorted order of JAX's dict pytrees)."""
    spec = specmod.parse(small(name))
    scn = specmod.batch(spec, spec.controllers[0], specmod.scenario_table(spec))
    traced = tuple(jax.eval_shape(lambda s: rollout_batch(spec.sim, s), scn)[0].columns())
    inputs = np.shape(scn.x0)[-1] // spec.order
    names = M.names(spec.order, inputs)
    assert len(names) == len(traced) and set(names) == set(traced)


def test_a_selection_leaves_what_it_does_not_need_out_of_the_program():
    """XLA drops the carry that no selected column reads: the motor's program with the
    tracking columns has far fewer operations than the one with every column."""
    spec = specmod.parse(small("motor_robustness"))
    scn = specmod.batch(spec, spec.controllers[0], specmod.scenario_table(spec))

    def size(sim):
        text = rollout_batch.lower(sim, scn).compile().as_text()
        return sum(1 for line in text.splitlines() if " = " in line)

    every = size(spec.sim)
    lean = size(dataclasses.replace(spec.sim, columns=("mae", "max_abs_e")))
    assert lean < 0.8 * every, (lean, every)


def test_columns_in_a_spec_are_checked_by_name():
    raw = small("motor_robustness")
    base = specmod.parse(raw).digest()
    assert specmod.parse({**raw, "sim": {**raw["sim"], "columns": []}}).digest() == base
    chosen = specmod.parse(small("motor_robustness", ["mae"]))
    assert chosen.sim.columns == ("mae",) and chosen.digest() != base
    bad = {
        "foo": "names of this plant's metrics: n_samples, mae",
        "mae_0": "names of this plant's metrics",  # the motor has one input: no channels
    }
    for name, says in bad.items():
        with pytest.raises(SpecError, match=f"sim.columns = '{name}' is invalid; accepted: {says}"):
            specmod.parse(small("motor_robustness", [name]))
    with pytest.raises(SpecError, match="sim.columns = 'mae' is invalid; accepted: a list"):
        specmod.parse({**raw, "sim": {**raw["sim"], "columns": "mae"}})
    with pytest.raises(SpecError, match="sim.columns .* distinct metric names"):
        specmod.parse(small("motor_robustness", ["mae", "mae"]))
    roa = specmod.read_toml(SWEEPS / "motor_roa.toml")
    roa["sim"]["columns"] = ["mae"]
    with pytest.raises(SpecError, match="none in a spec for `boundjax roa`"):
        specmod.parse(roa, ("roa",))
    with pytest.raises(ValueError, match="Sim.columns = 'mae' is invalid"):
        Sim(10, columns="mae")


def test_a_sweep_writes_and_reports_its_columns(tmp_path):
    spec = specmod.parse(small("arm_robustness", ["mae_0", "peak_u"], samples=10, n_steps=100))
    sweep.run(spec, tmp_path / "out", progress=False)
    df = results.load(tmp_path / "out")
    metric_columns = set(df.columns) - {"row", "controller", *(a.field for a in spec.axes)}
    assert metric_columns == {"mae_0", "peak_u", *M.KEPT}
    text = sweep_report.write(spec, tmp_path / "out").read_text()
    assert "columns computed: mae_0, peak_u (and n_samples, diverged, diverge_time)" in text
    assert "MAE of e, channel 0 (rad)" in text and r"peak \|u\| (N m)" in text
    assert "max |e|" not in text.replace("\\", "")


def test_a_rollout_refuses_an_unknown_name():
    spec = specmod.parse(small("example1_robustness"))
    scn = specmod.batch(spec, spec.controllers[0], specmod.scenario_table(spec))
    with pytest.raises(ValueError, match="Sim.columns names 'nope', which this plant's"):
        rollout_batch(dataclasses.replace(spec.sim, columns=("nope",)), scn)
