"""Per-trajectory metrics, accumulated online in the scan carry.

The accumulator sees one sample per Ts: the true state, the reference, u and the true
f, g, d at t_k. Eq. (27) of the paper and the standard definitions are both reported:

    MAE  = (1/N) sum |e|           ME = (1/N) sum e            (paper == standard)
    RMSE_paper = (1/N) sqrt(sum e^2)   as printed in eq. (27)
    RMSE       = sqrt((1/N) sum e^2)   the standard one
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax.numpy as jnp

from boundjax.engine import pairs
from boundjax.engine.pytree import pytree_dataclass

INF = jnp.inf


@pytree_dataclass
class Accumulator:
    n: Any
    sum_abs_e: Any
    sum_e: Any
    sum_e2: Any
    max_e: Any
    min_e: Any
    e_last: Any
    t_first_in: Any  # first sample with |e| <= band
    t_last_out: Any  # last sample with |e| > band
    u_prev: Any
    tv_u: Any
    sign_changes: Any
    peak_u: Any
    energy: Any
    diverged: Any  # the time of divergence is n Ts: n stops at the sample that diverged
    # What the plant saw (``seen``): running maxima as pairs (``engine.pairs``), which the
    # rollout's RK4 stages update in their own loop. They propagate NaN and inf: a
    # non-finite value at a live sample leaves them non-finite, and the flags unknown.
    f_x2: Any  # (max |f|, max |x2|)
    g: Any  # (max -g, max g)
    max_abs_d: Any
    max_abs_xd1: Any
    max_abs_xd2: Any


@pytree_dataclass
class Metrics:
    """Metrics of one trajectory (every field a scalar; ``[N]`` under vmap).

    Times are in seconds; ``inf`` means "never". Chattering (``tv_u``, ``sign_changes``)
    counts samples with t >= ``transient``. ``holds_*`` are 1.0 where the assumption held
    at every sample, 0.0 where it was violated, NaN where the controller states no bound.
    """

    n_samples: Any
    mae: Any
    me: Any
    rmse: Any
    rmse_paper: Any
    max_e: Any
    min_e: Any
    max_abs_e: Any
    e_final: Any
    entry_time: Any
    settling_time: Any
    tv_u: Any
    sign_changes: Any
    peak_u: Any
    energy: Any
    diverged: Any
    diverge_time: Any
    max_abs_f: Any
    min_g: Any
    max_g: Any
    max_abs_d: Any
    max_abs_x2: Any
    holds_fbar: Any
    holds_g_low: Any
    holds_gbar: Any
    holds_eps: Any
    holds_nu: Any
    holds_delta1: Any
    holds_delta2: Any
    holds_gain: Any
    loop_gain: Any
    precision_sensitive: Any


def init(dtype) -> Accumulator:
    z = jnp.zeros((), dtype)
    inf = jnp.full((), INF, dtype)
    return Accumulator(
        n=z,
        sum_abs_e=z,
        sum_e=z,
        sum_e2=z,
        max_e=-inf,
        min_e=inf,
        e_last=z,
        t_first_in=inf,
        t_last_out=-inf,
        u_prev=jnp.full((), jnp.nan, dtype),
        tv_u=z,
        sign_changes=z,
        peak_u=z,
        energy=z,
        diverged=jnp.zeros((), bool),
        f_x2=(z, z),
        g=(-inf, -inf),
        max_abs_d=z,
        max_abs_xd1=z,
        max_abs_xd2=z,
    )


def seen(xs, f, g, diverged):
    """What the assumption flags need from one evaluation of the plant (state components
    ``xs``, f and g) as the pairs of ``Accumulator`` whose maxima are taken: (|f|, |x2|)
    and (-g, g) (``-g`` so that its maximum is -min g). -inf where ``diverged`` (before
    this sample), so that a diverged trajectory's frozen evaluations change no maximum."""
    x2 = xs[1] if len(xs) > 1 else jnp.zeros_like(f)
    f_x2, g_g = (jnp.abs(f), jnp.abs(x2)), (-g, g)
    low = jnp.full_like(g, -INF)
    none = (low, low)
    return pairs.where(diverged, none, f_x2), pairs.where(diverged, none, g_g)


