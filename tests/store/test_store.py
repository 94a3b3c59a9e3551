"""The results store under faults: damaged chunks and manifests, concurrent runs, kills
between write steps, bad output paths, sizes. Every recovery must end with exactly the
rows of an uninterrupted run."""

import errno
import json
import os
import shutil

import pandas as pd
import pytest

from boundjax import cli
from boundjax.config import sweep as spec
from boundjax.jobs import sweep
from boundjax.store import files, results
from boundjax.store.files import StoreError
from boundjax.store.lock import FolderLock

SPEC = """
[sweep]
name = "faults"
seed = 1
samples = 12
chunk_size = 4

[sim]
n_steps = 40

[scenario]
Ts = 0.01
x0 = [0.5]
x_max = 100.0

[plant]
type = "first_order"

[controllers.tanh]
alpha = 20.0
g_low = 1.0
gain = 5.0
switching = "tanh"
q = 100.0

[controllers.sign]
alpha = 20.0
g_low = 1.0
gain = 5.0

[reference]
amplitude = 0.0

[axes.random]
"controller.alpha" = {uniform = [1.0, 30.0]}
"scenario.x0.0" = {uniform = [-1.0, 1.0]}
"""


@pytest.fixture(scope="module")
def ref(tmp_path_factory):
    """The spec and the rows of an uninterrupted run."""
    s = spec.parse(_raw())
    out = tmp_path_factory.mktemp("ref") / "ref"
    sweep.run(s, out, progress=False)
    return s, results.load(out)


def _raw(text=SPEC):
    import tomllib

    return tomllib.loads(text)


@pytest.fixture
def done(ref, tmp_path):
    """A finished folder, to damage."""
    s, _ = ref
    out = tmp_path / "done"
    sweep.run(s, out, progress=False)
    return out


def _chunks(out):
    return sorted((out / "chunks").glob("*.parquet"))


def _resumed_equals(ref, out):
    s, want = ref
    summary = sweep.run(s, out, progress=False)
    got = results.load(out)
    pd.testing.assert_frame_equal(got, want)
    assert summary.rows == len(want)
    return summary


