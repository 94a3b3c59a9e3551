"""The paper's comparison of the proposal with the AFC (Sec. III-B, Figs. 13-15, Tables II-III).

Setting: cart-pole (28), theta0 = 0.3, x_d = 0.1 sin t, d = 0.3 sin(0.5 t), Ts = 0.01,
Tf = 20 s (N = 2000 samples); proposal = eq. (18) with alpha = 0.01, beta = 10,
g_low = 0.375, K = 10, tanh(50 s); AFC = eqs. (29)-(34) (``boundjax.engine.afc.AFC``);
without (Table II) and with (Table III) the sensor noise of eq. (35).

Both controllers run in both simulation modes (``SIM_MODES``: "sampled", zero-order hold;
"continuous", the law re-evaluated at every integrator stage), RK4 with 10 substeps per
sample, each controller's two noise settings as one batch. ``run()`` computes everything
and returns a ``ComparisonResult``; ``boundjax.report.comparison`` writes Figs. 13-15,
tables 2-3 and the Markdown section from it.

Example:
    >>> res = run()                                                # doctest: +SKIP
    >>> res.table2.groupby("method").rel_dist.min()                # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import time

import jax
import numpy as np
import pandas as pd

from boundjax.engine import examples, gains
from boundjax.engine.afc import AFC
from boundjax.engine.metrics import Metrics
from boundjax.engine.plants import CartPole
from boundjax.engine.pytree import replace
from boundjax.engine.simulate import Sim, Trace, simulate_batch, stack
from boundjax.engine.statistics import DEFINITIONS, NAMES, Statistics, statistics

THETA0 = 0.3
TS = 0.01
N_STEPS = 2000  # Tf = 20 s
SUBSTEPS = 10
INTEGRATOR = "rk4"
SIM_MODES = ("sampled", "continuous")
CONTROLLERS = ("Proposal", "AFC")
NOISES = (False, True)  # batch index 0: Table II, 1: Table III
STATS = NAMES  # MAE, ME, RMSE, MAX, MIN
W_G0_SCALES = (1.5, 2.0)
LATE_S = 5.0  # "late" error: t >= 5 s
RK4_REAL = 2.785  # RK4's stability interval on the negative real axis

# The printed tables (MAE, ME, RMSE, MAX, MIN).
PAPER = {
    False: {
        "Proposal": (0.0652, 0.0091, 0.0016, 0.3000, -0.1011),
        "AFC": (0.0818, 0.0193, 0.0022, 0.3126, -0.1058),
    },
    True: {
        "Proposal": (0.0656, 0.0092, 0.0017, 0.3000, -0.1046),
        "AFC": (0.0831, 0.0194, 0.0022, 0.3131, -0.0983),
    },
}


@dataclasses.dataclass(frozen=True)
class Batch:
    """One batch of runs as NumPy: ``metrics`` fields ``[B]``, ``trace`` fields ``[B, T]``
    (x ``[B, T, 2]``); for the main runs B = ``len(NOISES)``, row i = ``NOISES[i]``."""

    metrics: Metrics
    trace: Trace


@dataclasses.dataclass(frozen=True)
class LiteralSign:
    """The AFC with the paper's literal e = x - x_d (sampled, noise off/on)."""

    batch: Batch
    t_exceeds_1rad: tuple  # first t with |theta| > 1 rad, per noise setting (inf: never)
    error_poles: tuple  # roots of p^2 - k2 p - k1: the error dynamics e'' = k^T [e, e']
    theta_end: float  # final theta without noise (rad)
    g_end: float  # g(theta_end, 0)


@dataclasses.dataclass(frozen=True)
class ComparisonResult:
    """Everything the comparison computes; every number of its report comes from here.

    Attributes:
        runs: ``(sim_mode, controller) -> Batch`` over ``NOISES``.
        table2, table3: Tables II / III, one row per controller, mode, signal, definition.
        w_g0: the AFC with initial w_g scaled by ``W_G0_SCALES`` (continuous, no noise).
        literal_sign: the AFC with e = x - x_d.
        loop_gain: the sampled loop gain of the proposal's tanh law (``engine.gains``).
        loop_gain_per_substep: L per RK4 stage of the continuous mode (h = Ts / SUBSTEPS).
        reference: statistics of x_d itself (paper definitions): a perfect tracker.
        late_max_abs_e: ``(sim_mode, controller) -> [len(NOISES)]`` max |e| for t >= 5 s.
        alpha, beta, q: the proposal's gains (q of tanh(q s)); seconds: wall time of the
            simulations (compilation included).
    """

    runs: dict
    table2: pd.DataFrame
    table3: pd.DataFrame
    w_g0: Batch
    literal_sign: LiteralSign
    loop_gain: gains.LoopGain
    loop_gain_per_substep: float
    reference: Statistics
    late_max_abs_e: dict
    alpha: float
    beta: float
    q: float
    seconds: float

    def table(self, noise: bool) -> pd.DataFrame:
        """Table II (``noise=False``) or III."""
        return self.table3 if noise else self.table2


# --- simulation ---------------------------------------------------------------------------


def scenario(controller: str, noise: bool, afc: AFC | None = None):
    """The comparison scenario of one controller; ``controller`` in ``CONTROLLERS``.

    ``afc`` replaces the default ``AFC()`` (controller "AFC" only).
    """
    if controller not in CONTROLLERS:
        raise ValueError(f"controller = {controller!r} is invalid; accepted: {CONTROLLERS}")
    scn, _ = examples.example2(
        "tanh",
        q=50.0,
        alpha=0.01,
        beta=10.0,
        gain=10.0,
        Ts=TS,
        theta0=THETA0,
        n_steps=N_STEPS,
        noise=noise,
    )
    if controller == "Proposal":
        return scn
    return replace(scn, controller=AFC() if afc is None else afc)