def seen_maximum(old, new) -> tuple:
    """The running maxima of two ``seen`` tuples ``(f_x2, g)``: (|f|, |x2|) are
    magnitudes (``pairs.magnitude_maximum``), (-g, g) signed (``pairs.maximum``)."""
    return pairs.magnitude_maximum(old[0], new[0]), pairs.maximum(old[1], new[1])


def seen_and_d_maximum(old, new) -> tuple:
    """``seen_maximum`` of ``(seen, |d|)`` tuples, for integrators that evaluate d too."""
    return seen_maximum(old[0], new[0]), pairs.magnitude_maximum(old[1], new[1])


def seen_so_far(acc: Accumulator, seen_now) -> tuple:
    """The running maxima ``(f_x2, g)`` of ``acc`` and the pairs of ``seen``."""
    return seen_maximum((acc.f_x2, acc.g), seen_now)


def update(acc: Accumulator, *, t, Ts, e, u, seen, d_abs, xd1, xd2, band, transient):
    """Add the sample at t_k. Samples after divergence are not counted.

    ``seen``: the running maxima ``(f_x2, g)`` up to and with this sample's interval
    (``seen_so_far`` of ``acc`` and of every point where the integrator evaluated the plant
    in it, or of the sample instant only, as the rollout's ``flags`` say); ``d_abs``: max
    |d| over the same points."""
    live = ~acc.diverged
    w = live.astype(acc.n.dtype)  # a select on 1.0/0.0 would be float64 under x64

    def add(old, new):  # a select, not w * new: 0 * inf is NaN after divergence
        return old + jnp.where(live, new, 0.0)

    def mx(old, new):
        return jnp.where(live, jnp.maximum(old, new), old)

    def mx_abs(old, new):  # of magnitudes
        return jnp.where(live, pairs.magnitude_maximum(old, new), old)

    def mn(old, new):
        return jnp.where(live, jnp.minimum(old, new), old)

    # u_prev stays NaN until t >= transient, so chattering counts only after the transient.
    counted = live & (t >= transient)
    chatter = counted & ~jnp.isnan(acc.u_prev)
    du = jnp.where(chatter, jnp.abs(u - jnp.where(chatter, acc.u_prev, u)), 0.0)
    inside = jnp.abs(e) <= band
    return Accumulator(
        n=acc.n + w,
        sum_abs_e=add(acc.sum_abs_e, jnp.abs(e)),
        sum_e=add(acc.sum_e, e),
        sum_e2=add(acc.sum_e2, e * e),
        max_e=mx(acc.max_e, e),
        min_e=mn(acc.min_e, e),
        e_last=jnp.where(live, e, acc.e_last),
        t_first_in=jnp.where(live & inside, jnp.minimum(acc.t_first_in, t), acc.t_first_in),
        t_last_out=jnp.where(live & ~inside, t, acc.t_last_out),
        u_prev=jnp.where(counted, u, acc.u_prev),
        tv_u=acc.tv_u + du,
        sign_changes=acc.sign_changes + (chatter & (u * acc.u_prev < 0)).astype(acc.n.dtype),
        peak_u=mx_abs(acc.peak_u, jnp.abs(u)),
        energy=add(acc.energy, u * u * Ts),
        diverged=acc.diverged,
        f_x2=seen[0],
        g=seen[1],
        max_abs_d=mx_abs(acc.max_abs_d, d_abs),
        max_abs_xd1=mx_abs(acc.max_abs_xd1, jnp.abs(xd1)),
        max_abs_xd2=mx_abs(acc.max_abs_xd2, jnp.abs(xd2)),
    )


