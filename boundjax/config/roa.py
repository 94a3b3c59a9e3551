"""The [roa] table of a region-of-attraction spec -> a typed, validated ``RoaSpec``.

A ROA spec is an ordinary sweep spec (``sweeps/roa_*.toml``) with one more table::

    [roa]
    axes = ["theta0", "theta_dot0"]   # the map's two axes: fields of [axes.grid] (a grid)
                                      #   or of [axes.random] (a quasi-random set, sobol)
    window = 5.0        # w (s): success iff no divergence and |e| <= scenario.band on
                        #   the final window [T - w, T], i.e. settling_time <= T - w
    early = 1.0         # (s) a divergence before this is "diverged_early", after it "_late"
    modes = ["sampled", "continuous"]  # run the spec once per sim.mode (default: [sim])
    sample_times = [0.005, 0.01, 0.02]  # optional: run once per Ts, n_steps = horizon / Ts,
    horizon = 20.0                      #   so every Ts is judged over the same T (a study)
    colour = "entry_time"              # colour scale of successes: or "e_final"
    region = [[-1.5, 1.5], [-2.0, 2.0]]  # a state box (one [lo, hi] per state): where
                                         #   bounds = "from_plant" takes its bounds
    region_t = [0.0, 20.0]               # its time range (default [0, T])
    companions = ["roa_claim_ts.toml"]   # other ROA specs, run into DIR/companions/NAME
                                         #   and summarised in this report
    [roa.claim]                          # optional: the paper's comparison claim
    proposal = "proposal"                # a bound controller
    baselines = ["afc_floor", "afc_none"]
    axis = "theta0"                      # one map axis; the claim is read on the line
    at = 0.0                             #   where the other map axis == at
    threshold = 0.3                      # the paper's |theta0| > 0.3
    [roa.refine]                         # optional: an adaptive map (jobs.refine)
    coarse = 51                          # the first grid, per map axis
    levels = 5                           # halvings: target = (coarse - 1) 2^levels + 1
    target = 1601                        # (or give two of the three)
    uniform = 201                        # a uniform map measured for the cost comparison
                                         #   (0: none; (target - 1) % (uniform - 1) == 0)
    extra = 2                            # batches after the last level, for the cells its
                                         #   points reopened; cells still disagreeing then
                                         #   are ``unresolved`` in roa.parquet

Further grid axes (at most two, e.g. ``controller.gain`` or ``scenario.Ts``) are *study*
axes: the same map is computed for each of their values in the same batched sweep. With
``sample_times`` + ``horizon`` there is one sweep per Ts (n_steps is structure) at the same
T, and ``scenario.Ts`` becomes a study axis all the same. Every axis keeps its resolved
``FieldPath``; ``RoaSpec.scenario(name, values)`` applies study values to a controller's
nominal scenario through it.

``bounds = "from_plant"`` in a bound controller's table fills its fbar, g_low and gbar
(and nu, if unset, from the region's last state axis) with ``analysis.estimate`` of the
spec's plant over [roa] region x region_t, before the sweep spec is parsed; setting
g_low as well is an error.

Example:
    >>> raw = {"sim": {"n_steps": 10}, "scenario": {"Ts": 0.01, "x0": [0.0]},
    ...        "plant": {"type": "first_order"}, "reference": {},
    ...        "controllers": {"c": {"alpha": 1.0, "g_low": 1.0, "gain": 1.0}},
    ...        "axes": {"grid": {"scenario.x0.0": [0.1, 0.2], "controller.gain": [1.0, 2.0],
    ...                          "plant.g0": [1.0, 2.0]}},
    ...        "roa": {"axes": ["scenario.x0.0", "plant.g0"], "window": 0.05}}
    >>> rspec = parse(raw)
    >>> rspec.x.label, [a.field for a in rspec.study], rspec.horizons
    ('scenario.x0.0', ['controller.gain'], (0.1,))
    >>> float(rspec.scenario("c", (2.0,)).controller.gain)
    2.0
"""

from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np

from boundjax.config import paths
from boundjax.config import sweep as specmod
from boundjax.config import validate as v
from boundjax.config.registry import plant_parameters, plant_type
from boundjax.engine import analysis, plants
from boundjax.engine.simulate import MODES, Scenario

