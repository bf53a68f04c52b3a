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


def test_the_oracle_reads_the_references_cost_to_go_instead_of_a_second_backward_pass(
    params, udds, monkeypatch
):
    import psfhv_opt.strategies.ecms_oracle as oracle

    cycle, grids = udds.head(120), {"soc_grid": 101, "ratio_grid": 21}
    alone = oracle.solve(params, cycle, 0.6, **grids)  # its own backward pass

    def no_second_pass(*args, **kwargs):
        raise AssertionError("the oracle ran its own DP backward pass")

    monkeypatch.setattr(oracle, "_dp_values", no_second_pass)
    results = {}
    rows = compare_rows(params, cycle, 0.6, grids, ("ecms-oracle", "dp"), results=results)
    assert [r["strategy"] for r in rows] == ["ecms-oracle", "dp"]  # the order asked for
    assert rows[0]["status"] == "ok"
    assert rows[0]["fuel_g"] == alone.summary["fuel_g"]  # the same cost-to-go, bit for bit
    assert results["dp"].value_functions is None  # not kept past the comparison


def test_a_reference_on_other_options_leaves_the_oracle_its_own_pass(params, udds, monkeypatch):
    import psfhv_opt.strategies.ecms_oracle as oracle

    passes = []
    own_pass = oracle._dp_values
    monkeypatch.setattr(oracle, "_dp_values", lambda *a, **k: passes.append(1) or own_pass(*a, **k))
    rows = compare_rows(
        params,
        udds.head(60),
        0.6,
        {"soc_grid": 101, "ratio_grid": 21, "dtype": "float64"},
        ("ecms-oracle", "dp"),
    )
    # DP's float64 cost-to-go is not the oracle's float32 problem: it runs its own pass
    assert all(r["status"] == "ok" for r in rows) and passes == [1]
