"""Test set-up: float64, strict rank promotion, and a ``slow`` marker (deselected by default)."""

import os

from boundjax.engine import batching  # imports jax, does not start its backend

# XLA:CPU's loop hoisting and LLVM's tail folding, as the CLI sets them: the tests check
# the code that users run
os.environ["XLA_FLAGS"] = batching.with_backend_options(os.environ.get("XLA_FLAGS", ""))

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")

import pytest  # noqa: E402

from boundjax.engine import executables  # noqa: E402


@pytest.fixture(autouse=True)
def _executable_cache_off():
    """The executable cache off after each test: a test that runs the CLI in this process
    turns it on, and a test that patches the engine must run what it patched."""
    yield
    executables.configure(None)
