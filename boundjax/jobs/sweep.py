"""The sweep runner: scenario table -> fixed-size chunks -> one compiled, sharded batch
function -> metrics, written chunk by chunk; resumable, one compilation per controller.

Rows run in chunks of ``chunk_size`` (the last one padded by repeating its last row, so
every chunk has the same shape and the executable compiled for the first serves all).
Each chunk is sharded along the batch axis over ``jax.devices()``; on a CPU host,
``XLA_FLAGS=--xla_force_host_platform_device_count=K`` (the CLI sets it) makes K devices
of the cores. Memory is bounded by the chunk size: only metrics leave the device.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import resource
import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import jax
import numpy as np
import pandas as pd

from boundjax.config import sweep as specmod
from boundjax.engine import batching, units
from boundjax.engine.metrics import Metrics
from boundjax.engine.simulate import check_dtype, rollout_batch
from boundjax.jobs.progress import Progress
from boundjax.store import results
from boundjax.store.folder import Plan, Writer, check_target

log = logging.getLogger("boundjax.sweep")


@dataclasses.dataclass
class Summary:
    rows: int
    rows_run: int  # rows computed in this call (0 for a finished sweep re-run)
    diverged: int
    wall_s: float
    compile_s: float
    steps_per_s: float  # trajectory-steps per second of the rows run, compile excluded
    peak_rss_mb: float
    out: Path

    def __str__(self) -> str:
        share = f" ({100 * self.diverged / self.rows:.1f} %)" if self.rows else ""
        rate = (
            f"{self.steps_per_s:.3g} trajectory-steps/s"
            if math.isfinite(self.steps_per_s)
            else "no rows computed now (trajectory-steps/s -)"
        )
        return (
            f"{self.rows} rows ({self.rows_run} run now), {self.diverged} diverged{share}; "
            f"wall {self.wall_s:.1f} s, compile {self.compile_s:.1f} s, "
            f"{rate}, peak RSS {self.peak_rss_mb:.0f} MB; results in {self.out}"
        )


def chunk_size_for(n_rows: int, requested: int, n_devices: int) -> int:
    """Rows per chunk: ``requested`` balanced over the chunks (10 000 rows at 8192 a chunk
    -> 2 x 5000, not 2 x 8192), rounded up to a multiple of the device count, and a large
    chunk to 64 rows per device, as XLA:CPU vectorizes an odd per-device batch badly
    (16 130 rows ran 2.3x slower than 16 384, reference workload, 2 devices)."""
    if not isinstance(requested, int) or isinstance(requested, bool) or requested < 1:
        raise ValueError(f"chunk_size = {requested!r} is invalid; accepted: an integer >= 1")
    n = max(n_rows, 1)
    size = -(-n // -(-n // requested))
    return batching.round_up(size, n_devices * (64 if size >= 4096 else 1))


@dataclasses.dataclass(frozen=True)
class SizeEstimate:
    """What a sweep will hold, in bytes, before anything is allocated."""

    rows: int
    table_bytes: int  # the scenario table in memory
    result_bytes: int  # the results on disk (uncompressed upper bound)

    def __str__(self) -> str:
        return (
            f"{self.rows:,} rows: scenario table {self.table_bytes / 2**20:,.1f} MiB in memory, "
            f"results up to {self.result_bytes / 2**20:,.1f} MiB on disk"
        )


def estimate(spec: specmod.SweepSpec) -> SizeEstimate:
    n_cols = len(spec.axes)
    n_metrics = len(dataclasses.fields(Metrics))
    rows = spec.n_rows
    per_result = (n_cols + n_metrics + 2) * 8
    return SizeEstimate(rows, rows * max(n_cols, 1) * 8, rows * len(spec.controllers) * per_result)


def _existing_parent(path: Path) -> Path:
    path = path.absolute()
    while not path.exists():
        path = path.parent
    return path


LARGE_WORK = 1e12  # trajectory-steps: hours on any host


def check_size(spec: specmod.SweepSpec, out: Path) -> SizeEstimate:
    """Refuse, with the numbers, a sweep larger than this host's memory or free disk; warn,
    with the count, of one that is ``LARGE_WORK`` trajectory-steps or more."""
    est = estimate(spec)
    memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    if est.table_bytes > memory // 2:
        raise ValueError(
            f"the sweep is too large for this host: {est}; the scenario table must fit in "
            f"half the memory ({memory / 2**30:.1f} GiB): use fewer rows, or split the sweep"
        )
    free = shutil.disk_usage(_existing_parent(out)).free
    if est.result_bytes > free:
        raise ValueError(
            f"the sweep is too large for the disk: {est}; {free / 2**20:,.1f} MiB free "
            f"under {str(_existing_parent(out))!r}"
        )
    steps = est.rows * len(spec.controllers) * spec.sim.n_steps
    if steps > LARGE_WORK:  # said before it starts, not found out from the ETA
        log.warning(
            "sweep %s: %.3g trajectory-steps (%s rows x %d controller(s) x %d steps); at "
            "10^8 trajectory-steps/s (the fastest float32 rate measured here) about %.3g h",
            spec.name, steps, f"{est.rows:,}", len(spec.controllers), spec.sim.n_steps,
            steps / 1e8 / 3600,
        )  # fmt: skip
    return est


def preflight(spec: specmod.SweepSpec, out: Path, chunk_size: int | None = None, say=None):
    """Everything that can fail before a file is written: the output folder's place, the
    size, every drawn value, every controller's batch (ranges and relations), and the
    batched rollout itself.

    With ``chunk_size`` (a local run) each controller's ``BatchRunner`` is compiled for
    chunks of that many rows and returned, so the rollout is traced once, here; without
    (a cluster computes) only its shapes are checked (``jax.eval_shape``, no compilation).
    ``say(text)`` is told what compiles. Returns ``(table, runners, compile seconds)``."""
    check_dtype(spec.sim)
    check_target(out)
    check_size(spec, out)
    # Start-up runs on one thread: the table is drawn (numpy, mostly outside the GIL) on
    # the idle core while the rollout traces and compiles here, for a nominal row (shapes
    # do not depend on values: one trace). 1e6 rows: 0.1-0.35 s of start-up saved.
    with ThreadPoolExecutor(1) as pool:
        drawing = pool.submit(specmod.scenario_table, spec)
        runners, compile_s = {}, 0.0
        for name in spec.controllers:
            scn = specmod.batch(spec, name, pd.DataFrame(index=pd.RangeIndex(1)))
            if chunk_size is None:
                jax.eval_shape(lambda s: rollout_batch(spec.sim, s), scn)
                continue
            if say:
                say(f"compiling {name}")
            t0 = time.perf_counter()
            runners[name] = _runner(spec, name, scn, chunk_size)
            compile_s += time.perf_counter() - t0
            if say:
                done = "loaded from the cache" if runners[name].from_cache else "compiled"
                say(f"{done} in {time.perf_counter() - t0:.1f} s ({runners[name].layout})")
        table = drawing.result()
    ends = table.iloc[[0, len(table) - 1]]
    for name in spec.controllers:  # the relations between fields, on drawn values
        specmod.batch(spec, name, ends)
    return table, runners, compile_s


def _runner(spec, name: str, scn, chunk_size: int) -> batching.BatchRunner:
    """``name``'s runner for chunks of ``chunk_size`` rows; ``scn``: any rows of it."""
    example = batching.pad(jax.tree.map(lambda a: np.asarray(a)[:1], scn), chunk_size)
    return batching.BatchRunner(spec.sim, example, shared=specmod.shared_leaves(spec, name))


