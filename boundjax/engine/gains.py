"""Closed-form analysis of the bounds-based law: one home for each formula.

    signal_bounds(reference, disturbance)   eps, delta1, delta2 of sums of sines
    theorem_gain(controller, signals, ...)  the K that Theorem 1 / 2 needs from the bounds
    loop_gain(plant, controller, Ts)        the sampled loop gain of the switching law
    holding_angle(plant, controller, eps)   where the law can still hold the pole at rest
    assumption_masks(plant, controller, sig, X, Y)  where Theorem 2's assumptions hold
    g_low_angle(plant, g_low)               the largest |theta| with g >= g_low

All take the engine's own objects (plants, controllers, signals) with scalar leaves, and
return plain floats; none traces or compiles anything that a sweep would.

Example:
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> from boundjax.engine import examples
    >>> scn, sim = examples.example2("tanh", n_steps=10)
    >>> lg = loop_gain(scn.plant, scn.controller, scn.Ts)
    >>> round(lg.per_q, 5), round(lg.q_max, 2)
    (0.03902, 51.25)
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from boundjax.engine.controllers import default_surface, required_gain, sampled_loop_gain


@dataclasses.dataclass(frozen=True)
class SignalBounds:
    """|d| <= eps, |x_d'| <= delta1, |x_d''| <= delta2 (Assumptions 2.3, 2.4) and, for an
    order-n plant, |x_d^(k)| <= delta_k for k = 3..n (``higher``)."""

    eps: float
    delta1: float
    delta2: float
    higher: tuple = ()

    @property
    def delta(self) -> tuple:
        """(delta_1, delta_2, ...): every bound of the reference's derivatives."""
        return (self.delta1, self.delta2, *self.higher)


def _abs(v) -> np.ndarray:
    return np.abs(np.atleast_1d(np.asarray(v, float)))


def signal_bounds(reference, disturbance, order: int = 2, law: str = "") -> SignalBounds:
    """Bounds of sums of sines: eps = |offset| + sum |A|; delta_k = sum |A| |omega|^k, for
    k up to max(2, order). Per-channel signals (``ChannelSines``) combine their channels'
    bounds in the law's norm (Euclidean for "unit_vector", the largest for
    "componentwise")."""
    if hasattr(reference, "channel"):
        m = np.shape(reference.offset)[-1]
        per = [signal_bounds(reference.channel(i), disturbance.channel(i), order) for i in range(m)]
        combine = (
            max if law == "componentwise" else (lambda *v: float(np.sqrt(np.sum(np.square(v)))))
        )
        fields = [[getattr(b, k) for b in per] for k in ("eps", "delta1", "delta2")]
        higher = tuple(combine(*[b.higher[j] for b in per]) for j in range(len(per[0].higher)))
        return SignalBounds(*(combine(*f) for f in fields), higher=higher)
    ra, rw = _abs(reference.amplitude), _abs(reference.omega)
    eps = float(abs(float(np.sum(disturbance.offset))) + _abs(disturbance.amplitude).sum())
    higher = tuple(float((ra * rw**k).sum()) for k in range(3, order + 1))
    return SignalBounds(
        eps=eps,
        delta1=float((ra * rw).sum()),
        delta2=float((ra * rw**2).sum()),
        higher=higher,
    )


def theorem_gain(
    controller, sig: SignalBounds, *, fbar=None, gbar=None, nu=None
) -> float | np.ndarray:
    """The K that the theorem needs (``controllers.required_gain``): fbar + delta1 + gbar eps
    (order 1, Theorem 1), fbar + delta2 + beta (nu + delta1) + gbar eps (order 2, Theorem 2),
    its order-n form, with the true signal bounds ``sig`` and the plant bounds given
    (default: the controller's own). Arrays of fbar, gbar, nu (|f|, g, |x2| at the points
    of a grid) give the K needed pointwise, of their broadcast shape; for order n, ``nu``
    may be a tuple (nu_1, ..., nu_{n-1})."""
    c = controller
    stated = c.bounds()
    nus = (stated["nu"], *(stated[f"nu{k}"] for k in range(2, c.order)))
    if nu is not None:
        nus = tuple(nu) if isinstance(nu, tuple) else (nu, *nus[1:])
    return required_gain(
        c.order,
        beta=float(c.beta),
        fbar=_number(c.fbar if fbar is None else fbar),
        gbar=_number(c.gbar if gbar is None else gbar),
        nu=tuple(_number(x) for x in nus),
        eps=sig.eps,
        delta=sig.delta,
        coefficients=None if c.coefficients is None else np.asarray(c.coefficients, float),
    )


