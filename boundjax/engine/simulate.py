"""The rollout: one trajectory, ``lax.scan`` over samples, then ``vmap`` outward.

Structure (``Sim``: mode, integrator, substeps, number of samples, trace decimation,
dtype) is hashed by ``jit``; numbers (the ``Scenario`` pytree: plant parameters, gains,
bounds, x0, Ts, disturbance, noise) are traced. New numbers never recompile.

Modes:
    sampled     at t_k = k Ts the controller reads y_k = x(t_k) + noise, computes u_k and
                holds it over [t_k, t_k + Ts); the plant is integrated over the interval
                with ``substeps`` steps; d(t) is evaluated at every integrator stage; a
                controller state is updated once per sample.
    continuous  the control law is re-evaluated at every integrator stage (a Simulink
                continuous model), with step h = Ts / substeps; the controller state is
                integrated with the plant; outputs are logged every Ts.

A trajectory whose state becomes non-finite or leaves |x| <= x_max is frozen at its last
good state and flagged; it never raises and never disturbs the rest of a batch.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from boundjax.engine import metrics as M
from boundjax.engine import mimo_rollout, pairs
from boundjax.engine.controllers import tracking_error
from boundjax.engine.integrators import METHODS, integrate, rk4_step_carried
from boundjax.engine.plants import f_and_g, inputs, state_rate
from boundjax.engine.pytree import pytree_dataclass
from boundjax.engine.ranges import ANY, NON_NEGATIVE, POSITIVE, Range, check_tree
from boundjax.engine.signals import Sines, derivatives, stepped

MODES = ("sampled", "continuous")
FLAGS = ("stages", "samples")  # where the assumption extremes are taken
DTYPES = ("float32", "float64")


@dataclasses.dataclass(frozen=True)
class Sim:
    """Simulation structure (static: a change recompiles).

    Args:
        n_steps: number of samples; the horizon is n_steps * Ts.
        mode: "sampled" (zero-order hold) or "continuous".
        integrator: "euler" or "rk4".
        substeps: integrator steps per sample.
        trace_every: record a trace sample every this many samples (0: no trace).
        dtype: "float64" (reproduction; needs jax_enable_x64) or "float32" (speed).
        checkpoint: ``jax.checkpoint`` the per-sample body, so that reverse mode
            (``jax.grad`` through ``rollout``) keeps only the scan carry per sample and
            recomputes the rest: residual memory O(n_steps x carry), not O(n_steps x body).
        flags: where the assumption extremes (max |f|, min/max g, max |d|, max |x2|) and so
            the ``holds_*`` flags are taken: "stages" (default), every point where the
            integrator evaluates the plant; "samples", the sample instants only, which a
            disturbance peaking between samples escapes, but 11-14 % faster on the
            reference workload (XLA:CPU, 32 768 rows x 500 steps, median of eight repeats)
            because the stage loop then carries no extremes.
        columns: the metrics to compute, by name (``Metrics.columns()``'s, ``mae``,
            ``holds_fbar``, ``mae_0``, ...); ``()`` computes every one. ``metrics.KEPT``
            (diverged, diverge_time, n_samples) are always computed. The rollout returns
            the others as None, and XLA leaves out of the compiled loop whatever only they
            need (the assumption extremes at every stage, for one): four columns of the
            DC motor run 1.2-1.4x, of the two-link arm 1.3-1.9x the trajectory-steps/s
            of all (``python benchmarks/higher.py``, docs/performance.md).
    """

    n_steps: int
    mode: str = "sampled"
    integrator: str = "rk4"
    substeps: int = 1
    trace_every: int = 0
    dtype: str = "float64"
    checkpoint: bool = False
    flags: str = "stages"
    columns: tuple = ()

    def __post_init__(self):
        def need(ok, field, value, accepted):
            if not ok:
                raise ValueError(f"Sim.{field} = {value!r} is invalid; accepted: {accepted}")

        need(
            isinstance(self.n_steps, int) and self.n_steps >= 1,
            "n_steps",
            self.n_steps,
            "an integer >= 1",
        )
        need(self.mode in MODES, "mode", self.mode, MODES)
        need(self.integrator in METHODS, "integrator", self.integrator, METHODS)
        need(
            isinstance(self.substeps, int) and self.substeps >= 1,
            "substeps",
            self.substeps,
            "an integer >= 1",
        )
        ok = isinstance(self.trace_every, int) and self.trace_every >= 0
        need(
            ok and (self.trace_every == 0 or self.n_steps % self.trace_every == 0),
            "trace_every",
            self.trace_every,
            "0, or an integer dividing n_steps",
        )
        need(self.dtype in DTYPES, "dtype", self.dtype, DTYPES)
        need(isinstance(self.checkpoint, bool), "checkpoint", self.checkpoint, "True or False")
        need(self.flags in FLAGS, "flags", self.flags, FLAGS)
        names = self.columns
        need(
            isinstance(names, tuple)
            and all(isinstance(c, str) for c in names)
            and len(set(names)) == len(names),
            "columns",
            names,
            "distinct metric names (Metrics.columns()) as a tuple, () for every metric",
        )


@pytree_dataclass
class Scenario:
    """One trajectory's numbers (every leaf a scalar or small array; ``[N, ...]`` batched).

    Args:
        plant: a plant (``boundjax.plants``).
        controller: a controller (``boundjax.controllers``).
        reference: x_d(t), a signal (``boundjax.signals``).
        x0: initial state ``[order]``.
        Ts: sample time (s).
        disturbance: input disturbance d(t).
        noise: sensor noise d_n(t), added to the measured x1.
        band: tolerance of the settling and entry times, |e| <= band.
        x_max: divergence bound on |x| (every component).
        transient: chattering metrics count samples with t >= transient (s).
    """

    plant: Any
    controller: Any
    reference: Any
    x0: Any
    Ts: Any
    disturbance: Any = Sines(0.0)
    noise: Any = Sines(0.0)
    band: Any = 0.01
    x_max: Any = math.inf
    transient: Any = 0.0

    RANGES: ClassVar[dict[str, Range]] = {
        "x0": ANY,
        "Ts": POSITIVE,
        "band": NON_NEGATIVE,
        "x_max": Range(0.0, lo_open=True, inf_ok=True),
        "transient": NON_NEGATIVE,
    }

    def check_relations(self, where: str) -> None:
        """x0 has one entry per plant state (its last axis): order x inputs."""
        order = getattr(self.plant, "order", None)
        n = np.shape(self.x0)[-1] if np.ndim(self.x0) else 1
        if order is not None and n != order * inputs(self.plant):
            m = inputs(self.plant)
            what = "the plant's order" if m == 1 else f"order {order} x {m} inputs"
            raise ValueError(f"{where}.x0 has {n} entries; accepted: {order * m} ({what})")


@pytree_dataclass
class Trace:
    """Decimated samples: every field ``[T]`` (``[T, order]`` for x), batched ``[N, T]``."""

    t: Any
    x: Any
    xd: Any
    e: Any
    s: Any
    u: Any
    V: Any


def _split(x):
    """``[order]`` -> a tuple of scalars. The scan carries components, not a stacked
    vector: batched, each is a contiguous ``[N]`` array, where ``[N, order]`` would be
    interleaved and read with strides by XLA:CPU's vectorizer."""
    return tuple(x[i] for i in range(x.shape[0]))


