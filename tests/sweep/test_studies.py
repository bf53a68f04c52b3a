"""The committed study configs: valid, and the quick and standard-cycles studies run."""

import dataclasses
from pathlib import Path

import pandas as pd
import pytest

from psfhv_opt.sweep import CycleSpec, load_study, read_results, run_sweep, sweep_report


ROOT = Path(__file__).resolve().parents[2]


QUICK = ROOT / "studies" / "sweep_quick.toml"


NEIGHBOURHOOD = ROOT / "studies" / "sweep_paper_neighbourhood.toml"


STANDARD_CYCLES = ROOT / "studies" / "sweep_standard_cycles.toml"


def quick_study(head_s=None):
    study = load_study(QUICK)
    if head_s is None:
        return study
    return dataclasses.replace(study, cycles=tuple(CycleSpec(c.name, head_s) for c in study.cycles))


def check_quick_table(study, table):
    n_designs = len(study.designs())
    assert len(table) == n_designs * len(study.cycles) * 2 and table["key"].is_unique
    for strategy in ("ecms", "dp"):
        rows = table[table["strategy"] == strategy]
        assert len(rows) == n_designs
        assert (rows["status"] == "infeasible_design").sum() == 1
    ok = table[table["status"] == "ok"]
    assert {"ecms", "dp"} <= set(ok["strategy"])
    assert (ok["fuel_g"] > 0).all()
    # both are charge-sustaining within their own tolerances (ECMS soc_tol, DP window)
    assert ((ok["soc_final"] - study.soc_initial).abs() < 0.02).all()


def test_quick_study_strategies_on_a_cycle_head(tmp_path):
    study = quick_study(head_s=150.0)
    run_sweep(study, tmp_path, jobs=2, progress=False)
    check_quick_table(study, read_results(tmp_path))
    written = sweep_report(tmp_path)
    gap = pd.read_csv(tmp_path / "report" / "gap.csv")
    assert len(gap) == len(study.designs())
    both = gap.dropna(subset=["gap_pct"])
    assert len(both) >= 1 and (tmp_path / "report" / "gap_vs_parameters.png") in written


@pytest.mark.slow
def test_quick_study_in_full(tmp_path):
    study = quick_study()
    run_sweep(study, tmp_path, jobs=2, progress=False)
    table = read_results(tmp_path)
    check_quick_table(study, table)
    gap = pd.read_csv(sweep_report(tmp_path)[1])
    # DP is the optimum on the same model and constraints; ECMS may beat it only by what
    # the coarser DP grids and a different final SOC give away
    assert (gap["gap_pct"].dropna() > -15.0).all()


def test_committed_study_configs_are_valid():
    quick = load_study(QUICK)
    assert set(quick.strategies) == {"ecms", "dp"}
    assert len(quick.designs()) == 9
    neighbourhood = load_study(NEIGHBOURHOOD)
    assert len(neighbourhood.designs()) >= 200
    standard = load_study(STANDARD_CYCLES)
    assert [c.label for c in standard.cycles] == ["UDDS", "HWFET", "WLTC3b", "US06", "NEDC"]
    assert {"k1", "k2", "k3", "k_fd", "k_fw"} <= set(neighbourhood.swept_fields)


def load_cycle_head(name, seconds):
    from psfhv_opt.cycles import load_cycle

    return load_cycle(name).head(seconds)


def test_the_standard_cycles_study_runs_every_new_cycle(tmp_path):
    """WLTC 3b, US06 and NEDC in a sweep: the study's designs on the first 120 s of each."""
    study = load_study(STANDARD_CYCLES)
    assert len(study.designs()) == 3
    study = dataclasses.replace(
        study,
        cycles=tuple(CycleSpec(c.name, 120.0) for c in study.cycles),
        design_sets=(),
        settings={
            **study.settings,
            "dp": {"soc_grid": 51, "ratio_grid": 21, "soc_final_tol": 0.05, "workers": 1},
        },
    )
    summary = run_sweep(study, tmp_path, jobs=2, progress=False)
    table = read_results(tmp_path)
    assert summary.total == len(table) == 5 * 2 and table["key"].is_unique
    assert set(table["cycle"]) == {
        f"{n}[:120s]" for n in ("UDDS", "HWFET", "WLTC3b", "US06", "NEDC")
    }
    dp = table[table.strategy == "dp"].set_index("cycle")
    # DP follows the first two minutes of every cycle. US06's launch empties the flywheel
    # from SOC 0.6; with the flywheel held the engine drives on, but the charge does not
    # come back to 0.6 +- 0.05 by 120 s (the row keeps what was reached)
    assert (dp.drop(index="US06[:120s]")["status"] == "ok").all(), dp[["status", "message"]]
    assert dp.loc["US06[:120s]", "status"] == "soc_window_missed"
    assert "final SOC" in dp.loc["US06[:120s]", "message"]
    assert table["soc_final"].between(0.0, 1.0).all()
    wltc = load_cycle_head("WLTC", 120.0)
    assert dp.loc["WLTC3b[:120s]", "distance_km"] == pytest.approx(wltc.distance_km)
