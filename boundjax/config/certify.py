"""The [certify] table of a certificate spec -> a typed, validated ``CertifySpec``.

A certificate spec is a sweep spec whose random axes are the uncertainty (no grid or zip
axes; ``design = "random"``, so rows are independent draws) with one more table::

    [certify]
    require = "success and peak_u <= 50"   # per trajectory; clauses joined by "and"
                        #   (a string, or a list of clause strings): "success" is the ROA
                        #   rule (not diverged and |e| <= scenario.band over [T - window, T]),
                        #   or METRIC OP VALUE with METRIC a field of engine.metrics.Metrics,
                        #   OP one of <= < >= > == != and VALUE a number (true/false for
                        #   diverged, with == or !=)
    window = 5.0        # (s) the final window of "success"
    method = "chernoff" # "chernoff" | "worst_case" | "sequential" (engine.probability)
    epsilon = 0.02      # certified: p <= epsilon (every method); chernoff also states
                        #   |p_hat - p| <= epsilon (Hoeffding, the rows it asks for)
    delta = 1e-3        # 1 - confidence
    width = 0.02        # sequential: stop once the interval is at most this wide
    first = 1000        # sequential: rows at the first look (then 2x, 4x, ... up to most)
    most = 64000        # sequential: rows at the last look
    controllers = ["proposal", "afc"]   # certified (default: every controller)
    radii = [0.5, 1.0, 1.5, 2.0]        # degradation curve: uncertainty radii r (optional)
    curve_samples = 4000                # its rows (drawn once at max(radii))
    fixed = ["disturbance.phase"]       # random axes not scaled by r (drawn in full)
    [certify.search]    # the falsification search (optional)
    method = "cross_entropy"   # "cross_entropy" (sampling, no gradient) | "gradient"
    budget = 256        # cross_entropy: trajectory simulations in all (random sampling,
                        #   the baseline it is reported against, gets as many)
    batch = 32          # cross_entropy: simulations per generation; the first is a
                        #   space-filling (Sobol) design of the box plus the starts
    starts = 8          # starts: the worst sampled rows inside the box
    steps = 30          # gradient: projected gradient ascent steps (optax adam)
    learning_rate = 0.05   # in unit-box coordinates
    sharpness = 100.0   # log-sum-exp temperature: smax exceeds max by <= ln(samples) / this
    radius = 1.0        # the searched box: the axes' supports scaled by this radius
    mode = "auto"       # "forward" (jax.jacfwd) | "reverse" (jax.grad) | "auto"

At radius r every scaled random axis is scaled about its nominal value (the spec's fixed
value of the field): uniform [lo, hi] -> [nom + r (lo - nom), nom + r (hi - nom)];
loguniform the same in log space; normal [mu, sd] -> [nom + r (mu - nom), r sd]. r = 1 is
the spec's own distribution. Uniform and loguniform sets are nested in r, so one draw at
max(radii) serves every radius (sample reuse); a normal axis is not, and each radius then
gets a sweep of its own.

Example:
    >>> parse_requirement("certify.require", "success and peak_u <= 50")
    (Clause(metric='success', op='==', value=True, text='success'), \
Clause(metric='peak_u', op='<=', value=50.0, text='peak_u <= 50'))
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import re
from typing import Any

import numpy as np

from boundjax.config import paths
from boundjax.config import sweep as specmod
from boundjax.config import validate as v
from boundjax.engine.metrics import Metrics
from boundjax.engine.probability import chernoff_samples, schedule, worst_case_samples

METHODS = ("chernoff", "worst_case", "sequential")
OPS = ("<=", "<", ">=", ">", "==", "!=")
BOOLEAN_METRICS = ("diverged",)
METRICS = tuple(f.name for f in dataclasses.fields(Metrics))
SEARCH_MODES = ("auto", "forward", "reverse")
CERTIFY_KEYS = {
    "require": None,
    "window": None,
    "method": "chernoff",
    "epsilon": 0.05,
    "delta": 1e-3,
    "width": None,
    "first": 1000,
    "most": 64000,
    "controllers": None,
    "radii": [],
    "curve_samples": 2000,
    "fixed": [],
    "search": None,
}
SEARCH_METHODS = ("cross_entropy", "gradient")
SEARCH_KEYS = {
    "method": "cross_entropy",
    "budget": 256,
    "batch": 32,
    "starts": 8,
    "steps": 30,
    "learning_rate": 0.05,
    "sharpness": 100.0,
    "radius": 1.0,
    "mode": "auto",
}
_CLAUSE = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(<=|>=|==|!=|<|>)\s*(\S+)\s*$")


@dataclasses.dataclass(frozen=True)
class Clause:
    """One condition on a trajectory's metrics: ``metric op value``. ``metric = "success"``
    is the ROA rule (``value`` True; the window is ``CertifySpec.window``)."""

    metric: str
    op: str
    value: float | bool
    text: str


@dataclasses.dataclass(frozen=True)
class Search:
    method: str
    budget: int
    batch: int
    starts: int
    steps: int
    learning_rate: float
    sharpness: float
    radius: float
    mode: str


@dataclasses.dataclass(frozen=True)
class Scaled:
    """A random axis as the degradation curve scales it: its nominal value and support."""

    axis: specmod.Axis
    nominal: float

    @property
    def field(self) -> str:
        return self.axis.field

    @property
    def nested(self) -> bool:
        """Uniform and loguniform boxes are nested in r (one draw serves every radius)."""
        return self.axis.dist in ("uniform", "loguniform")

    def params(self, r: float) -> tuple:
        """The distribution's parameters at radius r."""
        a, b = self.axis.params
        nom = self.nominal
        if self.axis.dist == "normal":
            return (nom + r * (a - nom), r * b)
        if self.axis.dist == "loguniform":
            ln = math.log(nom)
            return tuple(math.exp(ln + r * (math.log(x) - ln)) for x in (a, b))
        return (nom + r * (a - nom), nom + r * (b - nom))


