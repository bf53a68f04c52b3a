"""The README's quick start is two commands, and .ci/run runs its test command verbatim."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def quick_start_commands():
    text = (ROOT / "README.md").read_text()
    section = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```bash\n(.*?)\n```", section, flags=re.S)


def test_quick_start_has_exactly_two_commands():
    commands = quick_start_commands()
    assert len(commands) == 2
    assert all("\n" not in c and c.startswith("pip install") for c in commands)
    assert "psfhv-opt" in commands[0]
    assert "pytest" in commands[1]


def test_ci_runs_the_readme_test_command_verbatim():
    test_command = quick_start_commands()[1]
    ci = (ROOT / ".ci" / "run").read_text()
    assert any(line.strip().startswith(test_command) for line in ci.splitlines())
    assert "-eq 5" in ci  # pytest's "no tests collected" fails the run


def test_readme_results_block_is_the_studys_table():
    """The README's results table is written by studies/readme_results.py, never by hand."""
    text = (ROOT / "README.md").read_text()
    block = text.split("<!-- results:start -->", 1)[1].split("<!-- results:end -->", 1)[0]
    table = (ROOT / "results" / "readme_results" / "table.md").read_text()
    assert block.strip() == table.strip()
    assert block.count("| UDDS |") == block.count("| HWFET |") >= 4


def test_readme_results_study_quick_mode(run_quick_study):
    import pandas as pd

    out = run_quick_study("readme_results", timeout_s=900)
    table = pd.read_csv(out / "table.csv")
    assert set(table["strategy"]) == {
        "ecms",
        "adaptive-ecms",
        "launch-reserve-ecms",
        "ecms-oracle",
        "dp",
        "nlp",
    }
    assert set(table["cycle"]) == {"UDDS", "HWFET"}
    dp = table[table.strategy == "dp"]
    assert (dp["gap_to_dp_pct"] == 0).all()
    # a row that ends away from its initial SOC is compared at equal final SOC, and says how
    ok = table[table.status == "ok"]
    away = ok[(ok.soc_final - ok.soc_initial).abs() > 1e-3]
    assert away["soc_correction_method"].isin(["dp-rerun", "dp-cost-to-go"]).all()
    assert (out / "table.md").read_text().count("|") > 20