def mark_diverged(acc: Accumulator, diverged) -> Accumulator:
    """Record divergence (idempotent once diverged): no later sample is counted."""
    return dataclasses.replace(acc, diverged=acc.diverged | diverged)


def _holds(ok, bound, unknown):
    return jnp.where(jnp.isnan(bound) | unknown, jnp.nan, jnp.where(ok, 1.0, 0.0))


# Within this fraction of the sampled loop gain's limit 2, or beyond it, chattering metrics
# depend on the floating-point precision: Example 2 with tanh(50 s) (L = 1.95) has 18 477
# sign changes of u in 20 s in float32 against 6 in float64.
PRECISION_LOOP_GAIN = 1.5


def finalize(
    acc: Accumulator, Ts, band, bounds: dict, gain_covers=jnp.nan, loop_gain=jnp.nan
) -> Metrics:
    """Metrics from the accumulator; ``bounds`` are the controller's stated bounds,
    ``gain_covers`` whether its gain covers the theorem's inequality with them (1/0/NaN),
    ``loop_gain`` its sampled loop gain (NaN: none)."""
    n = jnp.maximum(acc.n, 1.0)
    # Settled: inside the band from some sample to the end; never if the last sample is
    # outside it or the trajectory diverged.
    settled = jnp.where(jnp.isneginf(acc.t_last_out), 0.0, acc.t_last_out + Ts)
    never = ~(jnp.abs(acc.e_last) <= band) | acc.diverged
    settled = jnp.where(never, jnp.inf, settled)
    b = {k: jnp.asarray(v) for k, v in bounds.items()}
    (max_abs_f, max_abs_x2), (g_neg, max_g) = acc.f_x2, acc.g
    min_g = -g_neg
    plant = (max_abs_f, min_g, max_g, acc.max_abs_d, max_abs_x2)
    # a live sample saw a non-finite f, g, d or x2 (each checked apart: a sum of large
    # finite extremes can overflow)
    unknown = ~functools.reduce(jnp.logical_and, [jnp.isfinite(a) for a in plant])
    L = jnp.asarray(loop_gain, acc.n.dtype)
    return Metrics(
        n_samples=acc.n,
        mae=acc.sum_abs_e / n,
        me=acc.sum_e / n,
        rmse=jnp.sqrt(acc.sum_e2 / n),
        rmse_paper=jnp.sqrt(acc.sum_e2) / n,
        max_e=acc.max_e,
        min_e=acc.min_e,
        max_abs_e=jnp.maximum(acc.max_e, -acc.min_e),
        e_final=acc.e_last,
        entry_time=acc.t_first_in,
        settling_time=settled,
        tv_u=acc.tv_u,
        sign_changes=acc.sign_changes,
        peak_u=acc.peak_u,
        energy=acc.energy,
        diverged=acc.diverged,
        diverge_time=jnp.where(acc.diverged, acc.n * Ts, jnp.inf),
        max_abs_f=max_abs_f,
        min_g=min_g,
        max_g=max_g,
        max_abs_d=acc.max_abs_d,
        max_abs_x2=max_abs_x2,
        holds_fbar=_holds(max_abs_f <= b["fbar"], b["fbar"], unknown),
        holds_g_low=_holds(min_g >= b["g_low"], b["g_low"], unknown),
        holds_gbar=_holds(max_g <= b["gbar"], b["gbar"], unknown),
        holds_eps=_holds(acc.max_abs_d <= b["eps"], b["eps"], unknown),
        holds_nu=_holds(max_abs_x2 <= b["nu"], b["nu"], unknown),
        holds_delta1=_holds(acc.max_abs_xd1 <= b["delta1"], b["delta1"], False),
        holds_delta2=_holds(acc.max_abs_xd2 <= b["delta2"], b["delta2"], False),
        holds_gain=jnp.asarray(gain_covers, acc.n.dtype),
        loop_gain=L,
        precision_sensitive=jnp.where(jnp.isnan(L), jnp.nan, (L >= PRECISION_LOOP_GAIN) * 1.0),
    )
