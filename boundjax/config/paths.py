"""Field paths: ``controller.q``, ``controllers.NAME.q``, ``plant.m``, ``theta0`` resolved
once, at parse time, to locations in the scenario pytree; used by batching, tuning and
reports alike.

    plant.K                 Scenario.plant.K
    scenario.Ts / band / transient / x_max      Scenario.Ts, ...
    scenario.x0.I (theta0 = scenario.x0.0, theta_dot0 = scenario.x0.1)   Scenario.x0[I]
    reference.K / disturbance.K / noise.K      Scenario.reference.K, ...
    reference.C.K (channel C of a plant with m >= 2 inputs)   Scenario.reference.K[C]
    controller.K            K in every controller whose structure has it
    controllers.NAME.K      K in controller NAME (refused if its structure ignores K)

Example:
    >>> import numpy as np
    >>> from boundjax.engine.signals import Sines
    >>> from boundjax.engine.simulate import Scenario
    >>> scn = Scenario(plant=None, controller=None, reference=Sines(0.1), x0=np.zeros((4, 2)),
    ...                Ts=0.01)
    >>> assign(scn, ("x0", 1), np.arange(4.0)).x0[:, 1]
    array([0., 1., 2., 3.])
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from boundjax.config import validate as v
from boundjax.config.registry import CONTROLLERS, plant_parameters, plant_type
from boundjax.engine.signals import Sines

ALIASES = {"theta0": "scenario.x0.0", "theta_dot0": "scenario.x0.1"}
SIGNALS = ("reference", "disturbance", "noise")
SCENARIO_SCALARS = ("Ts", "band", "transient", "x_max")


@dataclasses.dataclass(frozen=True)
class FieldPath:
    """A spec field resolved: ``locations`` maps controller name -> pytree path (a tuple of
    attribute names and, for x0, an int); fields outside the controllers apply to all."""

    name: str  # as written in the spec (an alias stays an alias)
    canonical: str
    locations: tuple  # ((controller name, path), ...)
    shared: bool  # True: the same location in every controller's scenario

    def location(self, controller: str) -> tuple | None:
        for name, path in self.locations:
            if name == controller:
                return path
        return None

    @property
    def leaf(self) -> str:
        """The last name in the path (``q``, ``Ts``, ``x0``)."""
        return self.canonical.split(".")[-1]


def canonical(field: str) -> str:
    return ALIASES.get(field, field)


def resolve(field: str, norm: dict, order: int) -> FieldPath:
    """Resolve ``field`` against a normalised spec (``norm``: its tables, defaults filled)."""
    canon = canonical(field)
    parts = canon.split(".")
    names = tuple(norm["controllers"])
    head = parts[0]
    if head in ("controller", "controllers"):
        return _controller_path(field, canon, parts, norm)
    inputs = plant_type(norm["plant"]).inputs
    if head == "scenario" and len(parts) == 3 and parts[1] == "x0":
        n = order * inputs
        if not parts[2].isdigit() or int(parts[2]) >= n:
            v.fail(field, None, f"scenario.x0.I with I < {n} (the plant's states)")
        path = ("x0", int(parts[2]))
    elif head == "scenario" and len(parts) == 2 and parts[1] in SCENARIO_SCALARS:
        if isinstance(norm["scenario"][parts[1]], list):
            v.fail(field, None, f"a scalar field of [scenario]; {parts[1]} is a list here")
        path = (parts[1],)
    elif head == "plant" and len(parts) == 2 and parts[1] in plant_parameters(norm["plant"]):
        path = ("plant", parts[1])
    elif head in SIGNALS and len(parts) == 2 and parts[1] in Sines.RANGES:
        if isinstance(norm[head][parts[1]], list):
            v.fail(field, None, f"a scalar field of [{head}]; {parts[1]} is a sum of sines here")
        for ch in range(inputs if inputs > 1 else 0):
            if parts[1] in norm[head].get(str(ch), {}):
                v.fail(field, None, f"{head}.{ch}.{parts[1]} (channel {ch} sets its own)")
        path = (head, parts[1])
    elif head in SIGNALS and len(parts) == 3 and inputs > 1 and parts[1].isdigit():
        ch, key = int(parts[1]), parts[2]
        if ch >= inputs or key not in Sines.RANGES:
            v.fail(field, None, f"{head}.C.K with C < {inputs} and K one of {list(Sines.RANGES)}")
        table = {**norm[head], **norm[head].get(str(ch), {})}
        if any(isinstance(x, list) for k, x in table.items() if k in Sines.RANGES):
            v.fail(field, None, f"a channel of one sine; channel {ch} of [{head}] is a sum")
        path = (head, key, ch)
    else:
        v.fail(
            field,
            None,
            "section.name: controller.K, controllers.NAME.K, plant.K, scenario.Ts, "
            "scenario.band, scenario.transient, scenario.x0.I, theta0, theta_dot0, "
            "reference.K, disturbance.K, noise.K (K a key of that table; reference.C.K "
            "for channel C of a plant with several inputs)",
        )
    return FieldPath(field, canon, tuple((n, path) for n in names), shared=True)


def _controller_path(field: str, canon: str, parts: list, norm: dict) -> FieldPath:
    ctrls = norm["controllers"]
    if parts[0] == "controller" and len(parts) == 2:
        key = parts[1]
        found = [
            (n, ("controller", *loc))
            for n, c in ctrls.items()
            if (loc := CONTROLLERS[c["type"]].location(key, c)) is not None
        ]
        if not found:
            v.fail(field, None, f"a numeric key that some controller uses ({_uses(ctrls)})")
        return FieldPath(field, canon, tuple(found), shared=False)
    if parts[0] == "controllers" and len(parts) == 3 and parts[1] in ctrls:
        name, key = parts[1], parts[2]
        c = ctrls[name]
        loc = CONTROLLERS[c["type"]].location(key, c)
        if loc is None:
            v.fail(
                field,
                None,
                f"a numeric key that controller {name!r} uses: {_uses({name: c})}"
                + _ignored_hint(key, c),
            )
        return FieldPath(field, canon, ((name, ("controller", *loc)),), shared=False)
    v.fail(field, None, f"controller.K or controllers.NAME.K with NAME in {list(ctrls)}")


def used_keys(cfg: dict) -> list[str]:
    """The numeric keys a controller table's structure uses."""
    ctype = CONTROLLERS[cfg["type"]]
    return [k for k in cfg if k != "type" and ctype.location(k, cfg) is not None]