def column_meta(spec: specmod.SweepSpec) -> dict:
    """Column name -> {unit, label, alias}: written into every chunk's Parquet schema so
    figures and reports (and users) know what a column is without the spec."""
    plant = spec.nominal(spec.controllers[0]).plant
    meta = {}
    for a in spec.axes:
        unit = units.field_unit(a.field, plant)
        meta[a.field] = {"unit": unit, "label": a.path.name, "alias": a.path.name, "log": a.log}
    for name, unit in units.metric_units(plant).items():
        meta[name] = {"unit": unit, "label": units.label(name, unit)}
    return meta


def metrics_columns(rows: pd.DataFrame, controller: str, metrics: dict) -> dict:
    """A chunk's columns (as ``Writer.add`` takes them): ``row``, ``controller``, the
    scenario columns, then every metric (``metrics``: name -> values, at least n rows)."""
    n = len(rows)
    cols = {"row": rows.index.to_numpy(), "controller": controller}
    cols.update({c: rows[c].to_numpy() for c in rows.columns})
    cols.update({field: np.asarray(values)[:n] for field, values in metrics.items()})
    return cols


def run(
    spec: specmod.SweepSpec,
    out: str | Path,
    *,
    chunk_size: int | None = None,
    overwrite: bool = False,
    progress: bool = True,
    client=None,
    label: str | None = None,
) -> Summary:
    """Run (or resume, or confirm finished) a sweep into ``out``. See the module doc.

    ``label`` names the run in the progress display (default ``sweep NAME``; the ROA job
    says which map and mode).

    ``client``: a ``distributed.Client``; the chunks then run as tasks on its cluster
    (``boundjax.jobs.cluster``), with the same rows as the local runner's.

    Raises:
        ValueError: a spec that cannot run, a sweep too large for the host.
        StoreError: an output folder that cannot be used (a file, read-only, full, held by
            another run, or holding another sweep).
        ClusterError: (with ``client``) a worker of other versions, or a chunk that raised
            (named; what was written is kept).
    """
    t_start = time.perf_counter()
    out = Path(out)
    label = label or f"sweep {spec.name}"
    n_devices, devices = len(jax.devices()), tuple(str(d) for d in jax.devices())
    if client is not None:
        from boundjax.jobs import cluster

        n_devices, devices = cluster.describe(client)
    size = chunk_size_for(spec.n_rows, chunk_size or spec.chunk_size, n_devices)
    say = (lambda text: log.info("%s: %s", label, text)) if progress else None
    table, runners, compile_s = preflight(spec, out, None if client else size, say)
    plan = Plan(
        spec.name, spec.digest(), spec.seed, spec.n_rows, spec.controllers, spec.raw, size, devices
    )
    with Writer(out, plan, overwrite=overwrite, columns=column_meta(spec)) as writer:
        for note in writer.notes:
            log.warning(note)
        if writer.manifest.chunk_size != size:  # a resumed folder keeps its chunk size
            runners = {}
        timing = _compute(spec, table, writer, progress, client, label, runners)
        writer.finish()
        m = writer.manifest
        if m.complete and spec.trace_rows:
            _write_traces(spec, table, out)
    diverged = sum(
        int(results.read_frame(out / c.file, columns=["diverged"])["diverged"].sum())
        for c in m.chunks
    )
    rows_run, more_compile_s, run_s = timing
    return Summary(
        rows=m.rows_written(),
        rows_run=rows_run,
        diverged=diverged,
        wall_s=time.perf_counter() - t_start,
        compile_s=compile_s + more_compile_s,
        steps_per_s=rows_run * spec.sim.n_steps / run_s if run_s > 0 else math.nan,
        peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        out=out,
    )


