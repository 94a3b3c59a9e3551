"""Bounds of a plant over a box of states and times: fbar, g_low, gbar (Assumptions 2.5-2.7).

The theorems need |f| <= fbar, g_low <= g <= gbar (and |x2| <= nu) wherever the trajectory
goes. A real plant satisfies them only on a region; this module finds the numbers for a
given region, and the largest region for given numbers:

    estimate(plant, box, t_range)      -> Bounds(fbar, g_low, gbar, and where each is met)
    largest_box(plant, box, g_low=...) -> the box scaled down (from the origin, or along
                                          one axis) until the stated bounds hold on it

``estimate`` samples f and g densely (a Cartesian grid over the box and the time range,
one vmapped JAX call), then polishes the best few samples of each extremum with bounded
L-BFGS-B on JAX gradients, so an extremum between grid points is found to ~1e-9, not
to the grid's resolution. It computes in float64 whatever the global JAX setting.

Example:
    >>> from boundjax.engine.plants import CartPole
    >>> b = estimate(CartPole(), [(-1.0, 1.0), (-2.0, 2.0)])
    >>> round(b.g_low, 4), round(b.gbar, 4)          # g(+-1 rad), g(0)
    (0.7517, 1.4634)
    >>> r = largest_box(CartPole(), [(-1.5, 1.5), (-2.0, 2.0)], g_low=0.375, axis=0)
    >>> round(r.box[0][1], 3)                         # g >= 0.375 for |theta| <= 1.294
    1.294
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from boundjax.engine import mimo
from boundjax.engine.plants import f_and_g, inputs
from boundjax.engine.pytree import pytree_dataclass, static

# The four extrema behind the three bounds: (name, sign) with the objective sign * value
# minimised; fbar = max(max f, -min f).
_EXTREMA = (("f", -1.0), ("f", 1.0), ("g", 1.0), ("g", -1.0))


@dataclasses.dataclass(frozen=True)
class Bounds:
    """Bounds of f and g over a box; each ``arg*`` is the point ``[order + 1]`` (x..., t)
    where the bound is attained."""

    fbar: float
    g_low: float
    gbar: float
    argmax_abs_f: np.ndarray
    argmin_g: np.ndarray
    argmax_g: np.ndarray

    def as_dict(self) -> dict:
        return {"fbar": self.fbar, "g_low": self.g_low, "gbar": self.gbar}


@dataclasses.dataclass(frozen=True)
class BoxResult:
    """``largest_box``: the scale r in [0, 1] of the given box, the box itself
    (``order`` pairs (lo, hi)) and the plant's bounds over it."""

    scale: float
    box: tuple
    bounds: Bounds


def _point_fg(plant, p):
    """(f, g) at one point p = [x..., t]."""
    x, t = p[:-1], p[-1]
    return plant.f(x, t), plant.g(x, t)


@jax.jit
def fg_batch(plant, points):
    """f, g of an unbatched plant at ``points [M, order + 1]`` (rows x..., t) -> ``[M]``,
    ``[M]``; one compiled, vmapped call per plant structure."""
    return jax.vmap(functools.partial(_point_fg, plant))(points)


@functools.partial(jax.jit, static_argnums=(2,))
def _objective(plant, p, which: int):
    """sign * (f or g) and its gradient at ``p [order + 1]``; ``which`` indexes _EXTREMA."""
    name, sign = _EXTREMA[which]

    def value(q):
        f, g = _point_fg(plant, q)
        return sign * (f if name == "f" else g)

    return jax.value_and_grad(value)(p)


def _check_box(box, order: int, where: str = "box") -> np.ndarray:
    arr = np.asarray(box, float)
    if arr.shape != (order, 2):
        raise ValueError(
            f"{where} = {box!r} is invalid; accepted: {order} pairs [lo, hi] (one per state)"
        )
    if not (np.all(np.isfinite(arr)) and np.all(arr[:, 0] <= arr[:, 1])):
        raise ValueError(f"{where} = {box!r} is invalid; accepted: finite pairs with lo <= hi")
    return arr


def _limits(plant, box, t_range) -> np.ndarray:
    """``[order + 1, 2]``: the state box and the time range."""
    lim = _check_box(box, plant.order)
    t = np.asarray(t_range, float)
    if t.shape != (2,) or not t[0] <= t[1]:
        raise ValueError(f"t_range = {t_range!r} is invalid; accepted: [t0, t1] with t0 <= t1")
    return np.vstack([lim, t])


