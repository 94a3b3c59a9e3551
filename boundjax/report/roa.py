"""Figures and the report of a region-of-attraction job, from its ``RoaResult``
(``boundjax.jobs.roa``): the maps with the sets where the paper's assumptions hold drawn
over them (``engine.gains.assumption_masks``), their differences, the area and study
plots, where the bound law's region ends (``gains.holding_angle``, ``gains.g_low_angle``)
and ``report.md`` from the numbers. Figure functions take data and return a Figure.

    write(result, out) -> RoaReport    figures, report.md (and the companions')
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np
import pandas as pd

from boundjax.config.roa import RoaSpec
from boundjax.engine import gains, plants, units
from boundjax.jobs.roa import FAILURES, LineRadius, RoaResult, groups, radius, study_groups
from boundjax.report import markdown, plotting
from boundjax.report import refine as refine_report

# --- what the plant and the bound law allow ----------------------------------------------

Y0 = "scenario.x0.0"  # the output's initial value: the line the region's end is read on


def _bound_scenario(rspec: RoaSpec, name: str, key: tuple):
    """Controller ``name``'s scenario at the study values ``key``, or None if it is not a
    bound controller or the map is not over the state."""
    if not rspec.state_map or rspec.base.controller_type(name) != "bound":
        return None
    return rspec.scenario(name, key)


def _masks(scn, X, Y, axes=(0, 1)) -> dict:
    """The assumption masks where state components ``axes`` are (X, Y), the others at the
    scenario's x0."""
    law = getattr(scn.controller, "law", "")
    sig = gains.signal_bounds(scn.reference, scn.disturbance, scn.plant.order, law)
    base = np.asarray(scn.x0, float)
    return gains.assumption_masks(scn.plant, scn.controller, sig, X, Y, axes=axes, base=base)


def overlay(rspec: RoaSpec, name: str, key: tuple = (), n: int = 301):
    """The assumption masks for controller ``name`` on a fine grid over the map, or None
    (not a bound controller, or the map is not over the state)."""
    scn = _bound_scenario(rspec, name, key)
    if scn is None:
        return None
    X, Y = np.meshgrid(np.linspace(*rspec.x.span, n), np.linspace(*rspec.y.span, n))
    return {"X": X, "Y": Y, "masks": _masks(scn, X, Y, rspec.state_axes)}


# --- labels and units --------------------------------------------------------------------


def column_meta(rspec: RoaSpec) -> dict:
    """roa.parquet column -> {alias, unit, log} for the map and study axes, and {label}
    for the colour columns (``plotting.column_label`` reads it)."""
    plant = rspec.base.nominal(rspec.base.controllers[0]).plant
    meta = {}
    for a in (rspec.x, rspec.y, *rspec.study):
        log = bool(a.axis.log) if a.axis is not None else False
        meta[a.label] = {"alias": a.label, "unit": units.field_unit(a.field, plant), "log": log}
    e_unit = units.metric_units(plant)["e_final"]
    meta["entry_time"] = {"label": "entry time (s)", "unit": "s"}
    meta["e_final"] = {"label": units.label("|e_final|", e_unit), "unit": e_unit}
    return meta


def area_unit(rspec: RoaSpec) -> str:
    """The unit of an ROA area: x's unit times y's (``rad x rad/s``); "" if both are
    dimensionless."""
    meta = column_meta(rspec)
    ux, uy = meta[rspec.x.label]["unit"], meta[rspec.y.label]["unit"]
    return f"{ux or '1'} x {uy or '1'}" if ux or uy else ""


# --- figures -----------------------------------------------------------------------------

_FAIL_COLOURS = ("#7f0000", "#f08030", "#9e9e9e", "#c9a0dc")  # order of FAILURES
_OVERLAY_STYLES = {
    "g >= g_low": ("white", "-"),
    "|f| <= fbar": ("cyan", "--"),
    "|theta'| <= nu": ("cyan", ":"),  # the cart-pole's; other |y^(k)| <= nu_k alike
    "K covers": ("magenta", "-."),
    "authority": ("black", "--"),
}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _grid(df: pd.DataFrame, x: str, y: str, column: str):
    """(xs [nx], ys [ny], Z [ny, nx]) if the points form a full grid, else None."""
    xs, ix = np.unique(df[x].to_numpy(float), return_inverse=True)
    ys, iy = np.unique(df[y].to_numpy(float), return_inverse=True)
    if len(df) != xs.size * ys.size:
        return None
    Z = np.full((ys.size, xs.size), np.nan)
    Z[iy, ix] = df[column].to_numpy(float)
    return xs, ys, Z


def _success_values(df: pd.DataFrame, colour: str) -> np.ndarray:
    """The colour values of the successes (NaN elsewhere): entry time, or |e_final|."""
    v = df[colour].to_numpy(float)
    v = np.abs(v) if colour == "e_final" else v
    return np.where(df["success"].to_numpy(bool), v, np.nan)


def _norm(colour: str, *frames):
    """One colour scale for the successes of all ``frames`` (log for |e_final|)."""
    from matplotlib.colors import LogNorm, Normalize

    v = np.concatenate([_success_values(d, colour) for d in frames])
    v = v[np.isfinite(v)]
    if colour == "e_final":
        v = v[v > 0]
        return LogNorm(v.min(), v.max()) if v.size else LogNorm(1e-6, 1.0)
    return Normalize(v.min(), v.max()) if v.size else Normalize(0.0, 1.0)


