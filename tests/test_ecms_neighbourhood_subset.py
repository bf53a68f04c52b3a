"""studies/ecms_neighbourhood_subset.py: the design subset and its summary."""

import sys
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def study():
    sys.path.insert(0, str(ROOT / "studies"))
    try:
        import ecms_neighbourhood_subset
    finally:
        sys.path.pop(0)
    return ecms_neighbourhood_subset


def test_every_nth_screened_design_starting_with_the_papers(study):
    chosen = study.designs(12)
    indices = [i for i, _, _ in chosen]
    assert indices == list(range(0, 12 * len(chosen), 12))
    assert chosen[0][1] == {}  # the base (paper) design comes first
    assert len(study.designs(1)) > 12 * (len(chosen) - 1)


def test_summary_counts_failures_only_where_dp_is_ok_and_gaps_at_equal_soc(study):
    rows = []
    for design, dp_status in ((0, "ok"), (1, "ok"), (2, "infeasible")):
        for cycle in study.CYCLES:
            rows += [
                {"design": design, "cycle": cycle, "strategy": "dp", "status": dp_status,
                 "fuel_g": 500.0, "fuel_equal_soc_g": 500.0},
                {"design": design, "cycle": cycle, "strategy": "ecms",
                 "status": "failed" if design else "ok", "fuel_g": 600.0,
                 "fuel_equal_soc_g": 600.0},
                {"design": design, "cycle": cycle, "strategy": "launch-reserve-ecms",
                 "status": "ok", "fuel_g": 400.0, "fuel_equal_soc_g": 450.0 + 50.0 * design}]
    text = study.summarise(pd.DataFrame(rows))
    assert "UDDS ecms: not ok on 1/2 DP-feasible designs" in text
    assert "+20.0 %" in text  # tuned ECMS on design 0: 600 / 500
    assert "UDDS launch-reserve-ecms: not ok on 0/2" in text
    assert "range -10.0 … +0.0 %" in text  # 450 and 500 at equal SOC against 500
