"""The sample step of a plant with m >= 2 inputs (``Loop``; ``simulate.rollout`` scans it).

The SISO step stays the compiled program it is; this one has its structure (the state
carried as ``order m`` scalar components, every integrator and mode, RK4 with (F, G)
carried through its stages, divergence frozen per row) with a carry of its own. Signals
are ``[m]``: the reference x_d(t) (its derivatives by autodiff, per channel), the
disturbance d(t) and the sensor noise added to y_1..y_m.

Metrics (``metrics.ChannelMetrics``): the SISO columns on the Euclidean norms of e and u
(``mae`` = mean ||e||, ``max_abs_e`` = max ||e||, ``peak_u`` = max ||u||, ``energy``
= sum_k ||u_k||^2 Ts; ``tv_u`` and ``sign_changes`` summed over the inputs), and per
channel ``NAME_i``. The assumption extremes are taken in the law's norm (``measure``:
Euclidean for the unit-vector law, the largest component for the componentwise law):
``max_abs_f`` of F, ``min_g`` / ``max_g`` of G (``plant_measures``), ``max_abs_d``,
``max_abs_x2`` (of y'), ``max_abs_x3..`` (y'', ...).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from boundjax.engine import metrics as M
from boundjax.engine.integrators import integrate, rk4_step_carried
from boundjax.engine.mimo import channel_errors, norm2
from boundjax.engine.plants import f_and_g, inputs
from boundjax.engine.signals import derivatives, stepped

INF = jnp.inf


def _rate(m: int, xs: tuple, F, G, v) -> tuple:
    """x' as components: [x[m:], F + G v] (``v = u + d``; F, G, v as ``fg`` gives them)."""
    last = tuple(F[i] + sum(G[i][j] * v[j] for j in range(m)) for i in range(m))
    return (*xs[m:], *last)


def _fg(plant, m: int, xs: tuple, t) -> tuple:
    """(F, G) at (x, t) as scalar components, F[i] and G[i][j]: carried through loops, each
    is a contiguous ``[N]`` column of the batch."""
    F, G = f_and_g(plant, jnp.stack(xs), t)
    return tuple(F[i] for i in range(m)), tuple(tuple(G[i, j] for j in range(m)) for i in range(m))