@dataclasses.dataclass(frozen=True)
class CertifySpec:
    """A validated certificate spec: the sweep (``sweep``), the requirement and the method."""

    sweep: specmod.SweepSpec
    requirement: tuple  # of Clause
    window: float | None
    method: str
    epsilon: float
    delta: float
    width: float | None
    first: int
    most: int
    controllers: tuple
    radii: tuple
    curve_samples: int
    fixed: tuple  # fields not scaled by r
    scaled: tuple  # of Scaled
    search: Search | None

    name = property(lambda self: self.sweep.name)
    seed = property(lambda self: self.sweep.seed)

    @property
    def samples(self) -> int:
        """Rows of a chernoff or worst_case run; the last look of a sequential one."""
        if self.method == "chernoff":
            return chernoff_samples(self.epsilon, self.delta)
        if self.method == "worst_case":
            return worst_case_samples(self.epsilon, self.delta)
        return self.most

    @property
    def looks(self) -> tuple:
        """The sequential rule's fixed schedule (rows at each look)."""
        return schedule(self.first, self.most)

    @property
    def horizon(self) -> float:
        """T = n_steps x Ts at the nominal Ts (s)."""
        return self.sweep.sim.n_steps * float(self.sweep.raw["scenario"]["Ts"])

    @property
    def band(self) -> float:
        """The scenario's band (the spec's value)."""
        return float(self.sweep.raw["scenario"].get("band", math.nan))

    @property
    def text(self) -> str:
        """The requirement as one line."""
        return " and ".join(c.text for c in self.requirement)

    def horizons(self, columns) -> np.ndarray | float:
        """T per row: n_steps x the row's Ts (``scenario.Ts`` a random axis) or the nominal."""
        if "scenario.Ts" in columns:
            return self.sweep.sim.n_steps * np.asarray(columns["scenario.Ts"], float)
        return self.horizon

    def violated(self, columns) -> np.ndarray:
        """Per row: True where the requirement fails (a NaN metric fails: unknown is not
        met). ``columns``: a DataFrame or a dict of metric arrays ``[N]``."""
        bad = None
        for c in self.requirement:
            ok = _holds(c, columns, self.horizons(columns), self.window)
            bad = ~ok if bad is None else bad | ~ok
        return np.asarray(bad, bool)

    def score(self, columns) -> np.ndarray:
        """Per row: how close to failing (> 0: failed), from the metrics alone, the largest
        over the clauses of (metric - bound) / |bound| (a ranking of sampled rows for the
        worst-case search's starts)."""
        out = None
        band = columns["scenario.band"] if "scenario.band" in columns else self.band
        for c in self.requirement:
            s = _score(c, columns, self.horizons(columns), self.window, band)
            out = s if out is None else np.fmax(out, s)
        return np.nan_to_num(np.asarray(out, float), nan=np.inf)

    def rows_spec(self, samples: int, seed: int | None = None) -> specmod.SweepSpec:
        """The sweep of ``samples`` draws (another ``seed``: an independent set of rows)."""
        raw = copy.deepcopy(self.sweep.raw)
        raw["sweep"]["samples"] = samples
        if seed is not None:
            raw["sweep"]["seed"] = seed
        return specmod.parse(raw, ("certify",))

    def scaled_spec(self, r: float, samples: int, seed: int | None = None) -> specmod.SweepSpec:
        """The sweep whose scaled axes are drawn at radius r (``samples`` rows)."""
        raw = copy.deepcopy(self.sweep.raw)
        raw["sweep"]["samples"] = samples
        if seed is not None:
            raw["sweep"]["seed"] = seed
        rnd = raw["axes"]["random"]
        for s in self.scaled:
            rnd[s.axis.path.name] = {s.axis.dist: list(s.params(r))}
        try:
            return specmod.parse(raw, ("certify",))
        except ValueError as err:  # a SpecError, or a range check's ValueError
            raise v.SpecError(f"certify.radii: at r = {r:g}: {err}") from None


