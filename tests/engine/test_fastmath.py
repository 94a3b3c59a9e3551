"""The polynomial sin/cos against NumPy's libm, and their derivatives."""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from boundjax.engine import fastmath

X = np.concatenate(
    [np.linspace(-20, 20, 20001), np.geomspace(1e-8, 1e5, 2001), -np.geomspace(1e-8, 1e5, 2001)]
    + [[0.0, np.pi / 4, np.pi / 2, np.pi]]
)


# (dtype, tolerance for |x| <= 100, tolerance up to |x| = 1e5); float32 libm: 6.3e-8.
@pytest.mark.parametrize("dtype, tol, tol_far", [("float64", 4e-16, 4e-16),
                                                 ("float32", 1.2e-7, 2e-6)])  # fmt: skip
def test_sin_cos_match_libm(dtype, tol, tol_far):
    x = X.astype(dtype)
    near = np.abs(x) <= 100
    ref = x.astype(np.float64)  # the exact sine of the rounded argument
    for f, exact in ((fastmath.sin, np.sin), (fastmath.cos, np.cos)):
        y = np.asarray(f(jnp.asarray(x)))
        assert y.dtype == np.dtype(dtype)
        err = np.abs(y - exact(ref))
        assert err[near].max() < tol and err.max() < tol_far


def test_non_finite_inputs_give_nan():
    out = np.asarray(fastmath.sin(jnp.array([np.nan, np.inf, -np.inf])))
    assert np.all(np.isnan(out))


def test_derivatives_are_cos_and_minus_sin():
    x = jnp.linspace(-7.0, 7.0, 101)
    d1 = jax.vmap(jax.grad(fastmath.sin))(x)
    d2 = jax.vmap(jax.grad(jax.grad(fastmath.sin)))(x)
    np.testing.assert_allclose(d1, np.cos(x), atol=1e-15)
    np.testing.assert_allclose(d2, -np.sin(x), atol=1e-15)
    np.testing.assert_allclose(jax.vmap(jax.grad(fastmath.cos))(x), -np.sin(x), atol=1e-15)


@pytest.mark.parametrize("fn", [fastmath.sincos, fastmath.state_sincos])
def test_the_jvp_gives_sincos_bit_for_bit_and_nan_where_x_is_not_finite(fn):
    x = jnp.array([-1e4, -7.0, -0.0, 0.3, 2.0, 1e4, np.inf, np.nan])
    (s, c), (ds, dc) = jax.jvp(fn, (x,), (jnp.ones_like(x),))
    want_s, want_c = fastmath.sincos(x)
    np.testing.assert_array_equal(s, want_s)  # state_sincos: divided by an exact 1
    np.testing.assert_array_equal(c, want_c)
    np.testing.assert_array_equal(ds, want_c)
    np.testing.assert_array_equal(dc, -want_s)
    assert np.all(np.isnan(np.asarray(s[-2:])))


# Run in a process configured as the tuning job's (``host_flags(fusion=False)``): the
# multi-output fusion of the sweeps' processes fuses the primal polynomials into the
# tangents' loop anyway, which is one reason the jobs that differentiate keep it off.
_TANGENT_LOOPS = """
import json, os, re, sys
from boundjax.engine import batching
os.environ["XLA_FLAGS"] = batching.host_flags("", None, fusion=False)
import jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
from boundjax.engine import fastmath

def loops(fn):
    def f(x):
        s, c = fn(x)
        return s * x + c

    def jac(x):
        tangents = jnp.arange(3.0)[:, None] * jnp.ones_like(x)[None]
        return jax.vmap(lambda t: jax.jvp(f, (x,), (t,))[1])(tangents)

    hlo = jax.jit(jac).lower(jnp.linspace(0.0, 1.0, 128)).compile().as_text()
    computations = re.split(r"\\n(?=\\S)", hlo)  # a header at column 0, its body indented
    batched = [c for c in computations if "[3,128]" in c.split("\\n")[0].split("->")[-1]]
    assert batched, "no loop over the batch of tangents"
    return [any("round-nearest-even" in c for c in cs) for cs in (batched, computations)]

print(json.dumps({name: loops(getattr(fastmath, name)) for name in sys.argv[1:]}))
"""


def test_a_batch_of_tangents_does_not_recompute_the_state_polynomials():
    """Forward mode with P tangents batched ``[P, N]`` (the tuning job's): XLA:CPU fuses
    cheap producers into each consumer, so with ``sincos`` the tangents' loop evaluates
    the polynomials P times per element (in a loop over the tangents, anywhere: their
    range reduction, ``round-nearest-even``); ``state_sincos`` keeps them out."""
    names = ["sincos", "state_sincos"]
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    proc = subprocess.run(
        [sys.executable, "-c", _TANGENT_LOOPS, *names], capture_output=True, text=True, env=env
    )
    assert proc.returncode == 0, proc.stderr
    found = json.loads(proc.stdout)
    assert found == {"sincos": [True, True], "state_sincos": [False, True]}
