"""The sweep engine: chunking, sharding, resume, row identity, validation."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pandas as pd
import pytest
from _processes import kill_after_chunks

from boundjax import cli
from boundjax.config import sweep as spec
from boundjax.engine.controllers import BoundController, Tanh
from boundjax.engine.plants import CartPole
from boundjax.engine.signals import Sines
from boundjax.engine.simulate import Scenario, simulate
from boundjax.jobs import sweep
from boundjax.store import results

SPEC = """
[sweep]
name = "tiny"
seed = 3
samples = 6
chunk_size = 5

[sim]
n_steps = 120
integrator = "rk4"

[scenario]
Ts = 0.002
x0 = [0.1, 0.0]
x_max = 50.0

[plant]
type = "cartpole"

[controllers.proposal]
alpha = 2.0
beta = 5.0
g_low = 0.375
gain = 10.0
switching = "tanh"
q = 20.0

[reference]
amplitude = 0.1

[disturbance]
amplitude = 0.5
omega = 2.0

[axes.grid]
"controller.alpha" = [0.5, 2.0]

[axes.random]
theta0 = {uniform = [-0.3, 0.3]}
"disturbance.phase" = {uniform = [0.0, 6.28]}
"plant.m" = {normal = [0.1, 0.01]}
"""

ROOT = Path(__file__).resolve().parents[2]


def _spec_file(tmp_path, text=SPEC, name="spec.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _frame(out):
    return sweep.frame(out).drop(columns=[])


def test_chunked_equals_unchunked_and_rows_are_scenarios(tmp_path):
    s = spec.load(_spec_file(tmp_path))
    a = sweep.run(s, tmp_path / "a", chunk_size=5, progress=False)
    b = sweep.run(s, tmp_path / "b", chunk_size=64, progress=False)
    assert a.rows == b.rows == 12
    fa, fb = _frame(tmp_path / "a"), _frame(tmp_path / "b")
    pd.testing.assert_frame_equal(fa, fb)
    # Row i is scenario i, built here by hand from the table's values.
    table = spec.scenario_table(s)
    for i in (0, 7, 11):
        r = table.iloc[i]
        scn = Scenario(
            plant=CartPole(m=r["plant.m"]),
            controller=BoundController(
                alpha=r["controller.alpha"],
                beta=5.0,
                g_low=0.375,
                gain=10.0,
                switching=Tanh(20.0),
                order=2,
            ),
            reference=Sines(0.1),
            x0=np.array([r["scenario.x0.0"], 0.0]),
            Ts=0.002,
            disturbance=Sines(0.5, 2.0, r["disturbance.phase"]),
            x_max=50.0,
        )
        m = simulate(scn, s.sim)[0]
        np.testing.assert_allclose(fa.loc[i, "mae"], float(m.mae), rtol=1e-13)
        np.testing.assert_allclose(fa.loc[i, "max_abs_e"], float(m.max_abs_e), rtol=1e-13)
        assert fa.loc[i, "row"] == i


def test_one_compilation_per_controller(tmp_path):
    text = SPEC + "\n[controllers.sign]\nalpha = 2.0\nbeta = 5.0\ng_low = 0.375\ngain = 10.0\n"
    text = text.replace("n_steps = 120", "n_steps = 97")  # a structure no other test compiles
    s = spec.load(_spec_file(tmp_path, text))
    compiles = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda name, *a, **k: (
            compiles.append(name) if name.endswith("backend_compile_duration") else None
        )
    )
    sweep.run(s, tmp_path / "c", chunk_size=4, progress=False)  # 3 chunks per controller
    n = compiles.count("/jax/core/compile/backend_compile_duration")
    assert n == 2, compiles
    df = sweep.frame(tmp_path / "c")
    assert list(df.controller.unique()) == ["proposal", "sign"]
    assert (df[df.controller == "sign"].row.to_numpy() == np.arange(12)).all()


@pytest.mark.slow
def test_two_device_sharding_gives_the_same_rows(tmp_path):
    s = spec.load(_spec_file(tmp_path))
    sweep.run(s, tmp_path / "one", chunk_size=6, progress=False)
    env = {
        **os.environ,
        "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
        "PYTHONPATH": str(ROOT),
    }
    code = (
        "import jax; jax.config.update('jax_enable_x64', True);"
        "from boundjax.config import sweep as spec; from boundjax.jobs import sweep;"
        "assert len(jax.devices()) == 2;"
        f"sweep.run(spec.load({str(tmp_path / 'spec.toml')!r}), "
        f"{str(tmp_path / 'two')!r}, chunk_size=6, progress=False)"
    )
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=120)
    assert len(results.read_manifest(tmp_path / "two").provenance["devices"]) == 2
    pd.testing.assert_frame_equal(_frame(tmp_path / "one"), _frame(tmp_path / "two"))


def test_diverging_rows_are_flagged_and_the_sweep_goes_on(tmp_path):
    # Ts = 0.05 makes the sampled loop of alpha = 200, beta = 100 unstable.
    text = (
        SPEC.replace('"controller.alpha" = [0.5, 2.0]', '"scenario.Ts" = [0.001, 0.05]')
        .replace("alpha = 2.0", "alpha = 200.0")
        .replace("beta = 5.0", "beta = 100.0")
    )
    s = spec.load(_spec_file(tmp_path, text))
    summary = sweep.run(s, tmp_path / "d", progress=False)
    df = sweep.frame(tmp_path / "d")
    fast = df["scenario.Ts"] == 0.001
    assert not df[fast].diverged.any() and df[~fast].diverged.all()
    assert summary.diverged == (~fast).sum() and summary.rows == len(df) == 12
    assert np.isfinite(df.mae).all()


@pytest.mark.slow
def test_resume_after_kill_matches_an_uninterrupted_run(tmp_path):
    text = SPEC.replace("samples = 6", "samples = 200").replace("n_steps = 120", "n_steps = 800")
    path = _spec_file(tmp_path, text)
    out = tmp_path / "killed"
    cmd = [
        sys.executable,
        "-m",
        "boundjax.cli",
        "sweep",
        str(path),
        "--out",
        str(out),
        "--chunk-size",
        "8",
        "--devices",
        "1",
        "--no-figures",
    ]
    kill_after_chunks(cmd, out)
    m = json.loads((out / "manifest.json").read_text())
    assert not m["complete"] and 3 <= len(m["chunks"]) < 50, len(m["chunks"])
    s = spec.load(path)
    resumed = sweep.run(s, out, progress=False)
    assert resumed.rows == 400 and 0 < resumed.rows_run < 400
    again = sweep.run(s, out, progress=False)
    assert again.rows_run == 0  # a finished sweep re-run is a no-op
    sweep.run(s, tmp_path / "whole", chunk_size=8, progress=False)
    pd.testing.assert_frame_equal(_frame(out), _frame(tmp_path / "whole"))


def test_a_different_spec_in_the_same_folder_is_refused(tmp_path):
    s = spec.load(_spec_file(tmp_path))
    sweep.run(s, tmp_path / "e", progress=False)
    other = spec.load(_spec_file(tmp_path, SPEC.replace("seed = 3", "seed = 4"), "b.toml"))
    with pytest.raises(ValueError, match="--overwrite"):
        sweep.run(other, tmp_path / "e", progress=False)
    assert sweep.run(other, tmp_path / "e", overwrite=True, progress=False).rows_run == 12


def test_draws_depend_on_seed_field_and_row_only(tmp_path):
    s6 = spec.load(_spec_file(tmp_path))
    t6 = spec.scenario_table(s6)
    t12 = spec.scenario_table(s6.with_samples(12))
    # Common random numbers: both grid points see the same draws; more samples extend them.
    np.testing.assert_array_equal(t6["scenario.x0.0"][:6], t6["scenario.x0.0"][6:])
    np.testing.assert_array_equal(t6["scenario.x0.0"][:6], t12["scenario.x0.0"][:6])
    lines = SPEC.splitlines()
    i = lines.index("theta0 = {uniform = [-0.3, 0.3]}")
    lines[i], lines[i + 1] = lines[i + 1], lines[i]  # reorder the axes
    t_re = spec.scenario_table(spec.load(_spec_file(tmp_path, "\n".join(lines), "r.toml")))
    np.testing.assert_array_equal(t_re["scenario.x0.0"], t6["scenario.x0.0"])


@pytest.mark.parametrize("design", ["lhs", "sobol"])
def test_space_filling_designs_cover_the_box(tmp_path, design):
    text = SPEC.replace("seed = 3", f'seed = 3\ndesign = "{design}"').replace(
        "samples = 6", "samples = 64"
    )
    t = spec.scenario_table(spec.load(_spec_file(tmp_path, text)))[:64]
    u = (t["scenario.x0.0"].to_numpy() + 0.3) / 0.6
    counts = np.histogram(u, bins=8, range=(0, 1))[0]
    assert counts.min() >= 6 and counts.max() <= 10  # LHS: exactly 8 per bin


def test_sobol_draws_are_prefix_stable_and_lhs_refuses_rows(tmp_path):
    text = SPEC.replace("seed = 3", 'seed = 3\ndesign = "sobol"')
    s = spec.load(_spec_file(tmp_path, text))
    t8, t16 = spec.scenario_table(s.with_samples(8)), spec.scenario_table(s.with_samples(16))
    np.testing.assert_array_equal(t8["scenario.x0.0"][:8], t16["scenario.x0.0"][:8])
    lhs = _spec_file(tmp_path, SPEC.replace("seed = 3", 'seed = 3\ndesign = "lhs"'), "l.toml")
    with pytest.raises(ValueError, match="--rows cannot extend a 'lhs' design"):
        spec.load(lhs, samples=12)


BAD = [
    ("alhpa = 2.0\nbeta", "alpha = 2.0\nbeta", "controllers.proposal.alhpa"),
    ("Ts = -0.002", "Ts = 0.002", "scenario.Ts"),
    ("g_low = 0.0", "g_low = 0.375", "controllers.proposal.g_low"),
    ('"controller.alpha" = []', '"controller.alpha" = [0.5, 2.0]', "controller.alpha"),
    ('"controller.alhpa" = [1.0]', '"controller.alpha" = [0.5, 2.0]', "controller.alhpa"),
    ('mode = "discrete"\nn_steps = 120', "n_steps = 120", "sim.mode"),
    ("n_steps = 0", "n_steps = 120", "sim.n_steps"),
    ("theta0 = {uniform = [0.3, -0.3]}", "theta0 = {uniform = [-0.3, 0.3]}", "theta0"),
    (
        '"scenario.Ts" = {uniform = [-1.0, 1.0]}',
        '"plant.m" = {normal = [0.1, 0.01]}',
        "scenario.Ts",
    ),
    ("x0 = [0.1]", "x0 = [0.1, 0.0]", "scenario.x0"),
    ('type = "segway"', 'type = "cartpole"', "plant.type"),
    ('switching = "tanhh"', 'switching = "tanh"', "switching"),
    ("samples = 0", "samples = 6", "sweep.samples"),
    ("[sweeep]", "[sweep]", "sweeep"),
]


@pytest.mark.parametrize("new, old, field", BAD, ids=[b[2] for b in BAD])
def test_malformed_specs_are_rejected_by_name_and_write_nothing(tmp_path, capsys, new, old, field):
    assert old in SPEC
    path = _spec_file(tmp_path, SPEC.replace(old, new, 1))
    out = tmp_path / "never"
    assert cli.main(["sweep", str(path), "--out", str(out), "--devices", "1"]) == 2
    err = capsys.readouterr().err
    assert field in err and "accepted" in err, err
    assert not out.exists()


def test_traced_rows_equal_single_rollouts(tmp_path):
    text = SPEC.replace("chunk_size = 5", "chunk_size = 5\ntrace_rows = [1, 8]\ntrace_every = 4")
    s = spec.load(_spec_file(tmp_path, text))
    sweep.run(s, tmp_path / "t", progress=False)
    tr = results.read_frame(tmp_path / "t" / "traces.parquet")
    assert sorted(tr.row.unique()) == [1, 8] and len(tr) == 2 * 120 // 4
    single = spec.batch(s, "proposal", spec.scenario_table(s).iloc[[8]])
    import dataclasses

    ref = simulate(jax.tree.map(lambda a: a[0], single), dataclasses.replace(s.sim, trace_every=4))[
        1
    ]
    np.testing.assert_allclose(tr[tr.row == 8].e.to_numpy(), np.asarray(ref.e), rtol=1e-13)
    np.testing.assert_allclose(tr[tr.row == 8].x1.to_numpy(), np.asarray(ref.x)[:, 0], rtol=1e-13)


def test_a_string_where_a_number_belongs_is_rejected(tmp_path):
    with pytest.raises(ValueError, match="plant.m.*a finite number"):
        spec.load(
            _spec_file(
                tmp_path, SPEC.replace('type = "cartpole"', 'type = "cartpole"\nm = "heavy"')
            )
        )
