"""Sweep specifications: TOML or dict -> validated, typed ``SweepSpec`` -> scenario table ->
batched scenario pytree.

Every mistake is a ``SpecError`` (a ``ValueError``) that names the field, the value and
what is accepted, raised before any computation. A spec (see ``sweeps/*.toml``)::

    [sweep]       name, seed, samples (draws per grid point), design, chunk_size,
                  trace_rows, trace_every
    [sim]         n_steps, mode, integrator, substeps, dtype, flags,    (structure)
                  columns (the metrics to compute; every one where not given)
    [scenario]    Ts, x0, band, x_max, transient
    [plant]       type = "cartpole" | "first_order" | a library plant, and its parameters;
                  or type = "python", source = "FILE.py:NAME" (``config.plantfile``)
    [controllers.NAME]  type = "bound" (or "afc"), gains, bounds, switching, q, phi
    [reference] [disturbance] [noise]   sums of sines: amplitude, omega, phase, offset
    [axes.grid]   FIELD = [values] | {linspace = [lo, hi, n]} | {logspace = [lo, hi, n]}
    [axes.zip]    FIELD = [values], all the same length; one more factor of the grid
    [axes.random] FIELD = {uniform = [lo, hi]} | {loguniform = [lo, hi]} | {normal = [mu, sd]}

Keys, defaults and ranges of the plant, controller and scenario tables come from the
engine's dataclasses (``boundjax.config.registry``); FIELD paths are resolved once by
``boundjax.config.paths``. Rows: the grid (times the zip) is the outer factor, ``samples``
random draws the inner one. Every grid point sees the same draws (common random numbers),
so differences across the grid are not sampling noise. With ``design = "random"`` a draw is
a function of (seed, field, row) only: neither chunking, nor axis order, nor ``samples``
changes it (a longer run extends a shorter one). ``sobol`` draws are prefix-stable too
(the first n points of the scrambled sequence do not depend on ``samples``) but depend on
the set of random fields and their names; ``lhs`` draws depend on ``samples`` (a Latin
hypercube is drawn whole), so ``--rows`` is refused for it.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import math
import tomllib
import zlib
from pathlib import Path
from typing import Any

import jax
import numpy as np

from boundjax.config import paths, plantfile
from boundjax.config import validate as v
from boundjax.config.registry import (
    CONTROLLERS,
    SOURCE_KEYS,
    numeric_fields,
    plant_parameters,
    plant_type,
)
from boundjax.engine import metrics
from boundjax.engine.integrators import METHODS
from boundjax.engine.ranges import check_tree
from boundjax.engine.signals import ChannelSines, Sines
from boundjax.engine.simulate import DTYPES, MODES, Scenario, Sim

DESIGNS = ("random", "lhs", "sobol")
DISTRIBUTIONS = ("uniform", "loguniform", "normal")
SECTIONS = (
    "sweep",
    "sim",
    "scenario",
    "plant",
    "controllers",
    "reference",
    "disturbance",
    "noise",
    "axes",
)
# Job tables: a spec holding one belongs to that command.
JOB_TABLES = {"roa": "boundjax roa", "tune": "boundjax tune", "certify": "boundjax certify"}


def missing_table(raw: dict, table: str) -> str:
    """What to say when a job's table is missing: which command the spec is for."""
    for other, command in JOB_TABLES.items():
        if other != table and other in raw:
            return f"a [{table}] table; this spec has a [{other}] table: run `{command} SPEC`"
    return f"a [{table}] table; a spec without one is a sweep: run `boundjax sweep SPEC`"


SWEEP_KEYS = {
    "name": "sweep",
    "seed": 0,
    "samples": 1,
    "design": "random",
    "chunk_size": 4096,
    "trace_rows": [],  # rows whose decimated trace is kept (the rest: metrics only)
    "trace_every": 10,
}
SIM_KEYS = {f.name: f.default for f in dataclasses.fields(Sim) if f.name != "trace_every"}
SCENARIO_KEYS = {
    k: d for k, d in numeric_fields(Scenario).items() if k in ("Ts", "x0", *paths.SCENARIO_SCALARS)
}
SINE_KEYS = numeric_fields(Sines)