def shared_scale(colour: str, df_a: pd.DataFrame, df_b: pd.DataFrame) -> bool:
    """Whether two maps can share one colour scale: always for |e_final| (a log scale
    shows orders of magnitude), for entry times when their spans are within a factor 1.5
    (else the smaller one's map is flat: the proposal's 0-1.2 s against the AFC's
    0-3.4 s on roa_map201 used a third of the scale)."""
    if colour == "e_final":
        return True
    na, nb = _norm(colour, df_a), _norm(colour, df_b)
    spans = sorted([na.vmax - na.vmin, nb.vmax - nb.vmin])
    return spans[0] > 0 and spans[1] <= 1.5 * spans[0]


def _edges(values: np.ndarray, log: bool) -> np.ndarray:
    """Cell edges around sorted grid ``values`` (midpoints; in log space on a log axis)."""
    v = np.log(values) if log else np.asarray(values, float)
    if v.size == 1:
        mid = np.array([v[0] - 0.5, v[0] + 0.5])
    else:
        inner = 0.5 * (v[1:] + v[:-1])
        mid = np.concatenate([[2 * v[0] - inner[0]], inner, [2 * v[-1] - inner[-1]]])
    return np.exp(mid) if log else mid


def _label_axes(ax, x: str, y: str, meta: dict | None) -> tuple:
    """Labels with units, log scales for log axes; returns (log x, log y)."""
    logs = []
    for name, axis, set_scale, set_label in (
        (x, ax.xaxis, ax.set_xscale, ax.set_xlabel),
        (y, ax.yaxis, ax.set_yscale, ax.set_ylabel),
    ):
        set_label(plotting.column_label(name, meta))
        logs.append(plotting.is_log(name, meta))
        if logs[-1]:
            set_scale("log")
            plotting.log_axis(axis)
    return tuple(logs)


def _draw(ax, df: pd.DataFrame, x: str, y: str, colour: str, ov=None, norm=None, meta=None):
    """Failures in class colours, successes coloured by ``colour`` (axes labelled with
    their units from ``meta``, ``column_meta``); returns the mappable."""
    from matplotlib.colors import BoundaryNorm, ListedColormap

    code = df["failure"].map({f: i for i, f in enumerate(FAILURES)}).fillna(-1).to_numpy(float)
    ok = df["success"].to_numpy(bool)
    value = _success_values(df, colour)
    fail = np.where(ok, np.nan, code)
    cmap_f = ListedColormap(_FAIL_COLOURS)
    norm_f = BoundaryNorm(np.arange(-0.5, len(FAILURES) + 0.5), len(FAILURES))
    norm = norm or _norm(colour, df)
    tmp = df.assign(_v=value, _f=fail)
    grid_v, grid_f = _grid(tmp, x, y, "_v"), _grid(tmp, x, y, "_f")
    logx, logy = plotting.is_log(x, meta), plotting.is_log(y, meta)
    if grid_v is not None:
        xs, ys, V = grid_v
        F = grid_f[2]
        ex, ey = _edges(xs, logx), _edges(ys, logy)
        ax.pcolormesh(ex, ey, np.ma.masked_invalid(F), cmap=cmap_f, norm=norm_f, shading="flat")
        m = ax.pcolormesh(
            ex, ey, np.ma.masked_invalid(V), cmap="viridis", norm=norm, shading="flat"
        )
    else:
        xv, yv = df[x].to_numpy(float), df[y].to_numpy(float)
        s = max(1.0, 4000.0 / max(len(df), 1))
        ax.scatter(
            xv[~ok], yv[~ok], c=fail[~ok], cmap=cmap_f, norm=norm_f, s=s, marker="s", linewidths=0
        )
        m = ax.scatter(
            xv[ok], yv[ok], c=value[ok], cmap="viridis", norm=norm, s=s, marker="s", linewidths=0
        )
    if ov is not None:
        _draw_overlay(ax, ov)
    _label_axes(ax, x, y, meta)
    return m


def _draw_overlay(ax, ov: dict) -> None:
    from matplotlib.lines import Line2D

    handles = []
    for label, mask in ov["masks"].items():
        if mask.all() or not mask.any():
            continue  # no boundary inside the map
        nu = ("cyan", ":") if "<= nu" in label else ("white", "-")  # any |y^(k)| <= nu_k
        colour, ls = _OVERLAY_STYLES.get(label, nu)
        ax.contour(
            ov["X"],
            ov["Y"],
            mask.astype(float),
            levels=[0.5],
            colors=colour,
            linestyles=ls,
            linewidths=1.2,
        )
        handles.append(Line2D([], [], color=colour, ls=ls, label=label))
    if handles:
        ax.legend(handles=handles, fontsize=6, loc="lower left", framealpha=0.6)


def _fail_legend(fig, axes) -> None:
    from matplotlib.patches import Patch

    handles = [Patch(color=c, label=f) for c, f in zip(_FAIL_COLOURS, FAILURES, strict=True)]
    fig.legend(handles=handles, loc="outside lower center", ncol=4, fontsize=7)


