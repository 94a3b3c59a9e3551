"""The rollout of a plant with m >= 2 inputs (``simulate.rollout`` dispatches here).

The SISO rollout stays the compiled program it is; this one has the same structure
(``lax.scan`` over samples, the state carried as ``order m`` scalar components, every
integrator and mode, divergence frozen per row) without the SISO kernel's carried RK4
stages. Signals are ``[m]``: the reference x_d(t) (its derivatives by autodiff, per
channel), the disturbance d(t) and the sensor noise added to y_1..y_m.

Metrics (``metrics.ChannelMetrics``): the SISO columns on the Euclidean norms of e and u
(``mae`` = mean ||e||, ``max_abs_e`` = max ||e||, ``peak_u`` = max ||u||, ``energy``
= sum_k ||u_k||^2 Ts; ``tv_u`` and ``sign_changes`` summed over the inputs), and per
channel ``NAME_i``. The assumption extremes are taken in the law's norm (``norm``:
Euclidean for the unit-vector law, the largest component for the componentwise law):
``max_abs_f`` of F, ``min_g`` / ``max_g`` of G (``plant_measures``), ``max_abs_d``,
``max_abs_x2`` (of y'), ``max_abs_x3..`` (y'', ...).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from boundjax.engine import metrics as M
from boundjax.engine.integrators import integrate, rk4_step_carried
from boundjax.engine.mimo import channel_errors, norm2
from boundjax.engine.plants import f_and_g, inputs
from boundjax.engine.signals import derivatives

INF = jnp.inf
CHANNEL_COLUMNS = (
    "mae", "rmse", "max_abs_e", "e_final", "entry_time", "settling_time",
    "peak_u", "energy", "tv_u", "sign_changes",
)  # fmt: skip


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


def rollout(sim, scn, Trace):
    """``simulate.rollout`` for ``inputs(scn.plant) >= 2`` (``scn`` cast to the run's
    dtype; ``Trace``: ``simulate.Trace``, whose fields here are ``[m]`` per sample)."""
    plant, ctrl = scn.plant, scn.controller
    m, order = inputs(plant), plant.order
    dtype = jnp.dtype(sim.dtype)
    h, observe = scn.Ts / sim.substeps, sim.flags == "stages"
    # RK4 with (F, G) carried from stage to stage and on to the next sample, d at the
    # three distinct stage times (``integrators.rk4_step_carried``), where it applies
    staged = sim.mode == "sampled" and sim.substeps == 1 and sim.integrator == "rk4"

    # the signals per channel, taken apart before the loop (``ChannelSines.channel``)
    refs, dists, noises = ([sig.channel(i) for i in range(m)]
                           for sig in (scn.reference, scn.disturbance, scn.noise))  # fmt: skip

    def reference(t):  # ref[k][i] = x_{d,i}^(k)(t)
        return tuple(zip(*(derivatives(r, t, order) for r in refs), strict=True))

    def disturbance(t):
        return tuple(d(t) for d in dists)

    def measured(xs, t):
        return jnp.stack([*(xs[i] + noises[i](t) for i in range(m)), *xs[m:]])

    def rhs(u, diverged):
        def at(xs, t):
            F, G = _fg(plant, m, xs, t)
            d = disturbance(t)
            if u is None:  # continuous: the law at every stage
                u_now = ctrl.control((), measured(xs, t), reference(t), t)
                v = tuple(u_now[i] + d[i] for i in range(m))
            else:
                v = tuple(u[i] + d[i] for i in range(m))
            rate = _rate(m, xs, F, G, v)
            if not observe:
                return rate
            return rate, (_seen(ctrl, m, xs, F, G, diverged), ctrl.measure(d))

        return at

    def slope(u, diverged):  # rk4_step_carried's: (F, G) prepared, d given
        def at(xs, fg, d):
            rate = _rate(m, xs, *fg, tuple(u[i] + d[i] for i in range(m)))
            return (rate, _seen(ctrl, m, xs, *fg, diverged)) if observe else rate

        return at

    def advance(xs, t, u, fg, d, seen, d_abs, diverged):
        """``(xs_next, seen, d_abs, ahead_next)`` over one sample."""
        if staged:  # d at t + h/2 once for stages 2 and 3, d(t + h) the next sample's d(t)
            half, end = disturbance(t + 0.5 * h), disturbance(t + h)
            k1 = _rate(m, xs, *fg, tuple(u[i] + d[i] for i in range(m)))
            xs_next, seen_next, fg_next = rk4_step_carried(
                slope(u, diverged), lambda z, tt: _fg(plant, m, z, tt), xs, t, h, k1,
                (half, end), observed=seen if observe else None, maximum=_maximum,
            )  # fmt: skip
            if observe:
                seen = seen_next
                d_abs = jnp.maximum(d_abs, jnp.maximum(ctrl.measure(half), ctrl.measure(end)))
            return xs_next, seen, d_abs, (fg_next, end)
        continuous = sim.mode == "continuous"
        fn = rhs(None if continuous else u, diverged)
        k1 = None if continuous else _rate(m, xs, *fg, tuple(u[i] + d[i] for i in range(m)))
        observed = (seen, d_abs) if observe else None
        out = integrate(fn, xs, t, h, sim.substeps, sim.integrator, k1=k1, observed=observed,
                        maximum=_maximum)  # fmt: skip
        xs_next, (seen, d_abs) = out if observe else (out, (seen, d_abs))
        return xs_next, seen, d_abs, ()

    def sample(carry, k):
        xs, acc, chans, seen_max, ahead = carry
        t = k * scn.Ts
        x = jnp.stack(xs)
        ref = reference(t)
        fg, d = ahead if staged else (_fg(plant, m, xs, t), disturbance(t))
        u = ctrl.control((), measured(xs, t), ref, t)
        seen = _maximum(seen_max, _seen(ctrl, m, xs, *fg, acc.diverged))
        d_abs = ctrl.measure(d)
        xs_next, seen, d_abs, ahead_next = advance(xs, t, u, fg, d, seen, d_abs, acc.diverged)
        e = channel_errors(x, ref, m, 1)[0]
        us = tuple(u[i] for i in range(m))
        common = dict(t=t, Ts=scn.Ts, band=scn.band, transient=scn.transient)
        levels = seen[len(seen) - order + 1 :] if order > 1 else ()
        pair_seen = ((seen[0], levels[0] if levels else jnp.zeros((), dtype)), (seen[1], seen[2]))
        if order >= 3:
            pair_seen = (*pair_seen, tuple(levels[1:]))
        norms = tuple(ctrl.measure(ref[k]) for k in range(1, len(ref)))
        acc = M.update(
            acc, e=norm2(e), u=norm2(us), seen=pair_seen, d_abs=d_abs, xd1=norms[0],
            xd2=norms[1], xd_higher=norms[2:], **common,
        )  # fmt: skip
        chans = tuple(
            M.update(
                c,
                e=e[i],
                u=us[i],
                seen=c_seen(c),
                d_abs=d_abs,
                xd1=norms[0],
                xd2=norms[1],
                xd_higher=norms[2:],
                **common,
            )  # fmt: skip
            for i, c in enumerate(chans)
        )
        ok = functools.reduce(
            jnp.logical_and, [jnp.all(jnp.isfinite(a)) for a in (*xs_next, u)], jnp.array(True)
        )
        x_max = jnp.broadcast_to(jnp.asarray(scn.x_max), (len(xs_next),))
        for i, a in enumerate(xs_next):
            ok = ok & (jnp.abs(a) <= x_max[i])
        acc = M.mark_diverged(acc, ~ok)
        chans = tuple(M.mark_diverged(c, ~ok) for c in chans)
        keep = acc.diverged  # a frozen trajectory keeps its state and what was evaluated there
        xs_next, ahead_next = jax.tree.map(
            lambda a, b: jnp.where(keep, a, b), (xs, ahead), (xs_next, ahead_next)
        )
        s = ctrl.surface(x, ref)
        record = Trace(t=t, x=x, xd=jnp.stack(ref[0]), e=jnp.stack(e), s=s, u=u, V=ctrl.lyapunov(s))
        return (xs_next, acc, chans, seen, ahead_next), record

    def c_seen(c):  # a channel's accumulator keeps its own (unused) plant maxima
        return (c.f_x2, c.g, c.x_higher) if order >= 3 else (c.f_x2, c.g)

    body = jax.checkpoint(sample) if sim.checkpoint else sample
    xs0 = tuple(scn.x0[i] for i in range(order * m))
    acc0 = M.init(dtype, order)
    t0 = jnp.zeros((), dtype)
    fg0 = _fg(plant, m, xs0, t0)
    n_seen = len(_seen(ctrl, m, xs0, *fg0, jnp.array(False)))
    ahead0 = (fg0, disturbance(t0)) if staged else ()
    carry0 = (xs0, acc0, (acc0,) * m, (jnp.full((), -INF, dtype),) * n_seen, ahead0)
    ks = jnp.arange(sim.n_steps, dtype=dtype)
    if sim.trace_every == 0:
        (_, acc, chans, seen, _), _ = jax.lax.scan(lambda c, k: (body(c, k)[0], None), carry0, ks)
        trace = None
    else:

        def block(carry, kb):
            carry, recs = jax.lax.scan(body, carry, kb)
            return carry, jax.tree.map(lambda r: r[0], recs)

        (_, acc, chans, seen, _), trace = jax.lax.scan(
            block, carry0, ks.reshape(-1, sim.trace_every)
        )
    return _finalize(scn, acc, chans, seen), trace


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
    bounds = ctrl.bounds()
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
        stated = ctrl.bounds()

        def one(name):  # 1 where every entry of the bound is stated, else NaN
            return jnp.where(jnp.any(jnp.isnan(jnp.asarray(stated[name]))), jnp.nan, 1.0)

        fields["holds_fbar"] = M.holds(seen[3] <= 1.0, one("fbar"), unknown)
        fields["holds_g_low"] = M.holds(-seen[4] >= 1.0, one("g_low"), unknown)
        fields["holds_gbar"] = M.holds(seen[5] <= 1.0, one("gbar"), unknown)
    channels = {f"{k}_{i}": getattr(p, k) for i, p in enumerate(per) for k in CHANNEL_COLUMNS}
    higher = getattr(base, "higher", None) or {}
    return M.ChannelMetrics(**fields, higher=higher, channels=channels)