COLOURS = ("entry_time", "e_final")
ROA_KEYS = {
    "axes": None,
    "window": None,
    "early": 1.0,
    "modes": None,
    "sample_times": None,
    "horizon": None,
    "colour": "entry_time",
    "region": None,
    "region_t": None,
    "claim": None,
    "companions": [],
    "refine": None,
}
REFINE_KEYS = {"coarse": None, "levels": None, "target": None, "uniform": 0, "extra": 2}
MIN_COARSE = 33  # the coarsest first grid that ``target`` alone picks
CLAIM_KEYS = {"proposal": None, "baselines": None, "axis": "theta0", "at": 0.0, "threshold": 0.3}
STATE_PREFIX = "scenario.x0."  # a map axis over an initial state component


@dataclasses.dataclass(frozen=True)
class Run:
    """One sweep of a job: its folder name, sim.mode, sample time (None: the spec's own)
    and the ``SweepSpec`` with those overrides."""

    key: str
    mode: str
    Ts: float | None
    spec: specmod.SweepSpec

    @property
    def horizons(self) -> tuple:
        """T = n_steps * Ts (s) over the spec's Ts values."""
        return horizons(self.spec)


@dataclasses.dataclass(frozen=True)
class RoaAxis:
    """A map or study axis: its column in roa.parquet (``label``, as written in the spec),
    its resolved ``path``, and the sweep ``axis`` it comes from (None for the Ts of
    ``sample_times``, which is a run of its own)."""

    label: str
    path: paths.FieldPath
    axis: specmod.Axis | None = None

    @property
    def field(self) -> str:
        """The canonical field (``scenario.x0.0``, ``controller.q``)."""
        return self.path.canonical

    @property
    def span(self) -> tuple:
        """(lo, hi) of the axis' grid values or of its distribution's parameters."""
        vals = self.axis.values or self.axis.params
        return (min(vals), max(vals))


@dataclasses.dataclass(frozen=True)
class Claim:
    """[roa.claim]: the proposal's and baselines' radii along ``axis`` on the line
    ``other == at``, against the paper's ``threshold``."""

    proposal: str
    baselines: tuple
    axis: RoaAxis
    other: RoaAxis
    at: float
    threshold: float


@dataclasses.dataclass(frozen=True)
class Refine:
    """[roa.refine]: an adaptive map on the lattice of ``target`` points per map axis,
    started from every 2^levels-th lattice point (``coarse`` per axis); ``uniform``: the
    resolution of a uniform map run for the cost comparison (0: none)."""

    coarse: int
    levels: int
    target: int
    uniform: int = 0
    extra: int = 2  # batches after the last level for cells reopened by its points

    @property
    def step(self) -> int:
        """The coarse grid's step in lattice points, 2^levels."""
        return 2**self.levels

    @staticmethod
    def lattice(axis: RoaAxis, n: int) -> np.ndarray:
        """The ``n`` values of a map axis's lattice, exactly as a ``{linspace = [lo, hi,
        n]}`` (or logspace) grid axis of the sweep spec would hold them."""
        lo, hi = axis.axis.values[0], axis.axis.values[-1]
        space = np.linspace if axis.axis.spacing == "linspace" else np.geomspace
        return np.array([float(a) for a in space(lo, hi, n)])


