"""The documentation's generated parts: the spec reference tables and the tour's figures.

    python benchmarks/docs.py               # both: the tables, then the tour
    python benchmarks/docs.py --reference   # the reference tables only (seconds)
    python benchmarks/docs.py --check       # exit 1 if a page's tables are not current

The reference tables are read from the registry (``boundjax.config.registry``), the spec
modules' key tables and the declared ranges (``engine.ranges``), and written into the
pages between ``<!-- BEGIN GENERATED NAME -->`` and ``<!-- END GENERATED NAME -->``, so a
new plant, field or key appears when this is run again (``tests/test_docs.py`` fails
until it is). The tour runs the README's five steps (its marked Python block and four
commands, at their small sizes) and ``boundjax reproduce``, each in a fresh process and
a temporary folder, prints each one's wall and CPU time, and copies one figure of each,
shrunk, into ``docs/images/``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
IMAGES = DOCS / "images"

# The README's tour: (command, the figure it writes below its --out, the image's name);
# "python" is the README's Python block marked <!-- tour: FIGURE -> IMAGE -->.
TOUR = (
    ("python", "example2.png", "tour_trajectory.png"),
    (
        "boundjax sweep sweeps/example2_robustness.toml --rows 200",
        "figures/max_abs_e_vs_axes.png",
        "tour_sweep.png",
    ),
    (
        "boundjax roa sweeps/roa_map201.toml --rows 41",
        "figures/compare_proposal_afc_sampled.png",
        "tour_roa.png",
    ),
    (
        "boundjax tune sweeps/tune_comparison.toml --rows 64",
        "figures/tradeoff.png",
        "tour_tune.png",
    ),
    ("boundjax reproduce", "fig12_theta_tanh.png", "tour_reproduce.png"),
    (
        "boundjax certify sweeps/certify_example2.toml --epsilon 0.05 --rows 200 --no-search",
        "figures/curve.png",
        "tour_certify.png",
    ),
)

# What each key of a job's table means, its accepted values and unit. The keys and their
# defaults come from the config modules; a key missing here fails tests/test_docs.py.
MEANINGS = {
    "sweep": {
        "name": ("a name", "", "the job's name: the default --out folder"),
        "seed": ("an integer >= 0", "", "the random draws are a function of (seed, field, row)"),
        "samples": ("an integer >= 1", "", "rows per grid point (--rows overrides)"),
        "design": ('"random", "lhs", "sobol"', "", "how random axes are drawn"),
        "chunk_size": ("an integer >= 1", "rows", "rows per batch and per chunk file"),
        "trace_rows": ("a list of row numbers", "", "rows whose decimated trace is kept"),
        "trace_every": ("an integer >= 1", "samples", "decimation of the kept traces"),
    },
    "sim": {
        "n_steps": ("an integer >= 1 (required)", "samples", "horizon T = n_steps Ts"),
        "mode": ('"sampled", "continuous"', "", "zero-order hold, or the law at every stage"),
        "integrator": ('"euler", "rk4"', "", "the plant's integrator"),
        "substeps": ("an integer >= 1", "", "integrator steps per sample"),
        "dtype": ('"float64", "float32"', "", "precision (see concepts: precision)"),
        "checkpoint": ("true, false", "", "checkpoint the step for reverse-mode gradients"),
        "flags": ('"stages", "samples"', "", "where the assumption extremes are taken"),
        "columns": (
            "a list of metric names",
            "",
            "the metrics computed (default: all); sweep only",
        ),
    },
    "roa": {
        "axes": ("two field names (required)", "", "the map's axes: grid or random axes"),
        "window": ("a number > 0, < T (required)", "s", "success: |e| <= band over [T - w, T]"),
        "early": ("a number >= 0", "s", "a divergence before this is diverged_early"),
        "modes": ('a list of "sampled", "continuous"', "", "one run per mode (default [sim])"),
        "sample_times": ("a list of numbers > 0", "s", "one run per Ts at the same horizon"),
        "horizon": ("a number > 0", "s", "T of the sample-time study"),
        "colour": ('"entry_time", "e_final"', "", "the colour scale of successes"),
        "region": ("one [lo, hi] per state", "state units", 'where bounds = "from_plant" looks'),
        "region_t": ("[lo, hi]", "s", "the time range of region (default [0, T])"),
        "claim": ("a table ([roa.claim])", "", "the paper's comparison claim, read off the map"),
        "companions": ("a list of spec paths", "", "other ROA specs run into companions/"),
        "refine": ("a table ([roa.refine])", "", "an adaptive map"),
    },
    "roa.refine": {
        "coarse": ("an integer >= 2", "points", "the first grid per map axis"),
        "levels": ("an integer >= 1", "", "halvings: target = (coarse - 1) 2^levels + 1"),
        "target": ("an integer >= 3", "points", "the final lattice per axis"),
        "uniform": ("0, or n >= 2 with n - 1 dividing target - 1", "points", "a uniform map"),
        "extra": ("an integer >= 0", "", "batches after the last level for reopened cells"),
    },
    "roa.claim": {
        "proposal": ("a bound controller's name", "", "the controller the claim favours"),
        "baselines": ("a list of controller names", "", "the controllers it is compared with"),
        "axis": ("a map axis", "", "the axis the claim's radius is read on"),
        "at": ("a number", "", "where the other map axis is held"),
        "threshold": ("a number >= 0", "axis unit", "the claim's radius (the paper's 0.3)"),
    },
    "tune": {
        "controller": ("a controller's name", "", "the tuned controller (default: the first)"),
        "params": ('a list of "q", "alpha", "beta"', "", "the tuned gains (log-parametrized)"),
        "iterations": ("an integer >= 1", "", "optimizer steps"),
        "mode": ('"auto", "forward", "reverse"', "", "how gradients are taken"),
        "compare": ("true, false", "", "also run the grid and random-search baselines"),
        "start": ("a table of parameter = value", "", "start values (default: the spec's)"),
        "bounds": ("a table of parameter = [lo, hi]", "", "a box the tuned parameters stay in"),
        "stall_window": ("an integer >= 1", "iterations", "the stall warning's window"),
        "stall_rtol": ("a number >= 0", "", "the stall warning's relative change"),
        "objective": ("a table", "", "[tune.objective]"),
        "optimizer": ("a table", "", "[tune.optimizer]"),
        "landscape": ("a table", "", "[tune.landscape]"),
        "baselines": ("a table", "", "[tune.baselines]"),
    },
    "tune.objective": {
        "tracking": ('"ise", "mae", "rmse"', "", "the tracking term"),
        "chattering": ('"du_dt", "tv_u"', "", "mean |du/dt| or total variation of u"),
        "aggregate": ('"mean", "cvar", "smooth_max"', "", "over the scenarios"),
        "w_tracking": ("a number >= 0", "", "weight of the tracking term"),
        "w_chattering": ("a number >= 0", "", "weight of the chattering term"),
        "w_effort": ("a number >= 0", "", "weight of the control energy"),
        "w_peak": ("a number >= 0", "", "weight of the peak-|u| penalty"),
        "peak_limit": ("a number > 0 (or inf)", "input unit", "peak |u| beyond this is penalised"),
        "peak_scale": ("a number > 0", "input unit", "the penalty's scale"),
        "cvar_alpha": ("a number in (0, 1]", "", "the worst fraction of cvar"),
        "temperature": ("a number > 0", "", "the smooth max's temperature"),
        "divergence_loss": ("a number > 0", "", "a diverged scenario's loss (no gradient)"),
    },
    "tune.optimizer": {
        "name": ("an optax optimizer's name", "", "adam, sgd, ..."),
        "learning_rate": ("a number > 0", "", "in log-parameter units"),
        "schedule": ("an optax schedule's name", "", "constant, cosine_decay, ..."),
        "schedule_kwargs": ("a table", "", "the schedule's keywords"),
        "kwargs": ("a table", "", "the optimizer's keywords"),
        "clip_norm": ("a number >= 0", "", "gradient clipping by global norm"),
    },
    "tune.landscape": {
        "q": ("[lo, hi], 0 < lo < hi", "", "the q range of the trade-off figures"),
        "points": ("an integer >= 2", "", "log-spaced points over it"),
    },
    "tune.baselines": {
        "grid_points": ("an integer >= 2", "", "the grid search over q"),
        "iterations": ("an integer >= 1", "", "the gradient run the baselines are timed against"),
        "search": ("a table of parameter = [lo, hi]", "", "the random search's box"),
        "search_batch": ("an integer >= 1", "", "candidates per batched evaluation"),
    },
    "certify": {
        "require": ('clauses joined by "and" (required)', "", "e.g. success and peak_u <= 50"),
        "window": ("a number > 0", "s", "the final window of success"),
        "method": ('"chernoff", "worst_case", "sequential"', "", "the sample-size rule"),
        "epsilon": ("a number in (0, 1)", "", "accuracy (chernoff) or violation rate"),
        "delta": ("a number in (0, 1)", "", "1 - confidence"),
        "width": ("a number in (0, 1]", "", "sequential: the interval width to stop at"),
        "first": ("an integer >= 1", "rows", "sequential: rows at the first look"),
        "most": ("an integer >= first", "rows", "sequential: rows at the last look"),
        "controllers": ("a list of controller names", "", "certified (default: every one)"),
        "radii": ("a list of numbers > 0", "", "the degradation curve's radii"),
        "curve_samples": ("an integer >= N(epsilon, delta)", "rows", "rows per radius (--rows)"),
        "fixed": ("a list of random axes", "", "axes not scaled by the radius"),
        "search": ("a table ([certify.search])", "", "the worst-case search"),
    },
    "certify.search": {
        "method": (
            '"cross_entropy", "gradient"',
            "",
            "sampling with no gradient, or projected Adam",
        ),
        "budget": ("an integer >= 1", "simulations", "cross_entropy: simulations in all"),
        "batch": ("an integer >= 1", "simulations", "cross_entropy: simulations per generation"),
        "starts": ("an integer >= 1", "", "starts: the worst sampled rows"),
        "steps": ("an integer >= 1", "", "projected Adam steps"),
        "learning_rate": ("a number > 0", "", "in unit-box coordinates"),
        "sharpness": ("a number > 0", "1/band", "the log-sum-exp's sharpness"),
        "radius": ("a number > 0", "", "the searched box: the supports scaled by it"),
        "mode": ('"auto", "forward", "reverse"', "", "how gradients are taken"),
    },
    "plant.python": {
        "source": ('"FILE.py:NAME"', "", "the plant class (required); FILE relative to the spec"),
        "source_text": ("the file's text", "", "written into the normalised spec, not by hand"),
    },
    "scenario": {
        "x0": ("one number per state (required)", "state units", "the initial state"),
        "Ts": ("a number > 0 (required)", "s", "the sample time"),
        "band": ("a number >= 0", "x1 unit", "the settling band |e| <= band"),
        "x_max": ("a number > 0 (or inf), or one per state", "state units", "divergence bound"),
        "transient": ("a number >= 0", "s", "chattering is counted after it"),
    },
    "signal": {
        "amplitude": ("a number or a list", "signal unit", "A_i of sum A_i sin(w_i t + phi_i)"),
        "omega": ("a number or a list", "rad/s", "w_i"),
        "phase": ("a number or a list", "rad", "phi_i"),
        "offset": ("a number", "signal unit", "a constant added"),
    },
    "bound": {
        "alpha": ("", "", "the |s| term of the law"),
        "g_low": ("", "", "g >= g_low (assumption)"),
        "beta": ("", "1/s", "the surface s = e' + beta e (order 2)"),
        "fbar": ("", "", "|f| <= fbar (not stated: NaN)"),
        "gbar": ("", "", "g <= gbar"),
        "eps": ("", "", "|d| <= eps"),
        "nu": ("", "", "|x2| <= nu (Theorem 2)"),
        "gain": ("", "", "the lumped gain K (or the bounds it needs)"),
        "coefficients": ("", "", "c_0..c_(n-2) of the surface s (default: from beta)"),
        "surface": (
            "a list of n - 1 numbers",
            "",
            "c_0..c_(n-2) of s (default: (d/dt + beta)^(n-1) e)",
        ),
        "delta_higher": ("", "", "delta_3..delta_n: bounds of |x_d^(k)| (order >= 3)"),
        "nu_higher": ("", "", "nu_2..nu_(n-1): bounds of |y^(k)| (order >= 3)"),
        "switching": ('"sign", "tanh", "sat"', "", "sigma(s) of the law"),
        "law": (
            '"unit_vector", "componentwise"',
            "",
            "the law of a plant with several inputs, and a key of its tables only "
            "([mimo.md](mimo.md))",
        ),
        "q": ("", "", "tanh(q s)"),
        "phi": ("", "", "sat(s / phi)"),
    },
    "afc": {
        "gamma1": ("", "", "adaptation gain of w_f, eq. (30)"),
        "gamma2": ("", "", "adaptation gain of w_g, eq. (30)"),
        "sigma1": ("", "", "membership width of theta, eqs. (31)-(32)"),
        "sigma2": ("", "", "membership width of theta'"),
        "g_min": ("", "", 'the floor of g_hat (g_hat_mode = "floor")'),
        "w_g_min": ("", "", 'the floor of w_g (g_hat_mode = "projection")'),
        "w_g0": ("", "", "every initial weight of g_hat"),
        "basis": ('"full", "printed"', "", "9 products, or eq. (33)'s 10"),
        "error_sign": ('"classical", "paper"', "", "e = x_d - x, or the paper's x - x_d"),
        "g_hat_mode": ('"floor", "projection", "none"', "", "how g_hat is kept from 0"),
    },
}
# The bound law's per-order bounds (delta1..delta8, nu1..nu7) share one meaning each.
ORDER_KEY = re.compile(r"^(delta|nu)(\d+)$")


class Text(str):
    """A default written as it is, not as a TOML string."""


def _fmt(value) -> str:
    if isinstance(value, Text):
        return str(value)
    if value is None:
        return "required"
    if value == "-":
        return "not set"
    if isinstance(value, float) and math.isnan(value):
        return "not stated"
    if isinstance(value, float) and math.isinf(value):
        return "inf"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, dict):
        return "{}" if not value else str(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return f"{value:g}" if isinstance(value, float) else str(value)


def _cell(text) -> str:
    return str(text).replace("|", "\\|")  # a bar inside a cell would end it


def _table(rows) -> list:
    out = ["| key | default | accepted | unit | meaning |", "|---|---|---|---|---|"]
    for key, default, accepted, unit, meaning in rows:
        cells = (f"`{key}`", _fmt(default), accepted, unit, meaning)
        out.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return out


# Keys without a default that a spec must give (the others, None here, are optional).
REQUIRED_KEYS = {"sim.n_steps", "scenario.x0", "scenario.Ts", "roa.axes", "roa.window"}
REQUIRED_KEYS |= {"certify.require", "roa.claim.proposal", "roa.claim.baselines"}


def _one_of(values) -> str:
    return ", ".join(f'"{x}"' for x in values)


def declared() -> dict:
    """The accepted values the code itself declares, ``"table.key"`` -> text: the choices
    of the spec modules and the engine, and the scenario's declared ranges. They win over
    the hand-written text of ``MEANINGS``."""
    from boundjax.config import certify, roa, sweep, tune
    from boundjax.engine import integrators, simulate
    from boundjax.engine.objective import AGGREGATES, CHATTERINGS, TRACKINGS

    out = {
        "sweep.design": _one_of(sweep.DESIGNS),
        "sim.mode": _one_of(simulate.MODES),
        "sim.integrator": _one_of(integrators.METHODS),
        "sim.dtype": _one_of(simulate.DTYPES),
        "sim.flags": _one_of(simulate.FLAGS),
        "roa.colour": _one_of(roa.COLOURS),
        "roa.modes": f"a list of {_one_of(simulate.MODES)}",
        "tune.params": f"a list of {_one_of(tune.PARAMS)}",
        "tune.mode": _one_of(tune.AD_MODES),
        "tune.objective.tracking": _one_of(TRACKINGS),
        "tune.objective.chattering": _one_of(CHATTERINGS),
        "tune.objective.aggregate": _one_of(AGGREGATES),
        "certify.method": _one_of(certify.METHODS),
        "certify.search.mode": _one_of(certify.SEARCH_MODES),
    }
    if hasattr(certify, "SEARCH_METHODS"):
        out["certify.search.method"] = _one_of(certify.SEARCH_METHODS)
    for key, rng in simulate.Scenario.RANGES.items():
        if key in sweep.SCENARIO_KEYS and key not in ("x0", "x_max"):  # those: per state
            out[f"scenario.{key}"] = rng.text
    return out


def _keys(table: str, keys: dict) -> list:
    notes, code = MEANINGS[table], declared()
    rows = []
    for k, d in keys.items():
        default = d if d is not None or f"{table}.{k}" in REQUIRED_KEYS else "-"
        accepted, unit, meaning = notes.get(k, ("", "", "MISSING"))
        rows.append((k, default, code.get(f"{table}.{k}", accepted), unit, meaning))
    return rows


def _order_meaning(key: str) -> str:
    name, i = ORDER_KEY.match(key).groups()
    if name == "delta":
        return f"|x_d^({i})| <= delta{i}, the reference's derivative of order {i}"
    return f"|x{int(i) + 1}| <= nu{i} (the bound of Theorem 2's state)"


def _controller_rows(ctype) -> list:
    from boundjax.config.registry import REQUIRED

    name = ctype.name
    defaults = ctype.defaults(2, inputs=2)  # with the keys of a plant with several inputs
    rows = []
    for key, default in defaults.items():
        accepted, unit, meaning = MEANINGS[name].get(key, ("", "", ""))
        if ORDER_KEY.match(key) and not meaning:
            meaning = _order_meaning(key)
        if not meaning:
            meaning = "MISSING"
        if not accepted and key not in ctype.choices(2):
            cfg = {**defaults, "switching": "tanh" if key == "q" else "sat"}
            accepted = ctype.range(key, cfg).text
        if default is REQUIRED and key not in getattr(ctype, "required", ()):
            default = "-"
        rows.append((key, default, accepted, unit, meaning))
    return rows


def _plant_rows(ptype) -> list:
    from boundjax.engine import units

    plant = ptype.cls()
    rows = []
    for key, default in ptype.defaults().items():
        unit = units.field_unit(f"plant.{key}", plant) or ""
        rng = ptype.cls.RANGES.get(key)
        rows.append((key, default, rng.text if rng else "", unit, f"`{ptype.cls.__name__}.{key}`"))
    return rows


def reference(name: str) -> str:
    """The generated Markdown of one reference block: ``sweep``, ``roa``, ``tune``,
    ``certify``, ``plants`` or ``controllers``."""
    from boundjax.config import certify, registry, roa, sweep, tune
    from boundjax.config.registry import CONTROLLERS, PLANTS
    from boundjax.engine.signals import Sines

    lines: list = []

    def section(title, rows):
        lines.extend(
            [f"`{title}`" if title.startswith("[") else f"`[{title}]`", "", *_table(rows), ""]
        )

    if name == "sweep":
        section("sweep", _keys("sweep", sweep.SWEEP_KEYS))
        sim = {k: (None if isinstance(d, type(dataclasses.MISSING)) else d)
               for k, d in sweep.SIM_KEYS.items()}  # fmt: skip
        section("sim", _keys("sim", sim))
        section("scenario", _keys("scenario", sweep.SCENARIO_KEYS))
        rows = _keys("signal", sweep.SINE_KEYS)
        rows = [(k, d, a or Sines.RANGES[k].text, u, m) for k, d, a, u, m in rows]
        section("[reference], [disturbance], [noise]", rows)
    elif name == "plants":
        for pname, ptype in PLANTS.items():
            section(f'[plant] type = "{pname}"', _plant_rows(ptype))
        python = getattr(registry, "PYTHON", None)  # a plant class from the user's file
        if python is not None:
            notes = MEANINGS["plant.python"]
            rows = [(k, "-", *notes.get(k, ("", "", "MISSING"))) for k in registry.SOURCE_KEYS]
            rows.append(("FIELD", Text("its own"), "its declared range", "", "each parameter"))
            section(f'[plant] type = "{python}"', rows)
    elif name == "controllers":
        for cname, ctype in CONTROLLERS.items():
            section(f'[controllers.NAME] type = "{cname}"', _controller_rows(ctype))
    elif name == "roa":
        section("roa", _keys("roa", roa.ROA_KEYS))
        section("roa.refine", _keys("roa.refine", roa.REFINE_KEYS))
        section("roa.claim", _keys("roa.claim", roa.CLAIM_KEYS))
    elif name == "tune":
        section("tune", _keys("tune", tune.TUNE_KEYS))
        for sub, keys in (
            ("objective", tune.OBJECTIVE_KEYS),
            ("optimizer", tune.OPTIMIZER_KEYS),
            ("landscape", tune.LANDSCAPE_KEYS),
            ("baselines", tune.BASELINE_KEYS),
        ):
            section(f"tune.{sub}", _keys(f"tune.{sub}", keys))
    elif name == "certify":
        section("certify", _keys("certify", certify.CERTIFY_KEYS))
        section("certify.search", _keys("certify.search", certify.SEARCH_KEYS))
    else:
        raise ValueError(f"reference block {name!r} is unknown")
    return "\n".join(lines).rstrip() + "\n"


BLOCK = re.compile(r"(<!-- BEGIN GENERATED (\w+) -->\n)(.*?)(<!-- END GENERATED \2 -->)", re.DOTALL)


def render(text: str) -> str:
    """``text`` with every generated block rewritten."""
    return BLOCK.sub(lambda m: m.group(1) + reference(m.group(2)) + m.group(4), text)


def pages() -> list:
    """Every Markdown page of the docs (and the README)."""
    return [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]


def stale() -> list:
    """The pages whose generated blocks are not what ``render`` writes."""
    return [p for p in pages() if render(p.read_text()) != p.read_text()]


def write_reference() -> list:
    changed = stale()
    for p in changed:
        p.write_text(render(p.read_text()))
    return changed


TOUR_BLOCK = re.compile(r"<!-- tour: (\S+) -> (\S+) -->\n```python\n(.*?)```", re.DOTALL)


def tour_snippet() -> tuple:
    """(figure, image, code) of the README's marked Python block."""
    found = TOUR_BLOCK.search((ROOT / "README.md").read_text())
    if found is None:
        raise ValueError("README.md has no <!-- tour: FIGURE -> IMAGE --> Python block")
    return found.groups()