def map_figure(
    df: pd.DataFrame,
    x: str,
    y: str,
    *,
    colour: str = "entry_time",
    overlay: dict | None = None,
    title: str = "",
    meta: dict | None = None,
):
    """The success map of one controller (and mode): failures by class, successes
    coloured by ``colour`` ("entry_time" s, or |e_final|), the assumption overlay drawn
    as contours (``overlay()``). ``df``: ROA rows with columns x, y, success, failure;
    ``meta``: ``column_meta`` (units on the axes and the colour bar, log axes)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.0, 5.0), layout="constrained")
    m = _draw(ax, df, x, y, colour, overlay, meta=meta)
    fig.colorbar(m, ax=ax, label=_colour_label(colour, meta))
    frac = df["success"].mean()
    ax.set_title(f"{title}  (success {100 * frac:.1f} %)", fontsize=9)
    _fail_legend(fig, [ax])
    return fig


def _colour_label(colour: str, meta: dict | None) -> str:
    default = "entry time (s)" if colour == "entry_time" else "|e_final|"
    return ((meta or {}).get(colour) or {}).get("label", default)


def compare_figure(
    df_a: pd.DataFrame,
    df_b: pd.DataFrame,
    x: str,
    y: str,
    *,
    names: tuple = ("A", "B"),
    colour: str = "entry_time",
    overlay: dict | None = None,
    title: str = "",
    meta: dict | None = None,
):
    """Two controllers' maps side by side, and their difference (both / only A / only B /
    neither). Both frames must hold the same points. The maps share one colour scale
    unless their ranges differ too much (``shared_scale``): then each has its own bar."""
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(16.0, 5.0), layout="constrained")
    shared = shared_scale(colour, df_a, df_b)
    norm = _norm(colour, df_a, df_b) if shared else None
    label = _colour_label(colour, meta)
    for ax, d, n in zip(axes[:2], (df_a, df_b), names, strict=True):
        m = _draw(ax, d, x, y, colour, overlay if d is df_a else None, norm=norm, meta=meta)
        scale = "" if shared else "; own colour scale"
        ax.set_title(f"{n}: success {100 * d['success'].mean():.1f} %{scale}", fontsize=9)
        if not shared:
            fig.colorbar(m, ax=ax, label=label)
    if shared:
        fig.colorbar(m, ax=axes[:2].tolist(), label=label)
    _difference_panel(axes[2], df_a, df_b, x, y, names, meta)
    fig.suptitle(title, fontsize=10)
    _fail_legend(fig, axes)
    return fig


def _difference_panel(ax, df_a, df_b, x: str, y: str, names: tuple, meta) -> None:
    """Where both, only A, only B or neither succeed, with the counts in the legend."""
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    key = [x, y]
    both = df_a[[*key, "success"]].merge(df_b[[*key, "success"]], on=key, suffixes=("_a", "_b"))
    code = both["success_a"].astype(int) + 2 * both["success_b"].astype(int)  # 0..3
    cmap = ListedColormap(["#eeeeee", "#1f77b4", "#ff7f0e", "#2ca02c"])
    grid = _grid(both.assign(_c=code), x, y, "_c")
    if grid is not None:
        ex, ey = (
            _edges(grid[0], plotting.is_log(x, meta)),
            _edges(grid[1], plotting.is_log(y, meta)),
        )
        ax.pcolormesh(ex, ey, grid[2], cmap=cmap, vmin=-0.5, vmax=3.5, shading="flat")
    else:
        ax.scatter(both[x], both[y], c=code, cmap=cmap, vmin=-0.5, vmax=3.5, s=4, marker="s")
    labels = ("neither", f"only {names[0]}", f"only {names[1]}", "both")
    counts = [int((code == i).sum()) for i in range(4)]
    ax.legend(
        handles=[
            Patch(color=cmap(i), label=f"{lab} ({c})")
            for i, (lab, c) in enumerate(zip(labels, counts, strict=True))
        ],
        fontsize=7,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.13),
        ncol=2,
    )
    _label_axes(ax, x, y, meta)
    ax.set_title("difference", fontsize=9)


def area_figure(table: pd.DataFrame, *, unit: str = "", note: str = ""):
    """ROA size per controller (bars) and mode (groups): the share of the map that
    succeeds, annotated with the area in ``unit`` (the axes' units multiplied);
    ``note`` goes under the bars. ``table``: ``areas()``."""
    plt = _plt()
    ctrls = list(dict.fromkeys(table["controller"]))
    modes = list(dict.fromkeys(table["mode"]))
    width_in = max(4.8, 1.2 + 1.1 * len(ctrls) * len(modes))
    fig, ax = plt.subplots(figsize=(width_in, 3.8), layout="constrained")
    width = 0.8 / len(modes)
    for j, mode in enumerate(modes):
        sub = table[table["mode"] == mode].groupby("controller", sort=False).mean(numeric_only=True)
        xs = np.arange(len(ctrls)) + (j - (len(modes) - 1) / 2) * width
        vals = [100 * sub["fraction"].get(c, np.nan) for c in ctrls]
        bars = ax.bar(xs, vals, width, label=mode)
        for b, c in zip(bars, ctrls, strict=True):
            a = sub["area"].get(c, np.nan)
            ax.annotate(
                markdown.num(a, 3),
                (b.get_x() + b.get_width() / 2, b.get_height()),
                ha="center",
                va="bottom",
                fontsize=7,
            )
    ax.set_xticks(np.arange(len(ctrls)), ctrls, rotation=20, fontsize=8)
    ax.set_ylabel("success (% of the map)")
    ax.set_title(f"ROA size; bar labels: area ({unit or 'dimensionless'})", fontsize=9)
    if note:
        ax.set_xlabel(note, fontsize=8)
    ax.set_ylim(0, 105)
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def study_figure(table: pd.DataFrame, params: list, meta: dict | None = None):
    """ROA share against one study parameter (a line per controller and mode) or two
    (a heatmap per controller and mode). ``table``: ``areas()`` with the study columns;
    ``meta``: ``column_meta`` (units, log axes)."""
    plt = _plt()
    groups = list(table.groupby(["controller", "mode"], sort=False))
    if len(params) == 1:
        (p,) = params
        fig, ax = plt.subplots(figsize=(6.0, 4.0), layout="constrained")
        for (c, m), g in groups:
            g = g.sort_values(p)
            ax.plot(g[p], 100 * g["fraction"], marker="o", label=f"{c} [{m}]")
        v = table[p].to_numpy(float)
        if np.all(v > 0) and (plotting.is_log(p, meta) or v.max() / v.min() > 20):
            ax.set_xscale("log")
            plotting.log_axis(ax.xaxis)
        ax.set_xlabel(plotting.column_label(p, meta))
        ax.set_ylabel("success (% of the map)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
        return fig
    p, q = params
    fig, axes = plt.subplots(
        1, len(groups), figsize=(4.2 * len(groups), 3.8), layout="constrained", squeeze=False
    )
    for ax, ((c, m), g) in zip(axes[0], groups, strict=True):
        xs, ys, Z = _grid(g.assign(_s=100 * g["fraction"]), p, q, "_s")
        # Cells by index: study values are often uneven (logspace, 10/50/200).
        mesh = ax.imshow(Z, origin="lower", vmin=0, vmax=100, aspect="auto")
        for (i, j), v in np.ndenumerate(Z):
            text = f"{v:.0f}" if np.isfinite(v) else markdown.DASH
            ink = "k" if np.isfinite(v) and v > 60 else "w"  # readable on viridis' yellow
            ax.text(j, i, text, ha="center", va="center", fontsize=7, color=ink)
        ax.set_xticks(range(xs.size), [markdown.num(v) for v in xs], fontsize=7)
        ax.set_yticks(range(ys.size), [markdown.num(v) for v in ys], fontsize=7)
        ax.set_xlabel(plotting.column_label(p, meta))
        ax.set_ylabel(plotting.column_label(q, meta))
        ax.set_title(f"{c} [{m}]", fontsize=9)
    fig.colorbar(mesh, ax=axes[0].tolist(), label="success (% of the map)")
    return fig


# --- figures and report of a job ---------------------------------------------------------


def _slug(*parts) -> str:
    text = "_".join(str(p) for p in parts if p != "")
    return "".join(ch if ch.isalnum() or ch in "-_." else "-" for ch in text)


def _pairs(rspec: RoaSpec) -> list:
    """(A, B) pairs to compare: the claim's proposal against each baseline, else the
    first controller against each other one."""
    if rspec.claim:
        return [(rspec.claim.proposal, b) for b in rspec.claim.baselines]
    names = list(rspec.base.controllers)
    return [(names[0], b) for b in names[1:]]


def _tag(rspec: RoaSpec, key: tuple, sep: str = ", ") -> str:
    """The study values of a group in words: ``controller.q = 50, ...``."""
    return sep.join(
        f"{lab} = {markdown.num(v)}" for lab, v in zip(rspec.study_labels, key, strict=True)
    )


def _group_figures(rspec: RoaSpec, key: tuple, g: pd.DataFrame, save) -> None:
    """The maps of one study group: one per controller and mode, and the comparisons."""
    x, y = rspec.x.label, rspec.y.label
    meta = column_meta(rspec)
    tag = _slug(*(f"{c}={v:g}" for c, v in zip(rspec.study_labels, key, strict=True)))
    words = _tag(rspec, key)  # for titles; ``tag`` names the files
    for mode, gm in g.groupby("mode", sort=False):
        by = dict(tuple(gm.groupby("controller", sort=False)))
        for name, gc in by.items():
            title = f"{name} [{mode}] {words}"
            ov = overlay(rspec, name, key)
            fig = map_figure(gc, x, y, colour=rspec.colour, overlay=ov, title=title, meta=meta)
            save(fig, f"map_{_slug(name, mode, tag)}.png")
        for a, b in _pairs(rspec):
            fig = compare_figure(
                by[a],
                by[b],
                x,
                y,
                names=(a, b),
                colour=rspec.colour,
                overlay=overlay(rspec, a, key),
                title=f"{a} vs {b} [{mode}] {words}",
                meta=meta,
            )
            save(fig, f"compare_{_slug(a, b, mode, tag)}.png")


def write_figures(result: RoaResult, out: Path) -> list:
    """All figures of a job into ``out/figures``; returns their paths (relative to out)."""
    from boundjax.report import plotting

    rspec = result.spec
    figs = Path(out) / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    made = []

    def save(fig, name):
        plotting.save(fig, figs / name)
        made.append(f"figures/{name}")

    for key, g in study_groups(result.frame, rspec):
        _group_figures(rspec, key, g, save)
    study_cols = rspec.study_labels
    note = "bars: mean over the study values" if study_cols else ""
    save(area_figure(result.areas, unit=area_unit(rspec), note=note), "area.png")
    if study_cols:
        save(study_figure(result.areas, study_cols, column_meta(rspec)), "study.png")
    return made


# --- the claim ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _Reading:
    """A controller's map read for the claim: its radius on the line, the share of the
    line beyond the threshold that succeeds and the share of the map (%)."""

    r: LineRadius
    beyond: float
    map: float


def _read(gc: pd.DataFrame, rspec: RoaSpec) -> _Reading:
    c = rspec.claim
    axis = c.axis.label
    r = radius(gc, axis, c.other.label, c.at)
    far = r.line[r.line[axis].abs() > c.threshold + 1e-12]
    beyond = 100 * far["success"].mean() if len(far) else math.nan
    return _Reading(r, beyond, 100 * gc["success"].mean())


def _first_fail_text(r: LineRadius, axis: str) -> str:
    """``first fails at |theta0| = 0.31 (why)``, or that it never fails on the line."""
    if math.isinf(r.first_fail):
        return "never fails on the line"
    return f"first fails at |{axis}| = {markdown.num(r.first_fail)} ({_why(r)})"


def _beyond_text(s: _Reading, thr: float) -> str:
    """What succeeds on the line beyond the threshold, in words (no "nan %")."""
    if not math.isfinite(s.beyond):
        return f"the line has no point beyond {thr:g}"
    if not math.isfinite(s.r.reach):
        return f"no point of the line succeeds (0 % beyond {thr:g})"
    return f"it succeeds on {s.beyond:.0f} % of the line beyond {thr:g}, up to {s.r.reach:.4g}"


def _verdict_line(where: str, rspec: RoaSpec, b: str, p: _Reading, s: _Reading) -> str:
    c = rspec.claim
    axis, thr = c.axis.label, c.threshold
    unit = column_meta(rspec)[axis]["unit"]
    return (
        f"- [{where}] {c.proposal} vs {b}: **{claim_verdict(p.r, s.r, thr)}**: "
        f"{b} {_first_fail_text(s.r, axis)}; radius {markdown.num(s.r.radius)} {unit} "
        f"against the claimed {thr:g}; {_beyond_text(s, thr)}. {c.proposal}: radius "
        f"{markdown.num(p.r.radius)} {unit}, {_first_fail_text(p.r, axis)}. Map: "
        f"{c.proposal} {markdown.num(p.map, 3)} %, {b} {markdown.num(s.map, 3)} % of the "
        "points succeed."
    )


def _claim_rows(df: pd.DataFrame, rspec: RoaSpec) -> tuple:
    """(table rows, verdict lines) of the claim, per study group and mode."""
    c = rspec.claim
    rows, verdicts = [], []
    for key, g in study_groups(df, rspec):
        for mode, gm in g.groupby("mode", sort=False):
            stats = {}
            for name in (c.proposal, *c.baselines):
                s = stats[name] = _read(gm[gm["controller"] == name], rspec)
                rows.append(
                    {
                        "mode": mode,
                        **dict(zip(rspec.study_labels, key, strict=True)),
                        "controller": name,
                        "radius": s.r.radius,
                        "first failure": s.r.first_fail,
                        "reach": s.r.reach,
                        "beyond %": s.beyond,
                        "map success %": s.map,
                    }
                )
            tag = _tag(rspec, key)
            where = f"{mode}{'; ' + tag if tag else ''}"
            for b in c.baselines:
                verdicts.append(_verdict_line(where, rspec, b, stats[c.proposal], stats[b]))
    return rows, verdicts


def _claim_section(result: RoaResult) -> list:
    rspec = result.spec
    c = rspec.claim
    axis, other, thr = c.axis.label, c.other.label, c.threshold
    rows, verdicts = _claim_rows(result.frame, rspec)
    lines = [
        "## The claim",
        "",
        f'Paper (Sec. III-B): the AFC "can not guarantee stability when |{axis}| > '
        f'{thr:g}" while the proposed controller "still works". Read on the line '
        f"{other} = {c.at:g} of the map (the paper's trials start at rest) and over "
        "the whole map. *radius*: the largest r such that every grid point with "
        f"|{axis}| <= r succeeds; *reach*: the largest |{axis}| that succeeds; "
        f"*beyond*: the share of the line with |{axis}| > {thr:g} that succeeds.",
        "",
        markdown.table(pd.DataFrame(rows), never=("first failure",)),
        "",
        f"Verdicts (one grid step of slack): holds: the baseline's radius is at most {thr:g} "
        f"and the proposal's beyond it; holds in part: both radii exceed {thr:g}, the "
        "proposal's is larger; does not hold: the proposal's radius is not beyond "
        f"{thr:g} or not larger than the baseline's. A baseline radius well below {thr:g} "
        "means it fails even where the paper's own trial (theta0 = 0.3) found it stable.",
        "",
        *verdicts,
        "",
    ]
    comp = _companion_lines(result.companions)
    if comp:
        lines += [
            "The companion studies (share of the map that succeeds; their reports have the "
            "maps and the claim read at each value):",
            "",
            *comp,
            "",
        ]
    return lines


def claim_verdict(p: LineRadius, s: LineRadius, threshold: float) -> str:
    """The claim "the baseline cannot guarantee stability beyond |axis| = threshold, the
    proposal still works" from two ``radius`` results (the proposal's ``p``, a baseline's
    ``s``; one grid step of slack):

        holds          the baseline fails at or before the threshold, the proposal's
                       radius reaches beyond it
        holds in part  both reach beyond the threshold, the proposal farther
        does not hold  the proposal does not reach beyond the threshold, or not farther
    """
    cell = p.cell
    if not (p.radius > threshold + cell and p.radius > s.radius):
        return "does not hold"
    return "holds" if s.radius <= threshold + cell else "holds in part"


def _why(r: LineRadius) -> str:
    if r.fail_class == "none":
        return "no failure on the line"
    if r.fail_class.startswith("diverged"):
        return f"{r.fail_class} at t = {markdown.num(r.fail_time, 3)} s"
    return r.fail_class


def _horizon_text(rspec: RoaSpec) -> str:
    """The horizon(s) T of a job, in words."""
    T = rspec.horizons
    if len(T) == 1:
        return f"T = {T[0]:g} s"
    return f"T = n_steps Ts = {', '.join(f'{t:g}' for t in T)} s"


def _companion_lines(companions: tuple) -> list:
    """One line per companion controller and mode: the success share against its study
    values (sample time, gain, ...) or its single value, with the horizon."""
    lines = []
    for comp in companions:
        crs, ctable = comp.spec, comp.areas
        cols = crs.study_labels
        head = f"`{crs.name}` ({_horizon_text(crs)})"
        for (name, mode), g in ctable.groupby(["controller", "mode"], sort=False):
            g = g.sort_values(cols) if cols else g
            if cols:
                pts = ", ".join(
                    f"{100 * row['fraction']:.1f} % at "
                    + ", ".join(f"{col.split('.')[-1]} = {row[col]:g}" for col in cols)
                    for _, row in g.iterrows()
                )
            else:
                pts = f"{100 * g['fraction'].iloc[0]:.1f} %"
            lines.append(f"- {head} {name} [{mode}]: {pts}")
    return lines


# --- where the bound law's region ends ---------------------------------------------------


def _theorem_shares(g: pd.DataFrame, rspec: RoaSpec, scn) -> dict:
    """Of a bound controller's map points: the share of successes that start where
    Theorem 2's pointwise inequality holds (g >= g_low and K covers, at t = 0), and the
    share of those starts that succeed."""
    X = g[rspec.x.label].to_numpy(float)
    Y = g[rspec.y.label].to_numpy(float)
    masks = _masks(scn, X, Y, rspec.state_axes)
    inside = masks["g >= g_low"] & masks["K covers"]
    ok = g["success"].to_numpy(bool)
    return {
        "successes starting in the theorem set %": 100 * inside[ok].mean() if ok.any() else np.nan,
        "theorem-set starts that succeed %": 100 * ok[inside].mean() if inside.any() else np.nan,
    }


def _line_labels(rspec: RoaSpec) -> tuple | None:
    """(y0's column, the other map axis's column) where the map is over the state and has
    y0 (``scenario.x0.0``) as one axis: the line other = 0 the region's end is read on."""
    if not rspec.state_map or Y0 not in (rspec.x.field, rspec.y.field):
        return None
    other = rspec.y if rspec.x.field == Y0 else rspec.x
    return rspec.labels[Y0], other.label


