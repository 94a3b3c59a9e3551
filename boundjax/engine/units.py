"""Units and labels of metrics and scenario fields: the one table that result files
(Parquet column metadata), figures and reports read.

A plant states the units of its state and input (its ``UNITS``, ``INPUT_UNITS`` and
``PARAM_UNITS``, read through ``engine.plants``); the units of every metric follow from
them: e has x1's unit, u the input's, f and g those of x' per input, times are seconds,
flags are 1 / 0 / NaN (held / violated / unknown).

Example:
    >>> from boundjax.engine.plants import CartPole
    >>> units = metric_units(CartPole())
    >>> units["max_abs_e"], units["peak_u"], units["energy"], units["settling_time"]
    ('rad', 'N', 'N^2 s', 's')
    >>> field_unit("plant.m", CartPole()), field_unit("disturbance.omega", CartPole())
    ('kg', 'rad/s')
"""

from __future__ import annotations

from boundjax.engine import plants
from boundjax.engine.metrics import CHANNEL_COLUMNS

LABELS = {
    "mae": "MAE of e",
    "me": "mean e",
    "rmse": "RMSE of e",
    "rmse_paper": "RMSE of e, eq. (27)",
    "max_e": "max e",
    "min_e": "min e",
    "max_abs_e": "max |e|",
    "e_final": "final e",
    "entry_time": "entry time (|e| <= band)",
    "settling_time": "settling time",
    "tv_u": "total variation of u",
    "sign_changes": "sign changes of u",
    "peak_u": "peak |u|",
    "energy": "control energy",
    "diverged": "diverged",
    "diverge_time": "divergence time",
    "max_abs_f": "max |f|",
    "min_g": "min g",
    "max_g": "max g",
    "max_abs_d": "max |d|",
    "max_abs_x2": "max |x2|",
    "n_samples": "samples counted",
}


def _plant(plant) -> dict:
    return {
        "x": plants.state_units(plant),
        "u": plants.input_unit(plant),
        "params": plants.param_units(plant),
    }


def _join(unit: str, per: str) -> str:
    if not unit and not per:
        return ""
    return f"{unit or '1'}/{per}" if per else unit


def metric_units(plant) -> dict:
    """Metric name -> unit for trajectories of ``plant``."""
    p = _plant(plant)
    e, u = p["x"][0], p["u"]
    x2 = p["x"][1] if len(p["x"]) > 1 else ""
    xdot = f"{x2}/s" if x2 else (f"{e}/s" if e else "1/s")
    units = {k: e for k in ("mae", "me", "rmse", "rmse_paper", "max_e", "min_e", "max_abs_e")}
    units.update(e_final=e, tv_u=u, peak_u=u, max_abs_d=u, max_abs_x2=x2)
    units.update({k: "s" for k in ("entry_time", "settling_time", "diverge_time")})
    units.update(energy=f"{u}^2 s" if u else "s", max_abs_f=xdot)
    units.update(min_g=_join(xdot, u), max_g=_join(xdot, u))
    units.update(sign_changes="count", n_samples="count", diverged="flag")
    # an m-input plant's per-channel columns NAME_i (``metrics.ChannelMetrics``): NAME's
    # unit (the plant states one unit for all its outputs and one for all its inputs)
    channels = plants.inputs(plant)
    if channels > 1:
        units.update({f"{k}_{i}": units[k] for k in CHANNEL_COLUMNS for i in range(channels)})
    return units


def field_unit(canonical: str, plant) -> str:
    """Unit of a scenario field (``plant.m``, ``scenario.Ts``, ``disturbance.omega``...)."""
    p = _plant(plant)
    section, _, key = canonical.partition(".")
    e = p["x"][0]
    if section == "plant":
        return p["params"].get(key, "")
    if section == "scenario":
        if key.startswith("x0."):
            return p["x"][int(key.split(".")[1])]
        return {"Ts": "s", "transient": "s", "band": e}.get(key, "")
    if section in ("reference", "disturbance", "noise"):
        amp = {"reference": e, "disturbance": p["u"], "noise": e}[section]
        leaf = key.rsplit(".", 1)[-1]  # reference.C.K: channel C's K
        return {"omega": "rad/s", "phase": "rad", "amplitude": amp, "offset": amp}.get(leaf, "")
    leaf = key.rsplit(".", 1)[-1]
    return {"beta": "1/s", "Ts": "s"}.get(leaf, "")


def label(name: str, unit: str) -> str:
    """``max |e| (rad)``; no brackets for a dimensionless quantity."""
    base, _, channel = name.rpartition("_")
    if name not in LABELS and base in CHANNEL_COLUMNS and channel.isdigit():
        text = f"{LABELS[base]}, channel {channel}"
    else:
        text = LABELS.get(name, name)
    return f"{text} ({unit})" if unit and unit not in ("flag", "count") else text
