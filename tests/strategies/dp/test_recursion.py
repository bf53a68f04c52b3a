"""The DP recursion: the value function equals brute force on tiny problems, and the fast
recursion (pruned candidates, shared rest stages, float32) equals the reference one."""

import numpy as np
import pytest

from psfhv_opt.cycles import DriveCycle
from psfhv_opt.strategies import dp
from psfhv_opt.strategies.dp import core, recursion


def _brute_force_value(params, problem, k, soc, candidates_full_model):
    """Cost-to-go [g] of step k at ``soc`` by enumerating the decision tree with DP's own
    grids (``problem.nodes_at``) and linear interpolation between nodes."""
    nodes = problem.nodes_at(k + 1)
    h = nodes[1] - nodes[0]
    fuel, soc_next, ok = candidates_full_model(params, problem.demand, k, soc, problem.ratio_nodes)
    best = dp.BIG
    for f, s, feasible in zip(fuel, soc_next, ok):
        if not feasible or not nodes[0] <= s <= nodes[-1]:
            continue
        if k == problem.n_steps - 1:
            cost = f + float(problem.terminal_cost_g(s))
        else:
            i = min(int((s - nodes[0]) / h), nodes.size - 2)
            w = (s - nodes[i]) / h
            lo = _brute_force_value(params, problem, k + 1, nodes[i], candidates_full_model)
            hi = _brute_force_value(params, problem, k + 1, nodes[i + 1], candidates_full_model)
            cost = f + lo + w * (hi - lo)
        best = min(best, cost)
    return min(best, dp.BIG)


# The tree below interpolates linearly between the nodes, as the "linear" cost-to-go does:
# these two tests check the recursion's bookkeeping (candidates, pruning, shared rest
# stages, the fine grid, float32), which both representations share.


def test_value_function_equals_brute_force_tree(params, tiny_cycle, full_model_candidates):
    """Same grids, same interpolation: enumerate every decision sequence as a tree."""
    # nodes equally spaced in SOC: the tree interpolates linearly in SOC
    options = dict(
        soc_grid=6,
        ratio_grid=4,
        soc_min=0.3,
        soc_max=0.9,
        soc_final_tol=0.02,
        endgame_steps=0,
        cost_to_go="linear",
        soc_spacing="uniform",
    )
    problem = dp.build_problem(params, tiny_cycle, 0.6, dtype="float64", **options)
    values = dp.backward(problem, workers=2)
    expected = np.array(
        [
            _brute_force_value(params, problem, 0, s, full_model_candidates)
            for s in problem.nodes_at(0)
        ]
    )
    assert np.any(expected < 1e29) and np.any(values[0].values < 1e29)
    np.testing.assert_allclose(values[0].values, expected, rtol=1e-9, atol=1e-9)
    # float32 recursion on the same problem: same value where feasible, to float32 accuracy
    problem32 = dp.build_problem(params, tiny_cycle, 0.6, **options)
    finite = expected < 1e29
    np.testing.assert_allclose(
        dp.backward(problem32)[0].values[finite], expected[finite], rtol=1e-4
    )


