"""compare_rows: one row per strategy, the gap to DP, failures as rows."""

import pytest

from psfhv_opt.compare import compare_rows


def test_rows_follow_the_order_and_gap_is_relative_to_dp(params, udds):
    cycle = udds.head(120)
    rows = compare_rows(
        params, cycle, 0.6, {"soc_grid": 101, "ratio_grid": 21}, strategies=("ecms", "dp")
    )
    assert [r["strategy"] for r in rows] == ["ecms", "dp"]
    ecms_row, dp_row = rows
    assert dp_row["status"] == "ok" and dp_row["gap_to_dp_pct"] == 0.0
    assert ecms_row["gap_to_dp_pct"] == pytest.approx(
        100.0 * (ecms_row["fuel_g"] - dp_row["fuel_g"]) / dp_row["fuel_g"], rel=1e-12
    )


def test_a_raising_strategy_is_an_error_row(params, udds):
    rows = compare_rows(params, udds.head(30), 0.6, {"soc_grid": 1}, strategies=("dp",))
    assert rows[0]["status"] == "error" and "soc_grid" in rows[0]["message"]
    assert rows[0]["fuel_g"] is None and rows[0]["wall_s"] >= 0.0


def test_design_outside_the_full_hybrid_rule_raises(params, udds):
    with pytest.raises(ValueError, match="N_fn"):
        compare_rows(params.with_design(n_max=0.8), udds.head(30), 0.6, strategies=("ecms",))