def _number(v):
    """A float, or a float array where ``v`` has a shape."""
    arr = np.asarray(v, float)
    return float(arr) if arr.ndim == 0 else arr


@dataclasses.dataclass(frozen=True)
class LoopGain:
    """The sampled loop gain of sigma(s) near s = 0 at the nominal plant (x = 0, t = 0).

    A sample changes s by about -Ts g (K / g_low) sigma'(0) s, so the discrete loop is
    stable near s = 0 only while L = Ts g (K / g_low) sigma'(0) < 2. ``per_q`` is L per
    unit q (tanh: sigma'(0) = q; sat: 1 / phi); ``q_max = 2 / per_q``; ``value`` is L for
    the controller's own switching (inf for sign: it always chatters under sampling).
    """

    g: float
    K: float
    g_low: float
    Ts: float
    per_q: float
    q_max: float
    value: float


def switching_slope(switching) -> float:
    """sigma'(0): q for tanh(q s), 1 / phi for sat(s / phi), inf for sign."""
    return float(switching.slope())


def loop_gain(plant, controller, Ts) -> LoopGain:
    """``LoopGain`` of a bound controller on ``plant`` with sample time ``Ts``, from the
    controller's own ``loop_terms`` (an m-input plant's g is ||G(0, 0)||_2, and K / g_low
    the largest channel's)."""
    g, K, g_low = (float(v) for v in controller.loop_terms(plant))
    Ts = float(Ts)
    per_q = Ts * g * K / g_low
    return LoopGain(
        g=g,
        K=K,
        g_low=g_low,
        Ts=Ts,
        per_q=per_q,
        q_max=2.0 / per_q if per_q > 0 else math.inf,
        value=sampled_loop_gain(Ts, g, K, g_low, switching_slope(controller.switching)),
    )


def _rest_surface_gain(controller) -> float:
    """ds/dy at rest (every derivative of y zero): c_0 of the surface (beta for order 2,
    1 for order 1)."""
    c = controller
    if c.order == 1:
        return 1.0
    if c.coefficients is not None:
        return float(np.ravel(np.asarray(c.coefficients, float))[0])
    return float(default_surface(c.order, float(c.beta))[0])


def _fg_points(plant, x):
    """f, g at states ``x [order, M]`` and t = 0, float64 (``analysis.fg_batch``)."""
    import jax
    import jax.numpy as jnp

    from boundjax.engine.analysis import fg_batch

    pts = np.concatenate([np.asarray(x, float), np.zeros((1, np.shape(x)[1]))]).T
    with jax.enable_x64(True):
        f, g = fg_batch(plant, jnp.asarray(pts))
    return np.asarray(f), np.asarray(g)


def holding_angle(plant, controller, eps: float, hi: float = math.pi / 2, n: int = 20001):
    """The largest y in [0, hi) at which the law can still hold the plant at rest there
    (every derivative of y zero): g(y) (|u|max - eps) >= |f(y)|, |u|max = (alpha c_0 y +
    K) / g_low (s = c_0 e at rest, c_0 = beta for order 2; sigma ~ 1). Beyond it f wins
    whatever the law does (the cart-pole: gravity beats the cart's force)."""
    th = np.linspace(0.0, hi, n)[:-1]
    x = np.zeros((plant.order, th.size))
    x[0] = th
    f, g = _fg_points(plant, x)
    c = controller
    slope = _rest_surface_gain(c)
    u_max = (float(c.alpha) * slope * th + float(c.lumped_gain())) / float(c.g_low)
    ok = g * (u_max - eps) >= np.abs(f)
    bad = np.flatnonzero(~ok)
    return float(th[bad[0] - 1]) if bad.size and bad[0] > 0 else (0.0 if bad.size else hi)