def _compute(spec, table, writer: Writer, progress: bool, client, label: str, runners) -> tuple:
    """Run every chunk the folder lacks on ``runners`` (``preflight``'s, compiled for the
    folder's chunk size; a missing one is compiled here); returns (rows run, compile s,
    run s)."""
    m = writer.manifest
    done = m.done()
    todo = [(c, k) for c in spec.controllers for k in range(m.n_chunks()) if (c, k) not in done]
    compile_s, run_rows, run_s = 0.0, 0, 0.0
    if not todo:
        return 0, 0.0, 0.0
    bar = Progress(
        m.rows * len(spec.controllers),
        m.rows_written(),
        spec.sim.n_steps,
        desc=label,
        enabled=progress,
    )
    if client is not None:
        return _compute_on(client, spec, table, writer, todo, bar)

    def finish(name, k, rows, submitted):
        metrics, _ = batching.BatchRunner.collect(submitted)
        writer.add(metrics_columns(rows, name, metrics.columns()), name, k)
        bar.update(len(rows))

    # One chunk in flight: chunk k is built and started before chunk k-1 is fetched and
    # written, so the host's table slicing, batching and Parquet writes overlap compute.
    pending = None
    try:
        t_loop = time.perf_counter()
        for name, k in todo:
            start, stop = m.expected(name, k)
            rows = table.iloc[start:stop]
            scn = specmod.batch(spec, name, rows)
            if name not in runners:
                bar.compiling(name)
                t0 = time.perf_counter()
                runners[name] = _runner(spec, name, scn, m.chunk_size)
                compile_s += time.perf_counter() - t0
                bar.compiled(time.perf_counter() - t0)
            submitted = runners[name].submit(scn)
            if pending is not None:
                finish(*pending)
            pending = (name, k, rows, submitted)
            run_rows += stop - start
        if pending is not None:
            finish(*pending)
        run_s = time.perf_counter() - t_loop - compile_s  # the rows' wall time, writes included
    finally:
        bar.close()
    return run_rows, compile_s, run_s