@dataclasses.dataclass(frozen=True)
class RoaSpec:
    """A validated ROA job.

    Attributes:
        runs: the sweeps, one per mode (x sample time), as ``Run``.
        x, y: the map axes (``RoaAxis``); study: the further axes (0-2, and Ts).
        window, early: the success criterion (s); colour: "entry_time" or "e_final".
        region, region_t: the state box and time range of "from_plant" (or None).
        claim: the ``Claim`` or None; companions: paths of companion ROA specs.
        from_plant: controller name -> the ``analysis.Bounds`` that filled it.
        refine: the ``Refine`` of [roa.refine], or None (a uniform map).
    """

    name: str
    runs: tuple
    x: RoaAxis
    y: RoaAxis
    study: tuple
    window: float
    early: float
    colour: str
    region: tuple | None
    region_t: tuple | None
    claim: Claim | None
    companions: tuple
    from_plant: dict
    refine: Refine | None = None
    rows: int | None = None  # --rows: points per map axis, passed on to the companions

    @property
    def base(self) -> specmod.SweepSpec:
        """The first run's sweep (the structure every run shares but sim.mode and Ts)."""
        return self.runs[0].spec

    @property
    def modes(self) -> list:
        return list(dict.fromkeys(r.mode for r in self.runs))

    @property
    def labels(self) -> dict:
        """Canonical field -> its column name in roa.parquet, for the map and study axes."""
        return {a.field: a.label for a in (self.x, self.y, *self.study)}

    @property
    def study_labels(self) -> list:
        return [a.label for a in self.study]

    @property
    def horizons(self) -> tuple:
        """The distinct horizons T (s) of every run, ascending."""
        return tuple(sorted({float(h) for r in self.runs for h in r.horizons}))

    @property
    def state_map(self) -> bool:
        """The map is over two initial state components (theta0 x theta_dot0 of the
        cart-pole; x0.0 x x0.2 of an order-3 plant, ...)."""
        return all(a.field.startswith(STATE_PREFIX) for a in (self.x, self.y))

    @property
    def state_axes(self) -> tuple:
        """The state components (i, j) of the x and y axes of a ``state_map``."""
        return tuple(int(a.field[len(STATE_PREFIX) :]) for a in (self.x, self.y))

    def scenario(self, name: str, values: tuple = ()) -> Scenario:
        """Controller ``name``'s nominal scenario with the study axes at ``values``."""
        scn = self.base.nominal(name)
        for a, val in zip(self.study, values, strict=True):
            loc = a.path.location(name)
            if loc is not None:
                scn = paths.assign(scn, loc, float(val))
        return scn


def horizons(spec: specmod.SweepSpec) -> tuple:
    """T = n_steps * Ts (s) over a sweep's Ts values (its scenario.Ts axis or its Ts)."""
    ts = [a.values for a in spec.axes if a.field == "scenario.Ts"]
    values = ts[0] if ts else [spec.nominal(spec.controllers[0]).Ts]
    return tuple(spec.sim.n_steps * float(t) for t in values)


def load(path: str | Path, rows: int | None = None) -> RoaSpec:
    """Read a TOML ROA spec (a sweep spec with a [roa] table) and validate it; ``rows``:
    points per map axis instead of the spec's (``with_rows``)."""
    path = Path(path)
    return parse(specmod.read_toml(path), base=path.parent, rows=rows)


def with_rows(raw: dict, rows: int) -> dict:
    """``raw`` with ``rows`` points per map axis (``boundjax roa --rows``), to try a spec small.

    A grid map axis becomes ``{linspace = [lo, hi, rows]}`` over its own ends (a logspace
    stays one), a quasi-random map draws rows^2 points, and ``[roa.refine]`` starts from a
    coarse grid of ``rows`` with its levels (no uniform comparison map).

    Example:
        >>> raw = {"axes": {"grid": {"theta0": {"linspace": [-1.0, 1.0, 121]},
        ...                          "theta_dot0": [-2.0, 0.0, 2.0]}},
        ...        "roa": {"axes": ["theta0", "theta_dot0"]}}
        >>> with_rows(raw, 5)["axes"]["grid"]
        {'theta0': {'linspace': [-1.0, 1.0, 5]}, 'theta_dot0': {'linspace': [-2.0, 2.0, 5]}}
    """
    rows = v.integer("--rows", rows, 2)
    raw = copy.deepcopy(raw)
    roa = raw.get("roa") if isinstance(raw.get("roa"), dict) else {}
    names = roa.get("axes") if isinstance(roa.get("axes"), list) else []
    wanted = {paths.canonical(n) for n in names if isinstance(n, str)}
    axes = raw.get("axes") if isinstance(raw.get("axes"), dict) else {}
    grid = axes.get("grid") if isinstance(axes.get("grid"), dict) else {}
    for key, val in grid.items():
        if paths.canonical(key) not in wanted:
            continue
        if isinstance(val, dict) and len(val) == 1 and next(iter(val)) in ("linspace", "logspace"):
            kind, params = next(iter(val.items()))
            grid[key] = {kind: [*list(params)[:2], rows]}
        elif isinstance(val, list) and val and all(isinstance(x, int | float) for x in val):
            grid[key] = {"linspace": [float(min(val)), float(max(val)), rows]}
    random = axes.get("random") if isinstance(axes.get("random"), dict) else {}
    if any(paths.canonical(k) in wanted for k in random):
        raw.setdefault("sweep", {})["samples"] = rows * rows
    if isinstance(roa.get("refine"), dict):
        kept = {k: x for k, x in roa["refine"].items() if k not in ("target", "uniform")}
        roa["refine"] = {**kept, "coarse": rows, "levels": kept.get("levels") or 2}
    return raw


