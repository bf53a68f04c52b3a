"""studies/cycle_followability.py --quick: the table of issue 16 (followable SOC range,
DP and ECMS km/L at equal final SOC)."""

import pandas as pd


def test_quick_study_writes_the_followability_table(run_quick_study):
    out = run_quick_study("cycle_followability")
    table = pd.read_csv(out / "followability.csv")
    assert list(table["cycle"]) == ["UDDS[:200s]", "HWFET[:200s]"]
    assert (out / "followability.md").read_text(encoding="utf-8").count("\n") == 4
    hwfet = table.set_index("cycle").loc["HWFET[:200s]"]
    # with the held mode an empty flywheel is no dead end: every initial SOC is followable
    assert hwfet["followable_soc_initial"] == "0.000–1.000"
    assert hwfet["dp_status"] == "ok" and hwfet["dp_km_per_l"] > 0
    # tuned ECMS at equal final SOC cannot beat DP on the same grid family by more than
    # DP's coarse-grid bias; on this stretch it is well above DP
    assert hwfet["ecms_status"] == "ok" and hwfet["ecms_gap_to_dp_pct"] > 0
    assert hwfet["ecms_km_per_l_equal_soc"] < hwfet["dp_km_per_l"]
