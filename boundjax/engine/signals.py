"""Scalar signals of time: references x_d(t), input disturbances d(t), sensor noise d_n(t).

All three are the same kind of object, a pytree whose numbers are traced and whose
``__call__(t)`` maps a scalar time to a scalar. Derivatives of a reference come from
autodiff (``derivatives``), never from hand-written formulas.

Example:
    >>> from boundjax.engine.signals import Sines, derivatives
    >>> xd = Sines(amplitude=0.1, omega=1.0)        # x_d = 0.1 sin t   (Example 2)
    >>> [round(float(v), 6) for v in derivatives(xd, 0.0)]
    [0.0, 0.1, -0.0]
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

import jax
import jax.numpy as jnp

from boundjax.engine import fastmath
from boundjax.engine.pytree import pytree_dataclass, static
from boundjax.engine.ranges import ANY, Range


@pytree_dataclass
class Sines:
    """offset + sum_k amplitude_k sin(omega_k t + phase_k).

    Fields are scalars or arrays ``[K]`` (a sum of K sines). ``Sines(0.0)`` is zero;
    the paper's d = cos t is ``Sines(1.0, 1.0, pi/2)``.
    """

    amplitude: Any = 0.0
    omega: Any = 1.0
    phase: Any = 0.0
    offset: Any = 0.0

    RANGES: ClassVar[dict[str, Range]] = {
        "amplitude": ANY,
        "omega": ANY,
        "phase": ANY,
        "offset": ANY,
    }

    def __call__(self, t):
        terms = jnp.asarray(self.amplitude) * fastmath.sin(
            jnp.asarray(self.omega) * t + jnp.asarray(self.phase)
        )
        return self.offset + jnp.sum(terms)

    def _pair(self, t, shift):
        """(x(t), x(t + dt)) from one sin/cos per sine, ``shift`` = (cos omega dt, sin
        omega dt): sin(theta + omega dt) = sin theta cos omega dt + cos theta sin omega dt."""
        a = jnp.asarray(self.amplitude)
        s, c = fastmath.sincos(jnp.asarray(self.omega) * t + jnp.asarray(self.phase))
        cos_w, sin_w = shift
        return self.offset + jnp.sum(a * s), self.offset + jnp.sum(a * (s * cos_w + c * sin_w))


@pytree_dataclass
class ChannelSines(Sines):
    """One sum of sines per channel of an m-input plant: ``__call__(t)`` is ``[m]``.

    Fields are ``[m]`` (one sine per channel) or ``[K, m]`` (K sines per channel, the
    channel on the last axis, as ``scenario.x0``'s components are); ``offset`` is ``[m]``.
    """

    def __call__(self, t):
        return jnp.stack([self.channel(i)(t) for i in range(jnp.shape(self.offset)[-1])])

    def channel(self, i: int) -> Sines:
        """Channel i's sines as one ``Sines`` (a rollout takes them apart before its loop:
        batched, each channel's fields are then contiguous ``[N]`` columns, not every m-th
        entry of an ``[N, m]`` array)."""
        pick = lambda a: jnp.asarray(a)[..., i]  # noqa: E731
        return Sines(pick(self.amplitude), pick(self.omega), pick(self.phase), pick(self.offset))


def stepped(signal: Callable, dt) -> Callable:
    """``at(t) -> (x(t), x(t + dt))``. A ``Sines`` (not a ``ChannelSines``: take its
    channels) gives both from one sin/cos per sine; the sin/cos of omega dt are computed
    here, so call this before a loop over t, not in its body. Any other signal is
    evaluated twice."""
    if type(signal) is Sines:
        shift = fastmath.sincos(jnp.asarray(signal.omega) * dt)[::-1]
        return lambda t: signal._pair(t, shift)
    return lambda t: (signal(t), signal(t + dt))


def constant(value: Any) -> Sines:
    """The constant signal ``value``."""
    return Sines(amplitude=0.0, offset=value)


@pytree_dataclass
class Sum:
    """The sum of a tuple of signals."""

    terms: tuple

    def __call__(self, t):
        return sum(term(t) for term in self.terms)


@pytree_dataclass
class Custom:
    """Any JAX function ``fn(t, params) -> scalar``; ``params`` is a traced pytree.

    ``fn`` is structure: pass the same function object each time (a module-level
    function, not a fresh lambda) or every call compiles anew.
    """

    params: Any
    fn: Callable = static()

    def __call__(self, t):
        return self.fn(t, self.params)


def derivatives(signal: Callable, t, n: int = 2) -> tuple:
    """(x_d, x_d', ..., x_d^(n)) at scalar time t, by nested forward-mode autodiff
    (``n >= 2``: the paper's three values at the least)."""
    t = jnp.asarray(t)
    t = t.astype(jnp.result_type(t.dtype, float))  # keep float32 time in float32 runs
    one = jnp.ones_like(t)

    def value_and_rate(tt):
        return jax.jvp(signal, (tt,), (one,))

    if n <= 2:
        (xd, xd1), (_, xd2) = jax.jvp(value_and_rate, (t,), (one,))
        return xd, xd1, xd2

    def up_to(k):  # tt -> (x_d, ..., x_d^(k))
        if k == 1:
            return lambda tt: value_and_rate(tt)

        def fn(tt):
            values, rates = jax.jvp(up_to(k - 1), (tt,), (one,))
            return (*values, rates[-1])

        return fn

    return tuple(up_to(n)(t))