def _seen(ctrl, m: int, xs: tuple, F, G, diverged) -> tuple:
    """What the flags need from one evaluation of the plant, as maxima: the law's plant
    measures (minima negated), then the norm of y^(k) for k = 1..order-1; -inf where
    ``diverged``, so that a frozen trajectory changes no maximum."""
    measures = ctrl.plant_measures(F, G)
    signs = (1.0, -1.0, 1.0) * (len(measures) // 3)
    levels = tuple(ctrl.measure(xs[k * m : (k + 1) * m]) for k in range(1, len(xs) // m))
    values = tuple(s * v for s, v in zip(signs, measures, strict=True)) + levels
    return tuple(jnp.where(diverged, -INF, v) for v in values)


def _maximum(a, b):
    return jax.tree.map(jnp.maximum, a, b)


class Loop:
    """One trajectory's sample loop: the structure (``sim``), the numbers (``scn``, in the
    run's dtype), the record type (``Trace``) and the signals per channel, taken apart
    before the loop (``ChannelSines.channel``)."""

    def __init__(self, sim, scn, Trace):
        self.sim, self.scn, self.Trace = sim, scn, Trace
        self.plant, self.ctrl = scn.plant, scn.controller
        self.m, self.order = inputs(scn.plant), scn.plant.order
        self.dtype = jnp.dtype(sim.dtype)
        self.h, self.observe = scn.Ts / sim.substeps, sim.flags == "stages"
        # RK4 with (F, G) carried from stage to stage and on to the next sample, d at the
        # three distinct stage times (``integrators.rk4_step_carried``), where it applies
        self.staged = sim.mode == "sampled" and sim.substeps == 1 and sim.integrator == "rk4"
        self.refs, self.dists, self.noises = (
            [sig.channel(i) for i in range(self.m)]
            for sig in (scn.reference, scn.disturbance, scn.noise)
        )
        # at(t) -> (d_i(t), d_i(t + h/2)), one sin/cos per sine; at t + h/2: RK4's later
        # stage times
        self.d_ahead = [stepped(d, 0.5 * self.h) for d in self.dists]

    def reference(self, t):  # ref[k][i] = x_{d,i}^(k)(t)
        return tuple(zip(*(derivatives(r, t, self.order) for r in self.refs), strict=True))

    def disturbance(self, t):
        return tuple(d(t) for d in self.dists)

    def measured(self, xs, t):
        m = self.m
        return jnp.stack([*(xs[i] + self.noises[i](t) for i in range(m)), *xs[m:]])

    def fg(self, xs, t):
        with jax.named_scope("plant"):
            return _fg(self.plant, self.m, xs, t)

    def rhs(self, u, diverged):
        """``integrate``'s right-hand side with u held (None: continuous, the law at every
        stage); with ``observe`` also what the flags need there."""

        def at(xs, t):
            F, G = self.fg(xs, t)
            d = self.disturbance(t)
            if u is None:
                u_now = self.ctrl.control((), self.measured(xs, t), self.reference(t), t)
                v = tuple(u_now[i] + d[i] for i in range(self.m))
            else:
                v = tuple(u[i] + d[i] for i in range(self.m))
            rate = _rate(self.m, xs, F, G, v)
            if not self.observe:
                return rate
            return rate, (_seen(self.ctrl, self.m, xs, F, G, diverged), self.ctrl.measure(d))

        return at

    def slope(self, u, diverged):
        """``rk4_step_carried``'s slope: (F, G) prepared, d given."""

        def at(xs, fg, d):
            rate = _rate(self.m, xs, *fg, tuple(u[i] + d[i] for i in range(self.m)))
            if not self.observe:
                return rate
            with jax.named_scope("observed"):
                return rate, _seen(self.ctrl, self.m, xs, *fg, diverged)

        return at

    def advance(self, xs, t, u, fg, d, seen, d_abs, diverged):
        """``(xs_next, seen, d_abs, ahead_next)`` over one sample."""
        m, h, sim, ctrl = self.m, self.h, self.sim, self.ctrl
        k1 = _rate(m, xs, *fg, tuple(u[i] + d[i] for i in range(m)))
        if self.staged:  # d at t + h/2 once for stages 2 and 3; d(t + h) the next d(t)
            with jax.named_scope("signals"):
                half, end = zip(*(at(t + 0.5 * h) for at in self.d_ahead), strict=True)
            xs_next, seen_next, fg_next = rk4_step_carried(
                self.slope(u, diverged), self.fg, xs, t, h, k1, (half, end),
                observed=seen if self.observe else None, maximum=_maximum, unrolled=True,
            )  # fmt: skip
            if self.observe:
                seen = seen_next
                d_abs = jnp.maximum(d_abs, jnp.maximum(ctrl.measure(half), ctrl.measure(end)))
            return xs_next, seen, d_abs, (fg_next, end)
        continuous = sim.mode == "continuous"
        fn = self.rhs(None if continuous else u, diverged)
        observed = (seen, d_abs) if self.observe else None
        k1 = None if continuous else k1
        out = integrate(
            fn, xs, t, h, sim.substeps, sim.integrator, k1=k1, observed=observed, maximum=_maximum
        )
        xs_next, (seen, d_abs) = out if self.observe else (out, (seen, d_abs))
        return xs_next, seen, d_abs, ()

    def accumulate(self, acc, chans, t, e, us, seen, d_abs, ref):
        """The norm accumulator and the channels' with the sample at t."""
        order, ctrl, scn = self.order, self.ctrl, self.scn
        common = dict(t=t, Ts=scn.Ts, band=scn.band, transient=scn.transient)
        levels = seen[len(seen) - order + 1 :] if order > 1 else ()
        x2 = levels[0] if levels else jnp.zeros((), self.dtype)
        pair_seen = ((seen[0], x2), (seen[1], seen[2]))
        if order >= 3:
            pair_seen = (*pair_seen, tuple(levels[1:]))
        norms = tuple(ctrl.measure(ref[k]) for k in range(1, len(ref)))
        signals = dict(d_abs=d_abs, xd1=norms[0], xd2=norms[1], xd_higher=norms[2:], **common)
        acc = M.update(acc, e=norm2(e), u=norm2(us), seen=pair_seen, **signals)
        # a channel's accumulator keeps its own (unused) plant maxima
        chans = tuple(
            M.update(c, e=e[i], u=us[i], seen=_own_seen(c, order), **signals)
            for i, c in enumerate(chans)
        )
        return acc, chans

    def sample(self, carry, k):
        """The scan body: ``(xs, acc, chans, seen, ahead), k -> (...), Trace``."""
        xs, acc, chans, seen_max, ahead = carry
        m, ctrl = self.m, self.ctrl
        t = k * self.scn.Ts
        x = jnp.stack(xs)
        with jax.named_scope("signals"):
            ref = self.reference(t)
        fg, d = ahead if self.staged else (self.fg(xs, t), self.disturbance(t))
        with jax.named_scope("control"):
            u = ctrl.control((), self.measured(xs, t), ref, t)
        with jax.named_scope("observed"):
            seen = _maximum(seen_max, _seen(ctrl, m, xs, *fg, acc.diverged))
        with jax.named_scope("integrate"):
            xs_next, seen, d_abs, ahead_next = self.advance(
                xs, t, u, fg, d, seen, ctrl.measure(d), acc.diverged
            )
        with jax.named_scope("metrics"):
            e = channel_errors(x, ref, m, 1)[0]
            us = tuple(u[i] for i in range(m))
            acc, chans = self.accumulate(acc, chans, t, e, us, seen, d_abs, ref)
        with jax.named_scope("divergence"):
            ok = M.healthy((xs_next, u), xs_next, self.scn.x_max)
            acc = M.mark_diverged(acc, ~ok)
            chans = tuple(M.mark_diverged(c, ~ok) for c in chans)
            keep = acc.diverged  # a frozen trajectory keeps its state and what was seen there
            xs_next, ahead_next = jax.tree.map(
                lambda a, b: jnp.where(keep, a, b), (xs, ahead), (xs_next, ahead_next)
            )
        s = ctrl.surface(x, ref)
        record = self.Trace(
            t=t, x=x, xd=jnp.stack(ref[0]), e=jnp.stack(e), s=s, u=u, V=ctrl.lyapunov(s)
        )
        return (xs_next, acc, chans, seen, ahead_next), record

    def finish(self, carry) -> M.ChannelMetrics:
        """The metrics of the scan's last carry."""
        _, acc, chans, seen, _ = carry
        return _finalize(self.scn, acc, chans, seen)

    def carry0(self):
        m, order, dtype = self.m, self.order, self.dtype
        xs0 = tuple(self.scn.x0[i] for i in range(order * m))
        acc0 = M.init(dtype, order)
        t0 = jnp.zeros((), dtype)
        fg0 = self.fg(xs0, t0)
        n_seen = len(_seen(self.ctrl, m, xs0, *fg0, jnp.array(False)))
        ahead0 = (fg0, self.disturbance(t0)) if self.staged else ()
        return (xs0, acc0, (acc0,) * m, (jnp.full((), -INF, dtype),) * n_seen, ahead0)


def _own_seen(c: M.Accumulator, order: int) -> tuple:
    return (c.f_x2, c.g, c.x_higher) if order >= 3 else (c.f_x2, c.g)


def _norms(ctrl, acc: M.Accumulator) -> M.Accumulator:
    """The accumulator's running maxima of measures (``measure``, ``plant_measures``) as
    the norms and plant values they measure."""
    (f, x2), (low_neg, high) = acc.f_x2, acc.g
    f, low, high = ctrl.plant_values((f, -low_neg, high))
    norm = ctrl.norm_of
    return dataclasses.replace(
        acc, f_x2=(f, norm(x2)), g=(-low, high), max_abs_d=norm(acc.max_abs_d),
        max_abs_xd1=norm(acc.max_abs_xd1), max_abs_xd2=norm(acc.max_abs_xd2),
        x_higher=tuple(map(norm, acc.x_higher)), xd_higher=tuple(map(norm, acc.xd_higher)),
    )  # fmt: skip


def _finalize(scn, acc, chans, seen) -> M.ChannelMetrics:
    ctrl = scn.controller
    acc = _norms(ctrl, acc)
    bounds = stated = ctrl.bounds()
    ratios = len(seen) >= 6 and ctrl.law == "componentwise"
    if ratios:  # entry bounds: flags from the ratios to them (each bound 1)
        bounds = {**bounds, "fbar": jnp.nan, "g_low": jnp.nan, "gbar": jnp.nan}
    base = M.finalize(
        acc, scn.Ts, scn.band, bounds, gain_covers=ctrl.gain_covers(),
        loop_gain=ctrl.loop_gain(scn.plant, scn.Ts),
    )  # fmt: skip
    per = [M.finalize(c, scn.Ts, scn.band, bounds) for c in chans]
    fields = {f.name: getattr(base, f.name) for f in dataclasses.fields(M.Metrics)}
    fields["tv_u"] = sum(p.tv_u for p in per)
    fields["sign_changes"] = sum(p.sign_changes for p in per)
    if ratios:
        unknown = ~(jnp.isfinite(seen[0]) & jnp.isfinite(seen[1]) & jnp.isfinite(seen[2]))

        def one(name):  # 1 where every entry of the bound is stated, else NaN
            return jnp.where(jnp.any(jnp.isnan(jnp.asarray(stated[name]))), jnp.nan, 1.0)

        fields["holds_fbar"] = M.holds(seen[3] <= 1.0, one("fbar"), unknown)
        fields["holds_g_low"] = M.holds(-seen[4] >= 1.0, one("g_low"), unknown)
        fields["holds_gbar"] = M.holds(seen[5] <= 1.0, one("gbar"), unknown)
    channels = {f"{k}_{i}": getattr(p, k) for i, p in enumerate(per) for k in M.CHANNEL_COLUMNS}
    higher = getattr(base, "higher", None) or {}
    return M.ChannelMetrics(**fields, higher=higher, channels=channels)