@dataclasses.dataclass(frozen=True)
class Axis:
    """One varied field: ``kind`` "grid" | "zip" (``values``) or "random" (``dist``,
    ``params``); ``path`` says where it lands in each controller's scenario."""

    field: str  # canonical path: the scenario table's column
    kind: str
    path: paths.FieldPath
    values: tuple = ()
    dist: str = ""
    params: tuple = ()
    spacing: str = ""  # "linspace" | "logspace" | "" (a list)

    @property
    def log(self) -> bool:
        """Log-spaced or log-uniform: draw it on a log axis."""
        return self.dist == "loguniform" or self.spacing == "logspace"


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A validated sweep: typed structure and nominal scenarios; ``raw`` is the normalised
    dict (what the manifest records and the digest hashes); ``extra`` the job tables
    (``[tune]``, ``[roa]``, ``[certify]``) that their own config modules validate."""

    raw: dict
    sim: Sim
    axes: tuple
    controllers: tuple  # names, in spec order
    scenarios: dict  # name -> nominal Scenario (scalar leaves)

    name = property(lambda self: self.raw["sweep"]["name"])
    seed = property(lambda self: self.raw["sweep"]["seed"])
    samples = property(lambda self: self.raw["sweep"]["samples"])
    design = property(lambda self: self.raw["sweep"]["design"])
    chunk_size = property(lambda self: self.raw["sweep"]["chunk_size"])
    trace_rows = property(lambda self: tuple(self.raw["sweep"]["trace_rows"]))
    trace_every = property(lambda self: self.raw["sweep"]["trace_every"])

    @property
    def plant_type(self) -> str:
        return self.raw["plant"]["type"]

    @property
    def order(self) -> int:
        return plant_type(self.raw["plant"]).order

    def controller_type(self, name: str) -> str:
        return self.raw["controllers"][name]["type"]

    def nominal(self, name: str) -> Scenario:
        """Controller ``name``'s scenario at the fixed values (no axis applied)."""
        return self.scenarios[name]

    def table(self, section: str) -> dict:
        """A normalised job table (``[roa]``, ``[tune]``, ...) or {} when absent."""
        return self.raw.get(section, {})

    @property
    def grid_size(self) -> int:
        grid = [len(a.values) for a in self.axes if a.kind == "grid"]
        zipped = [len(a.values) for a in self.axes if a.kind == "zip"]
        return math.prod(grid) * (zipped[0] if zipped else 1)

    @property
    def n_rows(self) -> int:
        return self.grid_size * self.samples

    def digest(self) -> str:
        """A hash of everything that determines the results."""
        return hashlib.sha256(json.dumps(self.raw, sort_keys=True).encode()).hexdigest()[:16]

    def with_samples(self, samples: int) -> SweepSpec:
        raw = copy.deepcopy(self.raw)
        raw["sweep"]["samples"] = samples
        return parse(raw, tuple(k for k in raw if k not in SECTIONS))


def read_toml(path: str | Path) -> dict:
    """A spec file as a dict; a missing or malformed file is a SpecError naming it."""
    path = Path(path)
    if not path.exists():
        raise v.SpecError(f"spec file {str(path)!r} does not exist")
    if not path.is_file():
        raise v.SpecError(f"spec file {str(path)!r} is not a file (a TOML spec is)")
    try:
        text = path.read_bytes().decode("utf-8-sig")  # a leading byte-order mark is ignored
        raw = tomllib.loads(text)
    except UnicodeDecodeError as err:
        raise v.SpecError(
            f"spec file {str(path)!r} is not UTF-8 text (byte {err.start}: {err.reason}); "
            "accepted: a TOML file in UTF-8"
        ) from None
    except tomllib.TOMLDecodeError as err:
        raise v.SpecError(f"spec file {str(path)!r} is not valid TOML: {err}") from None
    return plantfile.inline(raw, path.parent)  # a python plant's file, relative to the spec


