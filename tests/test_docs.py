"""The documentation cannot rot: every module's docstring examples run, every Python block
of the README and docs/ runs, every shell command in them parses, every spec key they
name exists, the generated reference tables are current, every image shown exists and
comes from the documented command, and no user-facing text tells the history of its
making."""

import ast
import doctest
import importlib
import importlib.util
import io
import os
import pkgutil
import re
import shlex
import tokenize
import tomllib
from pathlib import Path

import pytest

import boundjax

ROOT = Path(__file__).resolve().parents[1]
# benchmarks/docs.py, by its path: a plain ``import docs`` could find the docs/ folder
_spec = importlib.util.spec_from_file_location("docs_generator", ROOT / "benchmarks" / "docs.py")
generator = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(generator)

MODULES = sorted(
    m.name for m in pkgutil.walk_packages(boundjax.__path__, "boundjax.") if not m.ispkg
)
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.DOTALL | re.MULTILINE)


def blocks(lang: str) -> list:
    """(page, index, code) of every fenced block of ``lang`` in the README and docs/."""
    out = []
    for page in PAGES:
        found = [m.group(2) for m in FENCE.finditer(page.read_text()) if m.group(1) == lang]
        out += [(page.relative_to(ROOT).as_posix(), i, code) for i, code in enumerate(found)]
    return out


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.failed == 0


def test_the_architecture_table_names_every_module():
    """docs/architecture.md's table of layers names every module of the package."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    table = text[text.index("| layer | module | what it holds |") :].split("\n\n")[0]
    rows = {}
    for line in table.splitlines()[2:]:
        layer, modules = (cell.strip() for cell in line.strip("|").split("|")[:2])
        rows.setdefault(layer, "")
        rows[layer] += modules
    missing = []
    for path in sorted((ROOT / "boundjax").rglob("*.py")):
        rel = path.relative_to(ROOT / "boundjax")
        if rel.name == "__init__.py":
            continue
        layer = rel.parts[0] if len(rel.parts) > 1 else "-"
        if rel.name not in rows.get(layer, ""):
            missing.append(str(rel))
    assert not missing, missing


# --- the generated reference -------------------------------------------------------------


def test_the_reference_tables_are_current():
    """The key tables are what the registry says now: rerun the generator after a change."""
    stale = [p.relative_to(ROOT).as_posix() for p in generator.stale()]
    assert not stale, f"{stale}: run python benchmarks/docs.py --reference"


def test_every_generated_block_is_in_a_page_and_every_key_has_a_meaning():
    names = ("sweep", "plants", "controllers", "roa", "tune", "certify")
    text = "".join(p.read_text() for p in PAGES)
    for name in names:
        assert f"<!-- BEGIN GENERATED {name} -->" in text, name
        assert "MISSING" not in generator.reference(name), f"a key of {name} has no meaning"


def test_the_meanings_name_only_keys_that_exist():
    """A key dropped from a spec table is dropped from the reference's meanings too."""
    from boundjax.config import certify, roa, sweep, tune

    tables = {
        "sweep": sweep.SWEEP_KEYS,
        "sim": sweep.SIM_KEYS,
        "scenario": sweep.SCENARIO_KEYS,
        "signal": sweep.SINE_KEYS,
        "roa": roa.ROA_KEYS,
        "roa.refine": roa.REFINE_KEYS,
        "roa.claim": roa.CLAIM_KEYS,
        "tune": tune.TUNE_KEYS,
        "tune.objective": tune.OBJECTIVE_KEYS,
        "tune.optimizer": tune.OPTIMIZER_KEYS,
        "tune.landscape": tune.LANDSCAPE_KEYS,
        "tune.baselines": tune.BASELINE_KEYS,
        "certify": certify.CERTIFY_KEYS,
        "certify.search": certify.SEARCH_KEYS,
    }
    stale = {t: set(generator.MEANINGS[t]) - set(keys) for t, keys in tables.items()}
    assert not any(stale.values()), stale
    unknown = [
        k for k in generator.declared() if k.rsplit(".", 1)[1] not in tables[k.rsplit(".", 1)[0]]
    ]
    assert not unknown, f"declared accepted values of keys that do not exist: {unknown}"


def test_a_stale_page_is_found(tmp_path, monkeypatch):
    """The currency check fails on a page whose table misses a key (not a test that
    cannot fail)."""
    page = tmp_path / "page.md"
    current = generator.render("<!-- BEGIN GENERATED roa -->\n<!-- END GENERATED roa -->")
    page.write_text(current.replace("| `early` |", "| `earl` |"))
    monkeypatch.setattr(generator, "pages", lambda: [page])
    assert generator.stale() == [page]
    page.write_text(current)
    assert generator.stale() == []