def test_fine_grid_at_rest_and_dominance_equal_brute_force(params, full_model_candidates):
    """A stop on the fine grid, where only the least-fuel engine-on ratio is kept."""
    cycle = DriveCycle("stop-go", np.arange(4.0), np.array([0.0, 0.0, 4.0, 0.0]), 0.0)
    problem = dp.build_problem(
        params,
        cycle,
        0.6,
        soc_grid=6,
        ratio_grid=4,
        soc_min=0.3,
        soc_max=0.9,
        soc_final_tol=0.02,
        endgame_steps=0,
        dtype="float64",
        cost_to_go="linear",
        soc_spacing="uniform",
    )
    assert problem.at_rest[0] and problem.fine_steps[0] and not problem.fine_steps[1]
    values = dp.backward(problem)
    fine = problem.nodes_at(0)
    picks = np.linspace(0, fine.size - 1, 7).astype(int)
    expected = np.array(
        [_brute_force_value(params, problem, 0, fine[i], full_model_candidates) for i in picks]
    )
    assert np.any(expected < 1e29)
    np.testing.assert_allclose(values[0].values[picks], expected, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("method", ["boundary", "linear"])
def test_fast_recursion_equals_the_reference_step_by_step(params, udds, method):
    """Each step of the fast recursion (pruned engine-on candidates, blocked engine off,
    shared rest stages) gives the reference step's values (every candidate on every node)
    from the same next cost-to-go, to the bit in float64, with the same feasible set."""
    problem = dp.build_problem(
        params, udds.head(250), 0.6, soc_grid=61, ratio_grid=21, dtype="float64", cost_to_go=method
    )
    fast = recursion.backward_states(problem, workers=1)  # in the DP's state, as the stage
    stage = recursion.reference_stage(problem)
    assert problem.at_rest.any() and problem.fine_steps.any()
    for k in range(problem.n_steps - 1, -1, -1):
        expected = core.reference_step(problem.nodes_at(k), stage, k, fast[k + 1])
        finite = expected < core.FEASIBLE_BELOW
        np.testing.assert_array_equal(fast[k].values < core.FEASIBLE_BELOW, finite)
        np.testing.assert_array_equal(fast[k].values[finite], expected[finite])


def test_fast_recursion_equals_the_reference_recursion(params, udds):
    """The whole fast recursion reproduces the whole reference one (core.backward on the
    dense stage) to the bit in float64 with the boundary cost-to-go: node values and the
    cost-to-go between them, on 250 s of UDDS with its stops."""
    problem = dp.build_problem(
        params, udds.head(250), 0.6, soc_grid=61, ratio_grid=21, dtype="float64"
    )
    fast = recursion.backward_states(problem, workers=1)  # in the DP's state, as the reference
    reference = dp.backward_reference(problem)
    rng = np.random.default_rng(0)
    x = rng.uniform(0.0, 1.0, 400)
    for k in range(problem.n_steps):
        np.testing.assert_array_equal(fast[k].values, reference[k].values)
        np.testing.assert_array_equal(fast[k].at(x), reference[k].at(x))


def test_evaluation_count_covers_every_node_and_candidate(params, udds):
    problem = dp.build_problem(params, udds.head(100), 0.6, soc_grid=51, ratio_grid=11)
    moving = (~problem.at_rest).sum()
    count = recursion.backward_evaluations(problem)
    assert count >= moving * 51 * problem.n_candidates
    assert count % problem.n_candidates == 0


def test_bad_worker_count_raises(params, udds):
    problem = dp.build_problem(params, udds.head(20), 0.6, soc_grid=11, ratio_grid=5)
    with pytest.raises(ValueError, match="workers"):
        dp.backward(problem, workers=0)


def test_default_worker_count(params, udds, monkeypatch):
    """Two processes only where a second CPU is free and the problem pays for the fork."""
    large = dp.build_problem(params, udds, 0.6, soc_grid=301, ratio_grid=101)
    small = dp.build_problem(params, udds.head(60), 0.6, soc_grid=51, ratio_grid=11)
    assert recursion.moving_evaluations(large) >= recursion.MIN_PARALLEL_EVALUATIONS
    assert recursion.moving_evaluations(small) < recursion.MIN_PARALLEL_EVALUATIONS
    monkeypatch.setattr(recursion, "jax_loaded", lambda: False)
    monkeypatch.setattr(recursion, "usable_cpus", lambda: 2)
    monkeypatch.setattr(recursion, "busy_cpus", lambda: 0.3)
    assert recursion.default_workers(large) == 2 and recursion.default_workers(small) == 1
    monkeypatch.setattr(recursion, "busy_cpus", lambda: 1.2)  # another job on one core
    assert recursion.default_workers(large) == 1
    monkeypatch.setattr(recursion, "usable_cpus", lambda: 4)
    assert recursion.default_workers(large) == 2
    monkeypatch.setattr(recursion, "usable_cpus", lambda: 1)
    monkeypatch.setattr(recursion, "busy_cpus", lambda: 0.0)
    assert recursion.default_workers(large) == 1
    assert recursion.effective_workers(large, 1) == 1
    with pytest.raises(ValueError, match="workers"):
        recursion.effective_workers(large, 0)
