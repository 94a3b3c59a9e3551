"""The registry of plant, controller and switching types a spec may name.

Accepted keys, their defaults and their ranges come from the engine's dataclasses
themselves (``dataclasses.fields`` and each class's ``RANGES``), so a new field of a
plant is a new spec key with no second list to keep in step. A controller table is flat
(``alpha``, ``switching = "tanh"``, ``q``): ``ControllerType.location`` says where each
key lives in the built object, and ``None`` where the chosen structure ignores it
(``q`` of a sign controller).

Example:
    >>> PLANTS["cartpole"].defaults()
    {'mc': 1.0, 'm': 0.1, 'l': 0.5, 'a': 9.8}
    >>> bound = CONTROLLERS["bound"]
    >>> bound.location("q", {"switching": "tanh"}), bound.location("q", {"switching": "sign"})
    (('switching', 'q'), None)
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from boundjax.config import plantfile
from boundjax.config import validate as v
from boundjax.engine import library, mimo, plants
from boundjax.engine.afc import AFC, BASES, ERROR_SIGNS, G_HAT_MODES
from boundjax.engine.controllers import MAX_ORDER, BoundController, Sat, Sign, Tanh
from boundjax.engine.plants import CartPole, FirstOrderExample

REQUIRED = None  # the default of a key that has none


def _is_nan(x: Any) -> bool:
    return isinstance(x, float) and math.isnan(x)


def numeric_fields(cls: type) -> dict[str, Any]:
    """Traced fields of a dataclass -> default (``REQUIRED`` if none; arrays as given)."""
    out = {}
    for f in dataclasses.fields(cls):
        if f.metadata.get("static"):
            continue
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            out[f.name] = f.default_factory()
        else:
            out[f.name] = REQUIRED
    return out


@dataclasses.dataclass(frozen=True)
class PlantType:
    """A plant class as a spec names it (``type = "cartpole"``)."""

    name: str
    cls: type

    @property
    def order(self) -> int:
        return self.cls.order

    @property
    def inputs(self) -> int:
        return plants.inputs(self.cls)

    def defaults(self) -> dict:
        return numeric_fields(self.cls)

    def parse(self, where: str, given: dict) -> dict:
        cfg = v.table(where, given, self.defaults())
        ranges = getattr(self.cls, "RANGES", {})
        for key, value in cfg.items():
            v.number(f"{where}.{key}", value, ranges.get(key, v.ANY))
        return cfg

    def build(self, cfg: dict):
        return self.cls(**cfg)


PLANTS = {
    "cartpole": PlantType("cartpole", CartPole),
    "first_order": PlantType("first_order", FirstOrderExample),
    # the plant library (``engine.library``): single-input plants of orders 2 to 4, the arm
    "dc_motor": PlantType("dc_motor", library.DCMotor),
    "maglev": PlantType("maglev", library.MagneticLevitation),
    "flexible_joint": PlantType("flexible_joint", library.FlexibleJointArm),
    "duffing": PlantType("duffing", library.Duffing),
    "van_der_pol": PlantType("van_der_pol", library.VanDerPol),
    "two_link_arm": PlantType("two_link_arm", library.TwoLinkArm),
}
PYTHON = "python"  # type = "python": a plant class from the user's file (``plantfile``)
SOURCE_KEYS = ("source", "source_text")  # a python plant's keys beside its parameters


def plant_type(table: dict) -> PlantType:
    """The ``PlantType`` a ``[plant]`` table names: a built-in type, or ``"python"`` with
    ``source = "FILE.py:NAME"`` (the file's text in ``source_text`` where the spec was
    read from a file, else read relative to the working folder)."""
    name = v.choice("plant.type", table.get("type"), (*PLANTS, PYTHON))
    if name != PYTHON:
        return PLANTS[name]
    text = table.get("source_text")
    if text is None:
        _, text = plantfile.read_source(table.get("source"), None)
    if not isinstance(text, str):
        v.fail("plant.source_text", type(text).__name__, "the text of the plant's file")
    return PlantType(PYTHON, plantfile.load(table.get("source"), text))


def plant_parameters(table: dict) -> dict:
    """A ``[plant]`` table without its type and source keys: the parameters."""
    return {k: val for k, val in table.items() if k not in ("type", *SOURCE_KEYS)}


SWITCHINGS = {"sign": Sign, "tanh": Tanh, "sat": Sat}


class ControllerType:
    """How a flat controller table maps onto a controller object."""

    name: str
    options: dict[str, tuple]  # string keys -> accepted values
    required: tuple = ()  # numeric keys without a default

    def defaults(self, order: int = 2, inputs: int = 1) -> dict:
        """Every key of an order-``order`` plant's table with its default."""
        raise NotImplementedError

    def location(self, key: str, cfg: dict) -> tuple | None:
        """Where numeric ``key`` lives in the built controller; None if ignored."""
        raise NotImplementedError

    def range(self, key: str, cfg: dict) -> v.Range:
        raise NotImplementedError

    def build(self, cfg: dict, order: int, inputs: int = 1):
        raise NotImplementedError

    def choices(self, inputs: int) -> dict:
        """The string keys of a table for a plant with ``inputs`` inputs -> accepted values."""
        return self.options

    def parse(self, where: str, given: dict, order: int, inputs: int = 1) -> dict:
        """The normalised table: defaults filled, every value checked."""
        defaults = self.defaults(order, inputs)
        cfg = v.table(where, given, defaults)
        for key, accepted in self.choices(inputs).items():
            v.choice(f"{where}.{key}", cfg[key], accepted)
        for key, value in cfg.items():
            if key in self.choices(inputs):
                continue
            if value is REQUIRED:
                if key in self.required:
                    v.fail(f"{where}.{key}", None, "a value (this key is required)")
                continue
            if _is_nan(value) and _is_nan(defaults[key]):
                continue  # a bound left unstated
            if isinstance(value, list) and value and isinstance(value[0], list):  # a matrix
                for i, row in enumerate(value):
                    v.numbers(f"{where}.{key}[{i}]", row, self.range(key, cfg))
            elif isinstance(value, list):
                v.numbers(f"{where}.{key}", value, self.range(key, cfg))
            else:
                v.number(f"{where}.{key}", value, self.range(key, cfg))
        relations = getattr(self.build(cfg, order, inputs), "check_relations", None)
        if relations is not None:
            try:
                relations(where)
            except ValueError as err:
                raise v.SpecError(str(err)) from None
        return cfg


