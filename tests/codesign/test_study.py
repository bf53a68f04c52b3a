"""The study's quick mode writes every output and its answer holds together."""

import json

import pandas as pd


def test_quick_study_writes_the_outputs(run_quick_study):
    out = run_quick_study("codesign", timeout_s=900.0)
    for name in (
        "codesign_design.toml",
        "codesign_summary.json",
        "starts.csv",
        "rounds.csv",
        "comparison.csv",
        "sensitivity.csv",
        "fd_nlp.csv",
        "fd_dp.csv",
        "losses.csv",
        "tornado.png",
        "convergence.png",
    ):
        assert (out / name).is_file(), name
    summary = json.loads((out / "codesign_summary.json").read_text())
    # The loop accepts only improving rounds from the paper's design, and the sweep's best
    # is another start: the optimum is at least as good as both, checked with DP on the
    # verification grid and the NLP on its schedule.
    assert summary["improvement_over_paper_pct"] > 0  # by DP on the verification grid
    assert summary["improvement_over_paper_nlp_pct"] > 0
    nlp = summary["improvement_over_sweep_best_nlp_pct"]
    assert (nlp if nlp is not None else summary["improvement_over_sweep_best_pct"]) >= -0.1
    assert summary["verification"]["performance"]["ok"], summary["constraint_margins"]
    assert summary["fd_nlp_max_relative_error"] < 0.02
    starts = pd.read_csv(out / "starts.csv")
    assert set(starts["start"]) == {"paper", "sweep best"}
    comparison = pd.read_csv(out / "comparison.csv")
    assert {"PS-FHV co-designed", "PS-FHV paper", "PS-FHV sweep best", "Conventional"} <= set(
        comparison["vehicle"]
    )
    # Every piece is cached as it ends: the finished starts' checkpoints and the evaluations.
    checkpoints = {
        p.name.split(".checkpoint")[0] for p in (out / "starts").glob("*.checkpoint.r*.json")
    }
    assert checkpoints == {"paper", "sweep_best"}
    assert len(list((out / "cache").glob("*.pkl"))) >= 5