def load(path: str | Path, extra: tuple = (), **overrides) -> SweepSpec:
    """Read and validate a TOML spec; ``samples=`` etc. override ``[sweep]`` keys."""
    raw = read_toml(path)
    if overrides.get("samples") is not None and raw.get("sweep", {}).get("design") == "lhs":
        raise v.SpecError(
            "--rows cannot extend a 'lhs' design: a Latin hypercube of n rows is redrawn "
            "whole for every n, so its rows would silently change; set sweep.samples in the "
            "spec, or use design = 'random' or 'sobol' (prefix-stable)"
        )
    for k, val in overrides.items():
        if val is not None:
            raw.setdefault("sweep", {})[k] = val
    return parse(raw, extra)


def parse(raw: dict, extra: tuple = ()) -> SweepSpec:
    """Validate a spec dict; returns the typed ``SweepSpec``.

    ``extra`` names further top-level tables that a job validates itself (``[tune]``,
    ``[roa]``); they are kept verbatim in ``raw`` (and so in the digest).
    """
    raw = copy.deepcopy(raw)
    for table, command in JOB_TABLES.items():
        if table in raw and table not in extra:
            raise v.SpecError(
                f"this spec has a [{table}] table: it is a spec for `{command}`, not for the "
                "command it was given to (run `" + command + " SPEC`)"
            )
    v.check_keys("", raw, SECTIONS + tuple(extra))
    for required in ("sim", "scenario", "plant", "controllers", "reference"):
        if required not in raw:
            v.fail(required, None, f"a [{required}] table (it is required)")
    sweep = _sweep_table(raw.get("sweep", {}))
    sim_cfg, sim = _sim(raw["sim"])
    if not isinstance(raw["plant"], dict):
        v.fail("plant", raw["plant"], "a [plant] table")
    ptype = plant_type(raw["plant"])
    source = {k: raw["plant"][k] for k in SOURCE_KEYS if k in raw["plant"]}
    plant = {"type": ptype.name, **source, **ptype.parse("plant", plant_parameters(raw["plant"]))}
    scenario = _scenario(raw["scenario"], ptype.order * ptype.inputs)
    controllers = _controllers(raw["controllers"], ptype.order, ptype.inputs)
    signals = {sec: _signal(sec, raw.get(sec, {}), ptype.inputs) for sec in paths.SIGNALS}
    norm = {"sweep": sweep, "sim": sim_cfg, "scenario": scenario, "plant": plant}
    norm.update(controllers=controllers, **signals)
    axes = _axes(raw.get("axes", {}), norm, ptype.order)
    norm["axes"] = raw.get("axes", {})
    if sweep["trace_rows"]:
        try:
            dataclasses.replace(sim, trace_every=sweep["trace_every"])
        except ValueError:
            v.fail("sweep.trace_every", sweep["trace_every"], "an integer dividing sim.n_steps")
    norm.update({k: raw[k] for k in extra if k in raw})
    scenarios = {name: _nominal(norm, name) for name in controllers}
    spec = SweepSpec(norm, sim, axes, tuple(controllers), scenarios)
    if any(r >= spec.n_rows for r in sweep["trace_rows"]):
        v.fail("sweep.trace_rows", sweep["trace_rows"], f"row indices < {spec.n_rows}")
    check_in_dtype(spec)
    _check_columns(spec, extra)
    return spec


