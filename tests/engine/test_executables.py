"""The persistent cache of batch executables: what it loads runs as a fresh compilation
does, in this process and in others; what it cannot trust it recompiles."""

import dataclasses
import hashlib
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

from boundjax.engine import examples, executables
from boundjax.engine.batching import BatchRunner, constant_leaves
from boundjax.engine.plants import AffinePlant
from boundjax.engine.pytree import replace
from boundjax.engine.simulate import rollout, stack

ROOT = Path(__file__).resolve().parents[2]


def _batch(n=5, n_steps=200):
    scn, sim = examples.example2(switching="tanh", n_steps=n_steps, integrator="rk4")
    rows = [replace(scn, x0=np.array([0.05 * i - 0.1, 0.0])) for i in range(n)]
    return stack(rows), sim


def _run(sim, batch):
    runner = BatchRunner(sim, batch, shared=constant_leaves(batch))
    return runner, jax.tree.leaves(runner(batch)[0])


def _same_bits(a, b):
    return all(np.array_equal(x, y, equal_nan=True) for x, y in zip(a, b, strict=True))


@pytest.mark.slow
def test_a_loaded_runner_returns_the_bits_of_one_traced_and_compiled_afresh(tmp_path):
    batch, sim = _batch()
    _, fresh = _run(sim, batch)  # the cache off: traced and compiled
    executables.configure(tmp_path)
    first, saved = _run(sim, batch)
    second, loaded = _run(sim, batch)
    assert not first.from_cache and second.from_cache
    assert len(list(tmp_path.glob("*.pickle"))) == 1
    assert _same_bits(fresh, saved) and _same_bits(fresh, loaded)


@pytest.mark.slow
def test_another_structure_is_another_entry(tmp_path):
    batch, sim = _batch()
    executables.configure(tmp_path)
    _run(sim, batch)
    runner, _ = _run(dataclasses.replace(sim, n_steps=150), batch)
    assert not runner.from_cache  # the number of steps is part of the program
    assert len(list(tmp_path.glob("*.pickle"))) == 2


@pytest.mark.slow
def test_the_folder_keeps_the_entries_used_last(tmp_path, monkeypatch):
    batch, sim = _batch(n_steps=20)
    executables.configure(tmp_path)
    monkeypatch.setattr(executables, "KEEP", 2)

    def run(n):  # a program per number of steps
        return _run(dataclasses.replace(sim, n_steps=n), batch)[0].from_cache

    entries = []
    for n in (10, 20):
        before = set(tmp_path.glob("*.pickle"))
        run(n)
        (new,) = set(tmp_path.glob("*.pickle")) - before
        entries.append(new)
    for age, entry in zip((100, 200), entries, strict=True):  # 10 steps' is the older
        os.utime(entry, (age, age))
    assert run(10)  # used now: 20 steps' is the least recently used
    run(30)
    assert len(list(tmp_path.glob("*.pickle"))) == 2
    assert run(10) and not run(20)


@pytest.mark.slow
def test_changed_source_is_a_miss(tmp_path, monkeypatch):
    batch, sim = _batch()
    executables.configure(tmp_path)
    _run(sim, batch)
    monkeypatch.setattr(executables, "source_digest", lambda: "another version of the code")
    runner, _ = _run(sim, batch)
    assert not runner.from_cache


