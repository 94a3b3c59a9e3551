"""Controllers and switching functions.

Every controller follows one interface, so that the same rollout runs the bounds-based
law (no memory) and the adaptive fuzzy controller (weights as state):

    init(x0)                         -> state
    control(state, y, ref, t)        -> u          (y: measured state [order],
                                                    ref: (x_d, x_d', x_d''))
    adapt(state, y, ref, t, u)       -> state'     (continuous-time law; () if none)
    surface(x, ref)                  -> s          (the variable in V = s^2 / 2)
    step(state, y, ref, t, Ts)       -> (u, state) (one sample; adapt by Euler over Ts)
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from boundjax.engine.pytree import pytree_dataclass, static
from boundjax.engine.ranges import (
    NON_NEGATIVE,
    POSITIVE,
    STATED_NON_NEGATIVE,
    STATED_POSITIVE,
    Range,
)

NAN = math.nan


# --- switching functions sigma(s) -------------------------------------------------------


@pytree_dataclass
class Sign:
    """sigma(s) = sign(s), as in Theorems 1 and 2 (chatters under sampling)."""

    def __call__(self, s):
        return jnp.sign(s)

    def slope(self):
        """sigma'(0): infinite (a sampled sign law always chatters)."""
        return jnp.inf


@pytree_dataclass
class Tanh:
    """sigma(s) = tanh(q s): the paper's smoothing (q = 100 in Ex. 1, 50 in Ex. 2)."""

    q: Any = 50.0

    RANGES: ClassVar[dict[str, Range]] = {"q": POSITIVE}

    def __call__(self, s):
        return jnp.tanh(self.q * s)

    def slope(self):
        """sigma'(0) = q."""
        return self.q


@pytree_dataclass
class Sat:
    """sigma(s) = sat(s / phi), the classic boundary layer of width phi."""

    phi: Any = 0.01

    RANGES: ClassVar[dict[str, Range]] = {"phi": POSITIVE}

    def __call__(self, s):
        return jnp.clip(s / self.phi, -1.0, 1.0)

    def slope(self):
        """sigma'(0) = 1 / phi."""
        return 1.0 / self.phi


def required_gain(order: int, *, beta, fbar, gbar, eps, delta1, delta2, nu):
    """The K the theorem needs from the bounds: fbar + delta1 + gbar eps (Theorem 1,
    eq. (6)) or fbar + delta2 + beta (nu + delta1) + gbar eps (Theorem 2, eq. (18)).
    The one home of this formula (``BoundController.lumped_gain``, ``gains``)."""
    if order == 1:
        return fbar + delta1 + gbar * eps
    delta = delta2 + beta * (nu + delta1)  # eq. (18)'s delta
    return fbar + delta + gbar * eps


def sampled_loop_gain(Ts, g, K, g_low, slope):
    """L = Ts g (K / g_low) sigma'(0): a sample changes s by about -L s near s = 0, so the
    sampled switching loop is stable there only while L < 2 (above, it chatters)."""
    return Ts * g * K / g_low * slope


# --- the shared interface ---------------------------------------------------------------


class Controller:
    """Mixin: ``step`` from ``control`` and ``adapt`` (Euler update of the state once
    per sample, which is what a discrete implementation of an adaptive law does)."""

    def step(self, state, y, ref, t, Ts):
        u = self.control(state, y, ref, t)
        rate = self.adapt(state, y, ref, t, u)
        return u, jax.tree.map(lambda s, r: s + Ts * r, state, rate)

    def gain_covers(self):
        """The theorem's gain inequality: NaN (it states no bounds)."""
        return jnp.nan

    def loop_gain(self, plant, Ts):
        """The sampled loop gain of a switching law: NaN (it has none)."""
        return jnp.nan

    def bounds(self) -> dict:
        """The plant bounds this controller claims (NaN: not stated)."""
        return {k: NAN for k in ("fbar", "g_low", "gbar", "eps", "delta1", "delta2", "nu")}


def tracking_error(x, ref):
    """(e, e') with e = x1 - x_d; e' = x2 - x_d' (zero for a first-order plant)."""
    xd, xd1, _ = ref
    e = x[0] - xd
    de = x[1] - xd1 if x.shape[0] > 1 else jnp.zeros_like(e)
    return e, de