def _numeric_leaves(obj: Any, prefix: str):
    """(field, value) of every number of a scenario's dataclasses, by its spec name."""
    if dataclasses.is_dataclass(obj):
        for f in dataclasses.fields(obj):
            yield from _numeric_leaves(getattr(obj, f.name), f"{prefix}{f.name}.")
    elif isinstance(obj, float | int | np.ndarray | np.number) and not isinstance(obj, bool):
        yield prefix[:-1], obj


def check_in_dtype(spec: SweepSpec) -> None:
    """Every fixed value and every axis value as the run will hold it (``sim.dtype``): a
    finite value that overflows it (float32: 1e300 is inf) or a nonzero one that it
    flushes to zero (float32: 1e-300, below 1.2e-38) is refused by name, as is a horizon
    ``n_steps * Ts`` that is not finite in it."""
    dtype = np.dtype(spec.sim.dtype)
    info = np.finfo(dtype)
    accepted = (
        f"0 or a magnitude in [{info.tiny:.3g}, {info.max:.3g}] (what sim.dtype = "
        f"{spec.sim.dtype!r} holds; sim.dtype = 'float64' holds more)"
    )

    def check(field: str, value: Any) -> None:
        x = np.asarray(value, float)
        with np.errstate(over="ignore", under="ignore"):
            y = x.astype(dtype)
        if np.any(np.isfinite(x) & ~np.isfinite(y)) or np.any((x != 0) & (np.abs(y) < info.tiny)):
            v.fail(field, value if x.ndim == 0 else x.tolist(), accepted)

    for name, scn in spec.scenarios.items():
        for field, value in _numeric_leaves(scn, ""):
            head = field.split(".")[0]
            if head == "controller":
                field = f"controllers.{name}" + field[len("controller") :]
            elif head not in ("plant", *paths.SIGNALS):
                field = f"scenario.{field}"
            check(field, value)
    for a in spec.axes:
        where = f"axes.{a.kind}.{a.path.name}"
        check(where, a.params if a.kind == "random" else a.values)
    n = spec.sim.n_steps
    exact = 2 ** (info.nmant + 1)  # the step index k is held in the run's dtype
    if n > exact:
        v.fail(
            "sim.n_steps",
            n,
            f"at most {exact:,}: {spec.sim.dtype} counts steps exactly up to 2^{info.nmant + 1}",
        )
    v.fits("sim.n_steps", n, n * dtype.itemsize * 4, "the rollout's step indices and times")
    ts = np.asarray(spec.scenarios[spec.controllers[0]].Ts, float)
    with np.errstate(over="ignore"):
        horizon = (ts * spec.sim.n_steps).astype(dtype)
    if not np.all(np.isfinite(horizon)):
        v.fail("scenario.Ts", float(ts), f"Ts x sim.n_steps finite in {spec.sim.dtype}")


def _without(d: dict, key: str) -> dict:
    return {k: val for k, val in d.items() if k != key}


def _sweep_table(given: dict) -> dict:
    sweep = v.table("sweep", given, SWEEP_KEYS)
    v.name("sweep.name", sweep["name"])
    v.integer("sweep.seed", sweep["seed"], 0)
    v.integer("sweep.samples", sweep["samples"], 1)
    v.integer("sweep.chunk_size", sweep["chunk_size"], 1)
    v.integer("sweep.trace_every", sweep["trace_every"], 1)
    v.choice("sweep.design", sweep["design"], DESIGNS)
    rows = sweep["trace_rows"]
    if not isinstance(rows, list) or not all(
        isinstance(r, int) and not isinstance(r, bool) and r >= 0 for r in rows
    ):
        v.fail("sweep.trace_rows", rows, "a list of row indices >= 0")
    if len(set(rows)) != len(rows):
        v.fail("sweep.trace_rows", rows, "a list of distinct row indices (each row traced once)")
    return sweep