def _rate(plant, xs, f, g, v):
    return _split(state_rate(plant, jnp.stack(xs), f, g, v))


def _prepare(scn):
    """``prepare(xs, t)``: (f, g) at (x, t) as a pair, what every slope there needs."""

    def prepare(xs, t):
        with jax.named_scope("plant"):
            return tuple(f_and_g(scn.plant, jnp.stack(xs), t))

    return prepare


def _slope_held(scn, u, diverged, observe: bool):
    """``slope(xs, fg, d)`` with u held, from the prepared (f, g) and d at the stage time;
    with ``observe`` also what the plant saw there (``metrics.seen``; |d| is left to the
    caller, which has every d)."""

    def slope(xs, fg, d):
        f, g = fg
        rate = _rate(scn.plant, xs, f, g, u + d)
        return (rate, M.seen(xs, f, g, diverged)) if observe else rate

    return slope


def _rhs_held(scn, u, diverged, observe: bool):
    """``_slope_held`` as a right-hand side ``rhs(xs, t)`` that evaluates f, g and d
    itself (integrators without carried stages), and with ``observe`` also |d|."""
    slope, prepare = _slope_held(scn, u, diverged, observe), _prepare(scn)

    def rhs(xs, t):
        d = scn.disturbance(t)
        out = slope(xs, prepare(xs, t), d)
        return (out[0], (out[1], jnp.abs(d))) if observe else out

    return rhs