def _compute_on(client, spec, table, writer: Writer, todo: list, bar: Progress) -> tuple:
    """``_compute`` on a Dask cluster: workers compute, this process writes each chunk."""
    from boundjax.jobs import cluster

    m = writer.manifest

    def write(name: str, k: int, metrics: pd.DataFrame, workers: int) -> None:
        start, stop = m.expected(name, k)
        cols = {c: metrics[c].to_numpy() for c in metrics.columns}
        writer.add(metrics_columns(table.iloc[start:stop], name, cols), name, k)
        bar.update(stop - start, workers)

    rows = sum(m.expected(c, k)[1] - m.expected(c, k)[0] for c, k in todo)
    try:
        compile_s, run_s = cluster.compute(
            spec, todo, m.expected, client, write, chunk_size=m.chunk_size
        )
    finally:
        bar.close()
    return rows, compile_s, run_s


def _write_traces(spec, table, out: Path) -> None:
    """Decimated traces of ``sweep.trace_rows`` (long format: one row per sample)."""
    path = out / "traces.parquet"
    if path.exists():
        return
    rows = list(spec.trace_rows)
    sim = dataclasses.replace(spec.sim, trace_every=spec.trace_every)
    frames = []
    for name in spec.controllers:
        scn = specmod.batch(spec, name, table.iloc[rows])
        # the sweep's layout and shared leaves: the traced rows' bits are their sweep rows'
        trace = batching.BatchRunner(sim, scn, shared=specmod.shared_leaves(spec, name))(scn)[1]
        for i, row in enumerate(rows):
            cols = {}
            for k in ("t", "xd", "e", "s", "u", "V"):
                a = np.asarray(getattr(trace, k))[i]
                # an m-input plant's [T, m]: one column per channel, xd_0, xd_1, ...
                cols.update(
                    {k: a} if a.ndim == 1 else {f"{k}_{j}": a[:, j] for j in range(a.shape[1])}
                )
            f = pd.DataFrame(cols)
            for j in range(trace.x.shape[-1]):
                f.insert(1 + j, f"x{j + 1}", np.asarray(trace.x)[i, :, j])
            f.insert(0, "controller", name)
            f.insert(0, "row", row)
            frames.append(f)
    results.write_frame(pd.concat(frames, ignore_index=True), path)


def frame(out: str | Path) -> pd.DataFrame:
    """The results of a sweep folder as one DataFrame (scenario columns + metrics)."""
    return results.load(out)