def _words(plant) -> dict:
    """The names and unit the region-end text uses: the output's (y, theta) and what
    beats the law's authority (for the cart-pole, gravity: the pole falls)."""
    y, unit = plants.state_names(plant)[0], plants.state_units(plant)[0]
    cart = isinstance(plant, plants.CartPole)
    return {
        "y": y,
        "unit": f" {unit}" if unit else "",
        "u_unit": plants.input_unit(plant),
        "against": "against gravity" if cart else "against f",
        "falls": "the pole falls" if cart else "the loop diverges",
    }


def _limit_rows(df: pd.DataFrame, rspec: RoaSpec) -> tuple:
    """(table rows, causes) per study group, bound controller and mode."""
    y_lab, other_lab = _line_labels(rspec)
    rows, causes = [], []
    for key, g in study_groups(df, rspec):
        for name in rspec.base.controllers:
            scn = _bound_scenario(rspec, name, key)
            if scn is None or plants.inputs(scn.plant) > 1:  # read on y at rest: SISO
                continue
            ctrl, w = scn.controller, _words(scn.plant)
            unit = w["unit"].strip()
            in_unit = f", {unit}" if unit else ""
            K, g_low = float(ctrl.lumped_gain()), float(ctrl.g_low)
            sig = gains.signal_bounds(scn.reference, scn.disturbance, scn.plant.order)
            span = rspec.x.span if rspec.x.field == Y0 else rspec.y.span
            hi = max(math.pi / 2, *map(abs, span))  # the search reaches past the map
            th_g = gains.g_low_angle(scn.plant, g_low, hi=hi)
            th_u = gains.holding_angle(scn.plant, ctrl, sig.eps, hi=hi)
            u_unit = f" ({w['u_unit']})" if w["u_unit"] else ""
            for mode, gm in g.groupby("mode", sort=False):
                gc = gm[gm["controller"] == name]
                r = radius(gc, y_lab, other_lab, 0.0)
                rows.append(
                    {
                        "controller": name,
                        "mode": mode,
                        **dict(zip(rspec.study_labels, key, strict=True)),
                        "K": K,
                        "g_low": g_low,
                        f"K / g_low{u_unit}": K / g_low,
                        f"{w['y']}_u (authority{in_unit})": th_u,
                        f"{w['y']}_g (g = g_low{in_unit})": th_g,
                        f"radius{f' ({unit})' if unit else ''}": r.radius,
                        f"first failure{f' ({unit})' if unit else ''}": r.first_fail,
                        "class": r.fail_class,
                        **_theorem_shares(gc, rspec, scn),
                    }
                )
                causes.append(region_end_cause(r, th_u, th_g, w))
    return rows, causes