def estimate(
    plant,
    box: Sequence[Sequence[float]],
    t_range: Sequence[float] = (0.0, 0.0),
    *,
    n: int = 101,
    n_t: int = 33,
    refine: int = 4,
) -> Bounds:
    """fbar = max |f|, g_low = min g, gbar = max g over ``box`` x ``t_range``.

    Args:
        plant: a plant (``boundjax.plants``), unbatched.
        box: ``order`` pairs (lo, hi): the state region, e.g. [(-1.5, 1.5), (-2, 2)] for
            (theta, theta').
        t_range: (t0, t1) in s; (0, 0) for a time-invariant plant.
        n: grid points per state axis (edges included); n_t: along time (1 if t0 == t1).
        refine: the best ``refine`` grid points of each extremum are polished by L-BFGS-B
            inside the box (0: grid only).

    Returns:
        ``Bounds``; the values are the best of the grid and the polished points, so they
        are never worse than the grid alone.
    """
    lim = _limits(plant, box, t_range)
    axes = [np.linspace(lo, hi, n if lo < hi else 1) for lo, hi in lim[:-1]]
    t0, t1 = lim[-1]
    axes.append(np.linspace(t0, t1, n_t if t0 < t1 else 1))
    with jax.enable_x64(True):
        points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(axes))
        f, g = (np.asarray(v) for v in fg_batch(plant, jnp.asarray(points)))
        best = []
        for which, (name, sign) in enumerate(_EXTREMA):
            obj = sign * (f if name == "f" else g)
            order = np.argsort(obj)[: max(refine, 1)]
            cands = [(float(obj[order[0]]), points[order[0]])]
            for i in order[:refine]:
                cands.append(_polish(plant, points[i], lim, which))
            best.append(min(cands, key=lambda c: c[0]))
    (fmax, pf_max), (fmin, pf_min), (gmin, pg_min), (gmax, pg_max) = best
    fmax, gmax = -fmax, -gmax
    if fmax >= -fmin:
        fbar, arg_f = fmax, pf_max
    else:
        fbar, arg_f = -fmin, pf_min
    return Bounds(
        fbar=float(fbar),
        g_low=float(gmin),
        gbar=float(gmax),
        argmax_abs_f=np.asarray(arg_f),
        argmin_g=np.asarray(pg_min),
        argmax_g=np.asarray(pg_max),
    )


@pytree_dataclass
class _Entry:
    """A scalar view of an m-input plant for ``estimate``: f and g the measures one bound
    of a MIMO law names (``kind``): "norms" (f = ||F||, g = lambda_min(sym G)), "norm_G"
    (g = ||G||_2), "channel" (f = F_i, g = G_ii), "coupling" (f = G_ij)."""

    plant: Any
    kind: str = static("norms")
    i: int = static(0)
    j: int = static(0)
    order: int = static(2)  # the plant's state dimension, order x inputs

    def _fg(self, x, t):
        return f_and_g(self.plant, x, t)

    def f(self, x, t):
        F, G = self._fg(x, t)
        if self.kind == "norms":
            return jnp.sqrt(jnp.sum(F * F))
        if self.kind == "channel":
            return F[self.i]
        if self.kind == "coupling":
            return G[self.i, self.j]
        return 0.0 * F[0]

    def g(self, x, t):
        F, G = self._fg(x, t)
        if self.kind == "norm_G":
            return jnp.sqrt(mimo.g_measures(G)[1])
        if self.kind == "norms":
            return mimo.g_measures(G)[0]
        return G[self.i, self.i]


@dataclasses.dataclass(frozen=True)
class MimoBounds:
    """The bounds a MIMO law names (``estimate_mimo``): numbers for the unit-vector law,
    lists ([m], gbar [m][m]) for the componentwise law."""

    fbar: Any
    g_low: Any
    gbar: Any

    def as_dict(self) -> dict:
        return {"fbar": self.fbar, "g_low": self.g_low, "gbar": self.gbar}


def estimate_mimo(plant, box, t_range=(0.0, 0.0), law: str = "unit_vector", **kw) -> MimoBounds:
    """The bounds a MIMO law names over ``box`` (``order x inputs`` pairs) x ``t_range``:
    "unit_vector": fbar = max ||F||, g_low = min lambda_min(sym G), gbar = max ||G||_2;
    "componentwise": fbar_i = max |F_i|, g_low_i = min G_ii, gbar_ij = max |G_ij| (gbar_ii
    = max G_ii), as lists. ``kw``: ``estimate``'s (n_t defaults to 9 and n to what keeps the
    grid near 2 x 10^5 points; the polish finds the extrema between them)."""
    m, dims = inputs(plant), plant.order * inputs(plant)
    kw.setdefault("n_t", 9)
    kw.setdefault("n", max(5, min(101, round((2e5 / kw["n_t"]) ** (1 / dims)))))
    view = functools.partial(_Entry, plant, order=dims)
    if law == "unit_vector":
        a = estimate(view(kind="norms"), box, t_range, **kw)
        b = estimate(view(kind="norm_G"), box, t_range, **kw)
        return MimoBounds(a.fbar, a.g_low, b.gbar)
    per = [estimate(view(kind="channel", i=i), box, t_range, **kw) for i in range(m)]
    gbar = [[per[i].gbar if i == j else estimate(view(kind="coupling", i=i, j=j), box,
             t_range, **kw).fbar for j in range(m)] for i in range(m)]  # fmt: skip
    return MimoBounds([b.fbar for b in per], [b.g_low for b in per], gbar)