def test_flipped_bytes_are_detected_on_load_and_recomputed_on_resume(ref, done):
    path = _chunks(done)[1]
    data = bytearray(path.read_bytes())
    for i in range(64):
        data[len(data) // 3 + i] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(StoreError, match=path.name):
        results.load(done)
    assert _resumed_equals(ref, done).rows_run == 4


def test_a_chunk_replaced_by_a_copy_of_another_is_recomputed(ref, done):
    a, b = _chunks(done)[:2]
    shutil.copy(a, b)
    with pytest.raises(StoreError, match="fail verification"):
        results.load(done)
    _resumed_equals(ref, done)


@pytest.mark.parametrize("damage", ["truncate", "empty", "delete"])
def test_truncated_empty_or_deleted_chunks_are_recomputed(ref, done, damage):
    path = _chunks(done)[2]
    if damage == "truncate":
        path.write_bytes(path.read_bytes()[:100])
    elif damage == "empty":
        path.write_bytes(b"")
    else:
        path.unlink()
    assert _resumed_equals(ref, done).rows_run == 4


@pytest.mark.parametrize("text", ['{"format": 2, "na', "\x00\xff\x10binary", "[]", "{}"])
def test_a_damaged_manifest_is_rebuilt_from_the_chunks(ref, done, text):
    (done / "manifest.json").write_bytes(text.encode("latin-1"))
    with pytest.raises(StoreError, match="damaged"):
        results.load(done)
    assert _resumed_equals(ref, done).rows_run == 0  # every chunk verified and kept


def test_overwrite_works_whatever_the_folder_holds(ref, done):
    (done / "manifest.json").write_bytes(b"\x00garbage")
    (done / "traces.parquet").write_bytes(b"old")
    (done / "report.md").write_text("old report")
    s, want = ref
    summary = sweep.run(s, done, overwrite=True, progress=False)
    assert summary.rows_run == len(want)
    assert not (done / "traces.parquet").exists() and not (done / "report.md").exists()
    pd.testing.assert_frame_equal(results.load(done), want)


def test_overwrite_refuses_a_folder_of_someone_elses_files(ref, tmp_path):
    (tmp_path / "thesis.tex").write_text("do not delete")
    with pytest.raises(StoreError, match="thesis.tex"):
        sweep.run(ref[0], tmp_path, overwrite=True, progress=False)
    assert (tmp_path / "thesis.tex").exists()


@pytest.mark.slow
def test_a_chunk_listed_twice_or_an_edited_chunk_size_adds_no_rows(ref, done):
    m = json.loads((done / "manifest.json").read_text())
    m["chunks"].append(m["chunks"][0])
    (done / "manifest.json").write_text(json.dumps(m))
    _resumed_equals(ref, done)
    m = json.loads((done / "manifest.json").read_text())
    m["chunk_size"] = 6  # the records' row ranges no longer fit: all are recomputed
    (done / "manifest.json").write_text(json.dumps(m))
    s, want = ref
    sweep.run(s, done, progress=False)
    pd.testing.assert_frame_equal(results.load(done), want)


@pytest.mark.slow
def test_a_second_writer_is_refused_at_once_naming_the_holder(ref, tmp_path):
    out = tmp_path / "busy"
    out.mkdir()
    with FolderLock(out):
        with pytest.raises(StoreError, match=f"pid {os.getpid()}"):
            sweep.run(ref[0], out, progress=False)
        with pytest.raises(StoreError, match="another run"):
            sweep.run(ref[0], out, overwrite=True, progress=False)
    _resumed_equals(ref, out)  # released: the same folder works


class Crash(Exception):
    pass


@pytest.mark.parametrize("step", ["write", "fsync", "rename", "dirsync"])
# the kill after the 4th write in the default suite, the 1st and 6th with -m slow
@pytest.mark.parametrize(
    "when", [pytest.param(1, marks=pytest.mark.slow), 4, pytest.param(6, marks=pytest.mark.slow)]
)
def test_a_kill_between_any_two_write_steps_loses_nothing(ref, tmp_path, monkeypatch, step, when):
    """Crash at the ``when``-th call of one step of atomic_write, then resume."""
    calls = {"n": 0}
    import pyarrow.parquet as pq

    real = {"replace": os.replace, "fsync": os.fsync, "dirsync": files.fsync_dir}
    real_write_table = pq.write_table

    def maybe_crash():
        calls["n"] += 1
        if calls["n"] == when:
            raise Crash

    def replace(a, b):
        if step == "rename":
            maybe_crash()
        return real["replace"](a, b)

    def fsync(fd):
        if step == "fsync":
            maybe_crash()
        return real["fsync"](fd)

    def dirsync(p):
        if step == "dirsync":
            maybe_crash()
        return real["dirsync"](p)

    def write_table(table, where, **kw):
        if step == "write":
            maybe_crash()
        return real_write_table(table, where, **kw)

    out = tmp_path / "crash"
    with monkeypatch.context() as m:
        m.setattr(files.os, "replace", replace)
        m.setattr(files.os, "fsync", fsync)
        m.setattr(files, "fsync_dir", dirsync)
        m.setattr("boundjax.store.chunks.pq.write_table", write_table)
        with pytest.raises(Crash):
            sweep.run(ref[0], out, progress=False)
    _resumed_equals(ref, out)  # a real kill may leave temporaries: the resume removes them
    assert not list(out.rglob(".*.tmp"))


def test_a_full_disk_is_one_clear_error_and_leaves_no_temporary_files(ref, tmp_path, monkeypatch):
    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("boundjax.store.chunks.pq.write_table", full)
    out = tmp_path / "full"
    with pytest.raises(StoreError, match="disk is full"):
        sweep.run(ref[0], out, progress=False)
    assert not list(out.rglob(".*.tmp"))


def test_an_out_that_is_a_file_or_under_a_file_exits_2_with_one_line(tmp_path, capsys):
    path = tmp_path / "spec.toml"
    path.write_text(SPEC)
    (tmp_path / "afile").write_text("x")
    for out in ("afile", "afile/below"):
        code = cli.main(["sweep", str(path), "--out", str(tmp_path / out), "--no-figures"])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and "afile" in err[0], err


def test_nothing_is_written_before_the_spec_is_known_to_run(tmp_path):
    bad = SPEC.replace("x_max = 100.0", "x_max = [1.0, 2.0, 3.0]")
    with pytest.raises(ValueError, match="x_max"):
        spec.parse(_raw(bad))
    # Each value is in range, but one row breaks gbar >= g_low: found before any write.
    relation = SPEC.replace("gain = 5.0\nswitching", "gain = 5.0\ngbar = 0.8\nswitching")
    relation = relation.replace("g_low = 1.0\ngain = 5.0\ngbar", "g_low = 0.5\ngain = 5.0\ngbar")
    relation += '\n[axes.grid]\n"controllers.tanh.g_low" = [0.5, 1.0]\n'
    s = spec.parse(_raw(relation))
    with pytest.raises(ValueError, match="gbar"):
        sweep.run(s, tmp_path / "never", progress=False)
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize(
    "edit, field",
    [
        (('name = "faults"', 'name = "../../escaped"'), "sweep.name"),
        (('name = "faults"', 'name = "/abs"'), "sweep.name"),
        (("[controllers.sign]", '[controllers."a/b"]'), "controllers"),
    ],
)
def test_names_used_in_paths_are_validated(edit, field):
    with pytest.raises(ValueError, match=field):
        spec.parse(_raw(SPEC.replace(*edit)))


def test_a_sweep_too_large_is_refused_with_the_numbers_before_any_work(tmp_path):
    huge = SPEC.replace("samples = 12", "samples = 2000000000000000")
    s = spec.parse(_raw(huge))
    with pytest.raises(ValueError, match="too large.*rows"):
        sweep.run(s, tmp_path / "huge", progress=False)
    assert not (tmp_path / "huge").exists()


def test_resume_with_another_chunk_size_says_the_folders_is_kept(ref, done, caplog):
    with caplog.at_level("WARNING", logger="boundjax.sweep"):
        sweep.run(ref[0], done, chunk_size=7, progress=False)  # 2 chunks of 6
    assert "chunk size 4 is kept" in caplog.text


def test_a_resumed_folder_of_another_chunk_size_computes_in_its_own_chunks(ref, done):
    _chunks(done)[2].unlink()  # the run asks for chunks of 2; the folder's are 4
    summary = sweep.run(ref[0], done, chunk_size=2, progress=False)
    assert summary.rows_run == 4
    pd.testing.assert_frame_equal(results.load(done), ref[1])


def test_a_different_spec_is_refused_naming_the_keys_that_differ(ref, done):
    other = spec.parse(_raw(SPEC.replace("seed = 1", "seed = 2")))
    with pytest.raises(StoreError, match=r"sweep.seed: 1 -> 2"):
        sweep.run(other, done, progress=False)


def test_the_manifest_is_strict_json_with_provenance(done):
    text = (done / "manifest.json").read_text()
    m = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON: {c}"))
    prov = m["provenance"]
    assert prov["python"] and prov["versions"]["jax"] and prov["versions"]["pyarrow"]
    assert prov["started"] and prov["finished"] and prov["command"]
    assert all(len(c["sha256"]) == 64 for c in m["chunks"])


def test_a_chunk_given_as_columns_reads_back_as_the_same_frame(tmp_path):
    """``Writer.add`` takes a chunk's columns as arrays and one controller name (pandas
    skipped, 5 ms less a 32 768-row chunk); the file reads back as the DataFrame would."""
    import numpy as np

    from boundjax.store import chunks

    cols = {
        "row": np.arange(10, 15),
        "controller": "proposal",
        "q": np.linspace(1.0, 2.0, 5),
        "mae": np.arange(5, dtype=np.float32),
        "diverged": np.array([False, True, False, False, True]),
    }
    frame = pd.DataFrame({k: [v] * 5 if isinstance(v, str) else v for k, v in cols.items()})
    chunks.write_frame(cols, tmp_path / "a.parquet")
    chunks.write_frame(frame, tmp_path / "b.parquet")
    a, b = (chunks.read_frame(tmp_path / f) for f in ("a.parquet", "b.parquet"))
    pd.testing.assert_frame_equal(a, b)
    assert a.dtypes["mae"] == np.float32 and a["controller"].tolist() == ["proposal"] * 5


# --- one owner per folder, nothing trusted that is read back ------------------------------


def _manifest(out):
    return json.loads((out / "manifest.json").read_text())


def _edit_manifest(out, edit):
    m = _manifest(out)
    edit(m)
    (out / "manifest.json").write_text(json.dumps(m))


def test_an_unfinished_sweep_loads_only_when_asked_and_says_how_much(ref, done):
    def unfinish(m):
        m["complete"] = False
        del m["chunks"][2:]

    _edit_manifest(done, unfinish)
    with pytest.raises(StoreError, match=r"unfinished.*8 of 24 rows.*partial=True"):
        results.load(done)
    with pytest.warns(UserWarning, match="8 of 24 rows"):
        part = results.load(done, partial=True)
    assert len(part) == 8
    _resumed_equals(ref, done)
    pd.testing.assert_frame_equal(results.load(done), ref[1])  # finished: no flag needed


@pytest.mark.parametrize("job", ["tune", "certify", "roa"])
def test_a_sweep_refuses_another_jobs_folder_unless_overwrite(ref, tmp_path, job):
    from boundjax.store.folder import Claim

    out = tmp_path / job
    with Claim(out, job, "abc", {"sweep": {"seed": 0}}, overwrite=False):
        (out / "report.md").write_text("the other job's report")
    with pytest.raises(StoreError, match=f"a {job} job"):
        sweep.run(ref[0], out, progress=False)
    assert (out / "report.md").read_text() == "the other job's report"
    assert not (out / "manifest.json").exists()
    sweep.run(ref[0], out, overwrite=True, progress=False)
    pd.testing.assert_frame_equal(results.load(out), ref[1])


def test_a_users_own_manifest_is_never_rebuilt_nor_overwritten(ref, tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "manifest.json").write_text('{"my": "own manifest"}')
    for overwrite in (False, True):
        with pytest.raises(StoreError, match="did not write.*manifest.json"):
            sweep.run(ref[0], out, overwrite=overwrite, progress=False)
        assert (out / "manifest.json").read_text() == '{"my": "own manifest"}'
        assert sorted(p.name for p in out.iterdir()) == ["manifest.json"]


@pytest.mark.parametrize("through_link", [False, True])
def test_a_plain_run_refuses_a_folder_of_a_users_files(ref, tmp_path, through_link):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    out = mine
    if through_link:
        out = tmp_path / "link"
        out.symlink_to(mine)
    with pytest.raises(StoreError, match="did not write.*notes.txt"):
        sweep.run(ref[0], out, progress=False)
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]


