"""DP options and grids: bad input raises, the fine grid covers rest, the end and the window."""

import numpy as np
import pytest

from psfhv_opt.strategies import dp


@pytest.mark.parametrize(
    "options, name",
    [
        ({"soc_grid": 1}, "soc_grid"),
        ({"ratio_grid": 1}, "ratio_grid"),
        ({"soc_grid": 10.5}, "soc_grid"),
        ({"soc_final": 1.2}, "soc_final"),
        ({"soc_min": 0.7}, "soc_initial"),
        ({"dtype": "float16"}, "dtype"),
        ({"soc_min": 0.8, "soc_max": 0.7}, "soc_min"),
        ({"endgame_steps": -1}, "endgame_steps"),
    ],
)
def test_bad_input_raises(params, tiny_cycle, options, name):
    with pytest.raises(ValueError, match=name):
        dp.build_problem(params, tiny_cycle, 0.6, **options)


def test_soc_initial_out_of_range_raises(params, tiny_cycle):
    with pytest.raises(ValueError, match="soc_initial"):
        dp.build_problem(params, tiny_cycle, 1.5)


def test_slow_shift_rate_is_rejected(params, tiny_cycle):
    slow = params.with_design(dn_max_per_s=0.5)
    with pytest.raises(ValueError, match="dn_max_per_s"):
        dp.build_problem(slow, tiny_cycle, 0.6)


@pytest.mark.parametrize("spacing", ["uniform", "speed"])
def test_fine_grid_at_rest_and_at_the_end(params, udds, spacing):
    problem = dp.build_problem(
        params, udds.head(120), 0.6, soc_grid=101, endgame_steps=10, soc_spacing=spacing
    )
    n = problem.n_steps
    # the fine grid resolves the final window: at most half of it between two nodes there
    window = np.flatnonzero(
        np.abs(problem.endgame_nodes - 0.6) <= problem.soc_final_tol * (1 + 1e-9)
    )
    assert window.size >= 4
    assert np.diff(
        problem.endgame_nodes[window[0] - 1 : window[-1] + 2]
    ).max() <= problem.soc_final_tol / 2 * (1 + 1e-9)
    assert problem.endgame_nodes.size >= 2001
    assert problem.fine_steps[n - 10 :].all() and problem.at_rest.any()
    moving = ~problem.at_rest[: n - 10]
    np.testing.assert_array_equal(problem.fine_steps[: n - 10], ~moving)
    assert problem.nodes_at(n) is problem.endgame_grid
    # the terminal cost is zero inside 98 % of the window and linear outside
    tol = problem.soc_final_tol
    assert problem.terminal_cost_g(problem.to_state(0.6 + 0.97 * tol)) == 0.0
    assert problem.terminal_cost_g(problem.to_state(0.6 + 2 * tol)) == pytest.approx(
        1e4 * 1.02 * tol
    )


def test_nodes_spaced_in_flywheel_speed(params, udds):
    """soc_spacing="speed": the state is sqrt(SOC) (the flywheel speed as a share of its
    maximum) on equally spaced nodes, located in closed form; SOC below 0 is off every
    grid; the SOC and the state convert both ways to rounding."""
    problem = dp.build_problem(params, udds.head(60), 0.6, soc_grid=101, soc_spacing="speed")
    speed = np.sqrt(problem.soc_nodes)
    np.testing.assert_allclose(np.diff(speed), 0.01, rtol=1e-9)
    np.testing.assert_allclose(problem.soc_nodes[:3], [0.0, 1e-4, 4e-4], rtol=1e-9, atol=0)
    soc = np.array([0.0, 0.1, 0.6, 1.0])
    np.testing.assert_allclose(problem.to_soc(problem.to_state(soc)), soc, rtol=1e-15)
    inside, index, weight = dp.core.locate(
        problem.grid_nodes,
        problem.to_state(np.array([-1e-12, 0.0, 0.25, 1.0, 1.0 + 1e-9])),
        np.float64,
    )
    np.testing.assert_array_equal(inside, [False, True, True, True, False])
    assert (index[2], weight[2]) == (50, pytest.approx(0.0, abs=1e-9))