def _states(order: int, X, Y, axes=(0, 1), base=None) -> list:
    """The state components (each of X's shape) where components ``axes`` are (X, Y) and
    the others ``base`` (default 0)."""
    X, Y = np.asarray(X, float), np.asarray(Y, float)
    base = np.zeros(order) if base is None else np.asarray(base, float)
    state = [np.full_like(X, b) for b in base]
    state[axes[0]], state[axes[1]] = X, Y
    return state


def _fg_grid(plant, X, Y, axes=(0, 1), base=None):
    """f, g at the states of ``_states``, t = 0, float64."""
    state = _states(plant.order, X, Y, axes, base)
    f, g = _fg_points(plant, np.stack([x.ravel() for x in state]))
    shape = np.shape(X)
    return f.reshape(shape), g.reshape(shape)


def assumption_masks(plant, controller, sig: SignalBounds, X, Y, axes=(0, 1), base=None) -> dict:
    """Where, pointwise over the states whose components ``axes`` are (X, Y) (the others at
    ``base``, default 0; for the cart-pole (theta, theta')) at t = 0, the assumptions behind
    the theorem hold for a bound controller (label -> bool mask of X's shape):

        g >= g_low                  Assumption 2.6 (lower half)
        |f| <= fbar, |y^(k)| <= nu_k  Assumptions 2.5, 2.7 (where the controller states them)
        K covers                    ``theorem_gain`` with |f|, g, |y^(k)| of the point and
                                    the true signal bounds ``sig`` is <= the law's K: the
                                    pointwise inequality the proof needs; for a lumped gain
                                    it is the whole of the assumption on f, nu, delta, eps
        authority                   g (|u|max - eps) >= |f|, |u|max = (alpha|s| + K)/g_low
                                    with s the surface at the point: necessary to recover

    Example:
        >>> import jax; jax.config.update("jax_enable_x64", True)
        >>> from boundjax.engine import examples
        >>> scn, _ = examples.example2("tanh", n_steps=10)
        >>> sig = signal_bounds(scn.reference, scn.disturbance)
        >>> m = assumption_masks(scn.plant, scn.controller, sig, np.array([0.0, 1.4]),
        ...                      np.zeros(2))
        >>> list(m), m["g >= g_low"].tolist()
        (['g >= g_low', 'K covers', 'authority'], [True, False])
    """
    from boundjax.engine.plants import inputs, state_names

    c = controller
    if inputs(plant) > 1:
        return _mimo_masks(plant, c, sig, X, Y, axes, base)
    n = plant.order
    f, g = _fg_grid(plant, X, Y, axes, base)
    state = _states(n, X, Y, axes, base)
    g_low, alpha = float(c.g_low), float(c.alpha)
    masks = {"g >= g_low": g >= g_low}
    if not math.isnan(float(c.fbar)):
        masks["|f| <= fbar"] = np.abs(f) <= float(c.fbar)
    stated = c.bounds()
    names = state_names(plant)
    for k in range(1, n):
        key = "nu" if k == 1 else f"nu{k}"
        if not math.isnan(float(np.asarray(stated[key], float))):
            masks[f"|{names[k]}| <= {key}"] = np.abs(state[k]) <= float(stated[key])
    K = float(c.lumped_gain())
    nus = tuple(np.abs(state[k]) for k in range(1, n)) if n > 1 else (np.abs(np.asarray(Y)),)
    masks["K covers"] = theorem_gain(c, sig, fbar=np.abs(f), gbar=g, nu=nus) <= K
    if n == 1:
        s = state[0]
    elif n == 2 and c.coefficients is None:
        s = state[1] + float(c.beta) * state[0]
    else:
        coef = _surface(c)
        s = state[n - 1] + sum(coef[i] * state[i] for i in range(n - 1))
    u_max = (alpha * np.abs(s) + K) / g_low
    masks["authority"] = g * (u_max - sig.eps) >= np.abs(f)
    return masks