def shrink(src: Path, dst: Path, width: int = 960) -> None:
    """A small PNG: at most ``width`` pixels wide, 128 colours."""
    from PIL import Image

    with Image.open(src) as im:
        im = im.convert("RGB")
        if im.width > width:
            im = im.resize((width, round(im.height * width / im.width)), Image.LANCZOS)
        im.quantize(128).save(dst, optimize=True)


def _child_cpu() -> float:
    """CPU seconds (user + system) of this process's finished children."""
    use = resource.getrusage(resource.RUSAGE_CHILDREN)
    return use.ru_utime + use.ru_stime


def tour(out: Path) -> list:
    """Run the tour's commands into ``out`` and copy one figure of each into docs/images,
    with the wall time of each step."""
    IMAGES.mkdir(parents=True, exist_ok=True)
    done = []
    for i, (command, figure, image) in enumerate(TOUR):
        folder = out / f"step{i}"
        folder.mkdir(parents=True)
        if command == "python":
            figure, image, code = tour_snippet()
            (folder / "tour.py").write_text(code)
            exe, cwd = [sys.executable, "tour.py"], folder
        else:
            args = [*command.split(), "--out", str(folder), "--overwrite"]
            exe, cwd = [sys.executable, "-m", "boundjax", *args[1:]], ROOT
        print("$", command, flush=True)
        t0, cpu0 = time.perf_counter(), _child_cpu()
        subprocess.run(exe, check=True, cwd=cwd, stdout=subprocess.DEVNULL)
        wall, cpu = time.perf_counter() - t0, _child_cpu() - cpu0
        print(f"  {wall:.1f} s wall, {cpu:.1f} s CPU, load {os.getloadavg()[0]:.1f}", flush=True)
        shrink(folder / figure, IMAGES / image)
        done.append(IMAGES / image)
    return done


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reference", action="store_true", help="the reference tables only")
    p.add_argument("--check", action="store_true", help="exit 1 if a page is not current")
    args = p.parse_args(argv)
    if args.check:
        bad = stale()
        for page in bad:
            print(f"{page.relative_to(ROOT)}: not current; run python benchmarks/docs.py")
        return 1 if bad else 0
    for page in write_reference():
        print(f"wrote {page.relative_to(ROOT)}")
    if not args.reference:
        with tempfile.TemporaryDirectory() as tmp:
            for image in tour(Path(tmp)):
                print(f"wrote {image.relative_to(ROOT)} ({image.stat().st_size // 1024} KiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
