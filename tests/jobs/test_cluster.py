"""Sweeps on a Dask LocalCluster of 2 worker processes: the rows are the local runner's,
bit for bit; a worker killed, the driver killed, a worker of other versions, a task that
raises."""

import os
import shutil
import signal
import sys
import threading
import time
from pathlib import Path

import pandas as pd
import pytest

pytest.importorskip("distributed")

from _processes import kill_after_chunks  # noqa: E402
from test_sweep import SPEC  # noqa: E402

from boundjax import cli  # noqa: E402
from boundjax.config import sweep as spec  # noqa: E402
from boundjax.engine import batching, executables  # noqa: E402
from boundjax.jobs import cluster, sweep  # noqa: E402
from boundjax.store import results  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
# 800 rows of 800 steps in chunks of 8: 100 tasks, long enough to be killed mid-sweep.
LONG = SPEC.replace("samples = 6", "samples = 400").replace("n_steps = 120", "n_steps = 800")
N_LONG = 100


@pytest.fixture(scope="module")
def client():
    with cluster.connect("local:2") as c:
        yield c


@pytest.fixture(scope="module")
def long_spec(tmp_path_factory):
    """The long spec, its file, and its rows from an uninterrupted local run."""
    d = tmp_path_factory.mktemp("long")
    path = d / "long.toml"
    path.write_text(LONG)
    s = spec.load(path)
    sweep.run(s, d / "whole", chunk_size=8, progress=False)
    return s, path, sweep.frame(d / "whole")


def _two_workers(client):
    client.wait_for_workers(2, timeout=60)
    return client


def _idle(client, timeout=60):
    """Wait until no worker executes a task (a cancelled one runs on to its end)."""
    deadline = time.time() + timeout
    busy = lambda dask_worker: len(dask_worker.state.executing)  # noqa: E731
    while any(client.run(busy).values()) and time.time() < deadline:
        time.sleep(0.05)


def _records(out):
    m = results.read_manifest(out)
    keys = [(c.controller, c.index) for c in m.chunks]
    assert len(keys) == len(set(keys)), "a chunk recorded twice"
    return m, set(keys)


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="CPU affinity is Linux's")
def test_local_workers_run_on_cores_of_their_own(client):
    """Unpinned, XLA:CPU splits each worker's loops over every core (two workers on two
    cores ran at 0.61x their pinned rate, benchmarks/cluster.py)."""
    got = _two_workers(client).run(lambda: sorted(os.sched_getaffinity(0)))
    assert sorted(map(set, got.values()), key=min) == cluster.core_slots(2)


