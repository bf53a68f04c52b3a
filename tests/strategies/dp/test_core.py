"""The DP core: a known optimum, the fast step against the reference recursion, the
interpolation helpers."""

import numpy as np
import pytest

from psfhv_opt.strategies.dp import core


def _shuttle(n_controls=21):
    """Move one unit from x = 0 to x = 1 in 4 steps at cost u^2 per step."""
    controls = np.linspace(-0.5, 0.5, n_controls)[None, :]

    def stage(k, x):
        return controls**2, x + controls, np.ones_like(controls, dtype=bool)

    return stage


def test_reference_finds_known_optimum():
    # the cost u^2 is minimised by equal steps of 0.25: total 4 * 0.0625
    nodes = np.linspace(0.0, 1.0, 41)
    sol = core.solve(4, nodes, _shuttle(), core.window_penalty(1.0, 1e-9, 1e6), 0.0)
    assert sol.feasible
    assert sol.value_at_initial == pytest.approx(0.25, abs=1e-9)
    assert np.allclose(np.diff(sol.state), 0.25)


def test_walled_target_pays_the_penalty_and_no_candidate_is_infeasible():
    nodes = np.linspace(0.0, 1.0, 41)
    stage = _shuttle()
    terminal = core.window_penalty(1.0, 1e-9, 10.0)

    def walled(k, x):  # no state above 0.6: the target x = 1 is out of reach
        cost, x_next, ok = stage(k, x)
        return cost, x_next, ok & (x_next <= 0.6 + 1e-12)

    sol = core.solve(4, nodes, walled, terminal, 0.0)
    assert sol.feasible and sol.state[-1] == pytest.approx(0.6)
    # four equal steps of 0.15, then 10 per unit of the 0.4 still missing
    assert sol.value_at_initial == pytest.approx(4 * 0.15**2 + 10.0 * 0.4, abs=1e-6)

    def blocked(k, x):
        cost, x_next, ok = stage(k, x)
        return cost, x_next, ok & (k != 2)

    assert not core.solve(4, nodes, blocked, terminal, 0.0).feasible


@pytest.mark.parametrize("method", core.METHODS)
def test_fast_step_equals_the_reference_recursion(method):
    """core.step_values over located, dense parts, with the cost-to-go of each step built
    by core.make_cost_to_go, reproduces core.backward to the bit in float64 (same grid,
    same candidates) on a problem with infeasible candidates and states."""
    rng = np.random.default_rng(3)
    n_steps, nodes = 12, np.linspace(0.0, 1.0, 31)
    cost = rng.uniform(0.0, 2.0, (n_steps, 9))
    move = rng.uniform(0.05, 0.2, (n_steps, 9))  # high nodes leave the grid
    ok = rng.uniform(size=(n_steps, 9)) > 0.2

    def stage(k, x):
        return cost[k][None, :], x + move[k][None, :], ok[k][None, :]

    def dense(k, x):
        return core.dense_stage(stage, k, np.asarray(x)[:, None])

    terminal = core.window_penalty(0.5, 0.01, 100.0)
    reference = core.backward(n_steps, nodes, stage, terminal, cost_to_go=method)
    fast = [None] * (n_steps + 1)
    fast[n_steps] = core.TerminalCostToGo(nodes, terminal)
    for k in range(n_steps - 1, -1, -1):
        c, x_next = core.dense_stage(stage, k, nodes[:, None])
        inside, index, weight = core.locate(nodes, x_next, np.float64)
        parts = [(np.where(inside, c, core.BIG), index, weight, x_next, None)]
        following = None if k == n_steps - 1 else fast[k + 1]
        node_values = core.step_values(parts, following, terminal, np.float64)
        fast[k] = core.make_cost_to_go(
            method,
            nodes,
            node_values,
            fast[k + 1],
            dense,
            k,
            core.DEFAULT_BOUNDARY_POINTS,
            np.float64,
        )
    for k in range(n_steps):
        np.testing.assert_array_equal(fast[k].values, reference[k].values)
        x = np.linspace(-0.05, 1.05, 301)
        np.testing.assert_array_equal(fast[k].at(x), reference[k].at(x))
    assert np.any(reference[0].feasible) and not np.all(reference[5].feasible)


def test_locate_and_interpolate():
    nodes = np.linspace(0.0, 1.0, 5)
    values = np.array([4.0, 3.0, 1.0, 0.0, 2.0])
    inside, index, weight = core.locate(nodes, np.array([-0.1, 0.0, 0.3, 1.0, 1.2]), np.float64)
    np.testing.assert_array_equal(inside, [False, True, True, True, False])
    got = core.interpolate(values, index, weight)
    np.testing.assert_allclose(got[1:4], [4.0, 3.0 + 0.2 * (1.0 - 3.0), 2.0])
    ctg = core.LinearCostToGo(nodes, values)
    np.testing.assert_allclose(ctg.at([0.3, 1.2]), [3.0 - 0.4, core.BIG])
    assert ctg.value_at(0.875) == pytest.approx(1.0)


def test_row_min_dense_and_sparse():
    cost = np.array([3.0, 1.0, 2.0, 5.0, 4.0])
    bounds = np.array([0, 3, 3, 5])  # rows: [3, 1, 2], [], [5, 4]
    np.testing.assert_array_equal(core.row_min(cost, bounds, 99.0), [1.0, 99.0, 4.0])
    np.testing.assert_array_equal(core.row_min(cost.reshape(1, 5), None, 99.0), [1.0])


@pytest.mark.parametrize("nodes", [[0.0], [0.0, 0.5, 0.4], [0.0, 0.1, 0.3]])
def test_bad_nodes_raise(nodes):
    with pytest.raises(ValueError, match="state_nodes"):
        core.check_nodes(nodes)


@pytest.mark.parametrize("tol, penalty", [(-1.0, 1.0), (np.inf, 1.0), (0.1, -2.0)])
def test_bad_window_raises(tol, penalty):
    with pytest.raises(ValueError):
        core.window_penalty(0.5, tol, penalty)


def test_locate_takes_non_finite_states_off_the_grid_without_a_warning():
    """nan and far off-grid states (an infeasible candidate's) are off the grid; the
    float-to-index cast must not warn (the suite turns RuntimeWarnings into errors)."""
    nodes = np.linspace(0.0, 1.0, 2401)
    for dtype in (np.float32, np.float64):
        x = np.array([np.nan, np.inf, -np.inf, 1e12, -1e12, 0.5], dtype=dtype)
        inside, index, weight = core.locate(nodes, x, dtype)
        np.testing.assert_array_equal(inside, [False] * 5 + [True])
        assert index[-1] == 1200
    ctg = core.LinearCostToGo(nodes, np.zeros(nodes.size))
    np.testing.assert_array_equal(ctg.at(np.array([np.nan, 2.0])), [core.BIG, core.BIG])


def test_feasible_intervals_are_the_runs_of_feasible_nodes():
    nodes = np.linspace(0.0, 1.0, 11)
    values = np.where((nodes >= 0.15) & (nodes <= 0.45) | (nodes > 0.75), 1.0, core.BIG)
    assert core.LinearCostToGo(nodes, values).feasible_intervals() == [(0.2, 0.4), (0.8, 1.0)]
    assert core.LinearCostToGo(nodes, np.full(11, core.BIG)).feasible_intervals() == []
