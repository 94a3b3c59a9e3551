"""``boundjax reproduce`` end to end, on a 10 s horizon (Table I needs 10 s)."""

import dataclasses

import numpy as np
import pandas as pd
import pytest

from boundjax.jobs import reproduce
from boundjax.report import reproduce as reproduce_report


@pytest.mark.slow
def test_reproduce_writes_everything_and_finds_what_table1_measures(tmp_path):
    res = reproduce.run(n_steps=10_000)
    assert list(tmp_path.iterdir()) == []  # the job writes nothing
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.wall_s = 0.0
    reproduce_report.write(res, tmp_path)
    for name in (
        "table1.csv",
        "claims.csv",
        "report.md",
        "fig02_output.png",
        "fig07_lyapunov_tanh.png",
        "fig09_theta_sign.png",
        "fig12_theta_tanh.png",
        "fig13_theta.png",
        "fig14_error.png",
        "fig15_u.png",
        "table2.csv",
        "table3.csv",
    ):
        assert (tmp_path / name).stat().st_size > 0, name
    tab = pd.read_csv(tmp_path / "table1.csv")
    assert list(tab.columns[:8]) == [
        "function",
        "signal",
        "horizon_s",
        "N",
        "definition",
        "MAE",
        "ME",
        "RMSE",
    ]
    # The printed Table I is x over 10 s with N = 10000 samples, not e with N = 1000.
    best = tab.loc[tab.max_rel_dev.idxmin()]
    assert (best.signal, best.horizon_s, best.N) == ("x", 10.0, 10_000)
    sign = tab[
        (tab.function == "sign(e)")
        & (tab.signal == "x")
        & (tab.N == 10_000)
        & (tab.definition == "paper")
    ]
    assert bool(sign.agrees_to_print.iloc[0])
    claims = pd.read_csv(tmp_path / "claims.csv")
    assert list(claims.columns) == [
        "example",
        "claim",
        "switching",
        "integrator",
        "paper_value",
        "reproduced_value",
        "verdict",
    ]
    assert set(claims.example) == {1, 2}
    report = (tmp_path / "report.md").read_text()
    assert "Table I" in report and "Comparison with the AFC" in report
    assert res.wall_s < 120
    pd.testing.assert_frame_equal(claims, res.claims, check_dtype=False)
    # Theorem 2's K along the run, and where g >= g_low (bisection, not a grid)
    m = res.example2.runs["sign", "euler"].metrics
    need = m["max_abs_f"] + 0.1 + 100.0 * (m["max_abs_x2"] + 0.1) + m["max_g"] * 0.3
    assert res.example2.theorem_need == pytest.approx(need, rel=1e-14)
    assert res.example1.k_theorem == 6.0
    assert res.example2.theta_g_low == pytest.approx(1.2936661, abs=1e-6)
    # Fig. 10: the zoomed panel shows the chattering, not the -4000 N start
    tr = res.example2.runs["sign", "euler"].trace
    fig = reproduce_report.control_plot(
        tr["t"], tr["u"], t_conv=res.example2.t_conv, unit="N", title="u"
    )
    lo, hi = fig.axes[1].get_ylim()
    late = tr["u"][tr["t"] >= res.example2.t_conv]
    assert hi - lo < 0.05 * np.max(np.abs(tr["u"])) and lo <= late.min() and hi >= late.max()
