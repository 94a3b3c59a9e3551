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

import jax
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
    # Order n >= 3: max |y^(k)| for k = 2..n-1 (the rollout's stages update them with f_x2)
    # and max |x_d^(k)| for k = 3..n; empty for the paper's orders.
    x_higher: Any = ()
    xd_higher: Any = ()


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

    def columns(self) -> dict:
        """Every metric by name (for an order-n plant, ``HigherMetrics.higher``'s too);
        none that ``select`` left out."""
        return {k: v for k, v in vars(self).items() if v is not None}


@pytree_dataclass
class HigherMetrics(Metrics):
    """``Metrics`` of an order-n plant, n >= 3, with ``higher``: name -> value of
    max_abs_x3.. (max |y^(k)|, the paper's x_{k+1}), holds_nu2.. and holds_delta3..: one
    flag per bound the order-n theorem names (``higher_names``)."""

    higher: Any = None

    def columns(self) -> dict:
        out = {k: v for k, v in vars(self).items() if k != "higher" and v is not None}
        out.update(self.higher)
        return out


# The metrics an m-input plant's rollout also reports per channel, as NAME_0, NAME_1, ...
CHANNEL_COLUMNS = (
    "mae", "rmse", "max_abs_e", "e_final", "entry_time", "settling_time",
    "peak_u", "energy", "tv_u", "sign_changes",
)  # fmt: skip


@pytree_dataclass
class ChannelMetrics(HigherMetrics):
    """``Metrics`` of an m-input plant (``engine.mimo_rollout``): the scalar columns on
    norms, ``higher`` as for order n >= 3 ({} below), and ``channels``: per-channel
    columns ``NAME_i`` (``mae_0``, ``max_abs_e_1``, ...)."""

    channels: Any = None

    def columns(self) -> dict:
        out = {
            k: v for k, v in vars(self).items() if k not in ("higher", "channels") and v is not None
        }
        out.update(self.higher)
        out.update(self.channels)
        return out


def names(order: int, inputs: int = 1) -> tuple:
    """Every column an order-n plant with ``inputs`` inputs has (``Metrics.columns()``'s),
    derived from the structure alone: what ``Sim.columns`` accepts."""
    scalar = tuple(f.name for f in dataclasses.fields(Metrics))
    per = range(inputs) if inputs > 1 else ()
    return scalar + higher_names(order) + tuple(f"{k}_{i}" for i in per for k in CHANNEL_COLUMNS)


# What every selection keeps: a sweep's store counts its diverged rows, its reports cut
# traces at the divergence time; n_samples and diverge_time cost no operation of their own.
KEPT = ("n_samples", "diverged", "diverge_time")


def select(metrics: Metrics, names: tuple) -> Metrics:
    """``metrics`` with the columns ``names`` and ``KEPT`` only, the others None (and left
    out of ``higher`` and ``channels``); ``()`` keeps every one. A compiled rollout that
    returns the selection computes nothing that only the others need. An unknown name
    is refused, with the names this plant's metrics have."""
    if not names:
        return metrics
    have = metrics.columns()
    unknown = [n for n in names if n not in have]
    if unknown:
        raise ValueError(
            f"Sim.columns names {unknown[0]!r}, which this plant's rollout does not "
            f"compute; accepted: {', '.join(have)}"
        )
    keep = {*names, *KEPT}
    fields = {}
    for k, v in vars(metrics).items():
        if isinstance(v, dict):  # higher, channels: name -> value
            fields[k] = {n: x for n, x in v.items() if n in keep}
        else:
            fields[k] = v if k in keep else None
    return type(metrics)(**fields)


def higher_names(order: int) -> tuple:
    """The names ``Metrics.higher`` holds for an order-n plant (none for n <= 2)."""
    xs = tuple(f"max_abs_x{k + 1}" for k in range(2, order))
    nus = tuple(f"holds_nu{k}" for k in range(2, order))
    deltas = tuple(f"holds_delta{k}" for k in range(3, order + 1))
    return xs + nus + deltas


def init(dtype, order: int = 2) -> Accumulator:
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
        x_higher=(z,) * max(order - 2, 0),
        xd_higher=(z,) * max(order - 2, 0),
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
    out = pairs.where(diverged, none, f_x2), pairs.where(diverged, none, g_g)
    if len(xs) <= 2:
        return out
    higher = tuple(jnp.where(diverged, low, jnp.abs(x)) for x in xs[2:])  # order n >= 3
    return (*out, higher)


def seen_maximum(old, new) -> tuple:
    """The running maxima of two ``seen`` tuples ``(f_x2, g)`` (order n >= 3: ``(f_x2, g,
    x_higher)``): (|f|, |x2|) and |y^(k)| are magnitudes (``pairs.magnitude_maximum``),
    (-g, g) signed (``pairs.maximum``)."""
    out = pairs.magnitude_maximum(old[0], new[0]), pairs.maximum(old[1], new[1])
    if len(old) <= 2:
        return out
    return (*out, pairs.magnitude_maximum(old[2], new[2]))