class BoundType(ControllerType):
    """``type = "bound"``: eq. (6) / (18) and its order-n form; keys of ``BoundController``
    plus ``switching`` and the fields of every switching class (``q`` of tanh, ``phi`` of
    sat); for order n >= 3 also delta3..delta_n and nu2..nu_{n-1} (the entries of its
    ``delta_higher`` and ``nu_higher``); ``surface = [c_0, ..., c_{n-2}]`` (its
    ``coefficients``) in place of beta."""

    name = "bound"
    options = {"switching": tuple(SWITCHINGS)}
    required = ("alpha", "g_low")
    ARRAYS = ("coefficients", "delta_higher", "nu_higher")  # spelled out as the keys below

    def choices(self, inputs: int) -> dict:
        return {**self.options, "law": mimo.LAWS} if inputs > 1 else self.options

    def defaults(self, order: int = 2, inputs: int = 1) -> dict:
        skip = ("switching", *self.ARRAYS)
        out = {k: d for k, d in numeric_fields(BoundController).items() if k not in skip}
        out["surface"] = REQUIRED  # not given: (d/dt + beta)^(n-1)
        out.update({key: math.nan for key in self.higher_keys(order)})
        out["switching"] = "sign"
        if inputs > 1:
            out["law"] = mimo.LAWS[0]
        for cls in SWITCHINGS.values():
            out.update(numeric_fields(cls))
        return out

    @staticmethod
    def higher_keys(order: int) -> dict:
        """delta3..delta_n and nu2..nu_{n-1} -> their place in ``BoundController``."""
        keys = {f"delta{k}": ("delta_higher", k - 3) for k in range(3, order + 1)}
        keys.update({f"nu{k}": ("nu_higher", k - 2) for k in range(2, order)})
        return keys

    def location(self, key: str, cfg: dict) -> tuple | None:
        sw = SWITCHINGS[cfg["switching"]]
        if key in numeric_fields(sw):
            return ("switching", key)
        if key == "gain" and cfg.get("gain") is None:
            return None
        if key == "beta" and cfg.get("surface") is not None:
            return None  # the surface's coefficients are given
        higher = self.higher_keys(MAX_ORDER)
        if key in higher and key in cfg:
            return higher[key]
        if key in numeric_fields(BoundController) and key not in ("switching", *self.ARRAYS):
            return (key,)
        return None

    def range(self, key: str, cfg: dict) -> v.Range:
        for cls in SWITCHINGS.values():
            if key in getattr(cls, "RANGES", {}):
                return cls.RANGES[key]
        if key == "surface":
            return v.ANY  # any numbers: ``check_relations`` names the roots of a non-Hurwitz one
        if key in self.higher_keys(MAX_ORDER):
            return BoundController.RANGES["delta_higher"]
        return BoundController.RANGES[key]

    def parse(self, where: str, given: dict, order: int, inputs: int = 1) -> dict:
        if isinstance(given, dict) and inputs > 1:
            _check_shapes(where, given, inputs)
        if isinstance(given, dict) and given.get("surface") is not None:
            c = given["surface"]
            if not (isinstance(c, list) and len(c) == order - 1):
                v.fail(f"{where}.surface", c, f"a list of {order - 1} numbers [c_0..c_{order - 2}]")
            if "beta" in given:
                v.fail(f"{where}.beta", given["beta"], "beta or surface, not both")
        cfg = super().parse(where, given, order, inputs)
        if cfg["surface"] is None:  # not given: the normalised table (and digest) as without it
            del cfg["surface"]
        return cfg

    def build(self, cfg: dict, order: int, inputs: int = 1) -> BoundController:
        sw = SWITCHINGS[cfg["switching"]]
        switching = sw(**{k: cfg[k] for k in numeric_fields(sw)})
        skip = ("switching", "gain", *self.ARRAYS)
        fields = {k: cfg[k] for k in numeric_fields(BoundController) if k not in skip}
        higher = self.higher_keys(order)
        arrays = {  # None for order <= 2: the paper's controller, leaf for leaf
            name: np.array([cfg[k] for k, (f, _) in higher.items() if f == name], float)
            if order >= 3
            else None
            for name in ("delta_higher", "nu_higher")
        }
        surface = cfg.get("surface")
        cls, extra = BoundController, {}
        if inputs > 1:  # lists (componentwise entries) as arrays
            cls = LAW_CLASSES[cfg["law"]]
            fields = {k: _leaf(x) for k, x in fields.items()}
            extra = {"inputs": inputs}
        return cls(
            **fields,
            gain=_leaf(cfg["gain"]),
            switching=switching,
            coefficients=None if surface is None else np.asarray(surface, float),
            **arrays,
            order=order,
            **extra,
        )