def _sim(given: dict) -> tuple[dict, Sim]:
    cfg = v.table("sim", given, SIM_KEYS, required=("n_steps",))
    for k, accepted in (("mode", MODES), ("integrator", METHODS), ("dtype", DTYPES)):
        v.choice(f"sim.{k}", cfg[k], accepted)
    for k in ("n_steps", "substeps"):
        v.integer(f"sim.{k}", cfg[k], 1)
    names = cfg.pop("columns")  # kept in the digest only where given: older digests stay
    if not isinstance(names, list | tuple):
        v.fail("sim.columns", names, "a list of metric names (every metric where not given)")
    if names:
        cfg["columns"] = list(names)
    try:
        return cfg, Sim(**{**cfg, "columns": tuple(names)})
    except ValueError as err:
        raise v.SpecError(str(err).replace("Sim.", "sim.")) from None


def _check_columns(spec: SweepSpec, extra: tuple) -> None:
    """``sim.columns``: names this plant's metrics have, and only in a sweep's spec (the
    other jobs read columns of their own)."""
    names = spec.sim.columns
    if not names:
        return
    jobs = [JOB_TABLES[t] for t in extra if t in JOB_TABLES]
    if jobs:
        v.fail("sim.columns", list(names), f"none in a spec for `{jobs[0]}` (it reads columns "
               "of its own): leave sim.columns to `boundjax sweep` specs")  # fmt: skip
    have = metrics.names(spec.order, plant_type(spec.raw["plant"]).inputs)
    unknown = [n for n in names if n not in have]
    if unknown:
        v.fail("sim.columns", unknown[0], f"names of this plant's metrics: {', '.join(have)}")


def _signal(sec: str, given: Any, inputs: int) -> dict:
    """A ``[reference]``-like table: sums of sines; for a plant with m >= 2 inputs it
    applies to every channel alike, and tables ``[SEC.0]``, ``[SEC.1]``, ... change the
    keys they give for their channel."""
    if not isinstance(given, dict):
        v.fail(sec, given, "a table of sines (amplitude, omega, phase, offset)")
    channels = [str(i) for i in range(inputs)] if inputs > 1 else []
    base = {k: val for k, val in given.items() if k not in channels}
    out = v.table(sec, base, SINE_KEYS)
    tables = {sec: out}
    for ch in channels:
        if ch in given:
            if not isinstance(given[ch], dict):
                v.fail(f"{sec}.{ch}", given[ch], "a table of sines for channel " + ch)
            v.check_keys(f"{sec}.{ch}", given[ch], SINE_KEYS)
            out[ch] = dict(given[ch])
            tables[f"{sec}.{ch}"] = {**{k: x for k, x in out.items() if k not in channels},
                                     **out[ch]}  # fmt: skip
    for where, table in tables.items():
        for k, val in table.items():
            if k not in channels:
                v.numbers(f"{where}.{k}", val, Sines.RANGES[k])
        lists = {k: len(val) for k, val in table.items() if isinstance(val, list)}
        if len(set(lists.values())) > 1:  # one entry per sine in every list
            v.fail(where, lists, "lists of one common length (one entry per sine), or numbers")
    return out


def _channel_table(table: dict, channel: int) -> dict:
    """The sines of one channel: a signal table's keys with its ``[SEC.K]`` table's."""
    base = {k: val for k, val in table.items() if k in SINE_KEYS}
    return {**base, **table.get(str(channel), {})}


def _scenario(given: dict, order: int) -> dict:
    cfg = v.table("scenario", given, SCENARIO_KEYS, required=("Ts", "x0"))
    x0 = cfg["x0"]
    if not isinstance(x0, list) or len(x0) != order:
        v.fail("scenario.x0", x0, f"a list of {order} numbers (order x inputs of the plant)")
    for k, val in cfg.items():
        v.numbers(f"scenario.{k}", val, Scenario.RANGES[k])
    if isinstance(cfg["x_max"], list) and len(cfg["x_max"]) != order:
        v.fail("scenario.x_max", cfg["x_max"], f"a number or a list of {order} numbers")
    return cfg


