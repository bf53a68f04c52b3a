"""DP options and grids: bad input raises, the fine grid covers rest, the end and the window."""

import numpy as np
import pytest

from psfhv_opt.strategies import dp


@pytest.mark.parametrize("options, name", [
    ({"soc_grid": 1}, "soc_grid"), ({"ratio_grid": 1}, "ratio_grid"),
    ({"soc_grid": 10.5}, "soc_grid"), ({"soc_final": 1.2}, "soc_final"),
    ({"soc_min": 0.7}, "soc_initial"), ({"dtype": "float16"}, "dtype"),
    ({"soc_min": 0.8, "soc_max": 0.7}, "soc_min"), ({"endgame_steps": -1}, "endgame_steps"),
])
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


def test_fine_grid_at_rest_and_at_the_end(params, udds):
    problem = dp.build_problem(params, udds.head(120), 0.6, soc_grid=101, endgame_steps=10)
    n = problem.n_steps
    spacing = problem.endgame_nodes[1] - problem.endgame_nodes[0]
    assert spacing <= problem.soc_final_tol / 2 and problem.endgame_nodes.size >= 2001
    assert problem.fine_steps[n - 10:].all() and problem.at_rest.any()
    moving = ~problem.at_rest[: n - 10]
    np.testing.assert_array_equal(problem.fine_steps[: n - 10], ~moving)
    assert problem.nodes_at(n) is problem.endgame_nodes
    # the terminal cost is zero inside 98 % of the window and linear outside
    tol = problem.soc_final_tol
    assert problem.terminal_cost_g(0.6 + 0.97 * tol) == 0.0
    assert problem.terminal_cost_g(0.6 + 2 * tol) == pytest.approx(1e4 * 1.02 * tol)
