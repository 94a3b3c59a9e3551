"""Command-line conventions: --version, python -m boundjax, option values refused by name,
a spec of another job pointed to its command, one refuse-or---overwrite rule."""

import os
import subprocess
import sys

import pandas as pd
import pytest

import boundjax
from boundjax import cli
from boundjax.store import results
from boundjax.store.files import StoreError
from boundjax.store.folder import Claim


def test_version_and_python_m(capsys):
    with pytest.raises(SystemExit) as stop:
        cli.main(["--version"])
    assert (
        stop.value.code == 0
        and capsys.readouterr().out.strip() == f"boundjax {boundjax.__version__}"
    )
    proc = subprocess.run(
        [sys.executable, "-m", "boundjax", "--help"], capture_output=True, text=True
    )
    assert proc.returncode == 0 and "reproduce" in proc.stdout


@pytest.mark.slow
def test_the_console_entry_flushes_its_output_and_keeps_the_exit_code(tmp_path):
    """``entry`` ends with ``os._exit``: what a command printed to a pipe must still arrive,
    with the command's own exit code."""
    (tmp_path / "a_file").write_text("x")
    run = [sys.executable, "-m", "boundjax", "sweep", "sweeps/reference_workload.toml"]
    run += ["--rows", "2", "--no-figures", "-q", "--out"]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # buffered pipes
    ok = subprocess.run([*run, str(tmp_path / "ok")], capture_output=True, text=True, env=env)
    assert ok.returncode == 0 and "2 rows (2 run now)" in ok.stdout, ok
    bad = subprocess.run([*run, str(tmp_path / "a_file")], capture_output=True, text=True, env=env)
    assert bad.returncode == 2 and "is a file, not a folder" in bad.stderr, bad


