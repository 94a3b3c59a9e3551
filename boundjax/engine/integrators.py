"""Fixed-step integrators on pytree states: ``rhs(z, t) -> z'`` with z any pytree.

RK4 runs its stages as an inner ``lax.scan`` rather than written out: XLA:CPU's fusion
otherwise duplicates every stage's sin/cos into each consumer (24 range reductions per
sample in the optimized HLO of the reference workload, where 9 are needed), while a loop
boundary makes each stage's values materialise once. The arithmetic is the textbook
scheme's (a_i h with a_i in {0, 1/2, 1}, the weights 1, 2, 2, 1 summed left to right), so
results are bit for bit those of the written-out expression.

A caller that already holds the first slope ``k1 = rhs(z, t0)`` (the rollout evaluates
f and g at the sample for its metrics anyway) passes it, and it is not evaluated again.

A caller whose right-hand side depends on a signal of time alone (the sampled rollout's
d(t) with u held) evaluates it once per distinct stage time and passes the values as
``inputs``, one per stage evaluated: ``rhs(z, t, w)`` then reads them. RK4's second and
third stages share t + h/2 and its fourth is the next sample's t + h, so d costs two
evaluations per step instead of four (each a range-reduced sine).

A caller that wants to see what the plant sees at every stage passes ``observed``, a
pytree of running maxima (start from -inf, or from what the caller saw at t0); ``rhs``
then returns ``(z', obs)`` and the step returns ``(z_next, elementwise max of observed
and every stage's obs)`` (negate a value to track its minimum; a complex leaf is a pair of
maxima, ``engine.pairs``). The rollout's assumption flags use it: a bound must hold where
the integrator evaluates the plant, not only at the samples.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from boundjax.engine import pairs

METHODS = ("euler", "rk4")

# Classical RK4: stage offsets a_i (state z + a_i h k_{i-1}, time t + a_i h), weights b_i.
RK4_A = (0.0, 0.5, 0.5, 1.0)
RK4_B = (1.0, 2.0, 2.0, 1.0)


def _axpy(z, h, dz):
    return jax.tree.map(lambda a, b: a + h * b, z, dz)


def _maximum(seen, obs):
    return jax.tree.map(pairs.maximum, seen, obs)


def _call(rhs, z, t, w):
    return rhs(z, t) if w is None else rhs(z, t, w)


def euler_step(rhs, z, t, h, k1=None, observed=None, inputs=None):
    """Forward Euler: first order. ``k1``: ``rhs(z, t)`` if the caller has it;
    ``inputs``: ``(w,)``, the time signal at t (only read when k1 is not given)."""
    if k1 is None:
        k1 = _call(rhs, z, t, None if inputs is None else inputs[0])
        if observed is not None:
            k1, obs = k1
            observed = _maximum(observed, obs)
    z1 = _axpy(z, h, k1)
    return z1 if observed is None else (z1, observed)


def rk4_step(rhs, z, t, h, k1=None, observed=None, inputs=None):
    """Classical Runge-Kutta, fourth order. ``k1``: ``rhs(z, t)`` if the caller has it.

    The stages run as a ``lax.scan`` over (a_i, b_i): stage i takes the slope at
    ``z + a_i h k_{i-1}``, ``t + a_i h`` and adds ``b_i k_i`` to the increment.
    ``inputs``: the time signal at each stage evaluated here (at t + a_i h: four values,
    three with ``k1``), scanned with (a_i, b_i).
    """
    dtype = jnp.result_type(t)
    if k1 is None:  # all four stages in the loop; a_1 = 0 gives z and t exactly
        zero = jax.tree.map(jnp.zeros_like, z)
        carry0, ab = (zero, zero), jnp.asarray([RK4_A, RK4_B], dtype).T
    else:
        carry0, ab = (k1, k1), jnp.asarray([RK4_A[1:], RK4_B[1:]], dtype).T

    def stage(carry, xs):
        ab_i, w = xs
        k_prev, acc, seen = carry
        ah = ab_i[0] * h
        k = _call(rhs, _axpy(z, ah, k_prev), t + ah, w)
        if seen is not None:
            k, obs = k
            seen = _maximum(seen, obs)
        return (k, jax.tree.map(lambda s, ki: s + ab_i[1] * ki, acc, k), seen), None

    ws = None if inputs is None else jax.tree.map(lambda *w: jnp.stack(w), *inputs)
    (_, incr, seen), _ = jax.lax.scan(stage, (*carry0, observed), (ab, ws))
    z1 = _axpy(z, h, jax.tree.map(lambda s: s / 6, incr))
    return z1 if observed is None else (z1, seen)


def integrate(rhs, z, t0, h, n: int, method: str, k1=None, observed=None, inputs=None):
    """``n`` steps of size ``h`` from ``t0`` (``n`` and ``method`` are structure).

    Args:
        rhs: ``rhs(z, t) -> z'`` on the state pytree.
        z: the state (one trajectory: e.g. a tuple of scalars, or ``[order]``).
        t0, h: scalar start time and step.
        k1: ``rhs(z, t0)`` when the caller already has it (not evaluated again).
        observed: running maxima of what ``rhs`` observes (see the module doc), or None.
        inputs: the time signal at the stages (see ``rk4_step``); only with n == 1.

    Returns:
        The state after ``n`` steps, same structure as ``z``; with ``observed``, the pair
        ``(state, maxima over every stage evaluated)``.
    """
    step = {"euler": euler_step, "rk4": rk4_step}[method]
    if inputs is not None and n != 1:
        raise ValueError("integrate: inputs need n == 1 (one step)")
    out = step(rhs, z, t0, h, k1, observed, inputs)
    if n == 1:
        return out
    if observed is None:
        return jax.lax.fori_loop(1, n, lambda i, zi: step(rhs, zi, t0 + i * h, h), out)
    return jax.lax.fori_loop(1, n, lambda i, c: step(rhs, c[0], t0 + i * h, h, None, c[1]), out)