@pytree_dataclass
class BoundController(Controller):
    """The bounds-based law, eq. (6) (order 1) and eq. (18) (order 2):

        s = e                    (order 1)
        s = e' + beta e          (order 2)
        u = -(alpha |s| + K) / g_low * sigma(s)

    with K = fbar + delta1 + gbar eps (order 1), K = fbar + delta + gbar eps and
    delta = delta2 + beta (nu + delta1) (order 2), or K = ``gain`` when a lumped gain is
    given (eq. (26): K = 5; Example 2: K = 10). Bounds left NaN are "not stated"; they
    are only needed when ``gain`` is None.

    Example:
        >>> c = BoundController(alpha=20.0, g_low=1.0, gain=5.0, order=1)   # eq. (26)
        >>> float(c.control((), jnp.array([0.5]), (0.0, 0.0, 0.0), 0.0))
        -15.0
    """

    alpha: Any
    g_low: Any
    beta: Any = 0.0
    fbar: Any = NAN
    gbar: Any = NAN
    eps: Any = NAN
    delta1: Any = NAN
    delta2: Any = NAN
    nu: Any = NAN
    gain: Any = None
    switching: Any = Sign()
    order: int = static(2)

    RANGES: ClassVar[dict[str, Range]] = {
        "alpha": NON_NEGATIVE,
        "g_low": POSITIVE,
        "beta": NON_NEGATIVE,
        "fbar": STATED_NON_NEGATIVE,
        "gbar": STATED_POSITIVE,
        "eps": STATED_NON_NEGATIVE,
        "delta1": STATED_NON_NEGATIVE,
        "delta2": STATED_NON_NEGATIVE,
        "nu": STATED_NON_NEGATIVE,
        "gain": NON_NEGATIVE,
    }
    # The bounds K needs when no lumped gain is given (eq. (6) / eq. (18)).
    NEEDS: ClassVar[dict[int, tuple]] = {
        1: ("fbar", "gbar", "eps", "delta1"),
        2: ("fbar", "gbar", "eps", "delta1", "delta2", "nu"),
    }

    def check_relations(self, where: str) -> None:
        """gbar >= g_low; beta > 0 for order 2; a gain, or every bound K needs."""
        g_low, gbar, beta = (np.asarray(v, float) for v in (self.g_low, self.gbar, self.beta))
        bad = ~np.isnan(gbar) & (gbar < g_low)
        if np.any(bad):
            v = float(np.atleast_1d(gbar)[np.argmax(np.atleast_1d(bad))])
            raise ValueError(
                f"{where}.gbar = {v!r} is invalid; accepted: >= g_low (g_low <= g <= gbar)"
            )
        if self.order == 2 and np.any(beta <= 0):
            v = float(np.atleast_1d(beta)[np.argmax(np.atleast_1d(beta <= 0))])
            raise ValueError(
                f"{where}.beta = {v!r} is invalid; accepted: > 0 for order 2 (s = e' + beta e)"
            )
        if self.gain is None:
            missing = [
                k
                for k in self.NEEDS[self.order]
                if np.any(np.isnan(np.asarray(getattr(self, k), float)))
            ]
            if missing:
                raise ValueError(
                    f"{where}.gain = None is invalid; accepted: a lumped gain, or every "
                    f"bound K needs ({', '.join(self.NEEDS[self.order])}; not stated: "
                    f"{', '.join(missing)})"
                )

    def __post_init__(self):
        if self.order not in (1, 2):
            raise ValueError(f"BoundController.order must be 1 or 2, got {self.order!r}")

    def lumped_gain(self):
        """K, the constant part of the gain numerator."""
        return self.stated_gain() if self.gain is None else self.gain

    def stated_gain(self):
        """The K that the bounds this controller states require (NaN if one is not stated)."""
        b = {k: getattr(self, k) for k in ("fbar", "gbar", "eps", "delta1", "delta2", "nu")}
        return required_gain(self.order, beta=self.beta, **b)

    def gain_covers(self):
        """1.0 where K >= the gain its stated bounds require (the theorem's inequality),
        0.0 where not, NaN where a bound it needs is not stated."""
        need = self.stated_gain()
        ok = jnp.asarray(self.lumped_gain()) >= need * (1.0 - 1e-6)  # rounding of K
        return jnp.where(jnp.isnan(need), jnp.nan, jnp.where(ok, 1.0, 0.0))

    def loop_gain(self, plant, Ts):
        """The sampled loop gain at the nominal state x = 0, t = 0 (see sampled_loop_gain)."""
        g = plant.g(jnp.zeros(plant.order), 0.0)
        return sampled_loop_gain(Ts, g, self.lumped_gain(), self.g_low, self.switching.slope())

    def init(self, x0):
        return ()

    def surface(self, x, ref):
        e, de = tracking_error(x, ref)
        return e if self.order == 1 else de + self.beta * e

    def control(self, state, y, ref, t):
        s = self.surface(y, ref)
        # times 1 / g_low, not divided by it: where g_low is the same in every row (the
        # reference workload), a division of one number per sample, not one per row
        return (
            -(self.alpha * jnp.abs(s) + self.lumped_gain()) * (1.0 / self.g_low) * self.switching(s)
        )

    def adapt(self, state, y, ref, t, u):
        return ()

    def bounds(self) -> dict:
        return {
            "fbar": self.fbar,
            "g_low": self.g_low,
            "gbar": self.gbar,
            "eps": self.eps,
            "delta1": self.delta1,
            "delta2": self.delta2,
            "nu": self.nu,
        }