def parse(raw: dict, base: str | Path | None = None, rows: int | None = None) -> RoaSpec:
    """Validate a ROA spec dict (``base``: the folder companion paths are relative to;
    ``rows``: points per map axis, ``with_rows``)."""
    raw = copy.deepcopy(raw) if rows is None else with_rows(raw, rows)
    if not isinstance(raw.get("roa"), dict):
        v.fail("roa", raw.get("roa"), specmod.missing_table(raw, "roa"))
    roa = v.table("roa", raw.pop("roa"), ROA_KEYS, required=("window",))
    window = v.number("roa.window", roa["window"], v.POSITIVE)
    early = v.number("roa.early", roa["early"], v.NON_NEGATIVE)
    v.choice("roa.colour", roa["colour"], COLOURS)
    # "from_plant" must be resolved before the sweep spec is parsed (it rejects the key).
    region = _region(roa["region"], raw)
    region_t = None if roa["region_t"] is None else _pair("roa.region_t", roa["region_t"])
    resolved = resolve_from_plant(raw, region, region_t)
    runs = _runs(roa, raw)
    spec0 = runs[0].spec
    x, y, study = _axes(roa["axes"], spec0)
    if roa["sample_times"] is not None:
        if any(a.field == "scenario.Ts" for a in spec0.axes):
            v.fail("roa.sample_times", roa["sample_times"], "absent when scenario.Ts is an axis")
        if len(study) == 2:
            v.fail("roa.sample_times", roa["sample_times"], "at most one other study axis")
        ts_path = paths.resolve("scenario.Ts", spec0.raw, spec0.order)
        study = (*study, RoaAxis("scenario.Ts", ts_path))
    horizon = min(min(r.horizons) for r in runs)
    if not window < horizon:
        v.fail("roa.window", window, f"< the shortest horizon n_steps * Ts = {horizon:g} s")
    return RoaSpec(
        name=spec0.name,
        runs=runs,
        x=x,
        y=y,
        study=study,
        window=window,
        early=early,
        colour=roa["colour"],
        region=region,
        region_t=region_t,
        claim=_claim(roa["claim"], spec0, x, y),
        companions=_companions(roa["companions"], base),
        from_plant=resolved,
        refine=_refine(roa, x, y),
        rows=rows,
    )


def _runs(roa: dict, raw: dict) -> tuple:
    """One ``Run`` per mode x sample time."""
    modes = roa["modes"]
    if modes is None:
        modes = [raw.get("sim", {}).get("mode", "sampled")]
    if not (isinstance(modes, list) and modes and len(set(modes)) == len(modes)):
        v.fail("roa.modes", modes, f"a non-empty list of distinct modes from {list(MODES)}")
    for m in modes:
        v.choice("roa.modes", m, MODES)
    runs = []
    for m in modes:
        for ts, n_steps in _sample_times(roa):
            r = copy.deepcopy(raw)
            r.setdefault("sim", {})["mode"] = m
            if ts is not None:
                r["sim"]["n_steps"] = n_steps
                r.setdefault("scenario", {})["Ts"] = ts
            key = m if ts is None else f"{m}-Ts{ts:g}"
            runs.append(Run(key, m, ts, specmod.parse(r)))
    return tuple(runs)