# --- the pages' code -----------------------------------------------------------------


@pytest.mark.parametrize(("page", "index", "code"), blocks("python"), ids=lambda v: str(v)[:20])
def test_python_blocks_run(page, index, code, tmp_path, monkeypatch):
    """Each Python block of the README and docs/ runs as written, in an empty folder."""
    import matplotlib

    matplotlib.use("Agg")
    monkeypatch.chdir(tmp_path)
    env = dict(os.environ)
    try:
        exec(compile(code, f"{page}[{index}]", "exec"), {"__name__": "__docs__"})
    finally:
        os.environ.clear()
        os.environ.update(env)  # a block that sets XLA_FLAGS leaves the suite's alone


def _commands() -> list:
    out = []
    for page, _, code in blocks("sh"):
        for line in code.splitlines():
            if line.startswith(("boundjax ", "python benchmarks/")):
                out.append((page, line))
    return out


@pytest.mark.parametrize(("page", "line"), _commands(), ids=lambda v: str(v)[:40])
def test_shell_commands_parse(page, line):
    """Each command of a page is accepted by its parser; a spec it names exists."""
    from boundjax import cli

    args = shlex.split(line, comments=True)  # a trailing "# ..." is a comment
    if args[0] == "python":
        script = ROOT / args[1]
        assert script.is_file(), f"{page}: {line}"
        options = [a.split("=")[0] for a in args[2:] if a.startswith("--")]
        unknown = [o for o in options if f'"{o}"' not in script.read_text()]
        assert not unknown, f"{page}: {line}: {unknown} not options of {args[1]}"
        return
    try:
        parsed = cli.parser().parse_args(args[1:])
    except SystemExit:
        pytest.fail(f"{page}: {line} does not parse")
    spec = getattr(parsed, "spec", None)
    assert spec is None or (ROOT / spec).is_file(), f"{page}: {spec} does not exist"


JOB_PAGES = {"sweep": "sweep", "roa": "roa", "tune": "tune", "certify": "certify"}
JOB_PAGES["reproduce"] = "reproduce"


@pytest.mark.parametrize("job", sorted(JOB_PAGES))
def test_the_options_a_job_page_names_exist(job):
    from boundjax import cli

    sub = cli.parser()._subparsers._group_actions[0].choices[job]
    known = {s for a in sub._actions for s in a.option_strings}
    text = (ROOT / "docs" / f"{JOB_PAGES[job]}.md").read_text()
    named = set(re.findall(r"`(--[a-z-]+)", text))
    assert named <= known, f"docs/{job}.md names {sorted(named - known)}"


def _known_tables() -> dict:
    from boundjax.config import certify, roa, sweep, tune

    return {
        "sweep": sweep.SWEEP_KEYS,
        "sim": sweep.SIM_KEYS,
        "scenario": sweep.SCENARIO_KEYS,
        "reference": sweep.SINE_KEYS,
        "disturbance": sweep.SINE_KEYS,
        "noise": sweep.SINE_KEYS,
        "roa": roa.ROA_KEYS,
        "roa.refine": roa.REFINE_KEYS,
        "roa.claim": roa.CLAIM_KEYS,
        "tune": tune.TUNE_KEYS,
        "tune.objective": tune.OBJECTIVE_KEYS,
        "tune.optimizer": tune.OPTIMIZER_KEYS,
        "certify": certify.CERTIFY_KEYS,
        "certify.search": certify.SEARCH_KEYS,
    }


@pytest.mark.parametrize(("page", "index", "code"), blocks("toml"), ids=lambda v: str(v)[:20])
def test_toml_blocks_name_known_keys(page, index, code):
    """A TOML block's keys are keys of their table; a whole spec parses."""
    from boundjax.config import sweep

    raw = tomllib.loads(code)
    known = _known_tables()
    for table, keys in known.items():
        head, _, sub = table.partition(".")
        given = raw.get(head, {}).get(sub, {}) if sub else raw.get(head, {})
        nested = {k for k, v in given.items() if isinstance(v, dict) and f"{table}.{k}" in known}
        channels = {k for k, v in given.items() if isinstance(v, dict) and k.isdigit()}
        for k in channels & set(raw.get(table, {}) if table in sweep.paths.SIGNALS else ()):
            assert set(given[k]) <= set(keys), f"{page}: [{table}.{k}] {set(given[k]) - set(keys)}"
        nested |= channels if table in sweep.paths.SIGNALS else set()
        assert set(given) - nested <= set(keys), f"{page}: [{table}] {set(given) - set(keys)}"
    if "sim" in raw and "scenario" in raw:
        sweep.parse(raw)