def _rhs_continuous(scn, diverged, observe: bool):
    """Plant plus controller state, the control law re-evaluated at each stage."""

    def rhs(z, t):
        xs, c = z
        x = jnp.stack(xs)
        ref = derivatives(scn.reference, t, scn.plant.order)
        y = jnp.stack([xs[0] + scn.noise(t), *xs[1:]])
        u = scn.controller.control(c, y, ref, t)
        f, g = f_and_g(scn.plant, x, t)
        d = scn.disturbance(t)
        rates = (_rate(scn.plant, xs, f, g, u + d), scn.controller.adapt(c, y, ref, t, u))
        return (rates, (M.seen(xs, f, g, diverged), jnp.abs(d))) if observe else rates

    return rhs


def _staged(sim: Sim) -> bool:
    """Whether the sampled rollout runs ``rk4_step_carried``: d evaluated ahead at RK4's
    later stage times (t + h/2, t + h), (f, g) carried from stage to stage and on to the
    next sample; otherwise ``integrate``'s stages evaluate d, f and g themselves (Euler,
    continuous mode, several substeps)."""
    return sim.mode == "sampled" and sim.substeps == 1 and sim.integrator == "rk4"


@pytree_dataclass
class Ahead:
    """What sample t needs before its control, evaluated at the end of the previous sample
    and carried: a loop-carried value is computed once, where consumers in the same body
    would each re-compute its sin/cos (XLA:CPU's fusion duplicates cheap-op polynomials).
    Values from one sin/cos or one kind of signal travel as pairs (``engine.pairs``): one
    fused loop, one sin/cos, one pass over memory per pair. (f, g, d) serve both the
    metrics and RK4's first stage."""

    ref: Any  # (x_d, x_d')
    ref2: Any  # (x_d'', sensor noise)
    fg: Any  # (f, g) at (x, t)
    d: Any  # (d(t), d(t + h/2)) when staged, else d(t)
    d_end: Any = None  # d(t + h) when staged: the next sample's d(t)
    ref_higher: Any = ()  # (x_d^(3), ..., x_d^(n)) of an order-n plant, n >= 3

    def values(self) -> tuple:
        """``(ref, noise, d, f, g, d_half, d_end)``; d_half and d_end None unless staged;
        ``ref``: (x_d, x_d', x_d'', ...) up to the plant's order (x_d'' at the least)."""
        xd, xd1 = self.ref
        xd2, noise = self.ref2
        f, g = self.fg
        d, d_half = self.d if self.d_end is not None else (self.d, None)
        return (xd, xd1, xd2, *self.ref_higher), noise, d, f, g, d_half, self.d_end


def _later_d(sim, scn):
    """``at(t) -> (d(t + h/2), d(t + h))``, RK4's later stage times. Order n >= 3 takes
    both from one sin/cos per sine (``signals.stepped``); orders 1 and 2 evaluate d at
    each, so that the paper's programs stay as they are. Call it before the sample loop."""
    h = scn.Ts / sim.substeps
    if scn.plant.order >= 3:
        pair = stepped(scn.disturbance, 0.5 * h)
        return lambda t: pair(t + 0.5 * h)
    return lambda t: (scn.disturbance(t + 0.5 * h), scn.disturbance(t + h))


def _ahead(sim, scn, later_d, xs, t, prev: Ahead | None, fg=None) -> Ahead:
    """The ``Ahead`` of sample t (state xs); d(t) is the previous sample's ``d_end`` (its
    t + h) where there is one, (f, g) the integrator's ``fg`` where it has them; ``later_d``
    is ``_later_d``'s."""
    fg = _prepare(scn)(xs, t) if fg is None else fg
    xd, xd1, xd2, *higher = derivatives(scn.reference, t, scn.plant.order)
    ahead = Ahead((xd, xd1), (xd2, scn.noise(t)), fg, None, ref_higher=tuple(higher))
    d = scn.disturbance(t) if prev is None or prev.d_end is None else prev.d_end
    if not _staged(sim):
        return dataclasses.replace(ahead, d=d)
    half, end = later_d(t)
    return dataclasses.replace(ahead, d=(d, half), d_end=end)


