"""studies/ecms_gap_decomposition.py --quick: the table, its equal-SOC gaps, the figures."""

import pandas as pd


def test_quick_study_writes_the_table_and_figures(run_quick_study):
    out = run_quick_study("ecms_gap_decomposition", timeout_s=600)
    table = pd.read_csv(out / "table.csv")
    assert set(table["strategy"]) == {"ecms", "adaptive-ecms", "launch-reserve-ecms",
                                      "ecms-oracle", "dp"}
    assert set(table["cycle"]) == {"UDDS", "HWFET", "WLTC3b", "NEDC"}
    ok = table[table.status == "ok"]
    # every gap is at equal final SOC: a run away from its start names its correction
    away = ok[(ok.soc_final - 0.3).abs() > 1e-3]
    assert (away["soc_correction_method"].str.startswith("dp-")).all()
    # DP is the optimum up to its grid; the oracle follows its costate closely
    oracle = ok[ok.strategy == "ecms-oracle"]
    assert (oracle["gap_to_dp_pct"] > -1.0).all() and (oracle["gap_to_dp_pct"] < 6.0).all()
    assert (out / "factor_udds.png").stat().st_size > 0 and (out / "soc_udds.png").is_file()
    assert "held out" in (out / "table.md").read_text()
