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


MAX_ORDER = 8  # the highest plant order the bound law's fields name (delta8, nu7)


def default_surface(order: int, beta):
    """c_0..c_{n-2} of s = (d/dt + beta)^(n-1) e: c_i = C(n-1, i) beta^(n-1-i)
    (n = 2: s = e' + beta e, the paper's; n = 1: s = e, no coefficients)."""
    m = order - 1
    return tuple(math.comb(m, i) * beta ** (m - i) for i in range(m))


def unstable_roots(coefficients) -> np.ndarray:
    """The roots with non-negative real part of c_0 + c_1 r + ... + r^(n-1) (empty where
    the surface polynomial is Hurwitz, so that s = 0 makes e -> 0)."""
    c = np.asarray(coefficients, float).ravel()
    if c.size == 0:
        return np.zeros(0, complex)
    roots = np.roots(np.concatenate([[1.0], c[::-1]]))
    return roots[roots.real >= 0.0]


def required_gain(order: int, *, beta=None, fbar, gbar, eps, delta, nu=(), coefficients=None):
    """The K the n-th order theorem needs from the bounds (the one home of this formula):

        K >= fbar + delta_n + sum_{i <= n-2} |c_i| (nu_{i+1} + delta_{i+1}) + gbar eps

    with ``delta = (delta_1, ..., delta_n)`` bounds of |x_d^(k)|, ``nu = (nu_1, ...,
    nu_{n-1})`` bounds of |y^(k)| and c_i the surface's coefficients (default from
    ``beta``: ``default_surface``). n = 1: fbar + delta_1 + gbar eps, eq. (6); n = 2:
    fbar + delta_2 + beta (nu + delta_1) + gbar eps, eq. (18) (nu_1 is the paper's nu).

    Theorem (order n). Let x^(n) = f + g (u + d), s = sum_{i<n} c_i e^(i), c_{n-1} = 1,
    e = y - x_d, u = -(alpha |s| + K) / g_low sign(s), and |f| <= fbar,
    g_low <= g <= gbar, |d| <= eps, |x_d^(k)| <= delta_k, |y^(k)| <= nu_k along the
    trajectory. Then V = s^2 / 2 satisfies V' <= -2 alpha V wherever K is at least the
    bound above. Proof: s' = sum_{i<=n-2} c_i e^(i+1) + f - x_d^(n) + g (u + d), and
    |e^(i+1)| <= nu_{i+1} + delta_{i+1} for i + 1 <= n - 1, so
    s s' <= |s| (sum |c_i| (nu_{i+1} + delta_{i+1}) + fbar + delta_n + gbar eps)
    - (g / g_low) (alpha s^2 + K |s|) <= -alpha s^2 = -2 alpha V, since g / g_low >= 1.
    With a Hurwitz c, s -> 0 then gives e -> 0 (for sigma = tanh or sat, s enters a
    boundary layer instead).
    """
    delta = tuple(delta)
    if order == 1:
        return fbar + delta[0] + gbar * eps
    if order == 2 and coefficients is None:
        delta_ = delta[1] + beta * (nu[0] + delta[0])  # eq. (18)'s delta
        return fbar + delta_ + gbar * eps
    c = default_surface(order, beta) if coefficients is None else tuple(coefficients)
    chain = sum(abs(c[i]) * (nu[i] + delta[i]) for i in range(order - 1))
    return fbar + delta[order - 1] + chain + gbar * eps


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
        return dict.fromkeys(bound_names(2), NAN)


def bound_names(order: int) -> tuple:
    """The bounds the order-n theorem names: fbar, g_low, gbar, eps, delta1..delta_n and
    nu_1..nu_{n-1} (``nu`` for nu_1, the paper's; order 1 and 2 share the paper's seven)."""
    n = max(order, 2)
    nus = ("nu", *(f"nu{k}" for k in range(2, n)))
    return ("fbar", "g_low", "gbar", "eps", *(f"delta{k}" for k in range(1, n + 1)), *nus)