def _sample_times(roa: dict) -> list:
    """[(Ts, n_steps)] of ``sample_times`` x ``horizon``, or [(None, None)]."""
    times, horizon = roa["sample_times"], roa["horizon"]
    if times is None:
        if horizon is not None:
            v.fail("roa.horizon", horizon, "absent without roa.sample_times (T = n_steps Ts)")
        return [(None, None)]
    if not (isinstance(times, list) and times and len(set(times)) == len(times)):
        v.fail("roa.sample_times", times, "a non-empty list of distinct sample times (s)")
    if horizon is None:
        v.fail("roa.horizon", None, "a horizon T (s) (required with roa.sample_times)")
    T = v.number("roa.horizon", horizon, v.POSITIVE)
    out = []
    for ts in times:
        ts = v.number("roa.sample_times", ts, v.POSITIVE)
        n = round(T / ts)
        if n < 1 or abs(n * ts - T) > 1e-9 * T:
            v.fail("roa.sample_times", ts, f"a sample time that divides roa.horizon = {T:g} s")
        out.append((ts, n))
    return out


def _pair(field: str, val: Any) -> tuple:
    """[lo, hi] with lo <= hi, as a tuple of floats."""
    if not (isinstance(val, list) and len(val) == 2):
        v.fail(field, val, "[lo, hi] with lo <= hi")
    lo, hi = (v.number(field, a) for a in val)
    if not lo <= hi:
        v.fail(field, val, "[lo, hi] with lo <= hi")
    return (lo, hi)


def _region(val: Any, raw: dict) -> tuple | None:
    if val is None:
        return None
    try:
        ptype = plant_type(raw.get("plant", {}))
        order = ptype.order * ptype.inputs
    except (v.SpecError, AttributeError):
        order = None  # the sweep spec's parser reports the plant by name
    if order is None or not (isinstance(val, list) and len(val) == order):
        v.fail("roa.region", val, f"{order} pairs [lo, hi], one per state of the plant")
    return tuple(_pair(f"roa.region[{i}]", p) for i, p in enumerate(val))


def _plant(plant_cfg: dict):
    """The unbatched plant of a raw [plant] table, defaults filled. Unknown or non-numeric
    keys are skipped here: the sweep spec's parser reports them by name."""
    ptype = plant_type(plant_cfg)
    defaults = ptype.defaults()
    given = {
        k: float(val)
        for k, val in plant_parameters(plant_cfg).items()
        if k in defaults and isinstance(val, int | float) and not isinstance(val, bool)
    }
    return ptype.build({**defaults, **given})


def _t_range(raw: dict, region_t) -> tuple:
    """region_t, or [0, T] from the raw spec (the sweep parser reports a missing field)."""
    if region_t is not None:
        return region_t
    try:
        return (0.0, float(raw["sim"]["n_steps"]) * float(raw["scenario"]["Ts"]))
    except (KeyError, TypeError, ValueError):
        return (0.0, 0.0)


def resolve_from_plant(raw: dict, region, region_t) -> dict:
    """Replace ``bounds = "from_plant"`` in bound controllers by fbar, g_low, gbar (and nu)
    estimated over ``region`` x ``region_t`` (in place). Returns name -> ``Bounds``."""
    out = {}
    for name, cfg in raw.get("controllers", {}).items():
        if not isinstance(cfg, dict) or "bounds" not in cfg:
            continue
        where = f"controllers.{name}"
        v.choice(f"{where}.bounds", cfg["bounds"], ("from_plant",))
        if cfg.get("type", "bound") != "bound":
            v.fail(f"{where}.bounds", "from_plant", "a controller of type 'bound'")
        if region is None:
            v.fail("roa.region", None, f"a state box (required by {where}.bounds = 'from_plant')")
        for key in ("fbar", "g_low", "gbar"):
            if key in cfg:
                v.fail(f"{where}.{key}", cfg[key], "absent: bounds = 'from_plant' sets it")
        plant = _plant(raw.get("plant", {}))
        if plants.inputs(plant) > 1:
            out[name] = _from_plant_mimo(cfg, plant, region, _t_range(raw, region_t))
            continue
        b = analysis.estimate(plant, region, _t_range(raw, region_t))
        if not b.g_low > 0:
            v.fail(
                "roa.region",
                [list(p) for p in region],
                f"a box where g > 0 (g_low = {b.g_low:.4g} at x = {b.argmin_g[:-1].tolist()}: "
                "the plant loses control authority there)",
            )
        del cfg["bounds"]
        cfg.update(b.as_dict())
        _nu_from_region(cfg, plant, region, "unit_vector")
        out[name] = b
    return out


