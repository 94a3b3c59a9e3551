"""Two real arrays carried as one complex array, for XLA:CPU.

XLA:CPU fuses no multi-output loops by default: every array a loop body produces is
written by its own fused loop, one pass over memory each, re-reading whatever inputs it
shares with its siblings (its multi-output fusion pass, switched on, did not help: see
the README's Performance). Two quantities that are always updated together (a running
maximum of |f| and of |x2|, two sums) cost one pass when they are the real and imaginary
parts of a complex array. The arithmetic on each part is the real one, bit for bit:
``+`` and ``where`` act on both parts alike, ``maximum`` here takes each part's own
(complex numbers have no order). Reference workload, float64, assumption extremes at the
RK4 stages: 1.2-1.4x the trajectory-steps per second of four real running maxima. Not
everywhere: the whole metric accumulator as ten pairs made sweeps 5-25 % faster (0-5 %
once RK4's stages carried f and g) but the tuning job's forward-mode gradient 1.3-1.7x
slower, so only its plant extremes, which the stage loop carries, are pairs. The maxima
of magnitudes, paired or not, take ``magnitude_maximum``: one integer maximum of the bits.

Example:
    >>> import jax.numpy as jnp
    >>> z = maximum(pack(jnp.array(1.0), jnp.array(5.0)), pack(jnp.array(3.0), jnp.array(2.0)))
    >>> [float(v) for v in unpack(z)]
    [3.0, 5.0]
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def pack(a, b):
    """The pair (a, b) as ``a + i b`` (same precision: float32 -> complex64)."""
    return jax.lax.complex(a, b)


def unpack(z):
    """``(real, imaginary)`` of a pair."""
    return jnp.real(z), jnp.imag(z)


def maximum(x, y):
    """Elementwise maximum; of a pair, each part's own (NaN propagates, as jnp.maximum)."""
    if not jnp.iscomplexobj(x):
        return jnp.maximum(x, y)
    return pack(jnp.maximum(x.real, y.real), jnp.maximum(x.imag, y.imag))


def magnitude_maximum(x, y):
    """``maximum`` of magnitudes: values that are >= +0 (``|v|``, which clears the sign of
    a NaN too) or -inf ("nothing seen"), as one integer maximum of their bits. The result
    is ``maximum``'s: such a float's bits order as its value, -inf's (the sign bit set)
    lie below every other's and a positive NaN's above +inf's, so NaN propagates. Where
    jnp.maximum costs LLVM four instructions (a max, a NaN compare, a masked move, a sign
    fix-up), this is one (reference workload: 1.03-1.07x the trajectory-steps per second
    in float32, 1.05x in float64; README, "Performance"). It orders subnormals, which
    XLA:CPU's float maximum takes for zero."""
    if jnp.iscomplexobj(x):
        return pack(magnitude_maximum(x.real, y.real), magnitude_maximum(x.imag, y.imag))
    return _bits_maximum(x, y)


@jax.custom_jvp
def _bits_maximum(x, y):
    bits = jnp.dtype(f"int{jnp.dtype(x.dtype).itemsize * 8}")
    as_int = lambda v: jax.lax.bitcast_convert_type(v, bits)  # noqa: E731
    return jax.lax.bitcast_convert_type(jnp.maximum(as_int(x), as_int(y)), x.dtype)


@_bits_maximum.defjvp
def _bits_maximum_jvp(primals, tangents):
    # jnp.maximum's derivative (the larger operand's tangent, the mean at a tie): the tuning
    # job differentiates the peak |u|, which the bits alone would give a zero tangent
    return _bits_maximum(*primals), jax.jvp(jnp.maximum, primals, tangents)[1]
