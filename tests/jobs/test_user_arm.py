"""A two-link arm in a user's file (two inputs) through the jobs: a sweep with per-channel
references whose rows equal an independent NumPy closed loop of the unit-vector law written
from the arm's Lagrangian, a map over q1(0) x q2(0), and the shipped arm specs."""

import shutil
from pathlib import Path

import numpy as np
import pytest
from _reference import arm_lagrange, unit_vector_loop

from boundjax import cli
from boundjax.config import roa as roa_spec
from boundjax.config import sweep as specmod
from boundjax.config.validate import SpecError
from boundjax.jobs import roa, sweep
from boundjax.store import results

SWEEPS = Path(__file__).resolve().parents[2] / "sweeps"

SPEC = """
[sweep]
name = "arm_tiny"
seed = 5
samples = 3
chunk_size = 2

[sim]
n_steps = 200
integrator = "rk4"

[scenario]
Ts = 0.005
x0 = [0.2, -0.1, 0.0, 0.0]
x_max = 1000.0

[plant]
type = "python"
source = "plants/arm.py:TwoLinkArm"

[controllers.uv]
law = "unit_vector"
alpha = 1.0
beta = 5.0
g_low = 0.15
gain = 5.0
switching = "tanh"
q = 2.0

[reference]
amplitude = 0.4
omega = 1.0
offset = 0.2

[reference.1]
amplitude = 0.3
omega = 2.0
offset = -0.1

[disturbance]
amplitude = 0.5
omega = 3.0

[axes.random]
"plant.m2" = {uniform = [0.5, 2.0]}
"reference.1.amplitude" = {uniform = [0.1, 0.5]}
"disturbance.0.amplitude" = {uniform = [0.0, 1.0]}
"scenario.x0.1" = {uniform = [-0.5, 0.3]}
"""


def _spec_dir(tmp_path, text=SPEC):
    (tmp_path / "plants").mkdir()
    shutil.copy(SWEEPS / "plants" / "arm.py", tmp_path / "plants" / "arm.py")
    path = tmp_path / "spec.toml"
    path.write_text(text)
    return path


def _arm_numpy(row, n_steps, Ts):
    """The loop from Lagrange's equations of the planar elbow arm
    (``_reference.arm_lagrange``), M q'' + C q' + grav = u + d."""
    F, G = arm_lagrange(m2=row["plant.m2"])
    amp = np.array([0.4, row["reference.1.amplitude"]])
    w, off = np.array([1.0, 2.0]), np.array([0.2, -0.1])
    d_amp = np.array([row["disturbance.0.amplitude"], 0.5])

    def xd(t):
        return np.array([amp * np.sin(w * t) + off, amp * w * np.cos(w * t)])

    x0 = [0.2, row["scenario.x0.1"], 0.0, 0.0]
    return unit_vector_loop(
        F, G, 2, 2, x0, Ts, n_steps,
        1.0, 5.0, 0.15, [5.0, 1.0], lambda r: np.tanh(2.0 * r), xd,
        lambda t: d_amp * np.sin(3.0 * t),
    )  # fmt: skip


def test_a_user_arms_sweep_rows_equal_an_independent_numpy_loop(tmp_path):
    spec = specmod.load(_spec_dir(tmp_path))
    sweep.run(spec, tmp_path / "out", progress=False)
    df = results.load(tmp_path / "out")
    assert len(df) == 3 and {"mae_0", "mae_1", "max_abs_e_1"} <= set(df.columns)
    for _, row in df.iterrows():
        ref = _arm_numpy(row, 200, 0.005)
        for k in ("mae", "max_abs_e", "rmse", "peak_u"):
            np.testing.assert_allclose(row[k], ref[k][0], rtol=1e-6, err_msg=k)
        e1 = np.abs(ref["e"][:, 0, 1])
        np.testing.assert_allclose(row["mae_1"], e1.mean(), rtol=1e-6)


def test_a_map_over_both_initial_joint_angles(tmp_path):
    text = SPEC.replace("samples = 3", "samples = 1").split("[axes.random]")[0] + (
        '[axes.grid]\n"scenario.x0.0" = [-1.0, 0.5]\n"scenario.x0.1" = [-2.0, 0.0, 2.0]\n'
        '[roa]\naxes = ["scenario.x0.0", "scenario.x0.1"]\nwindow = 0.2\n'
    )
    rspec = roa_spec.load(_spec_dir(tmp_path, text))
    assert rspec.state_map and rspec.state_axes == (0, 1)
    res = roa.run(rspec, tmp_path / "roa", progress=False)
    assert len(res.frame) == 6


@pytest.mark.parametrize(
    "edit, match",
    [
        (("x0 = [0.2, -0.1, 0.0, 0.0]", "x0 = [0.2, -0.1]"), "scenario.x0.*4 numbers"),
        (('law = "unit_vector"', 'law = "diagonal"'), "law.*unit_vector"),
        (("gain = 5.0", "gain = [5.0, 5.0]"), "gain.*componentwise"),
        (('"scenario.x0.1" = {', '"reference.2.amplitude" = {'), "reference.C.K with C < 2"),
        (('law = "unit_vector"', 'type = "afc"'), "afc.*2 inputs"),
        (('law = "unit_vector"\n', 'law = "componentwise"\nfbar = 20.0\ngbar = [[0.5, 0.7], '
          '[0.7, 1.8]]\neps = 1.0\ndelta1 = 1.0\ndelta2 = 1.0\nnu = 6.0\n'), None),
    ],
)  # fmt: skip
def test_bad_mimo_specs_are_refused_in_one_line(tmp_path, edit, match):
    text = SPEC.replace(*edit)
    if match is None:  # componentwise from bounds: g_low = 0.15 -> rho(M) >= 1
        text = text.replace("gain = 5.0\n", "")
        match = r"rho\(M\) = \d"
    with pytest.raises(SpecError, match=match) as err:
        specmod.load(_spec_dir(tmp_path, text))
    assert "\n" not in str(err.value)


@pytest.mark.slow
def test_the_shipped_arm_specs_run_every_command(tmp_path):
    for argv in (
        ["sweep", "arm_robustness.toml", "--rows", "4"],
        ["roa", "arm_roa.toml", "--rows", "5"],
        ["tune", "arm_tune.toml", "--rows", "4"],
        ["certify", "arm_certify.toml", "--epsilon", "0.2", "--no-search"],
    ):
        out = tmp_path / argv[0]
        spec = str(SWEEPS / argv[1])
        assert cli.main([argv[0], spec, *argv[2:], "--out", str(out), "--no-cache", "-q"]) == 0
        text = (out / "report.md").read_text()
        # in the arm's own words (its torques in N m): nothing of the cart-pole's
        assert not [w for w in ("pole", "gravity", "(N)", " N,", " N;") if w in text], argv[0]