def _uses(ctrls: dict) -> str:
    return "; ".join(f"{n}: {', '.join(used_keys(c))}" for n, c in ctrls.items())


def _ignored_hint(key: str, cfg: dict) -> str:
    if cfg["type"] == "bound" and key in ("q", "phi"):
        need = "tanh" if key == "q" else "sat"
        return f" ({key} belongs to {need} switching; this controller uses {cfg['switching']})"
    return ""


def assign(tree: Any, path: tuple, values: Any) -> Any:
    """``tree`` with the leaf at ``path`` replaced by ``values`` (batched: ``[N]``).

    An int in the path indexes the last axis of an array leaf (x0's state component); a
    ``[N]`` column assigned to a ``[N, K]`` leaf fills every entry (AFC's ``w_g0``).
    """
    head, rest = path[0], path[1:]
    if isinstance(head, int):
        arr = np.array(tree, float, copy=True)
        arr[..., head] = values
        return arr
    old = getattr(tree, head)
    if rest:
        new = assign(old, rest, values)
    else:
        new = np.asarray(values, float)
        shape = np.shape(old)
        if new.ndim < len(shape):
            new = np.broadcast_to(new.reshape(new.shape + (1,) * (len(shape) - new.ndim)), shape)
            new = new.copy()
    return dataclasses.replace(tree, **{head: new})


def value_at(tree: Any, path: tuple) -> Any:
    """The leaf at ``path`` (an int indexes the last axis, as in ``assign``).

    Example:
        >>> from boundjax.engine.controllers import Tanh
        >>> value_at(Tanh(q=50.0), ("q",))
        50.0
    """
    for step in path:
        tree = tree[..., step] if isinstance(step, int) else getattr(tree, step)
    return tree


def replace_at(tree: Any, path: tuple, value: Any) -> Any:
    """``tree`` with the leaf at ``path`` replaced by ``value`` as it is: a functional
    ``dataclasses.replace`` down the path that keeps every other field (a ``Tanh`` stays the
    ``Tanh`` it was) and converts nothing, so a traced value stays traced (``assign``, for
    NumPy columns, converts to float arrays and broadcasts).

    Example:
        >>> from boundjax.engine.controllers import Tanh
        >>> replace_at(Tanh(q=50.0), ("q",), 20.0)
        Tanh(q=20.0)
    """
    head, rest = path[0], path[1:]
    if isinstance(head, int):
        import jax.numpy as jnp

        return jnp.asarray(tree).at[..., head].set(value)
    new = replace_at(getattr(tree, head), rest, value) if rest else value
    return dataclasses.replace(tree, **{head: new})
