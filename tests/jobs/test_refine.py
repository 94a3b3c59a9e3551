"""Adaptive ROA maps (boundjax.jobs.refine, [roa.refine] in boundjax.config.roa,
boundjax.report.refine): the refinement itself on synthetic maps (NumPy only), the
[roa.refine] table's validation, and the job on the linear plant of tests/test_roa.py
against the uniform map at the same resolution and the hand-derived region."""

import math
import tomllib

import numpy as np
import pandas as pd
import pytest
from test_roa import LINEAR, PHIS, predicted

from boundjax.config import roa as roa_config
from boundjax.jobs import refine

# --- the refinement on synthetic maps ----------------------------------------------------

N, STEP = 257, 16


def _wavy(i, j, level=0):
    """Three outcomes: a wavy curve (success below it), and a disk of class 2."""
    x, y = i / (N - 1) * 2 - 1, j / (N - 1) * 2 - 1
    c = (y > 0.3 * np.sin(9 * x) + 0.05 * np.sin(40 * x)).astype(int)
    return np.where((x - 0.5) ** 2 + (y + 0.5) ** 2 < 0.03, 2, c)[None]


def _truth(oracle, n=N):
    ii, jj = np.meshgrid(np.arange(n), np.arange(n))
    return oracle(ii.ravel(), jj.ravel()).reshape(-1, n, n)


def test_refinement_recovers_a_smooth_map_exactly_from_few_points():
    state = refine.refine_map(_wavy, N, STEP)
    truth = _truth(_wavy)
    assert state.known.mean() < 0.15  # 12 % here; far fewer than the lattice
    assert (refine.fill(state) == truth).all()  # every inferred point is right
    # The boundary cells are exactly the side-1 cells whose corners differ.
    c = truth[0]
    corners = np.stack([c[:-1, :-1], c[:-1, 1:], c[1:, :-1], c[1:, 1:]])
    want = np.argwhere((corners != corners[0]).any(axis=0))  # (j, i)
    got = np.stack([state.boundary[1], state.boundary[0]], axis=1)
    assert sorted(map(tuple, want)) == sorted(map(tuple, got))
    # Evaluated points are exactly the oracle's, and only on the lattice.
    assert (state.code[state.code >= 0] == truth[state.code >= 0]).all()
    assert (state.level >= 0).sum() == (state.code[0] >= 0).sum()


def test_a_hanging_node_reopens_an_agreeing_cell():
    """A thin tongue that crosses one coarse cell's edge twice between agreeing corners is
    only seen when a finer neighbour puts a point on that edge: the cell is reopened."""
    state = refine.refine_map(_wavy, N, STEP)
    assert sum(r["reopened"] for r in state.log) > 0
    assert state.unresolved == 0
    assert (refine.fill(state) == _truth(_wavy)).all()


def test_study_values_share_points_and_split_where_any_disagrees():
    def two(i, j, level=0):  # study value 1: a vertical edge; value 0: uniform
        return np.stack([np.zeros(i.size, int), (i > 100).astype(int)])

    state = refine.refine_map(two, N, STEP, n_study=2)
    truth = _truth(two)
    assert (refine.fill(state) == truth).all()
    assert set(state.boundary[0].tolist()) == {100}


