"""The reference workload (sweeps/reference_workload.toml) and its baselines.

Cart-pole of eq. (28) under the second-order bounds-based law
``u = -(alpha |s| + K) / g_low * tanh(q s)``, ``s = e' + beta e``, ``e = x1 - x_d``,
``x_d = 0.1 sin t``, input disturbance ``d(t) = A sin(w t + phi)``; sampled data, u held
over each sample, one RK4 step per sample with d evaluated at the stage times.
Metrics over the samples t_k (e before each step): MAE, RMSE = sqrt(mean e^2),
max |e|, diverged (non-finite or |x| > x_max). Samples after divergence are not counted
and the state is frozen, exactly as in ``boundjax.simulate.rollout``.

Every implementation reads the same rows: ``draw`` uses boundjax's own
``spec.load`` -> ``spec.scenario_table`` -> ``spec.batch``, and ``params`` flattens that
batched Scenario into NumPy arrays ``[B]`` cast to the run's dtype.

    run_numpy(p, n_steps)     NumPy, vectorized over the batch, Python loop over time
    run_numba(p, n_steps)     Numba @njit(parallel=True): prange over rows, time inside
    Boundjax(scn, sim, spec)  boundjax's BatchRunner, compiled once, sharded like sweep

Each returns a dict of ``[B]`` arrays: mae, rmse, max_abs_e, diverged, n_samples.

This module is imported by the benchmark scripts and tests/test_baselines.py; it sets no
global JAX configuration (``setup_jax`` does, and only the scripts call it).
"""

from __future__ import annotations

import functools
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # `python benchmarks/x.py` without PYTHONPATH
    sys.path.insert(0, str(ROOT))

SPEC_PATH = ROOT / "sweeps" / "reference_workload.toml"
OUT_DIR = ROOT / "out" / "benchmarks"
METRICS = ("mae", "rmse", "max_abs_e")  # compared numerically; `diverged` compared exactly
CONTROLLER = "proposal"


def setup_jax(
    devices: int | None = None, x64: bool = True, hoist: bool | None = None, fusion: bool = True
) -> None:
    """Host-device count, XLA:CPU's loop hoisting and (``fusion``) multi-output fusion, as
    the CLI sets them (all must precede JAX's backend start; ``hoist`` None: unless
    ``BOUNDJAX_NO_HOISTING=1``, which leaves it out for comparisons), and 64-bit mode."""
    from boundjax.engine import batching  # imports jax, does not start its backend

    if hoist is None:
        hoist = os.environ.get("BOUNDJAX_NO_HOISTING", "0") in ("", "0")
    os.environ["XLA_FLAGS"] = batching.host_flags(
        os.environ.get("XLA_FLAGS", ""), devices, hoist, fusion
    )
    import jax

    if x64:
        jax.config.update("jax_enable_x64", True)
    if devices and len(jax.devices()) != devices:
        raise RuntimeError(
            f"asked for {devices} host devices but JAX has {len(jax.devices())}: "
            "the backend started before setup_jax"
        )


def cpu_model() -> str:
    """The CPU's model name (Linux), for the reports' headers."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown CPU"


def pinned_command(cpu: int, argv: list) -> list:
    """The command running the script ``argv`` (its path first) pinned to CPU ``cpu``,
    pinned before anything is imported so that every thread the child starts inherits it;
    the script's folder goes on its path, as ``python script.py`` would put it."""
    code = (
        f"import os, runpy, sys; os.sched_setaffinity(0, {{{cpu}}}); sys.argv = {argv!r}; "
        "sys.path.insert(0, os.path.dirname(sys.argv[0])); "
        "runpy.run_path(sys.argv[0], run_name='__main__')"
    )
    return [sys.executable, "-c", code]