def _advance(sim, scn, xs, c, t, ahead: Ahead, acc):
    """One sample's control and integration: ``(u, xs_next, c_next, seen, d_abs,
    fg_next)``; ``seen``: ``acc``'s running maxima of ``metrics.seen`` with the sample's
    and, with ``flags = "stages"``, every later stage of the integrator in its interval;
    ``d_abs``: max |d| over the same points; ``fg_next``: (f, g) at (xs_next, t + h) where
    the integrator has them, else None."""
    ctrl, h = scn.controller, scn.Ts / sim.substeps
    ref, noise, d, f, g, d_half, d_end = ahead.values()
    y = jnp.stack([xs[0] + noise, *xs[1:]])  # not x.at[0].add: XLA keeps that a scatter
    observe, diverged = sim.flags == "stages", acc.diverged
    # the running maxima with the sample's own; the stages' maxima start from them, so
    # they leave the stage loop as the accumulator's next (no loop after it to merge)
    with jax.named_scope("observed"):
        seen = M.seen_so_far(acc, M.seen(xs, f, g, diverged))
        d_abs = jnp.abs(d)
    observed = (seen, d_abs) if observe else None  # for integrators that evaluate d too
    observing = {"observed": observed, "maximum": M.seen_and_d_maximum}
    if sim.mode == "continuous":
        u = ctrl.control(c, y, ref, t)
        rhs = _rhs_continuous(scn, diverged, observe)
        out = integrate(rhs, (xs, c), t, h, *_steps(sim), **observing)
        (xs_next, c_next), (seen, d_abs) = out if observe else (out, (seen, d_abs))
        return u, xs_next, c_next, seen, d_abs, None
    with jax.named_scope("control"):
        u, c_next = ctrl.step(c, y, ref, t, scn.Ts)
    k1 = _rate(scn.plant, xs, f, g, u + d)  # the first stage, from the shared f, g, d
    if d_end is None:
        rhs = _rhs_held(scn, u, diverged, observe)
        out = integrate(rhs, xs, t, h, *_steps(sim), k1=k1, **observing)
        xs_next, (seen, d_abs) = out if observe else (out, (seen, d_abs))
        return u, xs_next, c_next, seen, d_abs, None
    slope = _slope_held(scn, u, diverged, observe)
    # d is known: only seen is observed; orders 1 and 2 keep the stage loop (the paper's
    # programs), higher orders run the stages unrolled (``rk4_step_carried``)
    xs_next, stages, fg_next = rk4_step_carried(
        slope, _prepare(scn), xs, t, h, k1, (d_half, d_end),
        observed=seen if observe else None, maximum=M.seen_maximum,
        unrolled=scn.plant.order >= 3,
    )  # fmt: skip
    if observe:  # |d| over the sample and its later stage times
        with jax.named_scope("observed"):
            d_abs = pairs.magnitude_maximum(d_abs, jnp.abs(d_half))
            d_abs = pairs.magnitude_maximum(d_abs, jnp.abs(d_end))
        seen = stages
    return u, xs_next, c_next, seen, d_abs, fg_next


def _steps(sim: Sim) -> tuple:
    return sim.substeps, sim.integrator


def _sample(sim: Sim, scn: Scenario, later_d):
    """The scan body over samples: ``(xs, c, acc, ahead), k -> (...), Trace``; ``later_d``
    is ``_later_d``'s, built before the loop.

    Its parts carry ``jax.named_scope``s (integrate, plant, control, observed, metrics,
    divergence, signals), which XLA keeps in each loop's metadata, so a profile says what
    each loop computes (``benchmarks/loops.py``)."""
    Ts, ctrl = scn.Ts, scn.controller

    def sample(carry, k):
        xs, c, acc, ahead = carry
        ref = ahead.values()[0]
        x, t = jnp.stack(xs), k * Ts
        with jax.named_scope("integrate"):
            u, xs_next, c_next, seen, d_abs, fg_next = _advance(sim, scn, xs, c, t, ahead, acc)
        e, _ = tracking_error(x, ref)
        with jax.named_scope("metrics"):
            acc = M.update(
                acc,
                t=t,
                Ts=Ts,
                e=e,
                u=u,
                seen=seen,
                d_abs=d_abs,
                xd1=ref[1],
                xd2=ref[2],
                band=scn.band,
                transient=scn.transient,
                xd_higher=ref[3:],
            )
        with jax.named_scope("divergence"):
            ok = M.healthy((xs_next, c_next, u), xs_next, scn.x_max)
            acc = M.mark_diverged(acc, ~ok)
            keep = acc.diverged
            if fg_next is not None:  # a frozen trajectory keeps the (f, g) of the state it kept
                fg_next = pairs.where(keep, ahead.fg, fg_next)
            xs_next, c_next = jax.tree.map(
                lambda new, old: jnp.where(keep, old, new), (xs_next, c_next), (xs, c)
            )
        s = ctrl.surface(x, ref)
        record = Trace(t=t, x=x, xd=ref[0], e=e, s=s, u=u, V=0.5 * s * s)
        with jax.named_scope("signals"):
            ahead = _ahead(sim, scn, later_d, xs_next, (k + 1) * Ts, ahead, fg_next)
        return (xs_next, c_next, acc, ahead), record

    return sample


