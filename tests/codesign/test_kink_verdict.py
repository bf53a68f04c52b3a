"""The kink test of the sensitivity check: a corner against a smooth value function."""

import numpy as np
import pandas as pd

from psfhv_opt.codesign.sensitivity import kink_verdict


def _steps(value, slope_at_0, rel_steps=(1e-3, 3e-4), status="Solve_Succeeded"):
    """Step-study rows of a value function of one parameter at theta = 1."""
    rows = []
    for h in rel_steps:
        rows.append(
            {
                "design": "d",
                "cycle": "c",
                "parameter": "k",
                "rel_step": h,
                "envelope": slope_at_0,
                "right_difference": (value(h) - value(0.0)) / h,
                "left_difference": (value(0.0) - value(-h)) / h,
                "ipopt_plus": status,
                "ipopt_minus": status,
            }
        )
    return pd.DataFrame(rows)


def test_a_corner_is_a_kink_and_the_envelope_side_is_named():
    # right slope 1.2, left slope 0.4, with curvature on both sides
    def corner(x):
        return np.where(x >= 0, 1.2 * x, 0.4 * x) + 50.0 * x**2

    row = kink_verdict(_steps(corner, 1.2)).iloc[0]
    assert row["verdict"] == "kink"
    assert row["envelope_side"] == "right"
    # the one-sided difference extrapolated to step 0 is the side's slope
    assert abs(row["right_extrapolated"] - 1.2) < 1e-9
    assert abs(row["left_extrapolated"] - 0.4) < 1e-9
    assert row["envelope_vs_side_extrapolated"] < 1e-9


def test_a_smooth_function_with_strong_curvature_is_no_kink():
    # f'' h parts the one-sided differences by 5 % at h = 1e-3, but the gap shrinks with h
    def smooth(x):
        return 1.0 * x + 25.0 * x**2

    row = kink_verdict(_steps(smooth, 1.0)).iloc[0]
    assert row["gap_large"] > 0.02
    assert row["verdict"] != "kink"


def test_a_failed_solve_is_never_a_kink():
    def corner(x):
        return np.where(x >= 0, 1.2 * x, 0.4 * x)

    row = kink_verdict(_steps(corner, 1.2, status="Infeasible_Problem_Detected")).iloc[0]
    assert not row["all_success"]
    assert row["verdict"] != "kink"


def test_a_corner_next_to_the_design_is_seen_only_by_the_steps_that_reach_it():
    # a corner at x = -2e-6: steps of 1e-4 and 3e-5 straddle it, 1e-6 does not
    def near(x):
        return np.where(x >= -2e-6, 1.2 * x, 0.4 * x - 1.6e-6)

    rows = kink_verdict(_steps(near, 1.2, rel_steps=(1e-4, 3e-5, 1e-6)))
    assert list(rows["verdict"]) == ["kink", "smooth"]
    assert rows["envelope_vs_central_small"].iloc[-1] < 1e-6
