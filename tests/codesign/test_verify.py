"""Checks at a design: the performance margins are those of the performance analyses."""

import pytest

from psfhv_opt import performance
from psfhv_opt.codesign.verify import performance_check


def test_performance_check_of_the_paper_design(small_config, params):
    check = performance_check(small_config, params, 8.0)
    assert check["top_speed_kmh"] == pytest.approx(performance.top_speed(params)["top_speed_kmh"])
    grades = performance.gradeability(params, 15.0)
    grade = min(grades["steady_pct"], grades["adhesion_pct"])  # what the car can climb
    assert check["margins"]["gradeability_pct"] == pytest.approx(grade - 40.0)
    assert check["gradeability_limited_by"] == grades["limited_by"]
    assert check["margins"]["top_speed_kmh"] == pytest.approx(check["top_speed_kmh"] - 200.0)
    rule = performance.acceleration_run(params, 0.5, speed_final_kmh=101.0).summary["t_0_100_s"]
    assert check["t_0_100_s"] == pytest.approx(rule, rel=1e-9)
    assert check["margins"]["t_0_100_s"] == pytest.approx(8.0 - rule)
    # The paper's design sits on the screen's edge (N_en = n_min): margin 0, still passes.
    assert check["margins"]["lever_screen"] == pytest.approx(0.0, abs=1e-12)
    assert check["lever_screen"]
    assert not check["ok"]  # 8.0 s is faster than the paper's design: that margin fails