def _limits_section(df: pd.DataFrame, rspec: RoaSpec) -> list:
    """Where each bound controller's region ends along the line other = 0, against the
    value of y where g falls to g_low and the one where f beats |u|max at rest."""
    if _line_labels(rspec) is None:
        return []
    rows, causes = _limit_rows(df, rspec)
    if not rows:
        return []
    w = _words(rspec.base.nominal(rspec.base.controllers[0]).plant)
    y, first = w["y"], [k for k in rows[0] if k.startswith("first failure")][0]
    lines = [
        "## Where the bound law's region ends",
        "",
        f"Along {_line_labels(rspec)[1]} = 0 (the other states at rest). {y}_u: the largest "
        f"{y} at which g ({y}) (|u|max - eps) >= |f({y})| at rest, with |u|max = (alpha c_0 "
        f"{y} + K) / g_low (c_0 = beta for order 2): the bound law can no longer hold the "
        f"plant at rest {w['against']} beyond it, whatever the state of the loop (the law's "
        f"|u| is capped by its own gain). {y}_g: where g({y}) falls to the stated g_low "
        "(the assumption g >= g_low ends). The measured radius is on the map's grid. The "
        "theorem set: initial states where g >= g_low and K covers the theorem's gain "
        "with |f|, g and |y^(k)| of the point (``controllers.required_gain`` at t = 0); a "
        "success outside it is robustness the theorem does not explain.",
        "",
        markdown.table(pd.DataFrame(rows), never=(first,)),
        "",
    ]
    for r, cause in zip(rows, causes, strict=True):
        tag = ", ".join(f"{c} = {r[c]:g}" for c in rspec.study_labels)
        lines.append(f"- {r['controller']} [{r['mode']}{'; ' + tag if tag else ''}]: {cause}")
    lines.append("")
    return lines