@pytest.mark.slow
def test_the_command_sets_the_loop_hoisting_itself(tmp_path):
    """A sweep started with no XLA_FLAGS compiles its loops hoisted ("Performance")."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    run = [sys.executable, "-m", "boundjax", "sweep", "sweeps/reference_workload.toml"]
    run += ["--rows", "2", "--no-figures", "--out", str(tmp_path / "out")]
    proc = subprocess.run(run, capture_output=True, text=True, env=env)
    assert proc.returncode == 0 and "(cpu, loops hoisted)" in proc.stderr, proc.stderr


@pytest.mark.slow
def test_a_fresh_process_loads_the_executable_unless_the_cache_is_off(tmp_path):
    """The executable cache sits beside JAX's under XDG_CACHE_HOME; --no-cache and
    BOUNDJAX_NO_CACHE=1 turn both off, and the results are the same either way."""
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    env.pop("BOUNDJAX_NO_CACHE", None)
    run = [sys.executable, "-m", "boundjax", "sweep", "sweeps/reference_workload.toml"]
    run += ["--rows", "3", "--no-figures", "--overwrite", "--out"]
    said, frames = [], []
    for i, (extra, more_env) in enumerate(
        [([], {}), ([], {}), (["--no-cache"], {}), ([], {"BOUNDJAX_NO_CACHE": "1"})]
    ):
        out = tmp_path / f"out{i}"
        proc = subprocess.run(
            [*run, str(out), *extra], capture_output=True, text=True, env={**env, **more_env}
        )
        assert proc.returncode == 0, proc.stderr
        said.append("loaded from the cache" in proc.stderr)
        frames.append(results.load(out))
    assert said == [False, True, False, False]
    assert len(list((tmp_path / "cache" / "boundjax" / "executables").glob("*.pickle"))) == 1
    for f in frames[1:]:
        pd.testing.assert_frame_equal(frames[0], f)


@pytest.mark.parametrize("option", ["--chunk-size", "--rows", "--devices"])
@pytest.mark.parametrize("value", ["0", "-3", "1e12"])
def test_option_values_are_refused_by_name(option, value, capsys):
    with pytest.raises(SystemExit) as stop:
        cli.main(["sweep", "sweeps/example2_robustness.toml", option, value])
    assert stop.value.code == 2 and f"{option} = '{value}' is invalid" in capsys.readouterr().err


def test_the_dead_resume_flag_is_gone(capsys):
    with pytest.raises(SystemExit):
        cli.main(["sweep", "sweeps/example2_robustness.toml", "--resume"])
    assert "unrecognized arguments: --resume" in capsys.readouterr().err


@pytest.mark.parametrize(
    "command, spec, says",
    [
        ("sweep", "sweeps/roa_map201.toml", "run `boundjax roa SPEC`"),
        ("sweep", "sweeps/tune_example2.toml", "run `boundjax tune SPEC`"),
        ("roa", "sweeps/tune_example2.toml", "run `boundjax tune SPEC`"),
        ("tune", "sweeps/example2_robustness.toml", "run `boundjax sweep SPEC`"),
    ],
)
def test_a_spec_of_another_job_points_to_its_command(command, spec, says, capsys, tmp_path):
    assert cli.main([command, spec, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err


def test_one_refuse_or_overwrite_rule_for_recomputing_jobs(tmp_path):
    out = tmp_path / "tune"
    with Claim(out, "tune", "abc", {"sweep": {"seed": 0}}, overwrite=False):
        (out / "history.csv").write_text("old")
    with Claim(out, "tune", "abc", {"sweep": {"seed": 0}}, overwrite=False):
        pass  # the same job and spec may write again
    with pytest.raises(StoreError, match=r"sweep.seed: 0 -> 1"):
        Claim(out, "tune", "def", {"sweep": {"seed": 1}}, overwrite=False)
    with pytest.raises(StoreError, match="a tune job"):
        Claim(out, "reproduce", "float64", {}, overwrite=False)
    with Claim(out, "tune", "def", {"sweep": {"seed": 1}}, overwrite=True):
        assert not (out / "history.csv").exists()
    user = tmp_path / "mine"
    user.mkdir()
    (user / "notes.txt").write_text("keep")
    with pytest.raises(StoreError, match="did not write.*notes.txt"):
        Claim(user, "tune", "abc", {}, overwrite=False)
    with pytest.raises(StoreError, match="notes.txt"):
        Claim(user, "tune", "abc", {}, overwrite=True)
    assert (user / "notes.txt").read_text() == "keep"


def test_import_boundjax_reaches_every_layer_lazily():
    code = (
        "import boundjax, sys; assert 'boundjax.jobs.sweep' not in sys.modules;"
        "f = boundjax.jobs.sweep.frame; g = boundjax.store.results.columns;"
        "assert boundjax.load is boundjax.store.results.load"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def test_a_rejected_tune_spec_leaves_nothing_and_the_corrected_one_runs_there(tmp_path, capsys):
    """The folder is claimed only once the [tune] table is valid."""
    text = open("sweeps/tune_example2.toml").read()
    assert "iterations = 100\n" in text
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("iterations = 100\n", "iterations = 0\n", 1))
    out = tmp_path / "out"
    assert cli.main(["tune", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "tune.iterations" in err[0], err
    assert not out.exists()


@pytest.mark.parametrize("command", ["sweep", "roa", "tune", "certify"])
def test_an_empty_out_is_refused(command, capsys):
    with pytest.raises(SystemExit) as stop:
        cli.main([command, "sweeps/example2_robustness.toml", "--out", ""])
    assert stop.value.code == 2 and "--out = '' is invalid" in capsys.readouterr().err


def test_roa_refuses_another_jobs_folder(tmp_path, capsys):
    out = tmp_path / "cert"
    with Claim(out, "certify", "abc", {}, overwrite=False):
        (out / "report.md").write_text("the certificate's report")
    before = sorted(p.name for p in out.iterdir())
    assert cli.main(["roa", "sweeps/roa_claim.toml", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "a certify job" in err[0], err
    assert (out / "report.md").read_text() == "the certificate's report"
    assert sorted(p.name for p in out.iterdir()) == before


@pytest.mark.slow
def test_a_scheduler_that_does_not_answer_is_one_line_within_seconds(tmp_path, capsys):
    pytest.importorskip("distributed")
    import time

    out = tmp_path / "out"
    args = ["sweep", "sweeps/example2_robustness.toml", "--out", str(out), "--rows", "1"]
    t0 = time.perf_counter()
    assert cli.main([*args, "--scheduler", "tcp://127.0.0.1:1"]) == 1
    assert time.perf_counter() - t0 < 20
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'tcp://127.0.0.1:1'" in err[0], err
    assert not out.exists()


@pytest.mark.parametrize("address", ["garbage", "tcp://", "http://host:80", "host:port"])
def test_a_scheduler_address_of_no_form_is_refused_by_name(address, capsys):
    assert cli.main(["sweep", "sweeps/example2_robustness.toml", "--scheduler", address]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"--scheduler = {address!r} is invalid" in err[0], err


def test_more_devices_than_cores_is_refused_by_name(capsys):
    cores = len(os.sched_getaffinity(0))
    with pytest.raises(SystemExit) as stop:
        cli.main(["sweep", "sweeps/example2_robustness.toml", "--devices", str(cores + 1)])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and f"--devices = '{cores + 1}' is invalid" in err
    assert f"<= {cores} (this host's cores" in err