def _controllers(given: Any, order: int, inputs: int = 1) -> dict:
    if not isinstance(given, dict) or not given:
        v.fail("controllers", given, "one or more [controllers.NAME] tables")
    out = {}
    for name, cfg in given.items():
        where = f"controllers.{name}"
        v.name("controllers", name)
        if not isinstance(cfg, dict):
            v.fail(where, cfg, "a table")
        ctype = v.choice(f"{where}.type", cfg.get("type", "bound"), tuple(CONTROLLERS))
        parsed = CONTROLLERS[ctype].parse(where, _without(cfg, "type"), order, inputs)
        out[name] = {"type": ctype, **parsed}
    return out


def _nominal(norm: dict, name: str) -> Scenario:
    """The scenario of controller ``name`` at the spec's fixed values."""
    ptype = plant_type(norm["plant"])
    cfg = norm["controllers"][name]
    sc = norm["scenario"]

    # Lists (x0, a per-state x_max, sums of sines) are array leaves, not pytree lists.
    def leaf(value):
        return np.asarray(value, float) if isinstance(value, list) else value

    return Scenario(
        plant=ptype.build(plant_parameters(norm["plant"])),
        controller=CONTROLLERS[cfg["type"]].build(_without(cfg, "type"), ptype.order, ptype.inputs),
        x0=leaf(sc["x0"]),
        **{s: _sines(norm[s], ptype.inputs) for s in paths.SIGNALS},
        **{k: leaf(sc[k]) for k in paths.SCENARIO_SCALARS},
    )


def _sines(table: dict, inputs: int):
    """A signal table as ``Sines`` (one input) or ``ChannelSines``: every field ``[m]``,
    or ``[K, m]`` where a channel sums K sines (channels with fewer get zero terms)."""
    if inputs == 1:
        return Sines(**{k: np.asarray(x, float) if isinstance(x, list) else x
                        for k, x in table.items()})  # fmt: skip
    per = [_channel_table(table, i) for i in range(inputs)]
    own = [max([len(x) for x in c.values() if isinstance(x, list)] or [1]) for c in per]
    terms = max(own)
    fields = {}
    for k in ("amplitude", "omega", "phase"):  # each channel's K_c sines, zero terms after
        cols = [np.r_[np.broadcast_to(np.asarray(c[k], float), (n,)), np.zeros(terms - n)]
                for c, n in zip(per, own, strict=True)]  # fmt: skip
        fields[k] = np.stack(cols, axis=-1)  # [K, m]
    if terms == 1:
        fields = {k: x[0] for k, x in fields.items()}
    offsets = np.array([float(np.sum(c["offset"])) for c in per])
    return ChannelSines(**{**fields, "offset": offsets})


# --- axes -------------------------------------------------------------------------------


def _grid_values(field: str, val: Any) -> tuple[tuple, str]:
    if isinstance(val, list):
        numeric = all(isinstance(x, int | float) and not isinstance(x, bool) for x in val)
        # Numbers are checked at once by the axis's range (10^6 values: 0.1 s, not 60 s).
        vals, spacing = (val if numeric else [v.number(field, x) for x in val]), ""
    elif isinstance(val, dict) and len(val) == 1 and next(iter(val)) in ("linspace", "logspace"):
        spacing, args = next(iter(val.items()))
        ok = isinstance(args, list) and len(args) == 3 and isinstance(args[2], int)
        if not ok or isinstance(args[2], bool) or args[2] < 1:
            v.fail(field, val, f"{{{spacing} = [lo, hi, n]}} with an integer n >= 1")
        lo, hi, n = v.number(field, args[0]), v.number(field, args[1]), args[2]
        v.fits(field, val, n * 8 * 4, f"a grid axis of {n:,} values")
        if spacing == "logspace" and not (lo > 0 and hi > 0):
            v.fail(field, val, "logspace bounds > 0")
        space = np.linspace if spacing == "linspace" else np.geomspace
        vals = list(space(lo, hi, n))
    else:
        v.fail(field, val, "a list of values, {linspace = [lo, hi, n]} or {logspace = [lo, hi, n]}")
    if not vals:
        v.fail(field, val, "at least one value (an axis with no values)")
    return tuple(map(float, vals)), spacing