def _polish(plant, p0, lim, which: int):
    """Bounded L-BFGS-B from p0; returns (objective, point)."""
    from scipy.optimize import minimize

    def fun(p):
        v, dv = _objective(plant, jnp.asarray(p), which)
        return float(v), np.asarray(dv, float)

    res = minimize(fun, p0, jac=True, method="L-BFGS-B", bounds=[tuple(b) for b in lim])
    p = np.clip(res.x, lim[:, 0], lim[:, 1])
    return fun(p)[0], p


def holds(b: Bounds, box, *, fbar=None, g_low=None, gbar=None, nu=None, slack=0.0) -> bool:
    """Whether the stated bounds (None: not stated) hold for ``b`` over ``box``;
    ``nu`` bounds |x_order| (the velocity of a second-order plant) over the box."""
    ok = True
    if fbar is not None:
        ok &= b.fbar <= fbar + slack
    if g_low is not None:
        ok &= b.g_low >= g_low - slack
    if gbar is not None:
        ok &= b.gbar <= gbar + slack
    if nu is not None:
        ok &= max(abs(box[-1][0]), abs(box[-1][1])) <= nu + slack
    return bool(ok)


def largest_box(
    plant,
    box: Sequence[Sequence[float]],
    *,
    fbar: float | None = None,
    g_low: float | None = None,
    gbar: float | None = None,
    nu: float | None = None,
    axis: int | None = None,
    t_range: Sequence[float] = (0.0, 0.0),
    tol: float = 1e-7,
    n: int = 41,
) -> BoxResult:
    """The largest scaled copy of ``box`` on which the stated bounds hold.

    The box (it must contain the origin) is scaled by r in [0, 1] from the origin, every
    axis (``axis=None``) or one axis only; the boxes are nested, so "the bounds hold" is
    monotone in r and bisection finds the largest r to ``tol`` (relative to the box).

    Args:
        plant: a plant, unbatched.
        box: ``order`` pairs (lo, hi): the largest region considered.
        fbar, g_low, gbar, nu: the bounds to keep (None: not required).
        axis: scale only this state axis (e.g. 0: theta), or all (None).
        t_range: (t0, t1) of the time range.
        tol: bisection tolerance on r; n: grid points per axis of each ``estimate``.

    Returns:
        ``BoxResult``; scale 0 with a degenerate box if the bounds fail even at the origin.
    """
    lim = _check_box(box, plant.order)
    if not np.all((lim[:, 0] <= 0.0) & (lim[:, 1] >= 0.0)):
        raise ValueError(f"box = {box!r} is invalid; accepted: a box containing the origin")
    if axis is not None and not (isinstance(axis, int) and 0 <= axis < plant.order):
        raise ValueError(f"axis = {axis!r} is invalid; accepted: None or 0..{plant.order - 1}")
    if all(v is None for v in (fbar, g_low, gbar, nu)):
        raise ValueError("largest_box needs at least one of fbar, g_low, gbar, nu")

    def scaled(r: float) -> np.ndarray:
        out = lim.copy()
        rows = slice(None) if axis is None else slice(axis, axis + 1)
        out[rows] *= r
        return out

    def check(r: float):
        b = estimate(plant, scaled(r), t_range, n=n)
        return holds(b, scaled(r), fbar=fbar, g_low=g_low, gbar=gbar, nu=nu), b

    ok, b = check(1.0)
    if ok:
        return BoxResult(1.0, _pairs(scaled(1.0)), b)
    lo, hi = 0.0, 1.0
    ok0, b_lo = check(0.0)
    if not ok0:
        return BoxResult(0.0, _pairs(scaled(0.0)), b_lo)
    for _ in range(max(1, math.ceil(math.log2(1.0 / tol)))):
        mid = 0.5 * (lo + hi)
        ok, b = check(mid)
        if ok:
            lo, b_lo = mid, b
        else:
            hi = mid
    return BoxResult(lo, _pairs(scaled(lo)), b_lo)


def _pairs(arr: np.ndarray) -> tuple:
    return tuple((float(a), float(b)) for a, b in arr)