def load_spec(n: int, n_steps: int | None = None, dtype: str | None = None):
    """The reference spec with ``samples = n`` (and optionally n_steps / dtype replaced),
    parsed from the TOML file's own tables (not a parsed spec's normalised ``raw``)."""
    import tomllib

    from boundjax.config import sweep as specmod

    with open(SPEC_PATH, "rb") as fh:
        raw = tomllib.load(fh)
    raw["sweep"]["samples"] = int(n)
    if n_steps is not None:
        raw["sim"]["n_steps"] = int(n_steps)
    if dtype is not None:
        raw["sim"]["dtype"] = dtype
    return specmod.parse(raw)


def draw(n: int, n_steps: int = 2000, dtype: str = "float64"):
    """``(spec, table, scn)``: the first n rows of the reference draw as a batched Scenario.

    Draws depend on (seed, field, row) only, so row i is the same for every n.
    """
    from boundjax.config import sweep as specmod

    s = load_spec(n, n_steps, dtype)
    table = specmod.scenario_table(s)
    return s, table, specmod.batch(s, CONTROLLER, table)


def params(scn, dtype) -> dict:
    """Flatten a batched cart-pole/bound/tanh Scenario into NumPy arrays ``[B]``."""
    dt = np.dtype(dtype)

    def a(x):
        x = np.asarray(x, np.float64)
        if x.ndim != 1:
            raise ValueError(f"baselines take one sine per signal; leaf has shape {x.shape}")
        return x.astype(dt)

    c, pl = scn.controller, scn.plant
    x0 = np.asarray(scn.x0, np.float64).astype(dt)
    p = {
        "mc": a(pl.mc), "m": a(pl.m), "l": a(pl.l), "a": a(pl.a),
        "alpha": a(c.alpha), "beta": a(c.beta), "g_low": a(c.g_low), "K": a(c.gain),
        "q": a(c.switching.q),
        "xd_amp": a(scn.reference.amplitude), "xd_omega": a(scn.reference.omega),
        "xd_phase": a(scn.reference.phase), "xd_offset": a(scn.reference.offset),
        "d_amp": a(scn.disturbance.amplitude), "d_omega": a(scn.disturbance.omega),
        "d_phase": a(scn.disturbance.phase), "d_offset": a(scn.disturbance.offset),
        "theta0": np.ascontiguousarray(x0[:, 0]), "omega0": np.ascontiguousarray(x0[:, 1]),
        "Ts": a(scn.Ts), "x_max": a(scn.x_max),
    }  # fmt: skip
    if np.any(np.asarray(scn.noise.amplitude) != 0) or np.any(np.asarray(scn.noise.offset) != 0):
        raise ValueError("baselines assume no sensor noise (the reference workload has none)")
    return p


# --- NumPy: vectorized over the batch ---------------------------------------------------