def rollout(sim: Sim, scn: Scenario):
    """Simulate one trajectory.

    Args:
        sim: the structure.
        scn: one trajectory's numbers (``x0: [order]``).

    Returns:
        ``(Metrics, Trace | None)``: scalars; the trace's fields ``[n_steps / trace_every]``
        (``x``: ``[n_steps / trace_every, order]``).
    """
    check_dtype(sim)  # at trace time: a float64 Sim never runs in float32 unsaid
    dtype = jnp.dtype(sim.dtype)
    scn = jax.tree.map(lambda a: jnp.asarray(a, dtype), scn)
    if inputs(scn.plant) > 1:  # its own step: the SISO kernel stays as it is
        loop = mimo_rollout.Loop(sim, scn, Trace)
        sample, carry0, finish = loop.sample, loop.carry0(), loop.finish
    else:
        later_d = _later_d(sim, scn)
        sample = _sample(sim, scn, later_d)
        xs0 = _split(scn.x0)
        ahead0 = _ahead(sim, scn, later_d, xs0, jnp.zeros((), dtype), None)
        carry0 = (xs0, scn.controller.init(scn.x0), M.init(dtype, scn.plant.order), ahead0)
        finish = functools.partial(_finish, scn)
    sample = jax.checkpoint(sample) if sim.checkpoint else sample
    ks = jnp.arange(sim.n_steps, dtype=dtype)
    if sim.trace_every == 0:
        carry, _ = jax.lax.scan(lambda cr, k: (sample(cr, k)[0], None), carry0, ks)
        trace = None
    else:

        def block(carry, kb):
            carry, recs = jax.lax.scan(sample, carry, kb)
            return carry, jax.tree.map(lambda r: r[0], recs)

        blocks = ks.reshape(-1, sim.trace_every)
        carry, trace = jax.lax.scan(block, carry0, blocks)
    return M.select(finish(carry), sim.columns), trace


def _finish(scn: Scenario, carry) -> M.Metrics:
    """The metrics of the SISO scan's last carry."""
    ctrl = scn.controller
    return M.finalize(
        carry[2],
        scn.Ts,
        scn.band,
        ctrl.bounds(),
        gain_covers=ctrl.gain_covers(),
        loop_gain=ctrl.loop_gain(scn.plant, scn.Ts),
    )


def check_dtype(sim: Sim) -> None:
    """Refuse a float64 ``Sim`` while 64-bit JAX is off (it would silently run in float32)."""
    if sim.dtype == "float64" and not jax.config.jax_enable_x64:
        raise ValueError(
            "Sim.dtype = 'float64' needs 64-bit JAX: call "
            "jax.config.update('jax_enable_x64', True) at start-up, or use dtype='float32'"
        )


@functools.partial(jax.jit, static_argnums=0)
def rollout_one(sim: Sim, scn: Scenario):
    """``rollout`` jitted (one compilation per ``Sim`` and scenario structure)."""
    return rollout(sim, scn)


@functools.partial(jax.jit, static_argnums=0)
def rollout_batch(sim: Sim, scn: Scenario):
    """``vmap(rollout)`` over the leading axis of ``scn`` (every leaf ``[N, ...]``), jitted."""
    return jax.vmap(functools.partial(rollout, sim))(scn)


def simulate(scenario: Scenario, sim: Sim):
    """One trajectory, jitted (one compilation per ``Sim`` and scenario structure).

    Example:
        >>> import jax; jax.config.update("jax_enable_x64", True)
        >>> from boundjax.engine import examples
        >>> scn, sim = examples.example1(switching="tanh", n_steps=100)
        >>> metrics, _ = simulate(scn, sim)
        >>> bool(metrics.diverged)
        False
    """
    check_dtype(sim)
    check_tree(scenario, "scenario")
    return rollout_one(sim, scenario)


def simulate_batch(scenarios: Scenario, sim: Sim):
    """A batch: every leaf of ``scenarios`` has leading axis N (see ``stack``)."""
    check_dtype(sim)
    check_tree(scenarios, "scenario")
    return rollout_batch(sim, scenarios)


def stack(scenarios: list) -> Scenario:
    """Stack same-structure scenarios into one batched scenario (leading axis N)."""
    return jax.tree.map(lambda *a: jnp.stack([jnp.asarray(v) for v in a]), *scenarios)