def test_a_uniform_map_costs_the_coarse_grid_only():
    state = refine.refine_map(lambda i, j, level: np.zeros((1, i.size), int), N, STEP)
    assert state.known.sum() == (N // STEP + 1) ** 2 and len(state.log) == 1
    assert refine.refine_map.__doc__ and len(state.boundary[0]) == 0


def test_cells_still_disagreeing_when_the_batches_run_out_are_unresolved():
    state = refine.refine_map(_wavy, N, STEP, extra=0)  # no batch after the last level
    cells = refine.unresolved_cells(state)
    assert state.unresolved == sum(c[0].size for c in cells.values()) == 2
    for h, (i, j) in cells.items():  # each one's perimeter holds two outcomes
        assert refine.disagree(state.code, h, i, j).all()
    mask = refine.unresolved_points(state)
    assert mask.sum() == 8 and not (mask & state.known).any()  # their points not evaluated
    # each filled from its lower-left corner: marked, not passed off as inferred
    more = refine.refine_map(_wavy, N, STEP, extra=2)
    assert more.unresolved == 0 and not refine.unresolved_points(more).any()


def test_refine_map_refuses_a_step_that_does_not_fit():
    with pytest.raises(ValueError, match="power of 2"):
        refine.refine_map(_wavy, 257, 12)


# --- [roa.refine] -------------------------------------------------------------------------


def _raw(refine_table, **axes):
    raw = tomllib.loads(LINEAR)
    raw["roa"]["refine"] = refine_table
    raw["axes"]["grid"].update(axes)
    return raw


@pytest.mark.parametrize(
    ("table", "want"),
    [
        ({"coarse": 5, "levels": 4}, (5, 4, 65)),
        ({"target": 65, "levels": 4}, (5, 4, 65)),
        ({"target": 65, "coarse": 5}, (5, 4, 65)),
        ({"target": 1601}, (51, 5, 1601)),  # target alone: the coarsest grid >= 33
        ({"target": 801}, (51, 4, 801)),
    ],
)
def test_refine_table_sizes(table, want):
    r = roa_config.parse(_raw(table)).refine
    assert (r.coarse, r.levels, r.target) == want and r.step == 2**r.levels


@pytest.mark.parametrize(
    ("table", "field"),
    [
        ({"coarse": 5, "target": 64}, "roa.refine.target"),
        ({"coarse": 5, "levels": 4, "target": 63}, "roa.refine.target"),
        ({"coarse": 5}, "roa.refine"),
        ({"target": 1600}, "roa.refine.target"),
        ({"coarse": 1, "levels": 2}, "roa.refine.coarse"),
        ({"coarse": 5, "levels": 0}, "roa.refine.levels"),
        ({"coarse": 5, "levels": 4, "uniform": 7}, "roa.refine.uniform"),
        ({"coarse": 5, "levels": 4, "coarsee": 3}, "roa.refine.coarsee"),
        ({"coarse": 5, "levels": 4, "extra": -1}, "roa.refine.extra"),
    ],
)
def test_refine_table_refuses_by_name(table, field):
    with pytest.raises(ValueError, match=f"^{field} = "):
        roa_config.parse(_raw(table))


def test_refine_needs_two_linspace_grid_axes():
    with pytest.raises(ValueError, match=r"^axes\.grid\.plant\.g0 = .*grid axis with"):
        roa_config.parse(_raw({"target": 65}, **{"plant.g0": [0.2, 0.5, 1.0]}))
    raw = _raw({"target": 65})
    raw["axes"] = {
        "random": {"plant.g0": {"uniform": [0.2, 1.0]}, "controller.gain": {"uniform": [0.0, 4.0]}}
    }
    raw["sweep"]["samples"] = 4
    with pytest.raises(ValueError, match=r"^axes\.random\.plant\.g0 = "):
        roa_config.parse(raw)


def test_lattice_values_are_the_uniform_grid_values():
    rs = roa_config.parse(_raw({"coarse": 5, "levels": 4}))
    lat = rs.refine.lattice(rs.x, 65)
    assert lat.tolist() == list(np.linspace(0.2, 1.0, 65))
    sub = refine.uniform_spec(rs, 17)
    assert sub.x.axis.values == tuple(lat[::4]) and sub.refine is None


# --- the job on the linear plant ----------------------------------------------------------

# One controller (phi = 2), a 65 x 65 lattice from a 5 x 5 grid, and the uniform 65 x 65
# map (the same resolution) run beside it.
ONE = LINEAR[: LINEAR.index("[controllers.narrow]")] + LINEAR[LINEAR.index("[controllers.wide]") :]
REFINED = ONE + "\n[roa.refine]\ncoarse = 5\nlevels = 4\nuniform = 65\n"


@pytest.fixture(scope="module")
def job(tmp_path_factory):
    from boundjax.report import roa as roa_report

    root = tmp_path_factory.mktemp("refine")
    path = root / "linear_refined.toml"
    path.write_text(REFINED)
    rspec = roa_config.load(path)
    result = refine.run(rspec, root / "out", progress=False)
    written = roa_report.write(result, root / "out")
    return rspec, result, written, root / "out"


def test_refined_and_uniform_maps_agree_exactly_where_both_evaluate(job):
    _, result, _, _ = job
    (row,) = result.agreement.to_dict("records")
    assert row["points"] == 65 * 65 and row["evaluated"] == len(result.points)
    assert row["identical"] == row["evaluated"]  # every metric, bit for bit
    assert row["inferred_agree"] == row["inferred"]  # and the fill is right here
    assert result.uniform.measured and result.uniform.target_rows == 65 * 65


def test_refined_map_evaluates_a_fraction_of_the_lattice(job):
    _, result, _, out = job
    assert result.fraction < 0.25
    assert result.frame["evaluated"].sum() == len(result.points)
    assert (result.frame["level"] >= 0).sum() == len(result.points)
    assert result.levels["level"].max() >= 4 and result.levels["unresolved"].max() == 0
    assert not result.frame["unresolved"].any() and set(result.cells["kind"]) == {"boundary"}
    points = pd.read_parquet(out / refine.POINTS)
    assert len(points) == len(result.points)


def test_refined_boundary_matches_the_hand_derived_region(job):
    """Every boundary cell straddles the predicted boundary |1 - lambda| = r (one lattice
    step of slack) and the filled map matches the prediction off the boundary."""
    rspec, result, _, _ = job
    phi = PHIS[1]
    lat_g = rspec.refine.lattice(rspec.x, 65)
    lat_k = rspec.refine.lattice(rspec.y, 65)
    want = np.array([[predicted(g, k, phi) for g in lat_g] for k in lat_k])  # [j, i]
    assert want.any() and not want.all()
    for i, j in zip(result.cells["i"], result.cells["j"], strict=True):
        block = want[max(j - 1, 0) : j + 3, max(i - 1, 0) : i + 3]
        assert block.any() and not block.all(), (i, j)
    f = result.frame
    ii = np.searchsorted(lat_g, f[rspec.x.label])
    jj = np.searchsorted(lat_k, f[rspec.y.label])
    ok = np.zeros((65, 65), bool)
    ok[jj, ii] = f["success"]
    assert (ok != want).sum() <= 2  # the formula is exact: at most a rounding tie


@pytest.mark.slow
def test_rerun_resumes_without_computing(job):
    rspec, result, _, out = job
    again = refine.run(rspec, out, progress=False)
    assert all(r.summary.rows_run == 0 for r in again.runs)
    pd.testing.assert_frame_equal(again.points, result.points)
    assert again.uniform is not None and math.isnan(again.uniform.wall_s)


def test_report_draws_the_refined_map(job):
    _, result, written, out = job
    text = written.path.read_text()
    assert "## Adaptive refinement" in text and "measured" in text
    figs = [f for f in written.figures if "refine_" in f]
    assert len(figs) == 1 and (out / figs[0]).stat().st_size > 10_000


def test_the_report_counts_and_draws_unresolved_cells(job):
    import dataclasses

    from boundjax.report import refine as refine_report

    _, result, written, _ = job
    assert "Every cell was resolved" in written.path.read_text()
    # one cell of side 2 left disagreeing, its inner point filled from its corner
    first = result.cells.iloc[:1].assign(side=2, kind="unresolved")
    frame = result.frame.copy()
    frame["unresolved"] = False
    frame.loc[frame.index[0], "unresolved"] = True
    bad = dataclasses.replace(result, cells=pd.concat([result.cells, first]), frame=frame)
    text = "\n".join(refine_report.section(bad, []))
    assert "**1 cells were not resolved**" in text and "| 1 |" in text
    g = frame[
        (frame["run"] == first["run"].iloc[0])
        & (frame["controller"] == first["controller"].iloc[0])
    ]
    x, y = result.spec.x.label, result.spec.y.label
    fig = refine_report.refine_figure(g, bad.cells, x, y)
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert "unresolved cells (1)" in labels