def tracking_error(x, ref):
    """(e, e') with e = x1 - x_d; e' = x2 - x_d' (zero for a first-order plant)."""
    xd, xd1 = ref[0], ref[1]
    e = x[0] - xd
    de = x[1] - xd1 if x.shape[0] > 1 else jnp.zeros_like(e)
    return e, de


def errors(x, ref) -> tuple:
    """e^(i) = x_i - x_d^(i) for i < n (``x: [n]``, ``ref``: x_d, x_d', ... up to n - 1)."""
    return tuple(x[i] - ref[i] for i in range(x.shape[0]))


@pytree_dataclass
class BoundController(Controller):
    """The bounds-based law, eq. (6) (order 1), eq. (18) (order 2) and its order-n form
    (``required_gain`` states and proves the theorem):

        s = e                                    (order 1)
        s = e' + beta e                          (order 2)
        s = sum_{i<n} c_i e^(i), c_{n-1} = 1     (order n; c from beta: (d/dt + beta)^(n-1))
        u = -(alpha |s| + K) / g_low * sigma(s)

    K is ``required_gain`` of the stated bounds, or ``gain`` when a lumped gain is given
    (eq. (26): K = 5; Example 2: K = 10). Bounds left NaN are "not stated"; they are only
    needed when ``gain`` is None.

    Args (beyond the paper's): ``coefficients``: ``[n - 1]`` c_0..c_{n-2} of the surface
    (None: from beta); ``delta_higher``: ``[n - 2]`` delta_3..delta_n (|x_d^(k)|);
    ``nu_higher``: ``[n - 2]`` nu_2..nu_{n-1} (|y^(k)|); None for order <= 2.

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
    coefficients: Any = None
    delta_higher: Any = None
    nu_higher: Any = None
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
        "coefficients": POSITIVE,
        "delta_higher": STATED_NON_NEGATIVE,
        "nu_higher": STATED_NON_NEGATIVE,
    }

    def needs(self) -> tuple:
        """The bounds K needs when no lumped gain is given (eq. (6), eq. (18), order n)."""
        names = bound_names(self.order)
        if self.order == 1:
            return ("fbar", "gbar", "eps", "delta1")
        return tuple(k for k in names if k != "g_low")

    def check_relations(self, where: str) -> None:
        """gbar >= g_low; a Hurwitz surface (beta > 0, or coefficients); a gain, or every
        bound K needs; arrays of the lengths the order asks."""
        g_low, gbar = (np.asarray(v, float) for v in (self.g_low, self.gbar))
        bad = ~np.isnan(gbar) & (gbar < g_low)
        if np.any(bad):
            v = float(np.atleast_1d(gbar)[np.argmax(np.atleast_1d(bad))])
            raise ValueError(
                f"{where}.gbar = {v!r} is invalid; accepted: >= g_low (g_low <= g <= gbar)"
            )
        self.check_surface_and_gain(where)

    def check_surface_and_gain(self, where: str) -> None:
        """A Hurwitz surface, array fields of the order's lengths, a gain or its bounds."""
        beta = np.asarray(self.beta, float)
        n = self.order
        for field, size in (("coefficients", n - 1), ("delta_higher", n - 2), ("nu_higher", n - 2)):
            value = getattr(self, field)
            if value is not None and np.shape(value)[-1:] != (size,):
                raise ValueError(
                    f"{where}.{field} has shape {np.shape(value)}; accepted: [{size}] for order {n}"
                )
        if self.coefficients is not None:
            rows = np.asarray(self.coefficients, float).reshape(-1, n - 1)
            for c in rows:
                roots = unstable_roots(c)
                if roots.size:
                    shown = ", ".join(f"{r:.4g}" for r in roots)
                    raise ValueError(
                        f"{where}.surface = {c.tolist()!r} is invalid; accepted: a Hurwitz "
                        f"polynomial c_0 + c_1 r + ... + r^{n - 1} (roots with real part "
                        f">= 0: {shown})"
                    )
        elif n >= 2 and np.any(beta <= 0):
            v = float(np.atleast_1d(beta)[np.argmax(np.atleast_1d(beta <= 0))])
            raise ValueError(
                f"{where}.beta = {v!r} is invalid; accepted: > 0 for order {n} "
                "(s = (d/dt + beta)^(n-1) e)"
            )
        if self.gain is None:
            stated = self.bounds()
            missing = [k for k in self.needs() if np.any(np.isnan(np.asarray(stated[k], float)))]
            if missing:
                raise ValueError(
                    f"{where}.gain = None is invalid; accepted: a lumped gain, or every "
                    f"bound K needs ({', '.join(self.needs())}; not stated: "
                    f"{', '.join(missing)})"
                )

    def __post_init__(self):
        if not (isinstance(self.order, int) and 1 <= self.order <= MAX_ORDER):
            raise ValueError(
                f"BoundController.order = {self.order!r} is invalid; accepted: 1..{MAX_ORDER}"
            )

    def lumped_gain(self):
        """K, the constant part of the gain numerator."""
        return self.stated_gain() if self.gain is None else self.gain

    def stated_gain(self):
        """The K that the bounds this controller states require (NaN if one is not stated)."""
        b = self.bounds()
        n = max(self.order, 2)
        delta = tuple(b[f"delta{k}"] for k in range(1, n + 1))
        nu = (b["nu"], *(b[f"nu{k}"] for k in range(2, n)))
        return required_gain(
            self.order,
            beta=self.beta,
            fbar=b["fbar"],
            gbar=b["gbar"],
            eps=b["eps"],
            delta=delta,
            nu=nu,
            coefficients=self._coefficients() if self.coefficients is not None else None,
        )

    def _coefficients(self) -> tuple:
        """c_0..c_{n-2} as a tuple of scalars (given, or from beta)."""
        if self.coefficients is None:
            return default_surface(self.order, self.beta)
        c = _array(self.coefficients)
        return tuple(c[..., i] for i in range(self.order - 1))

    def gain_covers(self):
        """1.0 where K >= the gain its stated bounds require (the theorem's inequality),
        0.0 where not, NaN where a bound it needs is not stated."""
        need = self.stated_gain()
        ok = jnp.asarray(self.lumped_gain()) >= need * (1.0 - 1e-6)  # rounding of K
        return jnp.where(jnp.isnan(need), jnp.nan, jnp.where(ok, 1.0, 0.0))

    def loop_terms(self, plant) -> tuple:
        """(g, K, g_low) of ``sampled_loop_gain`` at the nominal state x = 0, t = 0."""
        return plant.g(jnp.zeros(plant.order), 0.0), self.lumped_gain(), self.g_low

    def loop_gain(self, plant, Ts):
        """The sampled loop gain at the nominal state x = 0, t = 0 (see sampled_loop_gain)."""
        return sampled_loop_gain(Ts, *self.loop_terms(plant), self.switching.slope())

    def init(self, x0):
        return ()

    def surface(self, x, ref):
        if self.order <= 2 and self.coefficients is None:
            e, de = tracking_error(x, ref)
            return e if self.order == 1 else de + self.beta * e
        es = errors(x, ref)
        c = self._coefficients()
        return es[-1] + sum(c[i] * es[i] for i in range(self.order - 1))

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
        """The stated bounds by name (``bound_names``), NaN where not stated."""
        out = {
            "fbar": self.fbar,
            "g_low": self.g_low,
            "gbar": self.gbar,
            "eps": self.eps,
            "delta1": self.delta1,
            "delta2": self.delta2,
            "nu": self.nu,
        }
        for k in range(3, self.order + 1):
            out[f"delta{k}"] = _entry(self.delta_higher, k - 3)
        for k in range(2, self.order):
            out[f"nu{k}"] = _entry(self.nu_higher, k - 2)
        return out


def _array(values):
    """A NumPy or JAX array as it is (NumPy stays NumPy: a spec's check starts no JAX
    backend), anything else as a NumPy array."""
    return values if hasattr(values, "shape") else np.asarray(values, float)


def _entry(values, i: int):
    """Entry i of an optional ``[K]`` field (NaN where the field is None)."""
    return NAN if values is None else _array(values)[..., i]
