"""The design constraints as NLP rows: the lever screen and the steady points agree with
the performance analyses."""

import casadi as ca
import numpy as np
import pytest

from psfhv_opt import performance
from psfhv_opt.codesign.constraints import (
    SteadyPoint,
    lever_rows,
    steady_point_function,
    steady_point_guess,
)
from psfhv_opt.codesign.space import DESIGN_FIELDS, design_values


def test_lever_rows_are_the_screen(params):
    values = {name: float(expr) for name, expr, _ in lever_rows(params)}
    d = params.design
    assert values["lever_n_en"] == pytest.approx(d.k3 - d.n_min * d.k2, abs=1e-15)
    assert values["lever_n_fn"] == pytest.approx(d.n_max * d.k1 - d.k3)
    assert values["lever_order"] == pytest.approx(d.k2 - d.k1)
    # Only rows that a free ratio moves: with k2 and k3 fixed, N_en is a number (the
    # paper's sits on n_min, below the rows' margin, and a fixed row could not be met).
    assert [name for name, _, _ in lever_rows(params, ("k1", "k_fd"))] == [
        "lever_n_fn",
        "lever_order",
    ]
    assert lever_rows(params, ("k_fd", "k_fw")) == []


@pytest.mark.parametrize("design", [{}, {"k_fd": 2.5, "k1": 0.33}])
def test_steady_points_bracket_the_performance_top_speed_and_gradeability(params, design):
    # A design holds "top speed >= v" iff some N gives a feasible WOT point at v: the best
    # smallest row changes sign where performance.top_speed / gradeability say.
    p = params.with_design(**design)
    top = performance.top_speed(p)["top_speed_kmh"]
    grade = performance.gradeability(p, 15.0)["steady_pct"]
    # The rows carry a 0.5 N m torque margin, hence the 1 km/h and 1 % brackets.
    assert steady_point_guess(p, SteadyPoint("top", top - 1.0, 0.0))[1] > 0
    assert steady_point_guess(p, SteadyPoint("top", top + 1.0, 0.0))[1] < 0
    assert steady_point_guess(p, SteadyPoint("grade", 15.0, grade - 1.0))[1] > 0
    assert steady_point_guess(p, SteadyPoint("grade", 15.0, grade + 1.0))[1] < 0


def test_symbolicsteady_rows_equal_the_numeric_ones(params):
    point = SteadyPoint("top", 200.0, 0.0)
    ratio, _ = steady_point_guess(params, point)
    function = steady_point_function(params, DESIGN_FIELDS, point)
    symbolic = np.array(function(ratio, design_values(params))).ravel()
    from psfhv_opt.backend import NUMPY
    from psfhv_opt.codesign import constraints

    # the numeric rows of the guess, through the same body
    numeric = np.array(
        [
            float(np.ravel(r)[0])
            for r in constraints.steady_rows(params, point, np.array([ratio]), 1.0, 0.5, NUMPY)
        ]
    )
    np.testing.assert_allclose(symbolic, numeric, rtol=1e-12)
    # and their gradient in the design exists (k_fd moves the demand at carrier 3)
    theta = ca.SX.sym("t", len(DESIGN_FIELDS))
    jac = ca.Function("j", [theta], [ca.jacobian(function(ratio, theta), theta)])
    assert np.all(np.isfinite(np.array(jac(design_values(params)))))
    assert abs(float(jac(design_values(params))[3, 3])) > 0