def run_numpy(p: dict, n_steps: int, d_at_stages: bool = True) -> dict:
    """NumPy baseline: arrays ``[B]``, Python loop over the n_steps samples.

    The arithmetic follows boundjax's expression order (plants.py, controllers.py,
    integrators.py) so that float64 agrees to ~1e-12. ``d_at_stages=False`` holds d(t_k)
    over the sample (a deliberately wrong variant the tests must tell apart).
    """
    F = p["Ts"].dtype.type
    mc, m, l, a = p["mc"], p["m"], p["l"], p["a"]  # noqa: E741  (the paper's symbols)
    mt = mc + m
    alpha, beta, g_low, K, q = p["alpha"], p["beta"], p["g_low"], p["K"], p["q"]
    Ts, x_max = p["Ts"], p["x_max"]
    h = Ts  # one RK4 step per sample
    h2 = h / F(2)
    four_thirds = F(4.0 / 3.0)

    def dist(t):
        return p["d_offset"] + p["d_amp"] * np.sin(p["d_omega"] * t + p["d_phase"])

    def rhs(th, om, v):
        s, c = np.sin(th), np.cos(th)
        den = l * (four_thirds - m * (c * c) / mt)
        f = (a * s - m * l * (om * om) * c * s / mt) / den
        g = (c / mt) / den
        return om, f + g * v

    th, om = p["theta0"].copy(), p["omega0"].copy()
    B = th.shape[0]
    zero = np.zeros(B, F)
    n, s_abs, s_e2, e_max = zero.copy(), zero.copy(), zero.copy(), zero.copy()
    diverged = np.zeros(B, bool)
    for k in range(n_steps):
        t = F(k) * Ts
        z = p["xd_omega"] * t + p["xd_phase"]
        xd = p["xd_offset"] + p["xd_amp"] * np.sin(z)
        xd1 = p["xd_amp"] * (np.cos(z) * p["xd_omega"])
        e = th - xd
        sv = (om - xd1) + beta * e
        u = -(alpha * np.abs(sv) + K) / g_low * np.tanh(q * sv)
        live = ~diverged
        n += live
        s_abs += np.where(live, np.abs(e), F(0))
        s_e2 += np.where(live, e * e, F(0))
        e_max = np.where(live, np.maximum(e_max, np.abs(e)), e_max)

        t2, t4 = t + h2, t + h
        d1 = dist(t)
        d2, d4 = (dist(t2), dist(t4)) if d_at_stages else (d1, d1)
        k1a, k1b = rhs(th, om, u + d1)
        k2a, k2b = rhs(th + h2 * k1a, om + h2 * k1b, u + d2)
        k3a, k3b = rhs(th + h2 * k2a, om + h2 * k2b, u + d2)
        k4a, k4b = rhs(th + h * k3a, om + h * k3b, u + d4)
        th_n = th + h * ((k1a + F(2) * k2a + F(2) * k3a + k4a) / F(6))
        om_n = om + h * ((k1b + F(2) * k2b + F(2) * k3b + k4b) / F(6))

        ok = np.isfinite(th_n) & np.isfinite(om_n) & np.isfinite(u)
        ok &= (np.abs(th_n) <= x_max) & (np.abs(om_n) <= x_max)
        diverged |= ~ok
        th = np.where(diverged, th, th_n)
        om = np.where(diverged, om, om_n)
    nn = np.maximum(n, F(1))
    return {
        "mae": s_abs / nn,
        "rmse": np.sqrt(s_e2 / nn),
        "max_abs_e": e_max,
        "diverged": diverged,
        "n_samples": n,
    }


# --- Numba: parallel over rows, time loop inside ----------------------------------------


@functools.cache
def _numba_kernel(dtype_name: str):
    """One compiled kernel per dtype; constants are closed over as dtype scalars so a
    float32 kernel never promotes to float64 (Numba types bare Python floats as f64)."""
    import math

    import numba

    F = np.dtype(dtype_name).type
    zero, one, two, six = F(0), F(1), F(2), F(6)
    four_thirds = F(4.0 / 3.0)

    @numba.njit(parallel=True, fastmath=False, error_model="numpy")
    def kernel(P, n_steps, out):
        # P: [n_params, B] in order PARAM_ORDER; out: [5, B]
        B = P.shape[1]
        for i in numba.prange(B):
            mc, m, l, a = P[0, i], P[1, i], P[2, i], P[3, i]  # noqa: E741
            alpha, beta, g_low, K, q = P[4, i], P[5, i], P[6, i], P[7, i], P[8, i]
            xa, xw, xp, xo = P[9, i], P[10, i], P[11, i], P[12, i]
            da, dw, dp, do = P[13, i], P[14, i], P[15, i], P[16, i]
            th, om, Ts, x_max = P[17, i], P[18, i], P[19, i], P[20, i]
            mt = mc + m
            h = Ts
            h2 = h / two
            n = zero
            s_abs = zero
            s_e2 = zero
            e_max = zero
            diverged = False
            for k in range(n_steps):
                t = F(k) * Ts
                z = xw * t + xp
                e = th - (xo + xa * math.sin(z))
                sv = (om - xa * (math.cos(z) * xw)) + beta * e
                u = -(alpha * abs(sv) + K) / g_low * math.tanh(q * sv)
                n += one
                s_abs += abs(e)
                s_e2 += e * e
                e_max = max(e_max, abs(e))

                ka = zero
                kb = zero
                tha = th
                oma = om
                # The four RK4 stages (weights 1, 2, 2, 1; stage offsets 0, h/2, h/2, h).
                for stage in range(4):
                    if stage == 0:
                        ts, xs, ws = t, zero, one
                    elif stage == 3:
                        ts, xs, ws = t + h, h, one
                    else:
                        ts, xs, ws = t + h2, h2, two
                    ths = th + xs * tha if stage > 0 else th
                    oms = om + xs * oma if stage > 0 else om
                    v = u + (do + da * math.sin(dw * ts + dp))
                    sn, cs = math.sin(ths), math.cos(ths)
                    den = l * (four_thirds - m * (cs * cs) / mt)
                    f = (a * sn - m * l * (oms * oms) * cs * sn / mt) / den
                    g = (cs / mt) / den
                    tha, oma = oms, f + g * v  # this stage's slope, used by the next
                    ka += ws * tha
                    kb += ws * oma
                th_n = th + h * (ka / six)
                om_n = om + h * (kb / six)
                ok = math.isfinite(th_n) and math.isfinite(om_n) and math.isfinite(u)
                ok = ok and abs(th_n) <= x_max and abs(om_n) <= x_max
                if not ok:
                    diverged = True
                    break  # frozen: later samples are not counted
                th, om = th_n, om_n
            nn = max(n, one)
            out[0, i] = s_abs / nn
            out[1, i] = math.sqrt(s_e2 / nn)
            out[2, i] = e_max
            out[3, i] = one if diverged else zero
            out[4, i] = n

    return kernel