def load(path, **overrides) -> CertifySpec:
    """Read and validate a certificate spec file; ``method=`` etc. override [certify] keys."""
    raw = specmod.read_toml(path)
    for k, val in overrides.items():
        if val is not None:
            raw.setdefault("certify", {})[k] = val
    return parse(specmod.parse(raw, ("certify",)))


def parse(spec: specmod.SweepSpec) -> CertifySpec:
    """Validate ``spec``'s [certify] table (``spec`` parsed with ``extra=("certify",)``)."""
    if "certify" not in spec.raw:
        v.fail("certify", None, specmod.missing_table(spec.raw, "certify"))
    cfg = v.table("certify", spec.table("certify"), CERTIFY_KEYS, required=("require",))
    _check_rows(spec)
    requirement = parse_requirement("certify.require", cfg["require"])
    window = _window(cfg, requirement, spec)
    method = v.choice("certify.method", cfg["method"], METHODS)
    eps = v.number("certify.epsilon", cfg["epsilon"], v.Range(0.0, 1.0, True, True))
    delta = v.number("certify.delta", cfg["delta"], v.Range(0.0, 1.0, True, True))
    # The rows that (epsilon, delta) need (the certificate's, the curve's), ~1 KiB each.
    need = {"chernoff": chernoff_samples, "worst_case": worst_case_samples}.get(method)
    need = need(eps, delta) if need else 0
    if cfg["radii"]:
        need = max(need, worst_case_samples(eps, delta))
    why = f"the {need:,} rows that epsilon = {eps:g} and delta = {delta:g} need"
    v.fits("certify.epsilon", eps, need * 1024, why)
    width = None
    if method == "sequential":
        if cfg["width"] is None:
            v.fail("certify.width", None, "a target interval width (required by 'sequential')")
        width = v.number("certify.width", cfg["width"], v.Range(0.0, 1.0, True))
        first = v.integer("certify.first", cfg["first"], 1)
        most = v.integer("certify.most", cfg["most"], first)
    else:
        first, most = cfg["first"], cfg["most"]
    controllers = _controllers(cfg["controllers"], spec)
    radii = _radii(cfg["radii"])
    curve_samples = v.integer("certify.curve_samples", cfg["curve_samples"], 1)
    if radii and curve_samples < worst_case_samples(eps, delta):
        v.fail(
            "certify.curve_samples", curve_samples,
            f"an integer >= {worst_case_samples(eps, delta)} (worst_case_samples(epsilon, "
            "delta): with fewer rows no radius can show p(r) < epsilon, even with no violation)",
        )  # fmt: skip
    search = None if cfg["search"] is None else _search(cfg["search"])
    need_nominal = bool(radii) or (search is not None and search.radius != 1.0)
    fixed, scaled = _scaled(cfg["fixed"], spec, need_nominal)
    out = CertifySpec(
        spec, requirement, window, method, eps, delta, width, first, most, controllers,
        radii, curve_samples, fixed, scaled, search,
    )  # fmt: skip
    for r in radii:
        out.scaled_spec(r, 1)  # every radius' distributions inside the fields' ranges
    return out


