"""Gradient-based tuning of the bounds-based law, eq. (18) / (6), over a batch of scenarios.

The tuned parameters theta are the logarithms of (a subset of) q, alpha, beta, so they stay
positive and Adam's step is a relative change; each lands in the scenario at the pytree
location ``config.tune`` resolved (``q`` -> ``controller.switching.q``). The scenarios
(random disturbances, initial states, plant parameters) come from a sweep spec and are
fixed for the run. The objective (per-scenario terms, the loss, a diverged scenario's
constant ``divergence_loss``, the aggregate J) is ``boundjax.engine.objective``.

Gradients go through the ``lax.scan`` rollout (``simulate.rollout``, one trajectory, vmapped
outward): forward mode (``jax.jvp``, one tangent per parameter, the tangents batched
outside the scenarios: ``_forward``; no residuals) or reverse mode (``jax.grad``;
residuals of every step, chunked over scenarios to bound memory). A scenario whose
gradient is not finite (a chattering loop amplifies tangents until they overflow) is masked
out of dJ/dtheta with a double ``where``; the count of masked scenarios goes into the
history.

A tuning that cannot go on fails (``TuneError``, with a message): every scenario masked or
diverged (no gradient to follow), J or the parameters non-finite. It warns (logger
``boundjax.tune``, and ``warnings`` of the result, which the report lists) when q enters the
regime q > q_max where the sampled loop gain exceeds 2, when the gradient norm is
non-finite (that update is skipped), when J stalls (no relative improvement above
``stall_rtol`` over ``stall_window`` iterations), and when a scenario that did not diverge
has a loss above ``divergence_loss`` (diverging would pay).

Entry points: ``run`` (tune and the landscape over q -> ``TuneResult``), ``compare``
(against a grid search over q and a random search -> ``Comparison``), ``benchmark`` (cost of
a gradient relative to a forward pass, both modes). Both write their data (``history.csv``,
``result.json``, ``landscape.csv``; ``compare.json``, ``grid.csv``, ``random_search.csv``)
into the output folder; ``boundjax.report.tune`` writes the figures and ``report.md``.

Example:
    >>> from boundjax.config import sweep                                  # doctest: +SKIP
    >>> s = sweep.load("sweeps/tune_example2.toml", extra=("tune",))       # doctest: +SKIP
    >>> result = run(s, "out/tune/example2")                               # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import NamedSharding, PartitionSpec

from boundjax.config import paths
from boundjax.config import sweep as specmod
from boundjax.config import tune as tunecfg
from boundjax.config.tune import TuneConfig
from boundjax.engine import batching, gains
from boundjax.engine import objective as objmod
from boundjax.engine.objective import TERMS, Objective, Stats
from boundjax.engine.simulate import Sim, check_dtype, rollout

logger = logging.getLogger("boundjax.tune")

# Measured (``benchmark`` in ``boundjax tune sweeps/tune_example2.toml``; cart-pole, RK4,
# 1000 scenarios x 2000 steps, float32, 2 CPU devices; ``benchmarks/gradient.py``): J with a
# forward-mode gradient costs 1.65-1.87 forward passes for P = 1 and 2.47-2.92 for P = 3,
# no residuals; with a reverse-mode one 29-36 forward passes (the job does not checkpoint
# the scan body) and 233-252 MB of residuals. Forward mode therefore wins for a handful of
# parameters.
FORWARD_MAX_PARAMS = 6
# Scenarios per device vectorized at once in forward mode, so that the tangents' ``[P,
# chunk]`` arrays stay small (same case, 3 parameters, J and its gradient, best of 15
# calls: 64 rows 25.2 ms, 128 rows 23.8-24.7, 256 rows 27.8, all 500 rows 29.2-29.3).
FORWARD_CHUNK = 128
REVERSE_BYTES_PER_STEP = 400  # float32; doubled for float64
REVERSE_MEMORY_BYTES = 2 << 30  # reverse mode runs scenarios in chunks that fit this
STALE = ("landscape.csv", "compare.json", "grid.csv", "random_search.csv")


class TuneError(RuntimeError):
    """A tuning that cannot go on: no scenario gives a gradient, or J or the parameters
    became non-finite. The message says at which iteration and why."""


# --- the batched objective ---------------------------------------------------------------


def with_params(scn, locations: tuple, values):
    """``scn`` (one row) with the leaves at ``locations`` (pytree paths) set to ``values:
    [P]``: a functional replace, so the switching object ``batch`` built stays as it was."""
    for i, loc in enumerate(locations):
        scn = paths.replace_at(scn, loc, values[i])
    return scn


def _row(theta, obj, scn, *, sim, locations):
    """One scenario: ``(loss, (loss, raw terms [4], diverged))``."""
    m, _ = rollout(sim, with_params(scn, locations, jnp.exp(theta)))
    raw = objmod.raw_terms(obj, m, scn, sim)
    value = objmod.row_loss(obj, raw, m.diverged)
    return value, (value, raw, m.diverged)


def _forward(f, theta):
    """``jax.jacfwd(f, has_aux=True)(theta)`` for a batched ``f: [P] -> [B]``, as ``(jac
    [B, P], aux)``, with the tangents' axis outside the batch's. jacfwd inside a vmap over
    the rows puts it last, so every tangent array is ``[B, P]`` with P = 3 innermost and
    every primal coefficient a broadcast along it; outside, the tangents are ``[P, B]``
    and a coefficient is one ``[B]`` row reused (docs/performance.md measures it)."""

    def push(tangent):
        return jax.jvp(f, (theta,), (tangent,), has_aux=True)

    basis = jnp.eye(theta.shape[0], dtype=theta.dtype)
    _, jac, aux = jax.vmap(push, out_axes=(None, 0, None))(basis)
    return jac.T, aux


def _rows(theta, obj, scn, *, sim, locations, kind, chunk, mesh, shared):
    """Every scenario: ``(loss, raw terms [4], diverged, jac [P'])``, each ``[N, ...]``,
    sharded over ``mesh``; ``chunk`` bounds the scenarios vectorized at once (the
    tangents' size, reverse mode's residual memory). ``shared[i]``: the scenario's leaf i
    is the same in every row and passed unbatched (no axis sets it), as
    ``engine.batching`` does."""
    leaves, treedef = jax.tree.flatten(scn)
    mine, fixed = batching.split(leaves, shared)
    row = functools.partial(_row, sim=sim, locations=locations)

    def local(theta, obj, mine, fixed):
        def one(th, rows):  # one scenario's batched leaves; the shared ones are constants
            return row(th, obj, batching.rejoin(treedef, shared, rows, fixed))

        def block(rows):  # a chunk of scenarios, vectorized
            many = jax.vmap(one, in_axes=(None, 0))
            if kind == "value":
                value, raw, div = many(theta, rows)[1]
                return value, raw, div, jnp.zeros((value.shape[0], 0), theta.dtype)
            if kind == "forward":
                jac, (value, raw, div) = _forward(lambda th: many(th, rows), theta)
            else:
                grad = jax.grad(one, has_aux=True)
                jac, (value, raw, div) = jax.vmap(grad, in_axes=(None, 0))(theta, rows)
            return value, raw, div, jac

        if chunk == mine[0].shape[0]:
            return block(mine)
        return batching.map_chunks(block, mine, chunk)

    # check_vma=False: the engine's scan starts from constants (unvarying across devices)
    # that become per-device values; the rows are independent, so nothing is lost.
    batch, replicated = PartitionSpec(batching.AXIS), PartitionSpec()
    specs = (replicated, replicated, [batch] * len(mine), [replicated] * len(fixed))
    sharded = jax.shard_map(local, mesh=mesh, in_specs=specs, out_specs=batch, check_vma=False)
    return sharded(theta, obj, mine, fixed)


_STATIC = ("sim", "locations", "kind", "chunk", "mesh", "shared")


@functools.partial(jax.jit, static_argnames=("optimizer",))
def _update(grads, opt_state, theta, *, optimizer):
    """One optax update of ``theta: [P]`` along ``grads[0]`` (``grads: [1, P]``, as
    ``Problem.run`` gives it: indexed here, not by an eager op per iteration)."""
    updates, opt_state = optimizer.update(grads[0], opt_state, theta)
    return optax.apply_updates(theta, updates), opt_state


def _evaluate(thetas, obj, scn, real, *, sim, locations, kind, chunk, mesh, shared):
    """``Stats`` at every row of ``thetas: [G, P]`` (sequential over G, batched over N)."""
    static = {"sim": sim, "locations": locations, "kind": kind, "chunk": chunk}

    def one(theta):
        rows = _rows(theta, obj, scn, **static, mesh=mesh, shared=shared)
        return objmod.summarize(obj, *rows, real)

    return jax.lax.map(one, thetas)


@functools.cache
def _evaluate_jit():
    """``_evaluate`` jitted with the XLA options the sweeps use (``batching.compiler_options``;
    chosen on first use, once the backend is known)."""
    options = batching.compiler_options()
    return jax.jit(_evaluate, static_argnames=_STATIC, compiler_options=options or None)


# --- the problem: fixed scenarios on the devices ------------------------------------------


def choose_mode(mode: str, n_params: int) -> str:
    """``mode`` (one of ``AD_MODES``) unless "auto": forward up to ``FORWARD_MAX_PARAMS``
    parameters, else reverse."""
    if mode != "auto":
        return mode
    return "forward" if n_params <= FORWARD_MAX_PARAMS else "reverse"


@dataclasses.dataclass(frozen=True)
class Problem:
    """The fixed batch: scenarios ``scn`` (leaves ``[N_pad, ...]``, sharded over the
    devices, except those that ``shared`` marks: the same in every row, unbatched and
    replicated), ``real [N_pad]`` (False on padding rows), the start ``theta0 [P]`` (log
    params) of ``names`` at ``locations``; ``joint`` (param, path) for every parameter the
    controller uses; ``nominal`` the spec's scenario at its fixed values (one row)."""

    sim: Sim
    names: tuple
    locations: tuple
    joint: tuple
    objective: Objective
    scn: Any
    real: Any
    theta0: Any
    n_rows: int
    nominal: Any
    shared: tuple  # per leaf of scn: True where unbatched

    @property
    def mesh(self):
        return batching.mesh()

    def static(self, kind: str) -> dict:
        """The static arguments of the jitted entry points for ``kind``; J alone runs the
        scenarios in the sweeps' sub-chunks (``batching.sub_rows_for``), forward mode in
        chunks of ``FORWARD_CHUNK``, reverse mode in chunks whose residuals fit
        ``REVERSE_MEMORY_BYTES``."""
        mesh = self.mesh
        n_local = self.real.shape[0] // mesh.size
        if kind == "reverse":
            per_row = self.sim.n_steps * REVERSE_BYTES_PER_STEP
            per_row *= 2 if self.sim.dtype == "float64" else 1
            chunk = max(1, min(n_local, REVERSE_MEMORY_BYTES // per_row))
        else:
            cap = FORWARD_CHUNK if kind == "forward" else batching.sub_rows_for(self.sim.dtype)
            # Equal chunks of whole SIMD widths, as the sweeps' sub-chunks: a loop over
            # another row count is tail-folded, every iteration masked (J alone 1.3x
            # slower at 500 rows a device). Below one width the rows are taken as they are.
            chunk = min(n_local, cap)
            if n_local >= batching.SIMD_ROWS:
                chunk = batching.sub_chunks(n_local, cap)[1]
        static = {"sim": self.sim, "locations": self.locations, "kind": kind, "chunk": chunk}
        return {**static, "shared": self.shared}

    def args(self):
        """(objective, scenarios, real), the scenarios on the devices, batched leaves
        sharded, shared ones replicated (a no-op when they already are; a Problem edited
        with ``dataclasses.replace`` may hold others, and another placement would compile
        anew)."""
        leaves, treedef = jax.tree.flatten(self.scn)
        replicated = NamedSharding(self.mesh, PartitionSpec())
        places = [replicated if f else batching.sharding() for f in self.shared]
        scn = treedef.unflatten([jax.device_put(a, p) for a, p in zip(leaves, places, strict=True)])
        return self.objective, scn, jax.device_put(self.real, batching.sharding())

    def unshared(self) -> Problem:
        """This problem with every leaf batched (``[N_pad, ...]``): a row of any field can
        then be edited (at the cost of the shared leaves' speed)."""
        n = self.real.shape[0]
        leaves, treedef = jax.tree.flatten(self.scn)
        full = [
            jnp.broadcast_to(a, (n, *jnp.shape(a))) if f else a
            for a, f in zip(leaves, self.shared, strict=True)
        ]
        prob = dataclasses.replace(self, scn=treedef.unflatten(full), shared=(False,) * len(full))
        _, scn, real = prob.args()
        return dataclasses.replace(prob, scn=scn, real=real)

    def put(self, theta):
        """``theta`` (or ``[G, P]`` thetas) replicated over the devices: the placement of
        the optimizer's outputs, so that its iterates never meet a recompilation."""
        return jax.device_put(theta, NamedSharding(self.mesh, PartitionSpec()))

    def run(self, thetas, kind: str):
        """``Stats`` (on device) at every row of the placed ``thetas: [G, P]``."""
        return _evaluate_jit()(thetas, *self.args(), mesh=self.mesh, **self.static(kind))

    def values(self, theta) -> dict:
        """param -> value of ``theta [P]`` (log params)."""
        return dict(zip(self.names, np.exp(np.asarray(theta)).tolist(), strict=True))

    def loop_gain(self, values: dict | None = None) -> gains.LoopGain:
        """The sampled loop gain at the nominal plant, the controller at ``values`` (param ->
        value; default: the spec's)."""
        scn = self.nominal
        for p, loc in self.joint:
            if values and p in values:
                scn = paths.replace_at(scn, loc, float(values[p]))
        return gains.loop_gain(scn.plant, scn.controller, scn.Ts)


def problem(spec: specmod.SweepSpec, cfg: TuneConfig, params: tuple | None = None) -> Problem:
    """The scenarios of ``spec`` (its scenario table, fixed) for tuning ``params``."""
    check_dtype(spec.sim)
    names = tuple(params or cfg.params)
    table = specmod.scenario_table(spec)
    scn = specmod.batch(spec, cfg.controller, table)
    n = len(table)
    n_pad = batching.round_up(n, len(jax.devices()))
    shared = tuple(jax.tree.leaves(specmod.shared_leaves(spec, cfg.controller)))
    leaves, treedef = jax.tree.flatten(batching.pad(scn, n_pad))
    scn = treedef.unflatten([a[0] if f else a for a, f in zip(leaves, shared, strict=True)])
    real = np.arange(n_pad) < n
    dtype = jnp.dtype(spec.sim.dtype)
    theta0 = jnp.log(jnp.array([cfg.start[p] for p in names], dtype))
    obj = jax.tree.map(lambda x: jnp.asarray(x, dtype), cfg.objective)
    locations = tuple(cfg.location(p) for p in names)
    nominal = spec.nominal(cfg.controller)
    prob = Problem(
        spec.sim, names, locations, cfg.locations, obj, scn, real, theta0, n, nominal, shared
    )
    _, scn, real = prob.args()  # placed once: the iterations then move nothing
    return dataclasses.replace(prob, scn=scn, real=real)


def fixing(prob: Problem, names: tuple, values: dict) -> Problem:
    """``prob`` tuning ``names`` only (from ``values``), every parameter in ``values`` set
    to its value in all the scenarios."""
    scn = prob.scn
    for p, loc in prob.joint:
        if p in values:
            scn = paths.replace_at(scn, loc, jnp.full_like(paths.value_at(scn, loc), values[p]))
    theta0 = jnp.log(jnp.array([values[p] for p in names], prob.theta0.dtype))
    locations = tuple(dict(prob.joint)[p] for p in names)
    return dataclasses.replace(
        prob, names=tuple(names), locations=locations, scn=scn, theta0=theta0
    )


def evaluate(prob: Problem, values: np.ndarray, kind: str = "value") -> Stats:
    """``Stats`` (NumPy leaves, leading axis G) at every row of ``values: [G, P]`` (the
    parameters themselves, not their logs); ``kind``: "value" (J only), "forward" or
    "reverse" (J and dJ/dtheta in that mode)."""
    thetas = prob.put(jnp.log(jnp.asarray(values, prob.theta0.dtype)))
    return jax.tree.map(np.asarray, jax.device_get(prob.run(thetas, kind)))


# --- the optimizer loop -------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Iterate:
    """One row of the history: J, its terms (plain means of the unweighted terms), the
    parameters, dJ/dlog(param) (NaN without a gradient), and the scenario counts."""

    iteration: int
    objective: float
    terms: dict
    params: dict
    grad: dict
    grad_norm: float
    coherence: float
    n_masked: int
    n_diverged: int
    n_live: int
    wall_s: float

    def row(self) -> dict:
        """The flat ``history.csv`` row."""
        out = {"iteration": self.iteration, "objective": self.objective, **self.terms}
        out.update(self.params)
        out.update({f"grad_{p}": g for p, g in self.grad.items()})
        out.update(grad_norm=self.grad_norm, coherence=self.coherence)
        out.update(n_masked=self.n_masked, n_diverged=self.n_diverged, wall_s=self.wall_s)
        return out

    @classmethod
    def from_stats(cls, k: int, st, prob: Problem, theta, t_start: float) -> Iterate:
        """The iterate ``k`` at ``theta`` from its ``Stats`` on the host."""
        grad = np.asarray(st.grad)
        has_grad = grad.size > 0
        nan = math.nan
        return cls(
            iteration=k,
            objective=float(st.objective),
            terms={t: float(x) for t, x in zip(TERMS, st.terms, strict=True)},
            params=prob.values(theta),
            grad={p: float(grad[i]) if has_grad else nan for i, p in enumerate(prob.names)},
            grad_norm=float(st.grad_norm) if has_grad else nan,
            coherence=float(st.coherence) if has_grad else nan,
            n_masked=int(st.n_masked),
            n_diverged=int(st.n_diverged),
            n_live=int(st.n_live),
            wall_s=time.perf_counter() - t_start,
        )


def _fmt(it: Iterate) -> str:
    terms = " ".join(f"{t}={it.terms[t]:.4g}" for t in TERMS)
    params = " ".join(f"{p}={x:.4g}" for p, x in it.params.items())
    grad = "-" if math.isnan(it.grad_norm) else f"{it.grad_norm:.3g}"  # "-": no gradient
    return (
        f"J={it.objective:.6g} [{terms}] {params} |g|={grad} "
        f"masked={it.n_masked} diverged={it.n_diverged}"
    )


@dataclasses.dataclass(frozen=True)
class TuneWarning:
    """A warning of the run: ``kind`` "loop_gain" | "grad_norm" | "stall" |
    "divergence_loss", at ``iteration``."""

    iteration: int
    kind: str
    message: str


class Monitor:
    """Checks every iterate: raises ``TuneError`` where the run cannot go on, logs (logger
    ``boundjax.tune``) and keeps each warning."""

    def __init__(self, prob: Problem, cfg: TuneConfig, label: str):
        self.prob, self.cfg, self.label = prob, cfg, label
        self.warnings: list[TuneWarning] = []
        self.chatters = False  # q > q_max at the previous iterate
        self.ref, self.ref_k, self.stall_warned = math.inf, 0, False
        self.loss_warned = False

    def warn(self, k: int, kind: str, message: str) -> None:
        logger.warning("%s: iteration %d: %s", self.label, k, message)
        self.warnings.append(TuneWarning(k, kind, message))

    def _fail(self, k: int, message: str):
        raise TuneError(f"{self.label}: iteration {k}: {message}")

    def _loop_gain(self, it: Iterate) -> str:
        """Warn on entering q > q_max; the hint for a failure message."""
        if "q" not in dict(self.prob.joint):
            return ""
        lg = self.prob.loop_gain(it.params)
        q = it.params.get("q", self.cfg.nominal["q"])
        chatters = lg.value > 2
        text = (
            f"q = {q:.5g} > q_max = {lg.q_max:.5g}: the sampled loop gain "
            f"L = Ts g (K / g_low) q = {lg.value:.3g} > 2: the sampled loop chatters, "
            "tanh(q s) acts as sign(s) and dJ/dq stops describing J (its gradients grow "
            "until they overflow); start below q_max with [tune.start]"
        )
        if chatters and not self.chatters:
            self.warn(it.iteration, "loop_gain", text)
        self.chatters = chatters
        return f"; {text}" if chatters else ""

    def _stall(self, it: Iterate) -> None:
        k, J = it.iteration, it.objective
        if not math.isfinite(self.ref) or J < self.ref - self.cfg.stall_rtol * abs(self.ref):
            self.ref, self.ref_k, self.stall_warned = J, k, False
        elif k - self.ref_k >= self.cfg.stall_window and not self.stall_warned:
            self.stall_warned = True
            self.warn(
                k,
                "stall",
                f"J has not improved by more than {self.cfg.stall_rtol:g} (relative) for "
                f"{k - self.ref_k} iterations (J = {J:.4g}; J = {self.ref:.4g} at iteration "
                f"{self.ref_k}, its last such improvement): the optimizer stalls (converged, "
                "or a learning rate too small or too large for this J)",
            )

    def check(self, it: Iterate, st, gradient: bool = True) -> None:
        """Raise or warn about ``it`` (``st``: its Stats on the host)."""
        k, n = it.iteration, self.prob.n_rows
        hint = self._loop_gain(it)
        if not math.isfinite(it.objective) or (gradient and it.n_live == 0):
            self._fail(
                k,
                f"no scenario gives a gradient: J = {it.objective:.6g}, {it.n_masked} of {n} "
                f"masked (a non-finite loss or gradient), {it.n_diverged} of {n} diverged "
                f"(loss = divergence_loss, no gradient){hint}",
            )
        if gradient and not math.isfinite(it.grad_norm):
            why = "overflowed" if math.isinf(it.grad_norm) else "is undefined"
            self.warn(
                k,
                "grad_norm",
                f"|dJ/dtheta| is not finite; the update is skipped (the gradient {why})" + hint,
            )
        limit = float(self.cfg.objective.divergence_loss)
        if float(st.max_live_loss) >= limit and not self.loss_warned:
            self.loss_warned = True
            self.warn(
                k,
                "divergence_loss",
                f"a scenario that did not diverge has loss {float(st.max_live_loss):.4g} >= "
                f"tune.objective.divergence_loss = {limit:g}: diverging would lower J; raise it",
            )
        if gradient:
            self._stall(it)

    def check_theta(self, k: int, theta) -> None:
        values = np.exp(np.asarray(theta, float))
        if not np.all(np.isfinite(values) & (values > 0)):
            shown = ", ".join(
                f"{p} = {x:.4g}" for p, x in zip(self.prob.names, values, strict=True)
            )
            self._fail(
                k,
                f"the parameters left (0, inf) after the update ({shown}); lower "
                "tune.optimizer.learning_rate or keep tune.optimizer.clip_norm > 0",
            )


@dataclasses.dataclass(frozen=True)
class Optimization:
    """``history``: iterations 0..K (the last the final theta, evaluated without a
    gradient); ``best``: the iterate with the lowest J; ``wall_s`` compilation included;
    ``step_s``: one iteration (median); ``forward_s``: one forward pass of J."""

    history: tuple
    best: Iterate
    mode: str
    wall_s: float
    compile_s: float
    step_s: float
    forward_s: float
    n_simulations: int
    warnings: tuple
    bounds: dict = dataclasses.field(default_factory=dict)  # param -> (lo, hi) projected into

    def frame(self):
        """The history as a DataFrame (``history.csv``)."""
        import pandas as pd

        return pd.DataFrame([it.row() for it in self.history])


def _final(prob: Problem, theta) -> tuple:
    """Stats at the final theta without a gradient, and the times of four calls: the
    first compiles, the others time one forward pass of J."""
    thetas, times = theta[None], []
    for _ in range(4):
        t0 = time.perf_counter()
        st = jax.tree.map(lambda a: a[0], jax.device_get(prob.run(thetas, "value")))
        times.append(time.perf_counter() - t0)
    return st, times


def _say(progress: bool, message: str) -> None:
    """A progress line (each iteration's J and parameters) on the ``boundjax.tune`` log."""
    if progress:
        logger.info(message)


def bounds(prob: Problem, cfg: TuneConfig) -> dict:
    """param -> (lo, hi) of the tuned parameters: ``[tune] bounds``, and for q of a sampled
    tanh or sat law q <= q_max at the start values (the loop gain L < 2, where dJ/dq still
    describes J) unless bounds give q's; (0, inf) for the others."""
    out = {p: (0.0, math.inf) for p in prob.names}
    if "q" in prob.names and prob.sim.mode == "sampled":
        q_max = prob.loop_gain(cfg.start).q_max
        if math.isfinite(q_max) and q_max > 0:
            out["q"] = (0.0, q_max)
    return {**out, **{p: tuple(b) for p, b in cfg.bounds.items() if p in prob.names}}


def log_box(prob: Problem, cfg: TuneConfig) -> tuple:
    """``bounds`` as the log parameters' box ``(lo [P], hi [P])``, the upper ends pulled in
    by 1e-12 so that exp(theta) <= hi after rounding."""
    b = bounds(prob, cfg)
    dtype = jnp.asarray(prob.theta0).dtype
    with np.errstate(divide="ignore"):
        lo = np.log([b[p][0] for p in prob.names])
        hi = np.log([b[p][1] for p in prob.names]) - 1e-12
    return jnp.asarray(lo, dtype), jnp.asarray(hi, dtype)


def optimize(
    prob: Problem,
    cfg: TuneConfig,
    *,
    iterations: int | None = None,
    mode: str | None = None,
    progress: bool = True,
    label: str = "tune",
) -> Optimization:
    """Run the optimizer from ``prob.theta0``; ``TuneError`` where it cannot go on."""
    iterations = iterations or cfg.iterations
    kind = choose_mode(mode or cfg.mode, len(prob.names))
    opt = tunecfg.make_optimizer(cfg.optimizer, iterations)
    monitor = Monitor(prob, cfg, label)
    t_start = time.perf_counter()
    lo, hi = (prob.put(b) for b in log_box(prob, cfg))
    theta = prob.put(jnp.clip(prob.theta0, lo, hi))
    state = opt.init(theta)
    history, step_times = [], []
    for k in range(iterations):
        t0 = time.perf_counter()
        st = prob.run(theta[None], kind)
        new_theta, new_state = _update(st.grad, state, theta, optimizer=opt)
        st = jax.tree.map(lambda a: a[0], jax.device_get(st))  # on the host: no dispatches
        step_times.append(time.perf_counter() - t0)
        it = Iterate.from_stats(k, st, prob, theta, t_start)
        history.append(it)
        _say(progress, f"{label} {k:4d}/{iterations} {_fmt(it)} {it.wall_s:.1f} s")
        monitor.check(it, st)
        if math.isfinite(it.grad_norm):
            new_theta = jnp.clip(new_theta, lo, hi)  # the projected step
            monitor.check_theta(k, new_theta)
            theta, state = new_theta, new_state
    st, times = _final(prob, theta)
    forward_s = min(times[1:])
    step_s = float(np.median(step_times[1:] if len(step_times) > 1 else step_times))
    # The first iteration and the first forward pass also compiled (traced, lowered, built).
    compile_s = max(step_times[0] - step_s, 0.0) + max(times[0] - forward_s, 0.0)
    history.append(Iterate.from_stats(iterations, st, prob, theta, t_start))
    monitor.check(history[-1], st, gradient=False)
    best = min(history, key=lambda r: r.objective if math.isfinite(r.objective) else math.inf)
    return Optimization(
        history=tuple(history),
        best=best,
        mode=kind,
        wall_s=history[-1].wall_s,
        compile_s=compile_s,
        step_s=step_s,
        forward_s=forward_s,
        n_simulations=(iterations + 1) * prob.n_rows,
        warnings=tuple(monitor.warnings),
        bounds=bounds(prob, cfg),
    )


# --- landscape over q, the tuning job -----------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Landscape:
    """J, its terms and dJ/dlog q (forward mode, one tangent; and the secant of J along the
    grid) at every q of ``q: [G]``, the other parameters fixed; ``L`` the sampled loop gain
    at the nominal plant. Every field ``[G]`` (``terms``: term -> ``[G]``)."""

    q: np.ndarray
    L: np.ndarray
    objective: np.ndarray
    terms: dict
    dJ_dlogq: np.ndarray
    dJ_dlogq_secant: np.ndarray
    coherence: np.ndarray
    n_masked: np.ndarray
    n_diverged: np.ndarray
    wall_s: float

    def frame(self):
        """The landscape as a DataFrame (``landscape.csv``)."""
        import pandas as pd

        cols = {"q": self.q, "L": self.L, "objective": self.objective, **self.terms}
        cols.update(dJ_dlogq=self.dJ_dlogq, dJ_dlogq_secant=self.dJ_dlogq_secant)
        cols.update(coherence=self.coherence, n_masked=self.n_masked, n_diverged=self.n_diverged)
        return pd.DataFrame(cols)


def landscape(prob: Problem, values: dict, q: np.ndarray) -> Landscape:
    """``Landscape`` at every q of ``q: [G]``, the other parameters at ``values``."""
    t0 = time.perf_counter()
    st = evaluate(fixing(prob, ("q",), values), q[:, None], kind="forward")
    return Landscape(
        q=q,
        L=prob.loop_gain().per_q * q,
        objective=st.objective,
        terms={t: st.terms[:, i] for i, t in enumerate(TERMS)},
        dJ_dlogq=st.grad[:, 0],
        dJ_dlogq_secant=np.gradient(st.objective, np.log(q)),
        coherence=st.coherence,
        n_masked=st.n_masked,
        n_diverged=st.n_diverged,
        wall_s=time.perf_counter() - t0,
    )


@dataclasses.dataclass(frozen=True)
class TuneResult:
    """A tuning run: its configuration, the optimizer's history, the tuned and initial
    values, the loop gain at the nominal plant and the landscape over q (None without tanh
    switching). ``controller_values``: every parameter the controller uses, tuned ones at
    their best value. ``to_json()`` is ``result.json``."""

    name: str
    config: TuneConfig
    optimization: Optimization
    controller_values: dict
    loop_gain: gains.LoopGain
    landscape: Landscape | None
    n_scenarios: int
    n_steps: int
    dtype: str
    devices: int
    plant: Any = None  # the nominal plant (its type names the units of the report)

    @property
    def warnings(self) -> tuple:
        return self.optimization.warnings

    def to_json(self) -> dict:
        opt, cfg = self.optimization, self.config
        best, first = opt.best, opt.history[0]
        return {
            "name": self.name,
            "controller": cfg.controller,
            "tuned": cfg.params,
            "params": best.params,
            "bounds": {p: list(b) for p, b in opt.bounds.items()},
            "initial": first.params,
            "objective": best.objective,
            "objective_initial": first.objective,
            "terms": best.terms,
            "terms_initial": first.terms,
            "best_iteration": best.iteration,
            "iterations": cfg.iterations,
            "mode": opt.mode,
            "n_scenarios": self.n_scenarios,
            "n_steps": self.n_steps,
            "dtype": self.dtype,
            "devices": self.devices,
            "n_simulations": opt.n_simulations,
            "n_masked_total": sum(it.n_masked for it in opt.history),
            "wall_s": opt.wall_s,
            "compile_s": opt.compile_s,
            "step_s": opt.step_s,
            "forward_s": opt.forward_s,
            "grad_over_forward": opt.step_s / opt.forward_s,
            "loop_gain": dataclasses.asdict(self.loop_gain),
            "objective_config": {
                f.name: getattr(cfg.objective, f.name) for f in dataclasses.fields(Objective)
            },
            "optimizer": dataclasses.asdict(cfg.optimizer),
            "controller_values": self.controller_values,
            "landscape_s": self.landscape.wall_s if self.landscape is not None else None,
            "warnings": [dataclasses.asdict(w) for w in opt.warnings],
        }


def dump_json(path: Path, data: dict) -> None:
    """``data`` as JSON, NumPy scalars as numbers, non-finite floats as null."""

    def clean(x):
        if isinstance(x, dict):
            return {k: clean(y) for k, y in x.items()}
        if isinstance(x, list | tuple):
            return [clean(y) for y in x]
        if isinstance(x, np.generic):
            x = x.item()
        if isinstance(x, float) and not math.isfinite(x):
            return None
        return x

    path.write_text(json.dumps(clean(data), indent=2) + "\n")


def save(result: TuneResult, out: str | Path) -> Path:
    """Write ``history.csv``, ``result.json`` and ``landscape.csv`` into ``out`` (and
    remove a previous run's comparison files: ``out`` holds this run's results only)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for stale in STALE:
        (out / stale).unlink(missing_ok=True)
    result.optimization.frame().to_csv(out / "history.csv", index=False)
    if result.landscape is not None:
        result.landscape.frame().to_csv(out / "landscape.csv", index=False)
    dump_json(out / "result.json", result.to_json())
    return out


def run(spec: specmod.SweepSpec, out: str | Path | None = None, *, progress: bool = True):
    """Tune ``spec``'s ``[tune].params`` and compute the landscape over q; the data go into
    ``out`` (``save``) when given. Raises ``SpecError`` for a bad [tune] table (before
    anything compiles) and ``TuneError`` for a run that cannot go on.

    Returns:
        TuneResult
    """
    cfg = tunecfg.parse(spec)
    prob = problem(spec, cfg)
    _say(
        progress,
        f"tune {spec.name}: {cfg.params} over {prob.n_rows} scenarios x "
        f"{spec.sim.n_steps} steps, {len(jax.devices())} device"
        + ("s" if len(jax.devices()) > 1 else ""),
    )
    res = optimize(prob, cfg, progress=progress)
    tuned = {**cfg.nominal, **res.best.params}
    land = None
    if cfg.has_q:
        land = landscape(prob, tuned, np.geomspace(*cfg.landscape_q, cfg.landscape_points))
    result = TuneResult(
        name=spec.name,
        config=cfg,
        optimization=res,
        controller_values=tuned,
        loop_gain=prob.loop_gain(),
        landscape=land,
        n_scenarios=prob.n_rows,
        n_steps=spec.sim.n_steps,
        dtype=spec.sim.dtype,
        devices=len(jax.devices()),
        plant=prob.nominal.plant,
    )
    if out is not None:
        save(result, out)
    first = res.history[0]
    _say(
        progress,
        f"tune {spec.name}: J {first.objective:.6g} -> {res.best.objective:.6g} "
        f"({_fmt(res.best)}), {res.wall_s:.1f} s" + (f"; results in {out}" if out else ""),
    )
    return result


# --- baselines: grid search over q, random search, cost of a gradient -----------------------


@dataclasses.dataclass(frozen=True)
class RandomSearch:
    """Candidates ``values: [K, P]`` of ``names``, their objectives ``[K]``, the wall time."""

    names: tuple
    values: np.ndarray
    objective: np.ndarray
    wall_s: float

    def frame(self):
        import pandas as pd

        frame = pd.DataFrame(self.values, columns=list(self.names))
        return frame.assign(objective=self.objective)


def _best(objective: np.ndarray, what: str) -> int:
    if not np.any(np.isfinite(objective)):
        raise TuneError(f"{what}: every candidate's J is non-finite")
    return int(np.nanargmin(objective))


def random_search(prob: Problem, box: dict, budget_s: float, batch: int, seed: int):
    """Log-uniform random search over ``box`` (param -> (lo, hi)) on ``prob``'s scenarios,
    ``batch`` candidates per compiled call, until the next call would exceed ``budget_s``
    (compilation included). Returns a ``RandomSearch``."""
    rng = np.random.default_rng(seed)
    lo = np.log([box[p][0] for p in prob.names])
    hi = np.log([box[p][1] for p in prob.names])
    t0 = time.perf_counter()
    values, objectives, last = [], [], 0.0
    while not values or time.perf_counter() - t0 + last <= budget_s:
        t1 = time.perf_counter()
        cand = np.exp(lo + (hi - lo) * rng.random((batch, len(prob.names))))
        objectives.append(evaluate(prob, cand).objective)  # the first call compiles
        values.append(cand)
        last = time.perf_counter() - t1
    return RandomSearch(
        prob.names, np.concatenate(values), np.concatenate(objectives), time.perf_counter() - t0
    )


@dataclasses.dataclass(frozen=True)
class Cost:
    """One pass ("value": J only; "forward" / "reverse": J and its gradient): best run
    time, cost in forward passes, XLA temporaries, compile time, scenarios per chunk."""

    run_s: float
    over_forward_pass: float
    temp_mb: float
    compile_s: float
    chunk: int


@dataclasses.dataclass(frozen=True)
class Benchmark:
    n_params: int
    n_scenarios: int
    n_steps: int
    value: Cost
    forward: Cost
    reverse: Cost


def benchmark(prob: Problem, repeats: int = 7, calls: int = 3) -> Benchmark:
    """Cost of J (one forward pass over the scenarios) and of J with dJ/dtheta in forward
    and reverse mode: run time (the best of ``repeats`` runs; in each, J and the
    forward-mode gradient run ``calls`` times back to back, then reverse mode once), cost
    in forward passes (best run over J's best run), XLA temporary memory, and compile time
    (0 when this process already compiled it).

    A short pass is slow right after a long one or a pause: J (8 ms, cart-pole, 1000
    scenarios x 2000 steps) took 17-26 ms right after a reverse-mode gradient, 8.2-8.6 ms
    from its second call on, and 12-15 ms after a 0.5 s sleep. Hence the calls in a row
    and the ratio of best runs: a median of per-run ratios against J's one call after
    reverse mode flatters a gradient (2.75 forward passes for one whose best over best
    is 6.7)."""
    theta = prob.put(prob.theta0[None])
    kinds = ("value", "forward", "reverse")
    exes, info = {}, {}
    for kind in kinds:
        t0 = time.perf_counter()
        exes[kind] = (
            _evaluate_jit()
            .lower(theta, *prob.args(), mesh=prob.mesh, **prob.static(kind))
            .compile()
        )
        compile_s = time.perf_counter() - t0
        jax.block_until_ready(exes[kind](theta, *prob.args()))
        mem = exes[kind].memory_analysis()
        temp = (mem.temp_size_in_bytes / 2**20) if mem is not None else math.nan
        info[kind] = (temp, compile_s, prob.static(kind)["chunk"])
    best = dict.fromkeys(kinds, math.inf)
    for _ in range(repeats):
        for kind in kinds:
            for _ in range(1 if kind == "reverse" else calls):
                t0 = time.perf_counter()
                jax.block_until_ready(exes[kind](theta, *prob.args()))
                best[kind] = min(best[kind], time.perf_counter() - t0)
    costs = {kind: Cost(best[kind], best[kind] / best["value"], *info[kind]) for kind in kinds}
    return Benchmark(len(prob.names), prob.n_rows, prob.sim.n_steps, **costs)


@dataclasses.dataclass(frozen=True)
class QOnly:
    """q alone (the other parameters at the spec's values): the tuning against a grid
    search over q on the same scenarios (``grid_q``, ``grid_objective``: ``[G]``)."""

    grid_q: np.ndarray
    grid_objective: np.ndarray
    grid_wall_s: float
    grid_simulations: int
    tuned_q: float
    tuned_objective: float
    tuned_wall_s: float
    tuned_compile_s: float
    tuned_iterations: int
    tuned_simulations: int

    @property
    def grid_best(self) -> int:
        return _best(self.grid_objective, "grid search over q")

    @property
    def gap(self) -> float:
        """(tuned J - grid best J) / |grid best J|."""
        best = float(self.grid_objective[self.grid_best])
        return (self.tuned_objective - best) / abs(best)


@dataclasses.dataclass(frozen=True)
class Joint:
    """The joint tuning against a log-uniform random search given the same wall time."""

    params: tuple
    tuned: dict
    tuned_objective: float
    tuned_wall_s: float
    tuned_iterations: int
    search: RandomSearch
    search_box: dict

    @property
    def random_best(self) -> int:
        return _best(self.search.objective, "random search")


@dataclasses.dataclass(frozen=True)
class Comparison:
    q_only: QOnly
    joint: Joint
    single: Benchmark  # the cost of a gradient of q alone
    joint_cost: Benchmark  # and of every parameter

    def to_json(self) -> dict:
        """``compare.json``."""
        qo, jo = self.q_only, self.joint
        i, k = qo.grid_best, jo.random_best
        q_only = {
            "grid_points": len(qo.grid_q),
            "grid_best_q": float(qo.grid_q[i]),
            "grid_best_objective": float(qo.grid_objective[i]),
            "grid_wall_s": qo.grid_wall_s,
            "grid_objective_range": [
                float(np.nanmin(qo.grid_objective)),
                float(np.nanmax(qo.grid_objective)),
            ],
            "grid_simulations": qo.grid_simulations,
            "tuned_q": qo.tuned_q,
            "tuned_objective": qo.tuned_objective,
            "tuned_wall_s": qo.tuned_wall_s,
            "tuned_compile_s": qo.tuned_compile_s,
            "tuned_iterations": qo.tuned_iterations,
            "tuned_simulations": qo.tuned_simulations,
            "gap": qo.gap,
            "within_1pct": bool(qo.gap <= 0.01),
            "faster": bool(qo.tuned_wall_s < qo.grid_wall_s),
        }
        best = float(jo.search.objective[k])
        joint = {
            "params": list(jo.params),
            "tuned": jo.tuned,
            "tuned_objective": jo.tuned_objective,
            "tuned_wall_s": jo.tuned_wall_s,
            "tuned_iterations": jo.tuned_iterations,
            "random_candidates": int(len(jo.search.objective)),
            "random_best": dict(zip(jo.params, map(float, jo.search.values[k]), strict=True)),
            "random_best_objective": best,
            "random_wall_s": jo.search.wall_s,
            "search_box": {p: list(b) for p, b in jo.search_box.items()},
            "tuned_better": bool(jo.tuned_objective < best),
        }
        bench = {
            "single": dataclasses.asdict(self.single),
            "joint": dataclasses.asdict(self.joint_cost),
        }
        return {"q_only": q_only, "joint": joint, "benchmark": bench}


def _q_only(spec, cfg: TuneConfig, progress: bool) -> QOnly:
    single = problem(spec, cfg, params=("q",))
    qs = np.geomspace(*cfg.landscape_q, cfg.grid_points)
    t0 = time.perf_counter()
    grid = evaluate(single, qs[:, None]).objective
    grid_s = time.perf_counter() - t0
    i = _best(grid, "grid search over q")
    _say(
        progress,
        f"grid search: {cfg.grid_points} q values, best J = {grid[i]:.6g} at "
        f"q = {qs[i]:.4g}, {grid_s:.1f} s",
    )
    tq = optimize(single, cfg, iterations=cfg.compare_iterations, progress=progress, label="tune q")
    return QOnly(
        grid_q=qs,
        grid_objective=grid,
        grid_wall_s=grid_s,
        grid_simulations=cfg.grid_points * single.n_rows,
        tuned_q=tq.best.params["q"],
        tuned_objective=tq.best.objective,
        tuned_wall_s=tq.wall_s,
        tuned_compile_s=tq.compile_s,
        tuned_iterations=cfg.compare_iterations,
        tuned_simulations=tq.n_simulations,
    )


def _joint(spec, cfg: TuneConfig, result: TuneResult | None, progress: bool) -> Joint:
    names = cfg.joint
    joint = problem(spec, cfg, params=names)
    if result is not None and tuple(result.config.params) == names:
        opt, iterations = result.optimization, cfg.iterations
    else:
        opt = optimize(joint, cfg, progress=progress, label="tune joint")
        iterations = cfg.iterations
    rs = random_search(joint, cfg.search, opt.wall_s, cfg.search_batch, spec.seed)
    k = _best(rs.objective, "random search")
    _say(
        progress,
        f"random search: {len(rs.objective)} candidates in {rs.wall_s:.1f} s, best J = "
        f"{rs.objective[k]:.6g}; tuned J = {opt.best.objective:.6g}",
    )
    return Joint(
        params=names,
        tuned=opt.best.params,
        tuned_objective=opt.best.objective,
        tuned_wall_s=opt.wall_s,
        tuned_iterations=iterations,
        search=rs,
        search_box={p: cfg.search[p] for p in names},
    )


def save_comparison(cmp: Comparison, out: str | Path) -> Path:
    """Write ``compare.json``, ``grid.csv`` and ``random_search.csv`` into ``out``."""
    import pandas as pd

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    grid = pd.DataFrame({"q": cmp.q_only.grid_q, "objective": cmp.q_only.grid_objective})
    grid.to_csv(out / "grid.csv", index=False)
    cmp.joint.search.frame().to_csv(out / "random_search.csv", index=False)
    dump_json(out / "compare.json", cmp.to_json())
    return out


def compare(
    spec: specmod.SweepSpec,
    out: str | Path | None = None,
    *,
    result: TuneResult | None = None,
    progress: bool = True,
) -> Comparison:
    """Tuning against baselines on the same scenarios (``save_comparison`` into ``out``):

    1. q alone (the others at the spec's values) against a ``grid_points`` grid search over
       q (``[tune.landscape].q`` range, one batched forward evaluation): objective gap and
       wall time, compilation included for both.
    2. (q, alpha[, beta]) jointly (``result`` when it tuned those) against a log-uniform
       random search over ``[tune.baselines].search`` given the same wall-clock budget.
    3. ``benchmark`` for one and for all parameters.
    """
    cfg = tunecfg.parse(spec)
    if not cfg.has_q:
        raise TuneError("compare: the controller does not switch with tanh (no q to search)")
    q_only = _q_only(spec, cfg, progress)
    joint = _joint(spec, cfg, result, progress)
    _say(progress, "benchmark: forward pass, forward- and reverse-mode gradients")
    single = benchmark(problem(spec, cfg, params=("q",)))
    joint_cost = benchmark(problem(spec, cfg, params=cfg.joint))
    cmp = Comparison(q_only, joint, single, joint_cost)
    if out is not None:
        save_comparison(cmp, out)
    return cmp