def _mimo_masks(plant, c, sig: SignalBounds, X, Y, axes, base) -> dict:
    """``assumption_masks`` of an m-input plant under the unit-vector law (norms) or the
    componentwise law (its entries' bounds, as ratios)."""
    import jax
    import jax.numpy as jnp

    from boundjax.engine.plants import f_and_g, inputs, state_names

    m, n = inputs(plant), plant.order
    state = _states(n * m, X, Y, axes, base)
    pts = np.stack([x.ravel() for x in state], axis=-1)
    with jax.enable_x64(True):
        F, G = jax.vmap(lambda x: f_and_g(plant, x, 0.0))(jnp.asarray(pts))
        Fs = tuple(F[:, i] for i in range(m))
        Gs = tuple(tuple(G[:, i, j] for j in range(m)) for i in range(m))
        measures = [np.asarray(v).reshape(np.shape(X)) for v in c.plant_measures(Fs, Gs)]
    levels = [np.asarray(c.measure(tuple(state[k * m + i] for i in range(m)))) for k in range(n)]
    names = state_names(plant)
    if c.law == "componentwise":
        return {"G_ii >= g_low_i": measures[4] >= 1.0}
    f, low, high = c.plant_values(measures[:3])
    nus = tuple(np.asarray(c.norm_of(levels[k])) for k in range(1, n))
    masks = {"lambda_min(sym G) >= g_low": low >= float(c.g_low)}
    if not math.isnan(float(c.fbar)):
        masks["||F|| <= fbar"] = f <= float(c.fbar)
    stated = c.bounds()
    for k in range(1, n):
        key = "nu" if k == 1 else f"nu{k}"
        if not math.isnan(float(np.asarray(stated[key], float))):
            label = ", ".join(names[k * m : (k + 1) * m])
            masks[f"||({label})|| <= {key}"] = nus[k - 1] <= float(stated[key])
    K = float(c.lumped_gain())
    masks["K covers"] = theorem_gain(c, sig, fbar=f, gbar=high, nu=nus) <= K
    surfaces = [sum(cf * state[k * m + i] for k, cf in enumerate((*_surface(c), 1.0)))
                for i in range(m)]  # fmt: skip
    s_norm = np.sqrt(sum(si * si for si in surfaces))
    u_max = (float(c.alpha) * s_norm + K) / float(c.g_low)
    masks["authority"] = low * u_max - high * sig.eps >= f
    return masks


def _surface(controller) -> tuple:
    """c_0..c_{n-2} of a bound controller, as floats."""
    c = controller
    if c.coefficients is not None:
        return tuple(np.asarray(c.coefficients, float).ravel())
    return default_surface(c.order, float(c.beta))


def g_low_angle(plant, g_low: float, hi: float = math.pi / 2, tol: float = 1e-6) -> float:
    """The largest |theta| < ``hi`` with g(theta, .) >= ``g_low`` at theta' = 0, t = 0: where
    Assumption 2.6 ends along the angle (``analysis.largest_box``; cached per plant).

    Example:
        >>> from boundjax.engine.plants import CartPole
        >>> round(g_low_angle(CartPole(), 0.375), 4)
        1.2937
    """
    try:
        return _g_low_angle_cached(plant, float(g_low), float(hi), float(tol))
    except TypeError:  # a plant with array leaves is not hashable
        return _g_low_angle(plant, float(g_low), float(hi), float(tol))


def _g_low_angle(plant, g_low: float, hi: float, tol: float) -> float:
    from boundjax.engine.analysis import largest_box

    box = [(-hi, hi)] + [(0.0, 0.0)] * (plant.order - 1)
    return largest_box(plant, box, g_low=g_low, axis=0, tol=tol).box[0][1]


_g_low_angle_cached = functools.lru_cache(maxsize=64)(_g_low_angle)