def parse_requirement(field: str, given: Any) -> tuple:
    """``"success and mae <= 0.01"`` (or a list of clause strings) -> a tuple of ``Clause``."""
    if isinstance(given, str):
        parts = [p for p in re.split(r"\s+and\s+", given.strip())]
    elif isinstance(given, list) and given and all(isinstance(p, str) for p in given):
        parts = [q for p in given for q in re.split(r"\s+and\s+", p.strip())]
    else:
        v.fail(field, given, "a string such as 'success and peak_u <= 50', or a list of them")
    clauses = [_clause(field, p) for p in parts]
    if not clauses:
        v.fail(field, given, "at least one clause")
    return tuple(clauses)


def _clause(field: str, text: str) -> Clause:
    if text.strip() == "success":
        return Clause("success", "==", True, "success")
    m = _CLAUSE.match(text)
    if not m:
        v.fail(field, text, "'success' or 'METRIC OP VALUE' (OP one of <= < >= > == !=)")
    metric, op, raw = m.groups()
    if metric not in METRICS:
        v.fail(f"{field}: {text!r}", metric, f"a metric: 'success' or one of {list(METRICS)}")
    if metric in BOOLEAN_METRICS:
        if op not in ("==", "!=") or raw not in ("true", "false"):
            v.fail(f"{field}: {text!r}", raw, f"{metric} == true|false or {metric} != true|false")
        return Clause(metric, op, raw == "true", text.strip())
    try:
        value = float(raw)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):  # a bound of inf holds (or fails) for every row: vacuous
        v.fail(f"{field}: {text!r}", raw, "a finite number after the operator")
    return Clause(metric, op, value, text.strip())


def _check_rows(spec: specmod.SweepSpec) -> None:
    kinds = {a.kind for a in spec.axes}
    if kinds - {"random"}:
        v.fail(
            "axes", sorted(kinds - {"random"}),
            "[axes.random] only: a certificate's rows are independent draws of the uncertainty",
        )  # fmt: skip
    if not spec.axes:
        v.fail("axes.random", None, "one or more random axes (the uncertainty)")
    if spec.design != "random":
        v.fail("sweep.design", spec.design, "'random' (lhs and sobol rows are not independent)")