def test_a_refused_overwrite_leaves_no_lock(ref, tmp_path):
    (tmp_path / "thesis.tex").write_text("do not delete")
    with pytest.raises(StoreError, match="thesis.tex"):
        sweep.run(ref[0], tmp_path, overwrite=True, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["thesis.tex"]


@pytest.mark.parametrize("path", ["../../outside.parquet", "/tmp/abs.parquet", "manifest.json"])
def test_chunk_paths_outside_the_chunks_folder_are_never_read(ref, done, path):
    outside = done.parent.parent / "outside.parquet"
    shutil.copy(_chunks(done)[0], outside)

    def point(m):
        m["chunks"][0]["file"] = path

    _edit_manifest(done, point)
    with pytest.raises(StoreError, match="chunks/"):
        results.load(done)
    _resumed_equals(ref, done)


def test_a_chunk_of_another_sweep_with_its_checksum_updated_is_refused(ref, done, tmp_path):
    other = spec.parse(_raw(SPEC.replace("seed = 1", "seed = 99")))
    sweep.run(other, tmp_path / "other", progress=False)
    theirs, ours = _chunks(tmp_path / "other")[0], _chunks(done)[0]
    shutil.copy(theirs, ours)

    def update(m):
        (rec,) = [c for c in m["chunks"] if c["file"] == f"chunks/{ours.name}"]
        rec.update(sha256=files.sha256(ours), bytes=ours.stat().st_size)

    _edit_manifest(done, update)
    with pytest.raises(StoreError, match=ours.name + ".*another sweep"):
        results.load(done)
    assert _resumed_equals(ref, done).rows_run == 4


def _flip_last_column(path):
    """Flip bytes in the values of the file's last column: its pages fail their checksum,
    the first column's (``row``) still read."""
    import pyarrow.parquet as pq

    meta = pq.ParquetFile(path).metadata.row_group(0)
    col = meta.column(meta.num_columns - 1)
    end = col.data_page_offset + col.total_compressed_size
    data = bytearray(path.read_bytes())
    for i in range(end - 6, end - 2):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


def test_a_bad_chunk_and_a_damaged_manifest_recompute_the_chunk(ref, done):
    path = _chunks(done)[1]
    _flip_last_column(path)
    text = (done / "manifest.json").read_text()
    (done / "manifest.json").write_text(text[: len(text) // 2])
    assert _resumed_equals(ref, done).rows_run == 4


def test_an_unreadable_chunk_is_named_even_unverified(done):
    path = _chunks(done)[1]
    data = bytearray(path.read_bytes())
    for i in range(64):
        data[len(data) // 3 + i] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(StoreError, match=path.name):
        results.load(done, verify=False)


def test_the_manifest_serializes_its_spec_once(monkeypatch):
    """The manifest is rewritten after every chunk; a spec of a long grid list is turned
    into text once, not at every chunk (10^6 values: 23 rows/s otherwise)."""
    from boundjax.store import manifest as mf

    grid = [float(i) for i in range(10_000)]
    m = mf.Manifest("g", "d", 0, 10, 5, ["c"], {"axes": {"grid": {"q": grid}}}, {}, [])
    calls = {"n": 0}
    real = mf.strict

    def counting(x):
        calls["n"] += 1
        return real(x)

    monkeypatch.setattr(mf, "strict", counting)
    first = m.to_json()
    calls["n"] = 0
    m.chunks.append(mf.ChunkRecord("c", 0, 0, 5, "chunks/c-00000.parquet", "0" * 64, 1))
    second = m.to_json()
    assert calls["n"] < 100, calls
    assert mf.parse(second).spec == mf.parse(first).spec == m.spec
    assert len(mf.parse(second).chunks) == 1


@pytest.mark.slow
def test_a_killed_sweep_loads_only_as_partial_and_resumes_to_the_whole(tmp_path):
    """SIGKILL mid-run: ``load`` refuses the unfinished folder (it would return a part of
    the sweep without a word), ``partial=True`` returns the whole chunks written, and the
    resumed folder holds exactly an uninterrupted run's rows."""
    import sys

    from _processes import kill_after_chunks

    text = SPEC.replace("samples = 12", "samples = 400").replace("chunk_size = 4", "chunk_size = 8")
    path = tmp_path / "long.toml"
    path.write_text(text)
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "boundjax.cli", "sweep", str(path), "--out", str(out)]
    kill_after_chunks([*cmd, "--devices", "1", "--no-figures"], out)
    m = results.read_manifest(out)
    assert not m.complete and 3 <= len(m.chunks) < 100
    with pytest.raises(StoreError, match=rf"unfinished.*{m.rows_written()} of 800 rows"):
        results.load(out)
    with pytest.warns(UserWarning, match=f"{m.rows_written()} of 800 rows"):
        part = results.load(out, partial=True)
    assert len(part) == m.rows_written()
    s = spec.parse(_raw(text))
    sweep.run(s, out, progress=False)
    sweep.run(s, tmp_path / "whole", progress=False)
    whole = results.load(tmp_path / "whole")
    pd.testing.assert_frame_equal(results.load(out), whole)
    key = ["controller", "row"]
    merged = part.merge(whole, on=key, suffixes=("", "_whole"))
    assert len(merged) == len(part)  # every partial row is a row of the whole sweep
    pd.testing.assert_series_equal(merged["mae"], merged["mae_whole"], check_names=False)


def test_the_python_entry_points_refuse_another_jobs_folder(tmp_path):
    """``jobs.roa.run`` and ``jobs.certify.run`` (which the CLI's claim may hold) refuse a
    folder another job owns, before anything is computed."""
    from boundjax.config import certify as certify_spec
    from boundjax.config import roa as roa_spec
    from boundjax.jobs import certify, roa
    from boundjax.store.folder import Claim

    out = tmp_path / "tuned"
    with Claim(out, "tune", "abc", {}, overwrite=False):
        (out / "report.md").write_text("the tuning report")
    before = sorted(p.name for p in out.iterdir())
    with pytest.raises(StoreError, match="a tune job"):
        roa.run(roa_spec.load("sweeps/roa_claim.toml"), out, progress=False)
    with pytest.raises(StoreError, match="a tune job"):
        certify.run(certify_spec.load("sweeps/certify_example2.toml"), out, progress=False)
    assert sorted(p.name for p in out.iterdir()) == before


def test_a_sweep_of_hours_is_said_with_its_count_before_it_starts(tmp_path, caplog):
    long = SPEC.replace("samples = 12", "samples = 200000").replace(
        "n_steps = 40", "n_steps = 5000000"
    )
    with caplog.at_level("WARNING", logger="boundjax.sweep"):
        sweep.check_size(spec.parse(_raw(long)), tmp_path / "long")
    assert "2e+12 trajectory-steps (200,000 rows x 2 controller(s) x 5000000 steps)" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING", logger="boundjax.sweep"):
        sweep.check_size(spec.parse(_raw()), tmp_path / "short")
    assert caplog.text == ""


def test_a_damaged_job_marker_is_refused_unless_overwrite(ref, done):
    (done / ".boundjax-job.json").write_bytes(b"\x00garbage")
    with pytest.raises(StoreError, match="whose .boundjax-job.json is unreadable"):
        sweep.run(ref[0], done, progress=False)
    sweep.run(ref[0], done, overwrite=True, progress=False)
    pd.testing.assert_frame_equal(results.load(done), ref[1])