class AFCType(ControllerType):
    """``type = "afc"``: the scalar numbers of ``AFC`` (``w_g0`` a scalar that sets every
    weight) and its static options."""

    name = "afc"
    options = {"basis": BASES, "error_sign": ERROR_SIGNS, "g_hat_mode": G_HAT_MODES}
    # The vector fields with distinct entries (gains k, P, b, centres) stay at the paper's.
    SCALARS = ("gamma1", "gamma2", "sigma1", "sigma2", "g_min", "w_g_min", "w_g0")

    def defaults(self, order: int = 2, inputs: int = 1) -> dict:
        fields = numeric_fields(AFC)
        out = {k: float(np.ravel(fields[k])[0]) for k in self.SCALARS}
        base = AFC()
        out.update({k: getattr(base, k) for k in self.options})
        return out

    def location(self, key: str, cfg: dict) -> tuple | None:
        return (key,) if key in self.SCALARS else None

    def range(self, key: str, cfg: dict) -> v.Range:
        return AFC.RANGES[key]

    def parse(self, where: str, given: dict, order: int, inputs: int = 1) -> dict:
        if inputs > 1:
            v.fail(f"{where}.type", "afc", f"'bound' for a plant with {inputs} inputs (the AFC "
                   "of eqs. (29)-(34) is single-input)")  # fmt: skip
        if order != 2:
            v.fail(f"{where}.type", "afc", f"'bound' for an order-{order} plant (the AFC of "
                   "eqs. (29)-(34) is written for order 2)")  # fmt: skip
        return super().parse(where, given, order)

    def build(self, cfg: dict, order: int, inputs: int = 1) -> AFC:
        base = AFC()
        values = {}
        for k in self.SCALARS:
            default = np.asarray(getattr(base, k), float)
            values[k] = np.full(default.shape, cfg[k]) if default.ndim else cfg[k]
        return AFC(**values, **{k: cfg[k] for k in self.options})


LAW_CLASSES = {
    "unit_vector": mimo.UnitVectorController,
    "componentwise": mimo.ComponentwiseController,
}
# Keys that the componentwise law takes per channel ([m]) or per entry of G (gbar: [m, m]).
ENTRY_KEYS = {"fbar": 1, "g_low": 1, "gain": 1, "gbar": 2}


def _leaf(value):
    """A list (a componentwise bound) as an array; anything else as it is."""
    return np.asarray(value, float) if isinstance(value, list) else value


def _check_shapes(where: str, given: dict, m: int) -> None:
    """Lists only where the componentwise law takes them, of the plant's shapes."""
    law = given.get("law", mimo.LAWS[0])
    for key, value in given.items():
        if not isinstance(value, list) or key == "surface":
            continue
        if law != "componentwise" or key not in ENTRY_KEYS:
            v.fail(f"{where}.{key}", value, "a number (lists: fbar, g_low, gain [m] and gbar "
                   "[m, m] of law = 'componentwise')")  # fmt: skip
        shape = np.shape(value)
        want = (m,) * ENTRY_KEYS[key]
        if shape != want:
            v.fail(f"{where}.{key}", value, f"a number or a list of shape {list(want)} "
                   f"({m} inputs)")  # fmt: skip


CONTROLLERS = {"bound": BoundType(), "afc": AFCType()}