def _random_dist(field: str, val: Any) -> tuple[str, tuple]:
    if not (isinstance(val, dict) and len(val) == 1 and next(iter(val)) in DISTRIBUTIONS):
        v.fail(field, val, "{uniform = [lo, hi]}, {loguniform = [lo, hi]} or {normal = [mu, sd]}")
    dist, args = next(iter(val.items()))
    if not (isinstance(args, list) and len(args) == 2):
        v.fail(field, val, f"{{{dist} = [a, b]}}: two numbers")
    a, b = v.number(field, args[0]), v.number(field, args[1])
    if dist in ("uniform", "loguniform") and not a < b:
        v.fail(field, val, "lo < hi")
    if dist == "loguniform" and not a > 0:
        v.fail(field, val, "lo > 0 for loguniform")
    if dist == "normal" and not b >= 0:
        v.fail(field, val, "sd >= 0")
    return dist, (a, b)


def field_range(norm: dict, path: paths.FieldPath) -> v.Range:
    """The declared range of the field an axis varies (its first location)."""
    name, loc = path.locations[0]
    loc = loc[:-1] if isinstance(loc[-1], int) else loc  # x0's component: x0's range
    owner = _nominal(norm, name)
    for step in loc[:-1]:
        owner = getattr(owner, step)
    return getattr(type(owner), "RANGES", {}).get(loc[-1], v.ANY)  # a user's plant: any


def _axes(axes_raw: dict, norm: dict, order: int) -> tuple:
    v.check_keys("axes", axes_raw, ("grid", "zip", "random"))
    axes, seen, placed = [], set(), {}
    for kind in ("grid", "zip", "random"):
        if not isinstance(axes_raw.get(kind, {}), dict):
            v.fail(f"axes.{kind}", axes_raw[kind], "a table of FIELD = values")
        for field, val in axes_raw.get(kind, {}).items():
            where = f"axes.{kind}.{field}"
            path = paths.resolve(field, norm, order)
            if path.canonical in seen:
                v.fail(where, val, "each field on one axis only")
            seen.add(path.canonical)
            for loc in path.locations:  # two names of one value: one would never be run
                if loc in placed:
                    v.fail(
                        where,
                        val,
                        f"a field no other axis sets; {placed[loc]} sets the same value of "
                        f"controller {loc[0]!r}",
                    )
                placed[loc] = where
            rng = field_range(norm, path)
            if kind == "random":
                dist, params = _random_dist(where, val)
                if dist != "normal":  # the support's ends; normal draws are checked drawn
                    rng.check(where, params, allow_nan=False)
                axes.append(Axis(path.canonical, kind, path, dist=dist, params=params))
            else:
                vals, spacing = _grid_values(where, val)
                rng.check(where, vals, allow_nan=False)
                axes.append(Axis(path.canonical, kind, path, values=vals, spacing=spacing))
    if len({len(a.values) for a in axes if a.kind == "zip"}) > 1:
        v.fail("axes.zip", axes_raw.get("zip"), "lists of one common length")
    return tuple(axes)


# --- the scenario table -----------------------------------------------------------------