def _from_plant_mimo(cfg: dict, plant, region, t_range) -> dict:
    """``resolve_from_plant`` for an m-input plant: the bounds of the controller's law
    (``analysis.estimate_mimo``) and nu, the bound of y' = [y_1'..y_m'] in its norm."""
    law = cfg.get("law", "unit_vector")
    b = analysis.estimate_mimo(plant, region, t_range, law)
    low = np.min(b.g_low)
    if not low > 0:
        v.fail("roa.region", [list(p) for p in region],
               f"a box where the law's lower bound of G is > 0 (g_low = {low:.4g})")  # fmt: skip
    del cfg["bounds"]
    cfg.update(b.as_dict())
    _nu_from_region(cfg, plant, region, law)
    return b


def _nu_from_region(cfg: dict, plant, region, law: str) -> None:
    """nu_k, the bound of y^(k) over the region in the law's norm, where not given (order
    2: the paper's nu, of theta'; m inputs: of [y_1^(k)..y_m^(k)], Euclidean for the
    unit-vector law, the largest component for the componentwise one)."""
    m = plants.inputs(plant)
    for k in range(1, plant.order):
        key = "nu" if k == 1 else f"nu{k}"
        peaks = [max(abs(lo), abs(hi)) for lo, hi in region[k * m : (k + 1) * m]]
        if key not in cfg:
            euclid = m > 1 and law == "unit_vector"
            cfg[key] = float(np.sqrt(np.sum(np.square(peaks)))) if euclid else max(peaks)


def _map_axes(names: Any, spec: specmod.SweepSpec) -> tuple:
    """The two map axes as ``RoaAxis`` (labels as written in roa.axes)."""
    if not (isinstance(names, list) and len(names) == 2 and all(isinstance(n, str) for n in names)):
        v.fail("roa.axes", names, "two field names, e.g. ['theta0', 'theta_dot0']")
    canon = [paths.canonical(n) for n in names]
    if canon[0] == canon[1]:
        v.fail("roa.axes", names, "two different fields")
    by_field = {a.field: a for a in spec.axes}
    for n, c in zip(names, canon, strict=True):
        if c not in by_field or by_field[c].kind == "zip":
            v.fail("roa.axes", n, "a field of [axes.grid] or [axes.random] of this spec")
    if len({by_field[c].kind for c in canon}) != 1:
        v.fail("roa.axes", names, "both grid axes or both random axes")
    pairs = zip(names, canon, strict=True)
    return tuple(RoaAxis(n, by_field[c].path, by_field[c]) for n, c in pairs)


def _axes(names: Any, spec: specmod.SweepSpec) -> tuple:
    """(x, y, study): the map axes and the further grid axes of the sweep."""
    x, y = _map_axes(names, spec)
    zipped = [a.path.name for a in spec.axes if a.kind == "zip"]
    if zipped:
        v.fail("axes.zip", zipped, "no [axes.zip] in a ROA spec")
    others = [a for a in spec.axes if a.field not in (x.field, y.field)]
    if any(a.kind == "random" for a in others):
        v.fail(
            "axes.random",
            [a.field for a in others if a.kind == "random"],
            "only the two roa.axes (a map has one trajectory per point)",
        )
    if x.axis.kind == "grid" and spec.samples != 1:
        v.fail("sweep.samples", spec.samples, "1 for a grid map")
    if len(others) > 2:
        v.fail("axes.grid", [a.field for a in others], "at most two study axes besides roa.axes")
    return x, y, tuple(RoaAxis(a.path.name, a.path, a) for a in others)


