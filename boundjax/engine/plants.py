"""Affine plants, written for one trajectory (state ``x: [order]``).

    order 1:  x'  = f(x, t) + g(x, t) (u + d(t))                      eq. (1)
    order 2:  x1' = x2,  x2' = f(x, t) + g(x, t) (u + d(t))            eq. (14)
    order n:  x = [y, y', ..., y^(n-1)],  y^(n) = f(x, t) + g(x, t) (u + d(t))

A plant exposes ``order``, ``f(x, t)`` and ``g(x, t)`` (optionally ``fg`` sharing work
between them, ``STATES``, ``UNITS``, ``INPUT_UNITS`` and ``PARAM_UNITS`` for reports);
``dynamics`` builds x' from them. The simulator evaluates the true f and g; the
bounds-based controller never does. ``plant_class`` makes a user's frozen dataclass a
plant (a pytree whose numeric fields are traced).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, ClassVar

import jax
import jax.numpy as jnp

from boundjax.engine import fastmath
from boundjax.engine.pytree import pytree_dataclass, static
from boundjax.engine.ranges import ANY, POSITIVE, Range


def f_and_g(plant, x, t):
    """``(f(x, t), g(x, t))``, from ``plant.fg`` where the plant shares work between them
    (the cart-pole's sin/cos and denominator), else from ``f`` and ``g``."""
    fg = getattr(plant, "fg", None)
    return fg(x, t) if fg is not None else (plant.f(x, t), plant.g(x, t))


def state_rate(plant, x, f, g, v):
    """x' from f, g already evaluated at x and ``v = u + d(t)``; ``x: [order]``."""
    xdot_last = f + g * v
    return jnp.stack([*(x[i] for i in range(1, plant.order)), xdot_last])


def dynamics(plant, x, t, v):
    """x' for input-plus-disturbance ``v = u + d(t)``; ``x: [order]``."""
    return state_rate(plant, x, *f_and_g(plant, x, t), v)


@pytree_dataclass
class FirstOrderExample:
    """Example 1, eqs. (23)-(24), with its constants as parameters (so sweeps can perturb
    them): f = f0 + f1 sin^2 x + f2 / (1 + cos^2 t), g = g0 / (1 + sin^2 t). The paper's
    values f0 = f1 = f2 = 1, g0 = 2 give |f| <= 3, 1 <= g <= 2."""

    f0: Any = 1.0
    f1: Any = 1.0
    f2: Any = 1.0
    g0: Any = 2.0

    order: ClassVar[int] = 1
    RANGES: ClassVar[dict[str, Range]] = {"f0": ANY, "f1": ANY, "f2": ANY, "g0": POSITIVE}
    STATES: ClassVar[tuple] = ("x",)

    def f(self, x, t):
        return (
            self.f0
            + self.f1 * fastmath.state_sincos(x[0])[0] ** 2
            + self.f2 / (1.0 + fastmath.cos(t) ** 2)
        )  # (23)

    def g(self, x, t):
        return self.g0 / (1.0 + fastmath.sin(t) ** 2)  # (24)


@pytree_dataclass
class CartPole:
    """Inverted pendulum on a cart, eq. (28); x = [theta, theta'] (rad, rad/s).

    mc: cart mass (kg), m: pole mass (kg), l: half pole length (m), a: gravity (m/s^2).
    """

    mc: Any = 1.0
    m: Any = 0.1
    l: Any = 0.5  # noqa: E741  (the paper's symbol)
    a: Any = 9.8

    order: ClassVar[int] = 2
    RANGES: ClassVar[dict[str, Range]] = {
        "mc": POSITIVE,
        "m": Range(0.0),
        "l": POSITIVE,
        "a": ANY,
    }
    STATES: ClassVar[tuple] = ("theta", "theta'")
    UNITS: ClassVar[tuple] = ("rad", "rad/s")
    INPUT_UNITS: ClassVar[tuple] = ("N",)
    PARAM_UNITS: ClassVar[dict] = {"mc": "kg", "m": "kg", "l": "m", "a": "m/s^2"}

    def fg(self, x, t):
        """(f, g) from one sin/cos of theta (``fg_of``)."""
        s, c = fastmath.state_sincos(x[0])
        return self.fg_of(s, c, x[1])

    def fg_of(self, sin_theta, cos_theta, omega):
        """(f, g) from sin and cos of theta and theta': one division per trajectory, 1/den,
        shared by f and g, and 1/(mc + m) once (one number where the plant is not swept;
        float64 reference workload: 73-77 against 67-73 M trajectory-steps/s dividing apart)."""
        s, c = sin_theta, cos_theta
        imt = 1.0 / (self.mc + self.m)
        inv = 1.0 / (self.l * (4.0 / 3.0 - self.m * c**2 * imt))
        num = self.a * s - self.m * self.l * omega**2 * c * s * imt
        return num * inv, c * imt * inv

    def f(self, x, t):
        return self.fg(x, t)[0]

    def g(self, x, t):
        return self.fg(x, t)[1]


@pytree_dataclass
class AffinePlant:
    """A plant from user functions ``f(x, t, params)`` and ``g(x, t, params)`` of any
    order (a plant class, ``plant_class``, is the other way to bring one).

    Example:
        >>> import jax.numpy as jnp
        >>> def f(x, t, p): return -p["a"] * x[0]
        >>> def g(x, t, p): return p["b"] + 0.0 * t
        >>> plant = AffinePlant({"a": 1.0, "b": 2.0}, f, g, order=1)
        >>> float(dynamics(plant, jnp.array([1.0]), 0.0, 0.5)[0])
        0.0
    """

    params: Any
    f_fn: Callable = static()
    g_fn: Callable = static()
    order: int = static(1)

    def __post_init__(self):
        if not (isinstance(self.order, int) and self.order >= 1):
            raise ValueError(f"AffinePlant.order = {self.order!r} is invalid; accepted: >= 1")

    def f(self, x, t):
        return self.f_fn(x, t, self.params)

    def g(self, x, t):
        return self.g_fn(x, t, self.params)


# --- a plant's description: names and units for reports ----------------------------------


def _prime(name: str, k: int) -> str:
    return name + "'" * k if k < 4 else f"{name}^({k})"


def inputs(plant) -> int:
    """The number of inputs m of a plant (``inputs``; 1 where it states none)."""
    return int(getattr(plant, "inputs", 1))


def state_names(plant) -> tuple:
    """One name per state component: ``STATES``, or y, y', y'', ... (m inputs: y1, y2,
    ..., y1', y2', ..., stacked by derivative)."""
    given = getattr(plant, "STATES", None)
    if given:
        return tuple(given)
    m = inputs(plant)
    if m == 1:
        return tuple(_prime("y", k) for k in range(plant.order))
    return tuple(_prime(f"y{i + 1}", k) for k in range(plant.order) for i in range(m))


def state_units(plant) -> tuple:
    """One unit per state component: ``UNITS``, or "" each."""
    given = getattr(plant, "UNITS", None)
    return tuple(given) if given else ("",) * (plant.order * inputs(plant))


def input_unit(plant) -> str:
    """The unit of u (and so of d): ``INPUT_UNITS[0]``, or ""."""
    return (tuple(getattr(plant, "INPUT_UNITS", ())) or ("",))[0]


def param_units(plant) -> dict:
    """Parameter name -> unit: ``PARAM_UNITS``, or {}."""
    return dict(getattr(plant, "PARAM_UNITS", {}))


def plant_class(cls: type) -> type:
    """A user's plant class made a plant: a frozen dataclass (plain ``dataclasses`` is
    enough) with a class attribute ``order`` and methods ``f(self, x, t)``, ``g(self, x, t)``;
    its fields are the parameters (traced). Registers it as a pytree (once) and returns it.

    Example:
        >>> import dataclasses
        >>> @plant_class
        ... @dataclasses.dataclass(frozen=True)
        ... class Duffing:
        ...     a: float = 1.0
        ...     order = 2
        ...     def f(self, x, t): return -self.a * x[0] ** 3
        ...     def g(self, x, t): return 1.0 + 0.0 * x[0]
        >>> float(dynamics(Duffing(), jnp.array([1.0, 0.0]), 0.0, 0.0)[1])
        -1.0
    """
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise TypeError(f"{cls!r} is not a dataclass; accepted: a frozen dataclass")
    if not cls.__dataclass_params__.frozen:
        raise TypeError(f"{cls.__name__} is not frozen; accepted: @dataclass(frozen=True)")
    if getattr(cls, "_boundjax_plant", False) is cls:
        return cls
    fields = dataclasses.fields(cls)
    meta = [f.name for f in fields if f.metadata.get("static", False)]
    data = [f.name for f in fields if not f.metadata.get("static", False)]
    try:
        jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)
    except ValueError:  # registered already (by the user, or an earlier call)
        pass
    cls._boundjax_plant = cls
    return cls