PARAM_ORDER = (
    "mc", "m", "l", "a", "alpha", "beta", "g_low", "K", "q",
    "xd_amp", "xd_omega", "xd_phase", "xd_offset", "d_amp", "d_omega", "d_phase", "d_offset",
    "theta0", "omega0", "Ts", "x_max",
)  # fmt: skip


def numba_pack(p: dict) -> np.ndarray:
    """The kernel's input: ``[n_params, B]`` (done once, outside the timed call)."""
    return np.ascontiguousarray(np.stack([p[k] for k in PARAM_ORDER]))


def run_numba(p: dict | np.ndarray, n_steps: int) -> dict:
    """Numba baseline (parallel over rows). Accepts ``params`` or ``numba_pack`` output."""
    P = numba_pack(p) if isinstance(p, dict) else p
    out = np.empty((5, P.shape[1]), P.dtype)
    _numba_kernel(P.dtype.name)(P, n_steps, out)
    return {
        "mae": out[0],
        "rmse": out[1],
        "max_abs_e": out[2],
        "diverged": out[3] != 0,
        "n_samples": out[4],
    }


def numba_compile(dtype: str) -> float:
    """Seconds for Numba's first-call compile of the kernel for ``dtype``."""
    P = numba_pack(params(draw(2, 2)[2], dtype))
    t0 = time.perf_counter()
    run_numba(P, 2)
    return time.perf_counter() - t0


# --- boundjax ---------------------------------------------------------------------------


class Boundjax:
    """boundjax on a batched Scenario through ``engine.batching.BatchRunner``, as
    ``boundjax sweep`` runs it: compiled once (``compile_s``), the batch padded and sharded
    over ``jax.devices()``, the leaves no axis of the reference spec sets passed once,
    unbatched (``config.sweep.shared_leaves``). Calling it runs and returns metrics.

    ``fn`` replaces the one-trajectory ``rollout`` (the roofline experiments pass a fresh
    function, so that a patched integrator is traced anew, not taken from jit's cache).
    """

    def __init__(self, scn, sim, fn=None, spec=None):
        import jax

        from boundjax.config import sweep as specmod
        from boundjax.engine.batching import BatchRunner, constant_leaves
        from boundjax.engine.simulate import rollout

        self.B = int(np.asarray(scn.Ts).shape[0])
        shared = constant_leaves(scn) if spec is None else specmod.shared_leaves(spec, CONTROLLER)
        t0 = time.perf_counter()
        self.runner = BatchRunner(sim, scn, fn=fn or rollout, shared=shared)
        self.compile_s = time.perf_counter() - t0
        self.scn = jax.block_until_ready(self.runner.place(scn))

    def __call__(self) -> dict:
        import jax

        metrics, _ = self.runner.run_placed(self.scn)
        return metrics_dict(jax.device_get(metrics), self.B)


