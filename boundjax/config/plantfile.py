"""Plants from a user's file: ``[plant] type = "python"``, ``source = "FILE.py:NAME"``.

NAME is a class in FILE.py (a path relative to the spec file): a frozen dataclass whose
numeric fields, each with a default, are the plant's parameters (spec keys of ``[plant]``
and sweepable axes ``plant.FIELD``), with a class attribute ``order`` and methods
``f(self, x, t)`` and ``g(self, x, t)`` written with ``jax.numpy`` for ONE trajectory
(``x: [order]``, scalars out; with ``inputs = m >= 2``, ``x: [order m]`` stacked by
derivative, x[k m + i] = y_i^(k), f ``[m]`` and g ``[m, m]``); optionally ``fg`` sharing
work, ``RANGES``, ``STATES``, ``UNITS``, ``INPUT_UNITS`` and ``PARAM_UNITS``. An example::

    import dataclasses
    import jax.numpy as jnp

    @dataclasses.dataclass(frozen=True)
    class Duffing:
        delta: float = 0.2
        alpha: float = -1.0
        beta: float = 1.0
        order = 2
        STATES = ("y", "y'")

        def f(self, x, t):
            return -self.delta * x[1] - self.alpha * x[0] - self.beta * x[0] ** 3

        def g(self, x, t):
            return 1.0 + 0.0 * x[0]

The file's text travels in the normalised spec (``source_text``), so a Dask worker
builds the same class with no shared filesystem, the digest of a sweep changes with
the file, and the class's module is named by the text's SHA-256 (the executable cache's
key). Every mistake is one ``SpecError`` line naming the file, before anything runs:
a missing file or class, an import error (with its line), no ``f``, ``g`` or ``order``,
a field without a default or with a non-numeric one, f or g of the wrong shape or dtype,
or reading past the state (``x[2]`` of an order-2 plant, which JAX would clamp).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
import sys
import traceback
import types
from pathlib import Path

from boundjax.config import validate as v
from boundjax.engine.controllers import MAX_ORDER
from boundjax.engine.plants import plant_class

MAX_INPUTS = 8  # the widest G a plant from a file declares (inputs = m: G is [m, m])
MODULE_PREFIX = "boundjax.plant_files"  # the executable cache keys package modules only


def split_source(source) -> tuple[str, str]:
    """``"FILE.py:NAME"`` -> (FILE.py, NAME), or a SpecError naming plant.source."""
    if not isinstance(source, str) or source.count(":") < 1:
        v.fail("plant.source", source, "'FILE.py:NAME' (a file relative to the spec, a class)")
    path, _, name = source.rpartition(":")
    if not path.endswith(".py") or not name.isidentifier():
        v.fail("plant.source", source, "'FILE.py:NAME' with NAME a class name")
    return path, name


def read_source(source: str, base: Path | None) -> tuple[Path, str]:
    """The file that ``source`` names (relative to ``base``, the spec's folder) and its
    text."""
    rel, _ = split_source(source)
    path = Path(rel) if base is None else Path(base) / rel
    if not path.is_file():
        v.fail("plant.source", source, f"an existing file ({str(path)!r} does not exist)")
    try:
        return path, path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise v.SpecError(
            f"plant.source: {str(path)!r} cannot be read as UTF-8 text: {err}"
        ) from None


def load(source: str, text: str) -> type:
    """The plant class NAME of ``source`` from the file's ``text``, checked (the same
    class object for the same text and name)."""
    file, name = split_source(source)
    return _load(file, name, text)


@functools.lru_cache(maxsize=32)
def _load(file: str, name: str, text: str) -> type:
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    module = types.ModuleType(f"{MODULE_PREFIX}.p{digest}")
    module.__file__ = file
    try:
        code = compile(text, file, "exec")
        sys.modules[module.__name__] = module  # dataclasses resolve annotations through it
        exec(code, module.__dict__)
    except Exception as err:  # the user's code: any error is theirs, named with its line
        sys.modules.pop(module.__name__, None)
        raise v.SpecError(f"plant.source: {file} does not import: {_where(err, file)}") from None
    cls = module.__dict__.get(name)
    if not isinstance(cls, type):
        found = sorted(k for k, c in module.__dict__.items() if isinstance(c, type))
        v.fail("plant.source", f"{file}:{name}", f"a class NAME defined in {file} ({found})")
    where = f"plant.source {file}:{name}"
    _check_class(cls, where)
    cls = plant_class(cls)
    _check_functions(cls(), where, file)
    return cls


def _where(err: BaseException, file: str) -> str:
    """``ErrorType: message (line N)`` of an exception raised by the user's file."""
    line = getattr(err, "lineno", None)
    for frame in reversed(traceback.extract_tb(err.__traceback__)):
        if frame.filename == file:
            line = frame.lineno
            break
    text = f"{type(err).__name__}: {err}"
    return f"{text} (line {line})" if line else text