def region_end_cause(r: LineRadius, theta_u: float, theta_g: float, words: dict | None = None):
    """Why a bound law's region ends on the line other = 0 (``r`` from ``radius``): the
    static authority limit y_u (``theta_u``), the g >= g_low limit y_g, or neither;
    ``words`` from ``_words`` (default: the cart-pole's)."""
    w = words or {
        "y": "theta", "unit": " rad", "against": "against gravity", "falls": "the pole falls"
    }  # fmt: skip
    y, u = w["y"], w["unit"]
    ff, tol = r.first_fail, 2 * r.cell
    limits = f"{y}_u = {markdown.num(theta_u)}{u}, {y}_g = {markdown.num(theta_g)}{u}"
    if math.isinf(ff):
        return f"no failure on the line, radius {markdown.num(r.radius)}{u} ({limits})."
    head = f"first failure at |{y}0| = {ff:.4g}{u} ({_why(r)}), radius {r.radius:.4g}{u}"
    first = "before" if theta_u < theta_g else "after"
    diverged = r.fail_class.startswith("diverged")
    if diverged and abs(ff - theta_u) <= tol:
        return (
            f"{head}: control authority {w['against']}. Beyond {y}_u = {theta_u:.4g}{u} "
            f"even |u| = (alpha |s| + K) / g_low cannot balance f, and {w['falls']}; "
            f"{y}_u comes {first} {y}_g = {theta_g:.4g}{u}, where g falls to g_low."
        )
    if diverged and ff < theta_u - tol:
        return (
            f"{head}: {w['falls']} before the static limit {y}_u = {theta_u:.4g}{u} "
            f"({y}_g = {theta_g:.4g}{u}): a dynamic limit of the transient, not of force "
            "at rest."
        )
    if not diverged:
        return (
            f"{head}: the loop stays up but does not settle in the band ({r.fail_class}): "
            f"not an authority limit ({limits})."
        )
    return (
        f"{head}: it recovers beyond the static limit {y}_u = {theta_u:.4g}{u} "
        f"({y}_g = {theta_g:.4g}{u}) before it falls."
    )