LINK = re.compile(r"\]\(([^)#\s]+\.md)(?:#([^)\s]+))?\)")


def _anchors(page: Path) -> set:
    """The code host's anchors of a page's headings: lower case, punctuation dropped."""
    heads = re.findall(r"^#+ (.+)$", FENCE.sub("", page.read_text()), re.MULTILINE)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-") for h in heads}


def test_every_link_between_pages_lands():
    bad = []
    for page in PAGES:
        for target, anchor in LINK.findall(page.read_text()):
            path = (page.parent / target).resolve()
            if not path.is_file() or (anchor and anchor not in _anchors(path)):
                bad.append(f"{page.name} -> {target}#{anchor}")
    assert not bad, bad


# --- the images ----------------------------------------------------------------------


IMAGE = re.compile(r"!\[[^\]]*\]\(([^)]+\.png)\)")


def test_every_image_shown_exists_and_comes_from_the_tour():
    shown = set()
    for page in PAGES:
        for ref in IMAGE.findall(page.read_text()):
            path = (page.parent / ref).resolve()
            assert path.is_file(), f"{page.name} shows {ref}, which does not exist"
            shown.add(path.name)
    produced = {image for _, _, image in generator.TOUR}
    files = {p.name for p in (ROOT / "docs" / "images").glob("*.png")}
    assert shown <= produced, f"shown, not produced by the tour: {shown - produced}"
    assert files == produced, f"docs/images differs from the tour: {files ^ produced}"
    big = [p.name for p in (ROOT / "docs" / "images").glob("*.png") if p.stat().st_size > 150_000]
    assert not big, f"images over 150 kB: {big}"


def test_the_readme_shows_every_tour_command():
    readme = (ROOT / "README.md").read_text()
    commands = [c for c, _, _ in generator.TOUR if c != "python"]
    assert all(c in readme for c in commands), [c for c in commands if c not in readme]
    assert generator.tour_snippet()[2] in readme


# --- no history in user text -----------------------------------------------------------

HISTORY = re.compile(
    r"\b(rounds?|sessions?|this (morning|afternoon|evening)|before this change|today"
    r"|yesterday|\d{1,2}:\d{2}|20\d\d-\d\d-\d\d)\b",
    re.IGNORECASE,
)
INLINE_CODE = re.compile(r"``[^`]*``|`[^`\n]*`|--\w[\w-]*")  # code and option names


def _prose_of_python(path: Path) -> list:
    """(line, text) of the comments and docstrings (triple-quoted strings) of a file,
    without their doctest code (the ``>>>`` and ``...`` lines)."""
    source = path.read_text()
    tokens = tokenize.generate_tokens(io.StringIO(source).readline)
    out = [(t.start[0], t.string) for t in tokens if t.type == tokenize.COMMENT]
    kinds = (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)
    for node in ast.walk(ast.parse(source)):
        doc = ast.get_docstring(node, clean=False) if isinstance(node, kinds) else None
        if doc is None:
            continue
        for i, line in enumerate(doc.splitlines()):
            if not line.lstrip().startswith((">>>", "... ")):
                out.append((node.body[0].lineno + i, line))
    return out


def _prose() -> list:
    """(file, line, text) of every user-facing text the history rule covers."""
    out = []
    for page in PAGES:
        for i, line in enumerate(page.read_text().splitlines(), 1):
            out.append((page, i, line))
    for folder in ("boundjax", "benchmarks", "tests"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            out += [(path, i, t) for i, t in _prose_of_python(path)]
    for path in sorted((ROOT / "sweeps").glob("*.toml")):
        for i, line in enumerate(path.read_text().splitlines(), 1):
            if "#" in line:
                out.append((path, i, line[line.index("#") :]))
    return out


def test_no_history_in_user_text():
    """README, docs, docstrings and comments say what is, not how it came to be: no
    account of the work's steps, no times of day, no dates of runs."""
    hits = []
    for path, line, text in _prose():
        for m in HISTORY.finditer(INLINE_CODE.sub("", text)):
            hits.append(f"{path.relative_to(ROOT)}:{line}: {m.group(0)!r}")
    assert not hits, "\n".join(hits)


def test_the_history_rule_finds_what_it_names(tmp_path):
    for text in ("the last round's table", "measured this morning", "06:03-06:15 UTC"):
        assert HISTORY.search(text), text
    for text in ("rounding to the last bit", "a ground truth", "`--rounds 2`"):
        assert not HISTORY.search(INLINE_CODE.sub("", text)), text