def _unit_draws(spec: SweepSpec, n: int) -> dict:
    """Uniform(0, 1) draws [n] per random axis (see the module doc for what they depend on)."""
    rnd = [a for a in spec.axes if a.kind == "random"]
    if spec.design == "sobol" and rnd:
        try:
            from scipy.stats import qmc
        except ImportError:
            raise v.SpecError(
                "sweep.design = 'sobol' needs scipy (pip install scipy); or use 'random' or 'lhs'"
            ) from None
        fields = sorted(a.field for a in rnd)  # axis order in the file does not matter
        u = qmc.Sobol(len(fields), scramble=True, seed=spec.seed).random(n)
        return {f: u[:, i] for i, f in enumerate(fields)}
    out = {}
    for a in rnd:
        rng = np.random.default_rng([spec.seed, zlib.crc32(a.field.encode())])
        if spec.design == "lhs":
            out[a.field] = (rng.permutation(n) + rng.random(n)) / n
        else:
            out[a.field] = rng.random(n)
    return out


def _from_unit(dist: str, params: tuple, u: np.ndarray) -> np.ndarray:
    a, b = params
    if dist == "uniform":
        return a + (b - a) * u
    if dist == "loguniform":
        return np.exp(np.log(a) + (np.log(b) - np.log(a)) * u)
    from statistics import NormalDist

    z = np.vectorize(NormalDist().inv_cdf)(np.clip(u, 1e-16, 1 - 1e-16))
    return a + b * z


def scenario_table(spec: SweepSpec):
    """One row per trajectory (row i is batch element i): the varied fields' values."""
    import pandas as pd

    grid = [a for a in spec.axes if a.kind == "grid"]
    zipped = [a for a in spec.axes if a.kind == "zip"]
    factors = [list(a.values) for a in grid]
    if zipped:
        factors.append(list(zip(*(a.values for a in zipped), strict=True)))
    points = list(itertools.product(*factors)) if factors else [()]
    S = spec.samples
    cols: dict[str, np.ndarray] = {}
    for j, a in enumerate(grid):
        cols[a.field] = np.repeat([p[j] for p in points], S)
    for j, a in enumerate(zipped):
        cols[a.field] = np.repeat([p[len(grid)][j] for p in points], S)
    draws = _unit_draws(spec, S)
    for a in spec.axes:
        if a.kind == "random":
            cols[a.field] = np.tile(_from_unit(a.dist, a.params, draws[a.field]), len(points))
            where = f"axes.random.{a.path.name} (a drawn value)"
            field_range(spec.raw, a.path).check(where, cols[a.field], allow_nan=False)
    # copy=False: one block per column, not a consolidating 2-D copy (0.2 s at 1e6 rows)
    return pd.DataFrame(cols, index=pd.RangeIndex(spec.n_rows, name="row"), copy=False)


# --- the batched pytree -----------------------------------------------------------------


def broadcast(tree: Any, n: int) -> Any:
    """Every leaf of a scalar-leaf pytree repeated along a new leading axis of length n."""
    return jax.tree.map(
        lambda a: np.broadcast_to(np.asarray(a, float), (n, *np.shape(a))).copy(), tree
    )


def shared_leaves(spec: SweepSpec, controller: str) -> Any:
    """``batching.BatchRunner``'s ``shared`` for ``batch``: True for every leaf of the
    controller's scenario that no axis sets (the same in every row of every chunk)."""
    mask = jax.tree.map(lambda _: True, spec.nominal(controller))
    for a in spec.axes:
        loc = a.path.location(controller)
        if loc is not None:
            leaf = tuple(step for step in loc if not isinstance(step, int))  # x0, not x0[i]
            mask = paths.replace_at(mask, leaf, False)
    return mask


def batch(spec: SweepSpec, controller: str, table) -> Scenario:
    """The batched ``Scenario`` of ``table``'s rows for one controller (every leaf [n, ...]).

    Every value is checked against its declared range and the relations between fields
    (gbar >= g_low, ...); a bad row is a ValueError naming the field.
    """
    scn = broadcast(spec.nominal(controller), len(table))
    for a in spec.axes:
        loc = a.path.location(controller)
        if loc is not None and a.field in table:
            scn = paths.assign(scn, loc, table[a.field].to_numpy(float))
    check_tree(scn, f"controllers.{controller} scenario")
    return scn