def seen_and_d_maximum(old, new) -> tuple:
    """``seen_maximum`` of ``(seen, |d|)`` tuples, for integrators that evaluate d too."""
    return seen_maximum(old[0], new[0]), pairs.magnitude_maximum(old[1], new[1])


def seen_so_far(acc: Accumulator, seen_now) -> tuple:
    """The running maxima ``(f_x2, g)`` of ``acc`` and the pairs of ``seen``."""
    so_far = (acc.f_x2, acc.g) if len(seen_now) <= 2 else (acc.f_x2, acc.g, acc.x_higher)
    return seen_maximum(so_far, seen_now)


def update(acc: Accumulator, *, t, Ts, e, u, seen, d_abs, xd1, xd2, band, transient, xd_higher=()):
    """Add the sample at t_k. Samples after divergence are not counted.

    ``seen``: the running maxima ``(f_x2, g)`` up to and with this sample's interval
    (``seen_so_far`` of ``acc`` and of every point where the integrator evaluated the plant
    in it, or of the sample instant only, as the rollout's ``flags`` say); ``d_abs``: max
    |d| over the same points; ``xd_higher``: x_d^(3).. at t_k (order n >= 3)."""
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
        x_higher=seen[2] if len(seen) > 2 else (),
        xd_higher=tuple(
            mx_abs(a, jnp.abs(x)) for a, x in zip(acc.xd_higher, xd_higher, strict=True)
        ),
    )


def healthy(values, xs, x_max):
    """Whether every leaf of ``values`` is finite and every state component of ``xs``
    within ``x_max`` (one bound, or one per state): a sample that is not diverged
    (``mark_diverged``)."""
    leaves = jax.tree.leaves(values)
    ok = functools.reduce(
        jnp.logical_and, [jnp.all(jnp.isfinite(a)) for a in leaves], jnp.array(True)
    )
    bound = jnp.broadcast_to(jnp.asarray(x_max), (len(xs),))
    inside = [jnp.abs(a) <= bound[i] for i, a in enumerate(xs)]
    return functools.reduce(jnp.logical_and, inside, ok)


def mark_diverged(acc: Accumulator, diverged) -> Accumulator:
    """Record divergence (idempotent once diverged): no later sample is counted."""
    return dataclasses.replace(acc, diverged=acc.diverged | diverged)


def holds(ok, bound, unknown):
    """A flag: 1.0 where ``ok``, 0.0 where not, NaN where ``bound`` is NaN (not stated) or
    ``unknown`` (a non-finite value was seen)."""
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
    plant = (max_abs_f, min_g, max_g, acc.max_abs_d, max_abs_x2, *acc.x_higher)
    # a live sample saw a non-finite f, g, d or x2 (each checked apart: a sum of large
    # finite extremes can overflow)
    unknown = ~functools.reduce(jnp.logical_and, [jnp.isfinite(a) for a in plant])
    L = jnp.asarray(loop_gain, acc.n.dtype)
    higher = _higher(acc, b, unknown)
    return (Metrics if higher is None else functools.partial(HigherMetrics, higher=higher))(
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
        holds_fbar=holds(max_abs_f <= b["fbar"], b["fbar"], unknown),
        holds_g_low=holds(min_g >= b["g_low"], b["g_low"], unknown),
        holds_gbar=holds(max_g <= b["gbar"], b["gbar"], unknown),
        holds_eps=holds(acc.max_abs_d <= b["eps"], b["eps"], unknown),
        holds_nu=holds(max_abs_x2 <= b["nu"], b["nu"], unknown),
        holds_delta1=holds(acc.max_abs_xd1 <= b["delta1"], b["delta1"], False),
        holds_delta2=holds(acc.max_abs_xd2 <= b["delta2"], b["delta2"], False),
        holds_gain=jnp.asarray(gain_covers, acc.n.dtype),
        loop_gain=L,
        precision_sensitive=jnp.where(jnp.isnan(L), jnp.nan, (L >= PRECISION_LOOP_GAIN) * 1.0),
    )


def _higher(acc: Accumulator, b: dict, unknown):
    """``Metrics.higher`` of an order-n accumulator (None for n <= 2)."""
    if not acc.xd_higher:
        return None
    n = len(acc.xd_higher) + 2
    out = {f"max_abs_x{k + 1}": acc.x_higher[k - 2] for k in range(2, n)}
    for k in range(2, n):
        out[f"holds_nu{k}"] = holds(acc.x_higher[k - 2] <= b[f"nu{k}"], b[f"nu{k}"], unknown)
    for k in range(3, n + 1):
        m = acc.xd_higher[k - 3]
        out[f"holds_delta{k}"] = holds(m <= b[f"delta{k}"], b[f"delta{k}"], False)
    return out