def metrics_dict(metrics, n: int | None = None) -> dict:
    """The compared fields of a boundjax ``Metrics`` as NumPy arrays (first n rows)."""
    keys = (*METRICS, "diverged", "n_samples")
    return {k: np.asarray(getattr(metrics, k))[:n] for k in keys}


def run_boundjax(scn, sim) -> dict:
    """Compile and run once (convenience for tests)."""
    return Boundjax(scn, sim)()


# --- comparison and timing --------------------------------------------------------------


def max_rel_diff(a: dict, b: dict) -> dict:
    """Per metric: max over rows of |a - b| / max(|b|, tiny); plus diverged mismatches."""
    out = {}
    for k in METRICS:
        x, y = np.asarray(a[k], np.float64), np.asarray(b[k], np.float64)
        tiny = np.finfo(np.asarray(b[k]).dtype).tiny
        out[k] = float(np.max(np.abs(x - y) / np.maximum(np.abs(y), tiny)))
    out["diverged_mismatch"] = int(np.sum(np.asarray(a["diverged"]) != np.asarray(b["diverged"])))
    return out


TOL = {"float32": 1e-3, "float64": 1e-9}  # max relative metric difference accepted


def check_agreement(got: dict, want: dict, dtype: str, what: str) -> dict:
    """``max_rel_diff``, raising if it exceeds ``TOL[dtype]`` or any diverged flag differs."""
    d = max_rel_diff(got, want)
    worst = max(d[k] for k in METRICS)
    if worst > TOL[dtype] or d["diverged_mismatch"]:
        raise AssertionError(f"{what} ({dtype}): metrics differ: {d}")
    return d


def max_rss_mb() -> float:
    """This process's peak resident set so far, in MiB.

    VmHWM from /proc (Linux): unlike ru_maxrss it is not inherited across fork + exec, so
    a fresh subprocess reports its own peak, not its parent's.
    """
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def interleaved_best(calls: dict, repeats: int) -> dict:
    """``{name: best seconds}`` of zero-argument ``calls``, each called once per repeat in
    turn: a drift in the machine's speed slows the calls of one repeat alike."""
    best = dict.fromkeys(calls, math.inf)
    for _ in range(repeats):
        for name, call in calls.items():
            t0 = time.perf_counter()
            call()
            best[name] = min(best[name], time.perf_counter() - t0)
    return best


def print_timed(what: str, rows: list, repeats: int) -> None:
    """``rows`` of ``interleaved_best`` timings as a Markdown table, under a header that
    says ``what`` ran, on which machine, jax and devices, best of how many repeats."""
    import jax

    print(
        f"# {what}, {cpu_model()}, {os.cpu_count()} CPUs, jax {jax.__version__}, "
        f"{len(jax.devices())} engine device(s), best of {repeats} interleaved repeats\n"
    )
    print(md_table(rows, list(rows[0])))


def md_table(rows: list, cols: list, fmt: dict | None = None) -> str:
    """A Markdown table of dicts (no tabulate dependency); floats as ``fmt[col]`` or .3g."""
    fmt = fmt or {}

    def cell(v, c):
        if v is None or (isinstance(v, float) and math.isnan(v)):
            return "-"
        if isinstance(v, float):
            return format(v, fmt.get(c, ".3g"))
        return str(v)

    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    out += ["| " + " | ".join(cell(r.get(c), c) for c in cols) + " |" for r in rows]
    return "\n".join(out)