def _check_class(cls: type, where: str) -> None:
    if not dataclasses.is_dataclass(cls) or not cls.__dataclass_params__.frozen:
        v.fail(where, cls.__name__, "a frozen dataclass (@dataclasses.dataclass(frozen=True))")
    order = getattr(cls, "order", None)
    if not (isinstance(order, int) and not isinstance(order, bool) and 1 <= order <= MAX_ORDER):
        v.fail(f"{where}.order", order, f"a class attribute order = 1..{MAX_ORDER}")
    m = getattr(cls, "inputs", 1)
    if not (isinstance(m, int) and not isinstance(m, bool) and 1 <= m <= MAX_INPUTS):
        v.fail(f"{where}.inputs", m, f"a class attribute inputs = 1..{MAX_INPUTS} (default 1)")
    for method in ("f", "g"):
        if not callable(getattr(cls, method, None)):
            v.fail(where, cls.__name__, f"a method {method}(self, x, t)")
    for f in dataclasses.fields(cls):
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            v.fail(f"{where}.{f.name}", None, "a default value (every field is a parameter)")
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        if isinstance(default, bool) or not isinstance(default, (int, float)):
            v.fail(f"{where}.{f.name}", default, "a number (a plant's parameter)")
        if not math.isfinite(default):
            v.fail(f"{where}.{f.name}", default, "a finite number")
    for attr in ("STATES", "UNITS"):
        names = getattr(cls, attr, None)
        if names is not None and (
            not isinstance(names, (tuple, list)) or len(names) != order * m
            or not all(isinstance(n, str) for n in names)
        ):  # fmt: skip
            v.fail(f"{where}.{attr}", names, f"{order * m} strings, one per state")


def _check_functions(plant, where: str, file: str) -> None:
    """f and g at two states: scalars of a float dtype, no index past the state.

    The state is a NumPy array, so reading past it raises an IndexError where JAX would
    clamp the index silently; f and g are traced (``jax.make_jaxpr``), not run, so the
    check starts no XLA backend (the CLI sets XLA's flags after reading the spec)."""
    import jax
    import numpy as np

    m = getattr(plant, "inputs", 1)
    n = plant.order * m
    shapes = {"f": (), "g": ()} if m == 1 else {"f": (m,), "g": (m, m)}
    for x in (np.zeros(n), np.full(n, 0.5)):
        try:
            out = jax.make_jaxpr(
                lambda x=x: (plant.f(x, np.float64(0.1)), plant.g(x, np.float64(0.1)))
            )()
        except IndexError as err:
            raise v.SpecError(
                f"{where}: f or g reads past the state x: [{n}] ({_where(err, file)})"
            ) from None
        except Exception as err:  # the user's f or g fails on a state of the right length
            raise v.SpecError(f"{where}: f or g fails on x: [{n}]: {_where(err, file)}") from None
        for name, aval in zip(("f", "g"), out.out_avals, strict=True):
            if aval.shape != shapes[name]:
                want = "a scalar, shape ()" if m == 1 else f"shape {shapes[name]} ({m} inputs)"
                v.fail(f"{where}.{name}", f"shape {aval.shape}", want)
            if not np.issubdtype(aval.dtype, np.floating):
                v.fail(f"{where}.{name}", f"dtype {aval.dtype}", "a float")


def inline(raw: dict, base: Path | None) -> dict:
    """``raw`` with a python plant's file text as ``plant.source_text`` (read relative to
    ``base``, the spec's folder), so that the spec is whole without the file."""
    plant = raw.get("plant")
    if isinstance(plant, dict) and plant.get("type") == "python" and "source_text" not in plant:
        _, plant["source_text"] = read_source(plant.get("source"), base)
    return raw