def make_sim(sim_mode: str) -> Sim:
    """The comparison's structure; equal ``Sim`` values share one compilation."""
    return Sim(N_STEPS, mode=sim_mode, integrator=INTEGRATOR, substeps=SUBSTEPS, trace_every=1)


def run_batch(scenarios: list, sim_mode: str) -> Batch:
    """``scenarios`` as one batch in ``sim_mode``, returned as NumPy."""
    metrics, trace = jax.tree.map(np.asarray, simulate_batch(stack(scenarios), make_sim(sim_mode)))
    return Batch(metrics, trace)


def simulate_all() -> dict:
    """Every (sim_mode, controller) as one batch over ``NOISES``: ``{(mode, ctrl): Batch}``."""
    return {
        (mode, ctrl): run_batch([scenario(ctrl, n) for n in NOISES], mode)
        for mode in SIM_MODES
        for ctrl in CONTROLLERS
    }


def side_runs() -> tuple[Batch, Batch]:
    """Two checks behind the report: the AFC with larger initial w_g (continuous, no
    noise; the batch has the shape of the main runs, so it reuses their compilation) and
    the AFC with the paper's literal e = x - x_d (sampled, noise off/on)."""
    w_g0 = AFC().w_g0
    bigger = [scenario("AFC", False, AFC(w_g0=w_g0 * f)) for f in W_G0_SCALES]
    literal = [scenario("AFC", n, AFC(error_sign="paper")) for n in NOISES]
    return run_batch(bigger, "continuous"), run_batch(literal, "sampled")


# --- tables -------------------------------------------------------------------------------


def _signals(trace: Trace, i: int, noise: bool) -> dict:
    """The candidate signals the tables could be statistics of, for batch row ``i``."""
    theta = trace.x[i, :, 0]
    sig = {"theta": theta, "e": trace.e[i]}
    if noise:  # the measured tilt angle theta + d_n (eq. 35)
        d_n = jax.vmap(scenario("Proposal", True).noise)(trace.t[i])
        sig["y"] = theta + np.asarray(d_n)
    return sig


def rel_dist(row: dict, paper: tuple, stats: tuple = STATS) -> float:
    """RMS over ``stats`` of (computed - printed) / |printed|."""
    r = [(row[k] - p) / abs(p) for k, p in zip(STATS, paper, strict=True) if k in stats]
    return float(np.sqrt(np.mean(np.square(r))))


def table(runs: dict, noise: bool) -> pd.DataFrame:
    """Table II (``noise=False``) or III as a DataFrame: one row per controller (column
    ``method``), mode, signal, definition, with the printed values and their relative
    distances ``rel_dist`` (all five statistics) and ``rel_dist_ex_ME`` (ME left out: it
    fits no reading, see the report)."""
    i = NOISES.index(noise)
    rows = []
    for (mode, ctrl), batch in runs.items():
        for signal, v in _signals(batch.trace, i, noise).items():
            for definition in DEFINITIONS:
                row = {
                    "method": ctrl,
                    "mode": mode,
                    "integrator": INTEGRATOR,
                    "substeps": SUBSTEPS,
                    "signal": signal,
                    "definition": definition,
                }
                row.update(statistics(v, definition).as_dict())
                paper = PAPER[noise][ctrl]
                row.update({f"paper_{k}": p for k, p in zip(STATS, paper, strict=True)})
                row["rel_dist"] = rel_dist(row, paper)
                row["rel_dist_ex_ME"] = rel_dist(row, paper, ("MAE", "RMSE", "MAX", "MIN"))
                rows.append(row)
    return pd.DataFrame(rows)


# --- derived facts ------------------------------------------------------------------------


def _first_time(t, mask) -> float:
    return float(t[np.argmax(mask)]) if np.any(mask) else float("inf")


def literal_sign_facts(batch: Batch) -> LiteralSign:
    """Where the AFC with e = x - x_d goes, and why: its error poles become a saddle."""
    tr = batch.trace
    t_one = tuple(_first_time(tr.t[i], np.abs(tr.x[i, :, 0]) > 1.0) for i in range(len(NOISES)))
    k1, k2 = (float(v) for v in AFC().k)
    poles = np.sort(np.roots([1.0, -k2, -k1]).real)  # e'' = k^T [e, e'] with e = x - x_d
    theta_end = float(tr.x[0, -1, 0])
    g_end = float(CartPole().g(np.array([theta_end, 0.0]), 0.0))
    return LiteralSign(batch, t_one, tuple(float(p) for p in poles), theta_end, g_end)


def run() -> ComparisonResult:
    """Simulate both controllers in both modes with and without noise, and the side runs."""
    start = time.perf_counter()
    runs = simulate_all()
    w_g0, literal = side_runs()
    seconds = time.perf_counter() - start
    proposal = scenario("Proposal", False)
    lg = gains.loop_gain(proposal.plant, proposal.controller, TS)
    xd = runs[SIM_MODES[0], CONTROLLERS[0]].trace.xd[0]
    late = {
        key: np.array([np.max(np.abs(b.trace.e[i][b.trace.t[i] >= LATE_S])) for i in range(2)])
        for key, b in runs.items()
    }
    return ComparisonResult(
        runs=runs,
        table2=table(runs, False),
        table3=table(runs, True),
        w_g0=w_g0,
        literal_sign=literal_sign_facts(literal),
        loop_gain=lg,
        loop_gain_per_substep=lg.value / SUBSTEPS,
        reference=statistics(xd, "paper"),
        late_max_abs_e=late,
        alpha=float(proposal.controller.alpha),
        beta=float(proposal.controller.beta),
        q=gains.switching_slope(proposal.controller.switching),
        seconds=seconds,
    )
