"""The performance report: the CLI's JSON and the study's quick mode."""

import json
import subprocess
import sys
from pathlib import Path

from psfhv_opt.cli import main

ROOT = Path(__file__).resolve().parents[2]


def test_cli_performance_json_has_the_keys(capsys):
    assert main(["performance", "--json", "--dt", "0.02"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["top_speed_kmh"] > 0
    grade = report["gradeability"]
    climbable = min(grade["steady_pct"], grade["adhesion_pct"])
    assert report["gradeability_pct_at_15kmh"] == climbable > 0
    assert report["gradeability_limited_by"] in ("powertrain", "tyre adhesion")
    rows = report["acceleration"]
    assert [row["soc_initial"] for row in rows] == [0.0, 0.5, 1.0]
    for row in rows:
        assert set(row) >= {"soc_initial", "t_0_100_s", "t_0_160_s"}
        assert row["t_0_100_s"] < row["t_0_160_s"]


def test_cli_performance_bad_input_exits_2(capsys, tmp_path):
    assert main(["performance", "--dt", "5"]) == 2
    assert "dt_s" in capsys.readouterr().err
    assert main(["performance", "--design", str(tmp_path / "missing.toml")]) == 2


def test_study_quick_mode_writes_figures_and_table(tmp_path):
    out = tmp_path / "performance"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "studies" / "performance.py"), "--quick", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    for name in (
        "torque_map.png",
        "mode_map.png",
        "load_curves.png",
        "acceleration_traces.png",
        "acceleration_times.png",
        "performance_table.csv",
    ):
        assert (out / name).stat().st_size > 0
