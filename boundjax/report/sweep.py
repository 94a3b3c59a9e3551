"""Figures and a Markdown report for a finished (or partial) sweep folder.

The report says what it shows: what was swept and what was fixed (from the spec), and
for every statistic the rows it covers and what it leaves out (diverged rows; infinite
values, such as a settling time never reached, counted as "never"). Columns are named by
their alias and unit (``results.columns``); missing values print as "-".

    write(spec, out) -> Path    figures/*.png and report.md
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pandas as pd

from boundjax.config.registry import plant_parameters
from boundjax.engine import units
from boundjax.engine.metrics import KEPT
from boundjax.report import markdown, plotting
from boundjax.store import results

METRICS = ["mae", "rmse", "max_abs_e", "settling_time", "peak_u", "tv_u"]
HOLDS = ["holds_fbar", "holds_g_low", "holds_gbar", "holds_eps", "holds_nu"]
HOLDS_HIGHER = ("holds_nu", "holds_delta")  # nu2.., delta3..: the order-n theorem's
QUANTILES = (0.5, 0.9, 0.99)
SIGNALS = ("reference", "disturbance", "noise")


# --- statistics ------------------------------------------------------------------------


def summary(df: pd.DataFrame) -> pd.DataFrame:
    """Per controller: rows, diverged (n and %), and the share of the rows along which each
    stated assumption held ("-" where the controller states no such bound)."""
    rows = []
    for name, g in df.groupby("controller", sort=False):
        n_div = int(g["diverged"].astype(bool).sum())
        row = {"controller": name, "rows": len(g), "diverged": markdown.percent(n_div, len(g))}
        higher = [c for c in g.columns if c.startswith(HOLDS_HIGHER) and c[-1].isdigit()]
        for h in HOLDS + [c for c in higher if c not in ("holds_delta1", "holds_delta2")]:
            if h in g:
                v = g[h].dropna()
                row[f"{h[6:]} held %"] = 100 * v.mean() if len(v) else np.nan
        rows.append(row)
    return pd.DataFrame(rows)


def statistics(df: pd.DataFrame, metrics: list, meta: dict | None = None) -> pd.DataFrame:
    """Per controller and metric: the quantiles ``QUANTILES`` of the finite values of the
    non-diverged rows, with n (the rows they cover) and what they leave out: the diverged
    rows, the infinite values ("never" for a time never reached) and the missing ones."""
    rows = []
    for name, g in df.groupby("controller", sort=False):
        for m in metrics:
            if m not in g:
                continue
            v, out = plotting.split_finite(g, m)
            q = np.quantile(v, QUANTILES) if v.size else [np.nan] * len(QUANTILES)
            never = (meta or {}).get(m, {}).get("unit") == "s"
            row = {"controller": name, "metric": plotting.column_label(m, meta), "n": v.size}
            row["left out: diverged"] = out["diverged"]
            row["left out: infinite"] = (
                f"{out['inf']} never" if never and out["inf"] else out["inf"]
            )
            row["left out: missing"] = out["missing"]
            row.update({f"p{int(100 * p)}": x for p, x in zip(QUANTILES, q, strict=True)})
            rows.append(row)
    return pd.DataFrame(rows)


def worst(df: pd.DataFrame, k: int = 10) -> pd.DataFrame:
    """The k rows with the largest max |e| (diverged rows first; only they where the
    sweep's ``sim.columns`` leave max |e| out)."""
    keys = ["_d", "max_abs_e"] if "max_abs_e" in df else ["_d"]
    order = df.assign(_d=df["diverged"].astype(int)).sort_values(keys, ascending=False)
    return order.drop(columns="_d").head(k)


def renamed(df: pd.DataFrame, meta: dict) -> pd.DataFrame:
    """``df`` with its columns named by alias and unit (``theta0 (rad)``)."""
    return df.rename(columns={c: plotting.column_label(c, meta) for c in df.columns})


# --- what was swept and what was fixed ------------------------------------------------


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def _with_unit(value, unit: str) -> str:
    text = markdown.num(value)
    return f"{text} {unit}" if unit and text != markdown.DASH else text


def _values_text(a) -> str:
    lo, hi = min(a.values), max(a.values)
    if not a.spacing:
        return f"{len(a.values)} values: {markdown.num(list(a.values))}"
    how = {"logspace": "log-spaced", "linspace": "evenly spaced"}[a.spacing]
    head = f"{len(a.values)} values, {how}, {markdown.num(lo)} to {markdown.num(hi)}"
    return head + (f": {markdown.num(list(a.values))}" if len(a.values) <= 10 else "")


def _dist_text(a) -> str:
    p0, p1 = (markdown.num(p) for p in a.params)
    return {
        "uniform": f"uniform on [{p0}, {p1}]",
        "loguniform": f"log-uniform on [{p0}, {p1}]",
        "normal": f"normal, mean {p0}, sd {p1}",
    }[a.dist]


def swept_table(spec, meta: dict) -> pd.DataFrame:
    """One row per axis: its alias, column, unit (from ``meta``, ``results.columns``, or
    the units table), kind and values or distribution."""
    plant = spec.nominal(spec.controllers[0]).plant
    rows = []
    for a in spec.axes:
        m = meta.get(a.field) or {}
        unit = m.get("unit", units.field_unit(a.field, plant))
        rows.append(
            {
                "axis": a.path.name,
                "column": a.field,
                "unit": unit or markdown.DASH,
                "kind": a.kind,
                "values": _values_text(a) if a.kind != "random" else _dist_text(a),
                "scale": "log" if a.log else "linear",
            }
        )
    return pd.DataFrame(rows)


def _params_text(section: str, cfg: dict, swept: set, plant) -> str:
    """``k = v unit`` for every number of a spec table (swept ones marked, not-stated
    bounds (NaN) listed apart)."""
    parts, unstated = [], []
    for k, v in cfg.items():
        if k == "type":
            continue
        canonical = f"{section}.{k}"
        if canonical in swept:
            parts.append(f"{k} swept")
        elif not isinstance(v, list | bool) and markdown.num(v) == markdown.DASH:
            unstated.append(k)  # NaN: a bound the controller does not state
        else:
            parts.append(f"{k} = {_with_unit(v, units.field_unit(canonical, plant))}")
    if unstated:
        parts.append(f"not stated: {', '.join(unstated)}")
    return "; ".join(parts)


def _x0_text(x0: list, swept: set, plant) -> str:
    parts = []
    for i, v in enumerate(x0):
        field = f"scenario.x0.{i}"
        parts.append("swept" if field in swept else _with_unit(v, units.field_unit(field, plant)))
    return "[" + ", ".join(parts) + "]"


def _plant_name(table: dict) -> str:
    """A built-in plant's type, or a python plant's source with its text's SHA-256 (as
    Markdown)."""
    if "source_text" not in table:
        return f"`{table['type']}`"
    digest = hashlib.sha256(table["source_text"].encode()).hexdigest()[:12]
    return f"`{table['source']}` (sha256 `{digest}`)"


def _columns_text(names: tuple) -> str:
    """What ``sim.columns`` computed, where it names a subset."""
    if not names:
        return ""
    kept = [k for k in KEPT if k not in names]
    return f"; columns computed: {', '.join(names)} (and {', '.join(kept)})"


def fixed_lines(spec) -> list:
    """The fixed parameters as bullets: simulation (horizon, mode, integrator, dtype),
    scenario, plant, each controller's gains and bounds, the signals."""
    raw, sim = spec.raw, spec.sim
    swept = {a.field for a in spec.axes}
    plant = spec.nominal(spec.controllers[0]).plant
    sc = raw["scenario"]
    Ts, T = f"{markdown.num(sc['Ts'])} s", f" = {markdown.num(sim.n_steps * sc['Ts'])} s"
    for a in spec.axes:
        if a.field == "scenario.Ts":  # the horizon's range over the swept sample times
            lo, hi = min(a.values or a.params), max(a.values or a.params)
            Ts = f"Ts (swept, {markdown.num(lo)} to {markdown.num(hi)} s)"
            T = f" = {markdown.num(sim.n_steps * lo)} to {markdown.num(sim.n_steps * hi)} s"
    band_unit = units.field_unit("scenario.band", plant)
    lines = [
        f"- simulation: horizon n_steps x Ts = {sim.n_steps} x {Ts}{T}; mode {sim.mode}; "
        f"integrator {sim.integrator} ({_plural(sim.substeps, 'substep')} per sample); "
        f"dtype {sim.dtype}{_columns_text(sim.columns)}",
        f"- scenario: x0 = {_x0_text(sc['x0'], swept, plant)}; band = "
        f"{_with_unit(sc['band'], band_unit)}; x_max = {markdown.num(sc['x_max'])} "
        f"(divergence bound on |x|); transient = {_with_unit(sc['transient'], 's')}",
        f"- plant {_plant_name(raw['plant'])}: "
        f"{_params_text('plant', plant_parameters(raw['plant']), swept, plant)}",
    ]
    for name in spec.controllers:
        cfg = raw["controllers"][name]
        text = _params_text("controller", cfg, swept, plant)
        lines.append(f"- controller `{name}` ({cfg['type']}): {text}")
    for s in SIGNALS:
        common = {k: v for k, v in raw[s].items() if not k.isdigit()}
        text = _params_text(s, common, swept, plant)
        for ch in sorted(k for k in raw[s] if k.isdigit()):  # [SEC.C] of an m-input plant
            prefix = f"{s}.{ch}"
            shown = "; ".join(
                f"{k} = " + ("swept" if f"{prefix}.{k}" in swept
                             else _with_unit(v, units.field_unit(f"{s}.{k}", plant)))
                for k, v in raw[s][ch].items()
            )  # fmt: skip
            text += f"; channel {ch}: {shown}"
        lines.append(f"- {s}: {text}")
    return lines


def head_lines(spec, manifest, df: pd.DataFrame, meta: dict) -> list:
    """Title, the rows, what was swept and what was fixed."""
    total = manifest.rows * len(manifest.controllers)
    design = spec.design if any(a.kind == "random" for a in spec.axes) else "grid only"
    return [
        f"# Sweep `{spec.name}`",
        "",
        f"{len(df)} rows of {total} ({'complete' if manifest.complete else 'partial'}): "
        f"{_plural(spec.grid_size, 'grid point')} x {_plural(spec.samples, 'sample')} x "
        f"{_plural(len(spec.controllers), 'controller')} ({', '.join(spec.controllers)}), "
        f"row i the same scenario for every controller; design {design}, seed "
        f"{manifest.seed}, spec digest `{manifest.digest}`, chunk size "
        f"{manifest.chunk_size}, devices {len(manifest.provenance.get('devices', ()))}.",
        "",
        "## What was swept",
        "",
        markdown.table(swept_table(spec, meta)) if spec.axes else "Nothing: one scenario.",
        "",
        "## What was fixed",
        "",
        *fixed_lines(spec),
        "",
    ]


# --- figures and report.md ------------------------------------------------------------


def _figures(df: pd.DataFrame, axes: list, meta: dict, figs: Path) -> list:
    """Distributions, the diverged share against every axis, the metrics against every
    axis; returns the report lines that show them."""
    lines = []
    shown = [m for m in METRICS if m in df]  # a sweep's sim.columns may leave some out
    if shown:
        plotting.save(plotting.distributions(df, shown, meta=meta), figs / "distributions.png")
        lines += ["![](figures/distributions.png)", ""]
    if not axes:
        return lines
    n_div = int(df["diverged"].astype(bool).sum())
    if n_div:
        fig = plotting.diverged_fraction(df, axes, meta=meta)
        plotting.save(fig, figs / "diverged_vs_axes.png")
        lines += ["![](figures/diverged_vs_axes.png)", ""]
    else:
        lines += [f"No row diverged (0 of {len(df)}): no divergence figure.", ""]
    live = df[~df["diverged"].astype(bool)]
    for metric in [m for m in ("max_abs_e", "mae") if m in df]:
        name = f"{metric}_vs_axes.png"
        title = (
            f"{plotting.column_label(metric, meta)}: median and 10-90 % band of the "
            f"{len(live)} non-diverged rows ({n_div} diverged left out)"
        )
        fig = plotting.against_axes(live, axes, metric, meta=meta, title=title)
        plotting.save(fig, figs / name)
        lines += [f"![](figures/{name})", ""]
    return lines


def _trace_series(df: pd.DataFrame, tr: pd.DataFrame, sig: str) -> dict:
    """label -> (t, values) of signal ``sig`` per traced row and controller; a diverged
    row's trace ends at its divergence time (after it the state is frozen, not physics)."""
    series = {}
    # an m-input plant's traces hold one column per channel: sig_0, sig_1, ...
    columns = {"": sig} if sig in tr else {
        f", channel {c[len(sig) + 1:]}": c for c in tr.columns
        if c.startswith(sig + "_") and c[len(sig) + 1:].isdigit()
    }  # fmt: skip
    for (row, ctrl), g in tr.groupby(["row", "controller"], sort=False):
        hit = df[(df["row"] == row) & (df["controller"] == ctrl)]
        for suffix, column in columns.items():
            t, y, label = g["t"].to_numpy(), g[column].to_numpy(), f"{ctrl} row {row}{suffix}"
            if len(hit) and bool(hit["diverged"].iloc[0]):
                t_div = float(hit["diverge_time"].iloc[0])
                t, y = t[t <= t_div], y[t <= t_div]
                label += f", diverged at t = {markdown.num(t_div)} s (trace ends there)"
            series[label] = (t, y)
    return series


def _trace_figures(out: Path, df: pd.DataFrame, meta: dict, figs: Path) -> list:
    """e and u of the traced rows (``traces.parquet``), if any, each row on its own time
    axis (rows may differ in Ts)."""
    path = out / "traces.parquet"
    if not path.exists():
        return []
    tr = results.read_frame(path)
    e_unit = (meta.get("max_abs_e") or {}).get("unit", "")
    u_unit = (meta.get("peak_u") or {}).get("unit", "")
    lines = []
    for sig, label in (("e", units.label("e = x1 - x_d", e_unit)), ("u", units.label("u", u_unit))):
        fig = plotting.curves(_trace_series(df, tr, sig), ylabel=label, title=f"traced rows: {sig}")
        plotting.save(fig, figs / f"traces_{sig}.png")
        lines += [f"![](figures/traces_{sig}.png)", ""]
    return lines


def _statistics_lines(df: pd.DataFrame, meta: dict) -> list:
    return [
        "## Summary",
        "",
        "Rows and diverged rows per controller, and the share of all its rows along which "
        "each bound the controller states held (- where it states none):",
        "",
        markdown.table(summary(df)),
        "",
        "Quantiles per metric over the finite values of the non-diverged rows; n is the "
        "number of rows they cover, the other columns what they leave out (infinite: a "
        "time never reached, e.g. a settling time when |e| never stays in the band).",
        "",
        markdown.table(statistics(df, METRICS, meta)),
        "",
    ]


def write(spec, out: str | Path) -> Path:
    """Write ``figures/*.png`` and ``report.md`` into ``out``; returns the report path."""
    out = Path(out)
    df = results.load(out)
    manifest = results.read_manifest(out)
    meta = results.columns(out)
    axes = [a.field for a in spec.axes if a.field in df.columns]
    figs = out / "figures"
    figs.mkdir(exist_ok=True)
    lines = head_lines(spec, manifest, df, meta)
    lines += _statistics_lines(df, meta)
    lines += _figures(df, axes, meta, figs)
    lines += _trace_figures(out, df, meta, figs)
    shown = spec.sim.columns or ("mae", "max_abs_e", "peak_u")
    cols = ["row", "controller", *axes, *shown, "diverged", "diverge_time"]
    table = renamed(worst(df)[list(dict.fromkeys(c for c in cols if c in df))], meta)
    by = "largest max |e|, diverged rows first" if "max_abs_e" in df else "diverged rows first"
    lines += [
        f"## Worst cases ({by})",
        "",
        markdown.table(table, never=(plotting.column_label("diverge_time", meta),)),
        "",
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