@pytest.mark.parametrize("damage", ["flip", "truncate", "garbage"])
@pytest.mark.slow
def test_a_damaged_entry_is_recompiled_not_trusted(tmp_path, caplog, damage):
    batch, sim = _batch()
    executables.configure(tmp_path)
    _, reference = _run(sim, batch)
    (entry,) = tmp_path.glob("*.pickle")
    data = bytearray(entry.read_bytes())
    if damage == "flip":
        data[len(data) // 2] ^= 0xFF
    elif damage == "truncate":
        del data[len(data) // 3 :]
    else:  # a well-formed checksum over something that is not an executable
        body = b"not an executable"
        data = bytearray(hashlib.sha256(body).digest() + body)
    entry.write_bytes(bytes(data))
    runner, got = _run(sim, batch)
    assert not runner.from_cache and "does not load" in caplog.text
    assert _same_bits(reference, got)
    assert _run(sim, batch)[0].from_cache  # rewritten whole


@pytest.mark.slow
def test_another_keys_valid_entry_is_recompiled_not_run(tmp_path, caplog):
    """An entry that loads but was saved for another program (another number of steps)
    is removed and recompiled under its name, never run on this one's arguments."""
    batch, sim = _batch(n_steps=20)
    executables.configure(tmp_path)
    _, reference = _run(sim, batch)
    (mine,) = tmp_path.glob("*.pickle")
    _run(dataclasses.replace(sim, n_steps=10), batch)
    (theirs,) = set(tmp_path.glob("*.pickle")) - {mine}
    mine.write_bytes(theirs.read_bytes())
    runner, got = _run(sim, batch)
    assert not runner.from_cache and "does not load" in caplog.text
    assert _same_bits(reference, got)
    assert _run(sim, batch)[0].from_cache


@pytest.mark.slow
def test_an_entry_that_does_not_take_the_arguments_is_recompiled_not_run(tmp_path, caplog):
    """An entry under this key that was compiled for other arguments (chunks of 600 rows, not 5) is
    removed and recompiled: the call would fail with a TypeError at every run."""
    import pickle

    batch, sim = _batch(n=5, n_steps=20)
    executables.configure(tmp_path)
    _, reference = _run(sim, batch)
    (mine,) = tmp_path.glob("*.pickle")
    _run(sim, _batch(n=600, n_steps=20)[0])
    (theirs,) = set(tmp_path.glob("*.pickle")) - {mine}
    body = theirs.read_bytes()[hashlib.sha256().digest_size :]
    _, *entry = pickle.loads(body)
    body = pickle.dumps((mine.stem, *entry))  # their executable under my key
    mine.write_bytes(hashlib.sha256(body).digest() + body)
    runner, got = _run(sim, batch)
    assert not runner.from_cache and "does not fit its use" in caplog.text
    assert _same_bits(reference, got)
    assert _run(sim, batch)[0].from_cache


def test_a_tree_holding_a_users_function_is_never_cached(tmp_path):
    executables.configure(tmp_path)

    def f(x, t, p):
        return -p["a"] * x[0]

    plant = AffinePlant({"a": 1.0}, f, lambda x, t, p: 1.0 + 0.0 * t, order=1)
    assert executables.spelled_out(jax.tree.structure(plant)) is None
    assert executables.key(rollout, jax.tree.structure(plant)) is None
    scn, _ = examples.example1(switching="tanh", n_steps=10)
    assert executables.spelled_out(jax.tree.structure(scn)) is not None
    assert executables.key(lambda: None, jax.tree.structure(scn)) is None  # not the package's


_CHILD = textwrap.dedent(
    """
    import os, sys
    from boundjax.engine import batching
    os.environ["XLA_FLAGS"] = batching.host_flags("", 2)
    import jax, numpy as np
    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_compilation_cache_dir", sys.argv[1])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    from boundjax.engine import examples, executables
    from boundjax.engine.simulate import stack
    if sys.argv[2] != "-":
        executables.configure(sys.argv[2])
    scn, sim = examples.example2(switching="tanh", n_steps=200, integrator="rk4")
    batch = stack([scn] * 4)
    runner = batching.BatchRunner(sim, batch, shared=batching.constant_leaves(batch))
    leaves = jax.tree.leaves(runner(batch)[0])
    np.savez(sys.argv[3], loaded=runner.from_cache, *leaves)
    """
)


@pytest.mark.slow
def test_an_entry_runs_in_another_process_after_jaxs_own_cache_served_the_first(tmp_path):
    """JAX's cache holds the program first (a process without this cache compiled it);
    an executable that JAX loads from disk serializes incompletely, so the entry saved
    next must come from a compilation of its own, or the process that loads it fails."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    jax_dir, ours = tmp_path / "jax", tmp_path / "ours"
    runs = []
    for i, cache in enumerate(["-", str(ours), str(ours)]):
        out = tmp_path / f"run{i}.npz"
        cmd = [sys.executable, "-c", _CHILD, str(jax_dir), cache, str(out)]
        subprocess.run(cmd, env=env, check=True, capture_output=True, timeout=300)
        runs.append(np.load(out))
    assert [bool(r["loaded"]) for r in runs] == [False, False, True]
    arrays = [[r[f"arr_{j}"] for j in range(len(r.files) - 1)] for r in runs]
    assert _same_bits(arrays[0], arrays[2]) and _same_bits(arrays[0], arrays[1])