# --- report.md ---------------------------------------------------------------------------


def _header(result: RoaResult, figures_s: float) -> list:
    """Title, what the map is, the success criterion, from_plant bounds and the runs."""
    rspec, df = result.spec, result.frame
    s = rspec.base
    scn = s.nominal(s.controllers[0])
    meta = column_meta(rspec)
    x, y = (plotting.column_label(a.label, meta) for a in (rspec.x, rspec.y))
    n_map = len(df) // max(1, df.groupby(groups(rspec)).ngroups)
    e_unit = meta["e_final"]["unit"]
    lines = [
        f"# Region of attraction `{rspec.name}`",
        "",
        f"Map over ({x}, {y}), {n_map} points per map; controllers "
        f"{', '.join(s.controllers)}; modes {', '.join(rspec.modes)}; "
        f"{s.sim.n_steps} samples, Ts = {markdown.num(scn.Ts)} s (unless a study axis), "
        f"{_horizon_text(rspec)}, {s.sim.integrator}, dtype {s.sim.dtype}.",
        "",
        f"Success: no divergence (non-finite state or |x| > x_max = "
        f"{markdown.num(scn.x_max)}) and |e| <= tol = {markdown.num(scn.band)} {e_unit} on "
        f"the final window [T - {rspec.window:g} s, T], T = n_steps Ts. Failures: diverged before "
        f"{rspec.early:g} s (early) or after (late), never entered the band before the "
        "window, entered and left it.",
        "",
    ]
    if rspec.from_plant:
        lines += [
            'Bounds from the plant (`bounds = "from_plant"`, over region '
            f"{markdown.num([list(p) for p in rspec.region])}, t in "
            f"{markdown.num(list(rspec.region_t)) if rspec.region_t else '[0, T]'}):",
            "",
        ]
        for name, b in rspec.from_plant.items():
            lines.append(
                f"- {name}: fbar = {markdown.num(b.fbar, 6)}, g_low = {markdown.num(b.g_low, 6)}, "
                f"gbar = {markdown.num(b.gbar, 6)}"
            )
        lines.append("")
    wall = ", ".join(_run_text(r) for r in result.runs)
    if wall:
        lines += [f"Runs: {wall}; figures {figures_s:.1f} s.", ""]
    return lines + _spec_lines(rspec)