def _window(cfg: dict, requirement: tuple, spec: specmod.SweepSpec) -> float | None:
    if not any(c.metric == "success" for c in requirement):
        if cfg["window"] is not None:
            v.fail("certify.window", cfg["window"], "no window: the requirement has no 'success'")
        return None
    if cfg["window"] is None:
        v.fail("certify.window", None, "a final window in s (required by 'success')")
    horizon = spec.sim.n_steps * float(spec.raw["scenario"]["Ts"])
    return v.number("certify.window", cfg["window"], v.Range(0.0, horizon, True))


def _controllers(given: Any, spec: specmod.SweepSpec) -> tuple:
    if given is None:
        return spec.controllers
    if not isinstance(given, list) or not given:
        v.fail("certify.controllers", given, f"a non-empty list of {list(spec.controllers)}")
    for name in given:
        v.choice("certify.controllers", name, spec.controllers)
    return tuple(dict.fromkeys(given))


def _radii(given: Any) -> tuple:
    if not isinstance(given, list):
        v.fail("certify.radii", given, "a list of increasing radii > 0")
    radii = tuple(v.number(f"certify.radii[{i}]", r, v.POSITIVE) for i, r in enumerate(given))
    if any(b <= a for a, b in zip(radii, radii[1:], strict=False)):
        v.fail("certify.radii", given, "increasing radii > 0")
    return radii


def _scaled(given: Any, spec: specmod.SweepSpec, curve: bool) -> tuple:
    """(fixed fields, the other random axes with their nominal values)."""
    rnd = {a.field: a for a in spec.axes if a.kind == "random"}
    if not isinstance(given, list):
        v.fail("certify.fixed", given, "a list of random-axis fields")
    fixed = tuple(paths.canonical(f) if isinstance(f, str) else f for f in given)
    for f in fixed:
        v.choice("certify.fixed", f, tuple(rnd))
    scaled = []
    for field, axis in rnd.items():
        if field in fixed:
            continue
        nominal = _nominal(axis, spec) if curve else math.nan
        lo, hi = axis.params
        if curve and axis.dist != "normal" and not lo <= nominal <= hi:
            v.fail(
                f"axes.random.{axis.path.name}", axis.params,
                f"a support holding the nominal value {nominal:g} (the curve scales about "
                "it), or the field in certify.fixed",
            )  # fmt: skip
        scaled.append(Scaled(axis, nominal))
    return fixed, tuple(scaled)


def _nominal(axis: specmod.Axis, spec: specmod.SweepSpec) -> float:
    values = {  # a field of every channel (disturbance.omega of an m-input plant): each entry
        float(x)
        for name, loc in axis.path.locations
        for x in np.ravel(paths.value_at(spec.nominal(name), loc))
    }
    if len(values) != 1:
        v.fail(
            f"axes.random.{axis.path.name}", sorted(values),
            "one nominal value in every controller (or the field in certify.fixed)",
        )  # fmt: skip
    return values.pop()


def _search(given: Any) -> Search:
    cfg = v.table("certify.search", given, SEARCH_KEYS)
    return Search(
        method=v.choice("certify.search.method", cfg["method"], SEARCH_METHODS),
        budget=v.integer("certify.search.budget", cfg["budget"], 1),
        batch=v.integer("certify.search.batch", cfg["batch"], 1),
        starts=v.integer("certify.search.starts", cfg["starts"], int(cfg["method"] == "gradient")),
        steps=v.integer("certify.search.steps", cfg["steps"], 1),
        learning_rate=v.number("certify.search.learning_rate", cfg["learning_rate"], v.POSITIVE),
        sharpness=v.number("certify.search.sharpness", cfg["sharpness"], v.POSITIVE),
        radius=v.number("certify.search.radius", cfg["radius"], v.POSITIVE),
        mode=v.choice("certify.search.mode", cfg["mode"], SEARCH_MODES),
    )


_COMPARE = {
    "<=": np.less_equal,
    "<": np.less,
    ">=": np.greater_equal,
    ">": np.greater,
    "==": np.equal,
    "!=": np.not_equal,
}


