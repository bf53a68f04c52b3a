"""The Pareto front's start rule and the multi-start's spread (studies/codesign.py)."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from psfhv_opt import codesign
from psfhv_opt.codesign.report import multistart_spread, nearest_looser_start

ROOT = Path(__file__).resolve().parents[2]


def test_each_floor_starts_from_the_nearest_looser_floor_run_before_it():
    theta0 = np.zeros(2)
    ends = {}
    starts = {}
    for floor_s in (8.6, 6.5, 6.35, 6.2, 6.6, 6.42, 6.27, 6.12):
        starts[floor_s] = nearest_looser_start(ends, floor_s, theta0)
        ends[floor_s] = np.array([floor_s, 0.0])  # each point's end marks its floor
    assert starts[8.6] is theta0
    # the first four are a chain; a later fill floor starts from its looser neighbour,
    # so the points run before it keep their starts (their checkpoints stay valid)
    assert [starts[f][0] for f in (6.5, 6.35, 6.2)] == [8.6, 6.5, 6.35]
    assert [starts[f][0] for f in (6.6, 6.42, 6.27, 6.12)] == [8.6, 6.5, 6.35, 6.2]
    assert nearest_looser_start(ends, 9.0, theta0) is theta0  # nothing looser: the start


def test_multistart_spread_measures_the_ok_ends_against_the_best():
    table = pd.DataFrame(
        {
            "start": ["paper", "sweep best", "far"],
            "status": ["ok", "ok", "failed"],
            "k1": [0.24, 0.26, 0.40],
            "k_fd": [4.0, 4.2, 2.0],
            "dp_combined_l_per_100km": [4.12, 4.15, np.nan],
            "nlp_short_combined_l_per_100km": [4.20, 4.21, np.nan],
        }
    )
    spread = multistart_spread(table, ["k1", "k_fd"], np.array([0.37, 2.22]))
    assert spread["best_start"] == "paper" and spread["starts_ok"] == 2
    assert spread["dp_spread_pct"] == pytest.approx(100 * 0.03 / 4.12)
    # the largest field step relative to the reference: k_fd 0.2 / 2.22 > k1 0.02 / 0.37
    assert spread["max_distance_to_best"] == pytest.approx(0.2 / 2.22)
    assert np.isnan(spread["distance_to_best"][2]) and spread["distance_to_best"][0] == 0.0
    with pytest.raises(ValueError, match="no start"):
        multistart_spread(table.assign(status="failed"), ["k1"], np.array([0.37]))


def test_the_multistart_config_holds_the_papers_design_and_the_sweeps_top_designs():
    config = codesign.load_config(ROOT / "studies" / "codesign_rotor_multistart.toml")
    names = [name for name, _ in config.start_params()]  # each checked against bounds, screen
    assert names[:4] == ["paper", "sweep best", "sweep rank 2", "sweep rank 3"]
    assert config.outer.max_rounds > 1
