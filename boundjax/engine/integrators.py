"""Fixed-step integrators on pytree states: ``rhs(z, t) -> z'`` with z any pytree.

RK4 runs its stages as an inner ``lax.scan`` rather than written out: XLA:CPU's fusion
otherwise duplicates every stage's sin/cos into each consumer (24 range reductions per
sample in the optimized HLO of the reference workload, where 9 are needed), while a loop
boundary makes each stage's values materialise once. The arithmetic is the textbook
scheme's (a_i h with a_i in {0, 1/2, 1}, the weights 1, 2, 2, 1 summed left to right), so
results are bit for bit those of the written-out expression.

A caller that already holds the first slope ``k1 = rhs(z, t0)`` (the rollout evaluates
f and g at the sample for its metrics anyway) passes it, and it is not evaluated again.

``rk4_step_carried`` is the sampled rollout's RK4: the slope split into what every slope
at a point needs (f and g: one sin/cos of theta) and the rest, the first carried from
stage to stage and on to the next step, and the right-hand side's signal of time (d(t)
with u held) passed in once per distinct stage time: RK4's second and third stages
share t + h/2 and its fourth is the next sample's t + h, so d costs two evaluations per
step instead of four (each a range-reduced sine).

A caller that wants to see what the plant sees at every stage passes ``observed``, a
pytree of running maxima (start from -inf, or from what the caller saw at t0); ``rhs``
then returns ``(z', obs)`` and the step returns ``(z_next, elementwise max of observed
and every stage's obs)`` (negate a value to track its minimum; a pair of maxima,
``engine.pairs``, is two leaves; ``maximum`` replaces the leafwise maximum, as the
rollout's magnitudes do). The rollout's assumption flags use it: a bound must hold where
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


def _maximum(seen, obs, maximum):
    with jax.named_scope("observed"):
        return jax.tree.map(pairs.maximum, seen, obs) if maximum is None else maximum(seen, obs)


def euler_step(rhs, z, t, h, k1=None, observed=None, maximum=None):
    """Forward Euler: first order. ``k1``: ``rhs(z, t)`` if the caller has it."""
    if k1 is None:
        k1 = rhs(z, t)
        if observed is not None:
            k1, obs = k1
            observed = _maximum(observed, obs, maximum)
    z1 = _axpy(z, h, k1)
    return z1 if observed is None else (z1, observed)


def rk4_step(rhs, z, t, h, k1=None, observed=None, maximum=None):
    """Classical Runge-Kutta, fourth order. ``k1``: ``rhs(z, t)`` if the caller has it.

    The stages run as a ``lax.scan`` over (a_i, b_i): stage i takes the slope at
    ``z + a_i h k_{i-1}``, ``t + a_i h`` and adds ``b_i k_i`` to the increment.
    """
    dtype = jnp.result_type(t)
    if k1 is None:  # all four stages in the loop; a_1 = 0 gives z and t exactly
        zero = jax.tree.map(jnp.zeros_like, z)
        carry0, ab = (zero, zero), jnp.asarray([RK4_A, RK4_B], dtype).T
    else:
        carry0, ab = (k1, k1), jnp.asarray([RK4_A[1:], RK4_B[1:]], dtype).T

    def stage(carry, ab_i):
        k_prev, acc, seen = carry
        ah = ab_i[0] * h
        k = rhs(_axpy(z, ah, k_prev), t + ah)
        if seen is not None:
            k, obs = k
            seen = _maximum(seen, obs, maximum)
        return (k, jax.tree.map(lambda s, ki: s + ab_i[1] * ki, acc, k), seen), None

    (_, incr, seen), _ = jax.lax.scan(stage, (*carry0, observed), ab)
    z1 = _axpy(z, h, jax.tree.map(lambda s: s / 6, incr))
    return z1 if observed is None else (z1, seen)


def rk4_step_carried(
    slope, prepare, z, t, h, k1, inputs, observed=None, maximum=None, unrolled=False
):
    """RK4 whose stages share the plant's costly values through the stage loop's carry.

    ``prepare(z, t) -> p`` evaluates what every slope at (z, t) needs (the rollout: f and
    g, one sin/cos of theta, as a pair); ``slope(z, p, w) -> k`` (with ``observed``:
    ``(k, obs)``) finishes the slope from it. Each stage prepares the next stage's p at the
    end and carries it: XLA:CPU materialises a loop-carried value once, where two
    consumers in one body (the slope and the stage's extremes) would each re-compute the
    sin/cos (it duplicates cheap producers into every consumer). The last stage prepares
    p at (z1, t + h): the next step's, from which the caller takes that step's k1. The
    arithmetic is ``rk4_step``'s (to an ulp where the compiler contracts a multiply-add
    into an FMA in one loop and not in the other).

    Args:
        k1: ``slope`` at (z, t), computed by the caller from the p it holds.
        inputs: ``(w_half, w_end)``, the time signal at t + h/2 (stages 2 and 3) and at
            t + h (stage 4); each stage selects its own, nothing is stacked per step.
        observed: running maxima of ``slope``'s obs, or None.
        maximum: ``maximum(seen, obs)`` of two such pytrees (default: ``pairs.maximum``
            leaf by leaf).
        unrolled: the three stages as straight-line code, not a loop (same arithmetic):
            XLA then fuses across stages and drops each stage's select between its next
            point and the step's end, and each stage point's sin/cos stay one (counted by
            ``python benchmarks/step_ops.py``). 1.19-1.25x the trajectory-steps/s on the
            order-3 motor and the order-4 flexible-joint arm, 1.04-1.05x on the two-link
            arm (8192 rows x 300 steps, one pinned core, alternating calls).

    Returns:
        ``(z1, seen, p1)``: the state at t + h, the maxima (None without ``observed``)
        and ``prepare(z1, t + h)``.
    """
    dtype = jnp.result_type(t)
    w_half, w_end = inputs
    z2 = _axpy(z, RK4_A[1] * h, k1)
    p2 = prepare(z2, t + RK4_A[1] * h)
    # Per stage i = 2, 3, 4: its weight b_i and the offset of the point it prepares.
    b, a_next = jnp.asarray(RK4_B[1:], dtype), jnp.asarray((*RK4_A[2:], 1.0), dtype)
    last = jnp.asarray([False, False, True])

    def stage(carry, xs):
        zi, pi, acc, seen = carry
        b_i, a_i, last_i = xs
        k = slope(zi, pi, jax.tree.map(lambda e, m: jnp.where(last_i, e, m), w_end, w_half))
        if seen is not None:
            k, obs = k
            seen = _maximum(seen, obs, maximum)
        acc = jax.tree.map(lambda s, ki: s + b_i * ki, acc, k)
        ah = a_i * h
        end = _axpy(z, h, jax.tree.map(lambda s: s / 6, acc))
        nxt = jax.tree.map(lambda e, m: jnp.where(last_i, e, m), end, _axpy(z, ah, k))
        return (nxt, prepare(nxt, t + ah), acc, seen), None

    carry, xs = (z2, p2, k1, observed), (b, a_next, last)
    (z1, p1, _, seen), _ = jax.lax.scan(stage, carry, xs, unroll=3 if unrolled else 1)
    return z1, seen, p1


def integrate(rhs, z, t0, h, n: int, method: str, k1=None, observed=None, maximum=None):
    """``n`` steps of size ``h`` from ``t0`` (``n`` and ``method`` are structure).

    Args:
        rhs: ``rhs(z, t) -> z'`` on the state pytree.
        z: the state (one trajectory: e.g. a tuple of scalars, or ``[order]``).
        t0, h: scalar start time and step.
        k1: ``rhs(z, t0)`` when the caller already has it (not evaluated again).
        observed: running maxima of what ``rhs`` observes (see the module doc), or None.
        maximum: ``maximum(observed, obs)`` of two such pytrees (default: ``pairs.maximum``
            leaf by leaf; the rollout's magnitudes take ``pairs.magnitude_maximum``).

    Returns:
        The state after ``n`` steps, same structure as ``z``; with ``observed``, the pair
        ``(state, maxima over every stage evaluated)``.
    """
    step = {"euler": euler_step, "rk4": rk4_step}[method]
    out = step(rhs, z, t0, h, k1, observed, maximum)
    if n == 1:
        return out
    if observed is None:
        return jax.lax.fori_loop(1, n, lambda i, zi: step(rhs, zi, t0 + i * h, h), out)

    def next_step(i, c):
        return step(rhs, c[0], t0 + i * h, h, None, c[1], maximum)

    return jax.lax.fori_loop(1, n, next_step, out)
