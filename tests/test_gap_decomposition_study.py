"""studies/ecms_gap_decomposition.py --quick: the table, its equal-SOC gaps, the figures."""

import pandas as pd


def test_quick_study_writes_the_table_and_figures(run_quick_study):
    out = run_quick_study("ecms_gap_decomposition", timeout_s=600)
    table = pd.read_csv(out / "table.csv")
    assert set(table["strategy"]) == {
        "ecms",
        "adaptive-ecms",
        "launch-reserve-ecms",
        "ecms-oracle",
        "dp",
    }
    assert set(table["cycle"]) == {"UDDS", "HWFET", "WLTC3b", "NEDC"}
    ok = table[table.status == "ok"]
    # every gap is at equal final SOC: a run away from its start names its correction
    away = ok[(ok.soc_final - 0.3).abs() > 1e-3]
    assert (away["soc_correction_method"].str.startswith("dp-")).all()
    # DP is the optimum up to its grid; the oracle follows its costate closely
    oracle = ok[ok.strategy == "ecms-oracle"]
    # (on the quick study's coarse DP grid the oracle, which decides at the actual SOC, beat
    # DP's replay by up to 4.7 % once DP had the held mode: DP's coarse-grid bias)
    assert (oracle["gap_to_dp_pct"] > -6.0).all() and (oracle["gap_to_dp_pct"] < 6.0).all()
    assert (out / "factor_udds.png").stat().st_size > 0 and (out / "soc_udds.png").is_file()
    assert "held out" in (out / "table.md").read_text()


def test_combine_merges_per_cycle_tables_in_the_cycle_order(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    strategies = ("ecms", "adaptive-ecms", "launch-reserve-ecms", "ecms-oracle", "dp")
    dirs = []
    for cycle, gap in (("NEDC", 5.0), ("UDDS", 2.5)):
        rows = [
            {
                "cycle": cycle,
                "strategy": s,
                "status": "ok" if s != "ecms" else "failed",
                "gap_to_dp_pct": 0.0 if s == "dp" else gap,
                "soc_final": 0.6,
                "soc_mean": 0.2,
            }
            for s in strategies
        ]
        (tmp_path / cycle).mkdir()
        pd.DataFrame(rows).to_csv(tmp_path / cycle / "table.csv", index=False)
        dirs.append(str(tmp_path / cycle))
    script = Path(__file__).resolve().parents[1] / "studies" / "ecms_gap_decomposition.py"
    done = subprocess.run(
        [sys.executable, str(script), "--combine", *dirs, "--out", str(tmp_path / "all")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    text = (tmp_path / "all" / "table.md").read_text()
    head = text.splitlines()[0]
    assert head.index("UDDS") < head.index("NEDC") and "HWFET" not in head
    assert "+2.5 %" in text and "+5.0 %" in text and "| failed | failed |" in text
    assert len(pd.read_csv(tmp_path / "all" / "table.csv")) == 2 * len(strategies)
