"""The 0-100 km/h launch block."""

import pytest

from psfhv_opt import performance
from psfhv_opt.codesign.launch import LaunchConstraint, launch_time


def test_minimum_time_launch_is_no_slower_than_the_rule_based_run(params):
    result = launch_time(params, LaunchConstraint(intervals_per_s=8.0))
    assert result["ipopt_status"] == "Solve_Succeeded"
    rule = performance.acceleration_run(params, 0.5, speed_final_kmh=101.0).summary["t_0_100_s"]
    assert result["t_rule_s"] == pytest.approx(rule, rel=1e-9)
    # The optimum of the same dynamics beats the greedy policy from 8 control intervals
    # per second on (piecewise-constant controls: 4 per second are slower than the policy,
    # docs/codesign.md; studies/launch_ocp.py: 0.3-0.4 s faster at 24 per second).
    assert 0.9 * rule < result["t_s"] <= rule
    assert set(result["phases_s"]) == {"flywheel_drive", "assist", "engine_only"}
    assert sum(result["phases_s"].values()) == pytest.approx(result["t_s"], rel=1e-9)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"soc_initial": 1.5}, "soc_initial"),
        ({"time_max_s": -1.0}, "time_max_s"),
        ({"intervals_per_s": 0.0}, "intervals_per_s"),
    ],
)
def test_bad_launch_settings_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LaunchConstraint(**kwargs)


def test_an_elastic_launch_row_subtracts_its_slack():
    import casadi as ca
    import numpy as np

    from psfhv_opt.codesign.launch import LaunchLinear

    row = LaunchLinear(7.0, np.array([-2.0, 0.5]), np.array([1.0, 1.0]), 6.0, elastic_weight=1.0)
    theta, slack = ca.DM([1.1, 1.0]), ca.DM(0.3)
    ((_, value, lower, upper),) = row.rows(theta)
    ((_, elastic, _, _),) = row.rows(theta, slack)
    assert float(value) == pytest.approx(6.8) and upper == 6.0 and lower == -np.inf
    assert float(elastic) == pytest.approx(6.5)
    assert row.value(np.array([1.1, 1.0])) == pytest.approx(6.8)
