"""Digests of the compiled single-input programs, to compare two checkouts.

    python benchmarks/programs.py                       # one line: program -> digest

The optimized HLO of ``rollout_batch`` for the paper's examples (Example 2 in float64 and
float32, Example 1 in float64; tanh, 200 steps, 256 rows), with the debug information
(source files, lines, function names, stack frames) removed: equal digests in two
checkouts mean XLA compiled the same program, so the same bits and the same speed.
Run it in each checkout (``PYTHONPATH=<checkout>``) and compare the lines.
"""

from __future__ import annotations

import dataclasses
import hashlib
import re

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from boundjax.engine import examples  # noqa: E402
from boundjax.engine.simulate import rollout_batch  # noqa: E402

DEBUG = re.compile(r"^\d+ (\"|\{).*$\n?", re.M)  # the tables of files, functions, frames


def digest(name: str, dtype: str, rows: int = 256) -> str:
    scn, sim = getattr(examples, name)("tanh", n_steps=200)
    sim = dataclasses.replace(sim, dtype=dtype)
    batch = jax.tree.map(
        lambda a: np.broadcast_to(np.asarray(a, float), (rows, *np.shape(a))).copy(), scn
    )
    text = rollout_batch.lower(sim, batch).compile().as_text()
    text = re.sub(r",? metadata=\{[^}]*\}", "", text)
    text = re.sub(r",? ?stack_frame_id=\d+", "", DEBUG.sub("", text))
    text = re.sub(r"^HloModule.*$", "", text, flags=re.M)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


if __name__ == "__main__":
    for name, dtype in (("example2", "float64"), ("example2", "float32"), ("example1", "float64")):
        print(f"{name} {dtype}: {digest(name, dtype)}")
