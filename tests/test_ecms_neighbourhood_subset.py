"""studies/ecms_neighbourhood_subset.py: the design subset and its summary (run as the
script it is, in a subprocess)."""

import io
import subprocess
import sys
from pathlib import Path

import pandas as pd

SCRIPT = Path(__file__).resolve().parents[1] / "studies" / "ecms_neighbourhood_subset.py"
CYCLES = ("UDDS", "HWFET")


def _study(*args: str) -> str:
    done = subprocess.run(
        [sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_every_nth_screened_design_starting_with_the_papers():
    chosen = pd.read_csv(io.StringIO(_study("--list", "--every", "12")))
    assert list(chosen["index"]) == list(range(0, 12 * len(chosen), 12))
    assert chosen.drop(columns="index").iloc[0].isna().all()  # the base (paper) design first
    every = pd.read_csv(io.StringIO(_study("--list", "--every", "1")))
    assert len(every) > 12 * (len(chosen) - 1)


def test_summary_counts_failures_only_where_dp_is_ok_and_gaps_at_equal_soc(tmp_path):
    rows = []
    for design, dp_status in ((0, "ok"), (1, "ok"), (2, "infeasible")):
        for cycle in CYCLES:
            rows += [
                {
                    "design": design,
                    "cycle": cycle,
                    "strategy": "dp",
                    "status": dp_status,
                    "fuel_g": 500.0,
                    "fuel_equal_soc_g": 500.0,
                },
                {
                    "design": design,
                    "cycle": cycle,
                    "strategy": "ecms",
                    "status": "failed" if design else "ok",
                    "fuel_g": 600.0,
                    "fuel_equal_soc_g": 600.0,
                },
                {
                    "design": design,
                    "cycle": cycle,
                    "strategy": "launch-reserve-ecms",
                    "status": "ok",
                    "fuel_g": 400.0,
                    "fuel_equal_soc_g": 450.0 + 50.0 * design,
                },
            ]
    path = tmp_path / "rows.csv"
    pd.DataFrame(rows).to_csv(path, index=False)
    text = _study("--summarise", str(path))
    assert "UDDS ecms: not ok on 1/2 DP-feasible designs" in text
    assert "+20.0 %" in text  # tuned ECMS on design 0: 600 / 500
    assert "UDDS launch-reserve-ecms: not ok on 0/2" in text
    assert "range -10.0 … +0.0 %" in text  # 450 and 500 at equal SOC against 500