def _claim(claim: Any, spec: specmod.SweepSpec, x: RoaAxis, y: RoaAxis) -> Claim | None:
    if claim is None:
        return None
    c = v.table("roa.claim", claim, CLAIM_KEYS)
    names = list(spec.controllers)
    if c["proposal"] not in names or spec.controller_type(c["proposal"]) != "bound":
        v.fail("roa.claim.proposal", c["proposal"], f"a bound controller of {names}")
    bl = c["baselines"]
    if not (isinstance(bl, list) and bl and all(b in names and b != c["proposal"] for b in bl)):
        v.fail("roa.claim.baselines", bl, f"a list of other controllers of {names}")
    axis = paths.canonical(v.string("roa.claim.axis", c["axis"]))
    if axis not in (x.field, y.field):
        v.fail("roa.claim.axis", c["axis"], f"one of roa.axes {[x.label, y.label]}")
    on, other = (x, y) if axis == x.field else (y, x)
    return Claim(
        proposal=c["proposal"],
        baselines=tuple(bl),
        axis=on,
        other=other,
        at=v.number("roa.claim.at", c["at"]),
        threshold=v.number("roa.claim.threshold", c["threshold"], v.POSITIVE),
    )


def _refine(roa: dict, x: RoaAxis, y: RoaAxis) -> Refine | None:
    """[roa.refine], validated: two of coarse, levels, target (or target alone)."""
    if roa["refine"] is None:
        return None
    r = v.table("roa.refine", roa["refine"], REFINE_KEYS)
    for a in (x, y):
        if a.axis.kind != "grid" or a.axis.spacing not in ("linspace", "logspace"):
            v.fail(
                f"axes.{a.axis.kind}.{a.label}",
                a.axis.values or a.axis.params,
                "a {linspace = [lo, hi, n]} or {logspace = ...} grid axis with [roa.refine]",
            )
    if roa["companions"]:
        v.fail("roa.companions", roa["companions"], "absent with [roa.refine]")
    coarse, levels, target = (
        None if r[k] is None else v.integer(f"roa.refine.{k}", r[k], lo)
        for k, lo in (("coarse", 2), ("levels", 1), ("target", 3))
    )
    if levels is None and target is not None and coarse is None:
        fits = [n for n in range(1, 31) if (target - 1) % 2**n == 0]
        fits = [n for n in fits if (target - 1) // 2**n + 1 >= MIN_COARSE] or fits[:1]
        if not fits:
            v.fail(
                "roa.refine.target", target, "an odd number (target - 1 = (coarse - 1) 2^levels)"
            )
        levels = fits[-1]
    if levels is None:
        if coarse is None or target is None:
            v.fail("roa.refine", roa["refine"], "two of coarse, levels, target (or target alone)")
        ratio = (target - 1) / (coarse - 1)
        levels = round(math.log2(ratio)) if ratio >= 2 else 0
        if levels < 1 or (coarse - 1) * 2**levels + 1 != target:
            v.fail("roa.refine.target", target, f"(coarse - 1) 2^levels + 1 with coarse = {coarse}")
    if coarse is None:
        if (target - 1) % 2**levels:
            v.fail(
                "roa.refine.target", target, f"(coarse - 1) 2^{levels} + 1 for an integer coarse"
            )
        coarse = (target - 1) // 2**levels + 1
    want = (coarse - 1) * 2**levels + 1
    # The lattice's points as cells and flags (a few arrays of 8 bytes each per point).
    v.fits("roa.refine.levels", levels, want**2 * 32, f"a {want:,} x {want:,} lattice")
    if target is not None and target != want:
        v.fail("roa.refine.target", target, f"(coarse - 1) 2^levels + 1 = {want}")
    uniform = v.integer("roa.refine.uniform", r["uniform"], 0)
    if uniform == 1 or (uniform and (want - 1) % (uniform - 1)):
        v.fail("roa.refine.uniform", uniform, f"0, or n >= 2 with (n - 1) dividing {want - 1}")
    extra = v.integer("roa.refine.extra", r["extra"], 0)
    return Refine(coarse, levels, want, uniform, extra)


def _companions(comps: Any, base: str | Path | None) -> tuple:
    if not (isinstance(comps, list) and all(isinstance(c, str) for c in comps)):
        v.fail("roa.companions", comps, "a list of spec paths (relative to this spec)")
    base = Path(base) if base is not None else Path.cwd()
    out = []
    for c in comps:
        p = (base / c).resolve()
        if not p.is_file():
            v.fail("roa.companions", c, f"an existing spec file (looked for {str(p)!r})")
        out.append(p)
    return tuple(out)