def _holds(c: Clause, columns, horizon, window) -> np.ndarray:
    """Where clause ``c`` holds, per row (NaN: it does not)."""
    if c.metric == "success":
        settle = np.asarray(columns["settling_time"], float)
        diverged = np.asarray(columns["diverged"], bool)
        with np.errstate(invalid="ignore"):
            return ~diverged & (settle <= horizon - window)
    x = np.asarray(columns[c.metric])
    if c.metric in BOOLEAN_METRICS:
        return _COMPARE[c.op](x.astype(bool), c.value)
    x = x.astype(float)
    with np.errstate(invalid="ignore"):
        return _COMPARE[c.op](x, c.value) & ~np.isnan(x)


def _score(c: Clause, columns, horizon, window, band=math.nan) -> np.ndarray:
    diverged = np.asarray(columns["diverged"], bool)
    if c.metric in ("success", *BOOLEAN_METRICS):
        # failed: 1 + |e_final| / band-ish; held: -(1 - how late it settled, in units of
        # T - window) (1 - tanh(mae / band)), in [-1, 0]: the mean error grades the rows
        # that settle alike (a chattering loop's near-failures track worse)
        e = np.abs(np.asarray(columns["e_final"], float))
        settle = np.asarray(columns["settling_time"], float)
        fin = np.where(np.isfinite(settle), settle, np.inf)
        late = np.clip(fin / np.maximum(horizon - (window or 0.0), 1e-12), 0.0, 1.0)
        mae = np.asarray(columns["mae"], float) if "mae" in columns else np.zeros_like(e)
        with np.errstate(invalid="ignore", divide="ignore"):
            m = np.nan_to_num(np.tanh(np.abs(mae) / np.asarray(band, float)), nan=0.0)
        held = _holds(c, columns, horizon, window)
        return np.where(held, -(1.0 - late) * (1.0 - m) if c.metric == "success" else -1.0,
                        1.0 + e + diverged)  # fmt: skip
    x = np.asarray(columns[c.metric], float)
    scale = max(abs(float(c.value)), 1e-12)
    if c.op in (">=", ">"):
        return (float(c.value) - x) / scale
    if c.op in ("==", "!="):
        return np.where(_holds(c, columns, horizon, window), -1.0, 1.0)
    return (x - float(c.value)) / scale


def dump_toml(raw: dict) -> str:
    """A spec dict as TOML (what ``read_toml`` reads back to the same dict): top-level
    sections and their sub-tables as [tables], deeper tables inline; None values are
    left out (they are the defaults)."""
    lines: list[str] = []
    _dump_table(lines, [], raw)
    return "\n".join(lines).strip() + "\n"


def _dump_table(lines: list, where: list, d: dict) -> None:
    subs, own = [], []
    for k, val in d.items():
        if val is None or (isinstance(val, float) and math.isnan(val)):
            continue  # not stated: the default
        if isinstance(val, dict) and len(where) < 2:
            subs.append((k, val))
        else:
            own.append(f"{_toml_key(k)} = {_toml_value(val)}")
    if where and (own or not subs):
        lines += ["", "[" + ".".join(_toml_key(k) for k in where) + "]"]
    lines += own
    for k, val in subs:
        _dump_table(lines, [*where, k], val)


def _toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def _toml_value(x) -> str:
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        if math.isnan(x):
            return "nan"
        return ("inf" if x > 0 else "-inf") if math.isinf(x) else repr(x)
    if isinstance(x, str):
        return json.dumps(x)
    if isinstance(x, list | tuple):
        return "[" + ", ".join(_toml_value(y) for y in x) + "]"
    if isinstance(x, dict):
        inner = ", ".join(
            f"{_toml_key(k)} = {_toml_value(y)}" for k, y in x.items() if y is not None
        )
        return "{" + inner + "}"
    if isinstance(x, np.generic):
        return _toml_value(x.item())
    raise TypeError(f"cannot write {x!r} as TOML")