@pytest.mark.slow
def test_rows_equal_the_local_runner_whatever_the_chunk_size(tmp_path, client):
    path = tmp_path / "spec.toml"
    path.write_text(SPEC)
    s = spec.load(path)
    sweep.run(s, tmp_path / "local", chunk_size=5, progress=False)
    local = sweep.frame(tmp_path / "local")
    for size in (3,):  # 4 tasks over 2 workers (1 worker, chunks of 4: the CLI test)
        out = tmp_path / f"dask{size}"
        summary = sweep.run(s, out, chunk_size=size, progress=False, client=_two_workers(client))
        assert summary.rows == summary.rows_run == 12
        pd.testing.assert_frame_equal(sweep.frame(out), local)  # bit for bit
        m, keys = _records(out)
        assert m.complete and len(keys) == m.n_chunks() == -(-12 // size)
        assert all(d.startswith("tcp://") for d in m.provenance["devices"])


@pytest.mark.slow
def test_a_user_plant_runs_on_workers_without_its_file(tmp_path, client):
    """A python plant's spec carries its file's text: the workers build the class from it
    (the file is moved away before the cluster runs) and the rows equal the local run's."""
    from test_user_plant import SPEC as MOTOR
    from test_user_plant import _spec_dir

    s = spec.load(_spec_dir(tmp_path, MOTOR))
    sweep.run(s, tmp_path / "local", chunk_size=2, progress=False)
    (tmp_path / "plants" / "motor.py").rename(tmp_path / "gone.py")
    out = tmp_path / "dask"
    sweep.run(s, out, chunk_size=2, progress=False, client=_two_workers(client))
    pd.testing.assert_frame_equal(sweep.frame(out), sweep.frame(tmp_path / "local"))


@pytest.mark.slow
def test_a_worker_killed_mid_sweep_loses_and_duplicates_nothing(tmp_path, client, long_spec):
    s, _, whole = long_spec
    client = _two_workers(client)
    pids = client.run(os.getpid)
    victim = sorted(pids.values())[0]
    out = tmp_path / "killed_worker"

    def kill_when_started():
        deadline = time.time() + 60
        while time.time() < deadline:
            if (out / "manifest.json").exists() and len(results.read_manifest(out).chunks) >= 3:
                break
            time.sleep(0.01)
        os.kill(victim, signal.SIGKILL)

    killer = threading.Thread(target=kill_when_started)
    killer.start()
    summary = sweep.run(s, out, chunk_size=8, progress=False, client=client)
    killer.join()
    m, keys = _records(out)
    assert m.complete and len(keys) == N_LONG and summary.rows == 8 * N_LONG
    assert victim not in client.run(os.getpid).values()  # the worker did die (and was replaced)
    pd.testing.assert_frame_equal(sweep.frame(out), whole)


def _resumes_with_or_without_the_cluster(tmp_path, out, client, long_spec):
    s, _, whole = long_spec
    m, keys = _records(out)
    assert not m.complete and 3 <= len(keys) < N_LONG
    shutil.copytree(out, tmp_path / "copy")
    on_cluster = sweep.run(s, out, progress=False, client=_two_workers(client))
    alone = sweep.run(s, tmp_path / "copy", progress=False)
    for summary, folder in ((on_cluster, out), (alone, tmp_path / "copy")):
        assert summary.rows == 8 * N_LONG and summary.rows_run == 8 * (N_LONG - len(keys))
        assert len(_records(folder)[1]) == N_LONG
        pd.testing.assert_frame_equal(sweep.frame(folder), whole)


@pytest.mark.slow
def test_the_killed_driver_resumes_with_or_without_the_cluster(tmp_path, client, long_spec):
    """``boundjax sweep --cluster local:1`` killed: its worker goes with it; the folder
    resumes on the 2-worker cluster, and (a copy of it) on the local runner, to the same
    rows as an uninterrupted local run."""
    import psutil

    out = tmp_path / "killed_driver"
    cmd = [sys.executable, "-m", "boundjax.cli", "sweep", str(long_spec[1]), "--out", str(out)]
    cmd += ["--chunk-size", "8", "--cluster", "local:1", "--no-figures"]
    children = kill_after_chunks(cmd, out, children=True)
    gone, alive = psutil.wait_procs(children, timeout=30)
    for p in alive:  # never leave a worker behind
        p.kill()
    assert children and not alive, alive
    _resumes_with_or_without_the_cluster(tmp_path, out, client, long_spec)


@pytest.mark.slow
def test_a_driver_killed_on_an_existing_cluster_resumes(tmp_path, client, long_spec):
    """The driver (``boundjax sweep --scheduler ADDRESS``) is killed; the cluster lives on."""
    out = tmp_path / "killed_driver"
    cmd = [sys.executable, "-m", "boundjax.cli", "sweep", str(long_spec[1]), "--out", str(out)]
    cmd += ["--chunk-size", "8", "--scheduler", client.scheduler.address, "--no-figures"]
    kill_after_chunks(cmd, out)
    _resumes_with_or_without_the_cluster(tmp_path, out, client, long_spec)


def test_a_worker_of_other_versions_is_refused_naming_both(tmp_path, client):
    client = _two_workers(client)
    ours = cluster.versions()
    hook = f"import os; os.environ[{cluster.VERSIONS_HOOK!r}] = 'boundjax=9.9.9,jax=0.0.1'"
    client.run(exec, hook)
    try:
        with pytest.raises(cluster.VersionMismatch) as err:
            path = tmp_path / "spec.toml"
            path.write_text(SPEC)
            sweep.run(spec.load(path), tmp_path / "refused", progress=False, client=client)
        text = str(err.value)
        assert "boundjax 9.9.9 with jax 0.0.1" in text
        assert f"boundjax {ours['boundjax']} with jax {ours['jax']}" in text
        assert not (tmp_path / "refused").exists()  # refused before anything is written
    finally:
        client.run(exec, f"import os; os.environ.pop({cluster.VERSIONS_HOOK!r}, None)")
    cluster.describe(client)  # accepted again


def test_every_task_checks_the_versions_too():
    task = cluster.ChunkTask({}, "0", "proposal", 0, 0, 1, 1, True, {"boundjax": "0", "jax": "0"})
    with pytest.raises(cluster.VersionMismatch, match="the driver runs boundjax 0 with jax 0"):
        cluster.run_chunk(task)


# On the workers: chunks of controller.alpha = 2.0 raise (after the others are written).
# Cached executables are wrapped, not rebuilt, so that nothing compiles again.
INJECT = """
import types
from boundjax.engine import batching
from boundjax.jobs import cluster

class Boom:
    def __init__(self, inner):
        self.inner = inner

    def __call__(self, scn):
        import time
        import numpy as np
        if float(np.asarray(scn.controller.alpha)[0]) == 2.0:
            time.sleep(1.0)
            raise MemoryError("injected: out of memory")
        return self.inner(scn)

for k, v in list(cluster._CACHE.items()):
    if isinstance(v, batching.BatchRunner):
        cluster._CACHE[k] = Boom(v)
cluster.batching = types.SimpleNamespace(
    BatchRunner=lambda *a, **kw: Boom(batching.BatchRunner(*a, **kw)), pad=batching.pad
)
"""
RESTORE = """
from boundjax.engine import batching
from boundjax.jobs import cluster
for k, v in list(cluster._CACHE.items()):
    cluster._CACHE[k] = getattr(v, "inner", v)
cluster.batching = batching
"""


@pytest.mark.slow
def test_a_task_that_raises_is_named_and_the_sweep_stops_keeping_what_was_written(tmp_path, client):
    path = tmp_path / "spec.toml"
    path.write_text(SPEC)
    s, out = spec.load(path), tmp_path / "raised"
    client = _two_workers(client)
    client.run(exec, INJECT, {})
    try:
        with pytest.raises(cluster.ChunkFailed) as err:
            sweep.run(s, out, chunk_size=3, progress=False, client=client)
    finally:
        _idle(client)  # a cancelled task may still be running: let it end, then restore
        client.run(exec, RESTORE, {})
    text = str(err.value)
    assert "of controller 'proposal'" in text and "MemoryError: injected" in text
    assert "chunk 2 " in text or "chunk 3 " in text  # rows 6-11 have alpha = 2.0
    m, keys = _records(out)  # what was written before the failure arrived is kept
    assert keys <= {("proposal", 0), ("proposal", 1)} and not m.complete
    assert f"the {len(keys)} chunk(s) written are kept" in text
    resumed = sweep.run(s, out, progress=False, client=client)
    assert resumed.rows_run == 12 - 3 * len(keys) and len(_records(out)[1]) == 4
    sweep.run(s, tmp_path / "local", chunk_size=3, progress=False)
    pd.testing.assert_frame_equal(sweep.frame(out), sweep.frame(tmp_path / "local"))


def test_cli_cluster_options(tmp_path, capsys, monkeypatch):
    path = tmp_path / "spec.toml"
    path.write_text(SPEC)
    assert cli.main(["sweep", str(path), "--cluster", "remote:2", "--no-figures"]) == 2
    assert "--cluster 'remote:2' is invalid; accepted: local:N" in capsys.readouterr().err
    monkeypatch.delenv(cluster.SCHEDULER_ENV, raising=False)
    assert cluster.parse_target(None, None) is None  # the local runner stays the default
    assert cluster.parse_target("local:3", None) == ("local", 3)
    monkeypatch.setenv(cluster.SCHEDULER_ENV, "tcp://10.0.0.1:8786")
    assert cluster.parse_target(None, None) == ("address", "tcp://10.0.0.1:8786")
    assert cluster.parse_target(None, "tcp://h:1") == ("address", "tcp://h:1")
    env = cluster.worker_env(2, cores=range(8))["XLA_FLAGS"]
    assert "device_count=4" in env and "--xla_cpu_multi_thread_eigen=false" in env
    assert batching.hoisting(env)  # the workers compile what the driver compiles
    executables.configure(None)
    assert executables.ENV not in cluster.worker_env(2)
    executables.configure(tmp_path / "executables")  # the driver's executable cache
    assert cluster.worker_env(2)[executables.ENV] == str(tmp_path / "executables")
    assert cluster.core_slots(2, [3, 1, 2, 0]) == [{0, 1}, {2, 3}]  # disjoint, in order
    assert cluster.core_slots(3, [0, 1]) == [{0}, {1}, {0}]  # more workers than cores


@pytest.mark.slow
def test_cli_sweep_on_a_local_cluster_of_one_worker(tmp_path, capsys):
    path = tmp_path / "spec.toml"
    path.write_text(SPEC)
    out = tmp_path / "cli"
    args = ["sweep", str(path), "--out", str(out), "--chunk-size", "4", "--no-figures"]
    assert cli.main([*args, "--cluster", "local:1"]) == 0
    assert "12 rows (12 run now)" in capsys.readouterr().out
    sweep.run(spec.load(path), tmp_path / "local", chunk_size=5, progress=False)
    pd.testing.assert_frame_equal(sweep.frame(out), sweep.frame(tmp_path / "local"))