def _run_text(r) -> str:
    """One run's rows and times (a run whose rows were all written before: resumed)."""
    sm = r.summary
    if not sm.rows_run:
        return f"{r.run.key}: {sm.rows} rows, all computed before (resumed)"
    return (
        f"{r.run.key}: {sm.rows} rows in {r.wall_s:.1f} s (compile {sm.compile_s:.1f} s, "
        f"{markdown.num(sm.steps_per_s, 3)} traj-steps/s)"
    )


def _spec_lines(rspec: RoaSpec) -> list:
    """What was swept (the map and study axes) and what was fixed (``report.sweep``)."""
    from boundjax.report import sweep as sweep_report

    s = rspec.base
    lines = ["## What was swept", ""]
    lines += [markdown.table(sweep_report.swept_table(s, {})), ""]
    if rspec.from_plant:
        lines += ["(fbar, g_low, gbar below are the bounds `from_plant` estimated, above.)", ""]
    return lines + ["## What was fixed", "", *sweep_report.fixed_lines(s), ""]


def _size_section(result: RoaResult) -> list:
    x, y = result.spec.x.label, result.spec.y.label
    unit = area_unit(result.spec)
    lines = [
        "## ROA size",
        "",
        f"fraction: share of the map that succeeds; area: fraction x ({x} range) x "
        f"({y} range), in {unit or 'the axes units'}; bounds_held: share of the successes "
        "along which every bound the controller states held (the theorem's premise, as far "
        "as stated); then "
        "counts per failure class.",
        "",
        markdown.table(result.areas),
        "",
        "![](figures/area.png)",
        "",
    ]
    if result.spec.study:
        lines += ["![](figures/study.png)", ""]
    return lines


def _maps_section(figures: list, several_inputs: bool = False) -> list:
    overlay = (
        "Overlay (bound controllers, states at t = 0): white, "
        "g >= g_low; magenta dash-dot, where K covers |f| + delta + g eps pointwise "
        "(the theorem's inequality); black dashed, where the law's |u|max can still "
        "balance |f| (necessary for recovery); cyan, |f| <= fbar and |y^(k)| <= nu_k "
        "where stated. A success outside the first two sets is not explained by "
        "the theorem."
    )
    if several_inputs:  # the unit-vector law's measures (docs/mimo.md)
        overlay = (
            "Overlay (bound controllers, states at t = 0, in norms over the inputs): "
            "white, lambda_min(sym G) >= g_low (G_ii >= g_low_i for the componentwise "
            "law); magenta dash-dot, where K covers ||F|| + delta + ||G|| eps pointwise "
            "(the unit-vector theorem's inequality); black dashed, where lambda_min(sym G) "
            "||u||max - ||G|| eps >= ||F|| (necessary for recovery); cyan, ||F|| <= fbar "
            "and ||y^(k)|| <= nu_k where stated. A success outside the first two sets is "
            "not explained by the theorem."
        )
    return [
        "## Maps",
        "",
        overlay,
        "",
        *(f"![]({f})" for f in figures if "/area" not in f and "/study" not in f),
        "",
    ]


def _companion_sections(companions: tuple) -> list:
    lines = []
    for comp in companions:
        name = comp.spec.name
        lines += [
            f"## Companion `{name}`",
            "",
            f"Report: [companions/{name}/report.md](companions/{name}/report.md)",
            "",
            markdown.table(comp.areas),
            "",
            f"![](companions/{name}/figures/{'study' if comp.spec.study else 'area'}.png)",
            "",
        ]
    return lines


def write_report(result: RoaResult, out: Path, figures: list, figures_s: float = 0.0) -> Path:
    """``out/report.md`` from the numbers (``figures``: from ``write_figures``, which took
    ``figures_s`` seconds)."""
    lines = _header(result, figures_s)
    lines += _size_section(result)
    if result.spec.claim:
        lines += _claim_section(result)
    lines += _limits_section(result.frame, result.spec)
    plant = result.spec.base.nominal(result.spec.base.controllers[0]).plant
    lines += _maps_section(figures, plants.inputs(plant) > 1)
    lines += _companion_sections(result.companions)
    path = Path(out) / "report.md"
    path.write_text("\n".join(lines))
    return path


@dataclasses.dataclass(frozen=True)
class RoaReport:
    """What ``write`` wrote: report.md's path, the figures, their time (s), and the
    companions' ``RoaReport`` (in DIR/companions/NAME)."""

    name: str
    path: Path
    figures: tuple
    figures_s: float
    companions: tuple = ()

    def messages(self) -> list:
        """One line per report written, companions first."""
        lines = [m for c in self.companions for m in c.messages()]
        return lines + [
            f"roa {self.name}: {len(self.figures)} figures in {self.figures_s:.1f} s; "
            f"report {self.path}"
        ]


def write(result: RoaResult, out: str | Path) -> RoaReport:
    """Figures and report.md of a job into ``out`` (the folder ``jobs.roa.run`` wrote),
    and those of its companions into ``out/companions/NAME``."""
    out = Path(out)
    comps = tuple(write(c, out / "companions" / c.spec.name) for c in result.companions)
    t0 = time.perf_counter()
    figures = write_figures(result, out)
    figures_s = time.perf_counter() - t0
    path = write_report(result, out, figures, figures_s)
    figures += refine_report.write(result, out, path)  # [roa.refine]: its figures and section
    return RoaReport(result.spec.name, path, tuple(figures), figures_s, comps)
