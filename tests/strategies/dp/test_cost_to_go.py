"""The cost-to-go representations: the boundary method finds the edge of the feasible set
inside a cell where the linear one rounds it up to a node at every step; the monotone
cubic does not overshoot; the fast gather and the float64 evaluation agree."""

import numpy as np
import pytest

from psfhv_opt.strategies.dp import core
from psfhv_opt.strategies.dp.cost_to_go import (
    BIG,
    BoundaryCostToGo,
    TerminalCostToGo,
    boundary_cost_to_go,
    locate,
)


def _drain(drop, cost_per_step=1.0, threshold=None):
    """Stage: one candidate lowers x by ``drop`` at a cost; with ``threshold`` a second,
    free candidate exists only at x >= threshold and lowers x by the same amount."""

    def stage(k, x):
        cost = np.array([[cost_per_step, 0.0]])
        ok = (
            np.array([[True, False]])
            if threshold is None
            else np.hstack([np.ones_like(x, dtype=bool), x >= threshold])
        )
        return cost, x - drop, ok

    return stage


@pytest.mark.parametrize("method", ["boundary", "linear"])
def test_edge_of_the_feasible_set_after_many_steps(method):
    """Ten steps that each lower x by 0.0333 on [0, 1] can be followed from x >= 0.333.
    The boundary method finds that edge inside its cell (11 nodes); the linear method
    rounds it up to the next node at every step."""
    n_steps, drop = 10, 0.0333
    nodes = np.linspace(0.0, 1.0, 11)
    values = core.backward(
        n_steps, nodes, _drain(drop), lambda x: 0.0 * np.asarray(x), cost_to_go=method
    )
    if method == "boundary":
        ((lo, hi),) = values[0].feasible_intervals()
        # the edge within the widening of WEIGHT_TOL per step (1e-7 here)
        assert hi == 1.0 and lo == pytest.approx(n_steps * drop, abs=1e-5)
        assert values[0].value_at(lo + 1e-5) == pytest.approx(10.0)
        assert values[0].value_at(lo - 1e-4) >= core.FEASIBLE_BELOW
    else:
        assert nodes[values[0].feasible].min() >= 0.4  # above the true edge, 0.333


def test_model_threshold_inside_a_cell_is_found_to_the_sub_cell_spacing():
    """The only candidate is feasible from x = 0.4567 up (a limit of the model, not of the
    state): the edge of the feasible set is found in the cell [0.4, 0.5] to within one of
    its ``points`` + 1 sub-cells, never below the threshold; the linear method puts it at
    the node 0.5."""
    nodes = np.linspace(0.0, 1.0, 11)

    def stage(k, x):
        return np.array([[1.0]]), x - 0.01, x >= 0.4567

    for points in (4, 8, 16):
        ctg = core.backward(1, nodes, stage, lambda x: 0.0 * np.asarray(x), boundary_points=points)[
            0
        ]
        ((lo, hi),) = ctg.feasible_intervals()
        assert 0.4567 - 1e-9 <= lo <= 0.4567 + 0.1 / (points + 1) and hi == 1.0
        assert ctg.value_at(lo + 1e-6) == pytest.approx(1.0)
    linear = core.backward(1, nodes, stage, lambda x: 0.0 * np.asarray(x), cost_to_go="linear")
    assert linear[0].feasible_intervals() == [(0.5, 1.0)]


def test_monotone_cubic_reproduces_lines_and_does_not_overshoot():
    nodes = np.linspace(0.0, 1.0, 21)
    terminal = TerminalCostToGo(nodes, lambda x: 0.0 * np.asarray(x))

    def build(values):
        return boundary_cost_to_go(nodes, values, terminal, None, 0, 8, np.float64)

    line = build(3.0 - 2.0 * nodes)
    x = np.linspace(0.0, 1.0, 997)
    np.testing.assert_allclose(line.at(x), 3.0 - 2.0 * x, rtol=0, atol=1e-12)
    step = build(np.where(nodes < 0.5, 1.0, 0.0))  # a jump: monotone, no ringing
    v = step.at(x)
    assert np.all(np.diff(v) <= 1e-12) and v.min() >= -1e-12 and v.max() <= 1.0 + 1e-12
    smooth = build(np.exp(-3.0 * nodes))
    # a smooth curve: much closer than linear interpolation, the ends included
    error = np.abs(smooth.at(x) - np.exp(-3.0 * x))
    linear = np.abs(np.interp(x, nodes, np.exp(-3.0 * nodes)) - np.exp(-3.0 * x))
    assert error.max() < 0.1 * linear.max()


def test_gather_equals_the_float64_evaluation():
    rng = np.random.default_rng(4)
    nodes = np.linspace(0.0, 1.0, 31)
    values = np.cumsum(rng.uniform(0, 1, 31))[::-1].copy()
    values[:4] = BIG
    following = TerminalCostToGo(nodes, lambda x: 0.0 * np.asarray(x))
    stage = _drain(0.05)
    dense = lambda k, x: core.dense_stage(stage, k, np.asarray(x)[:, None])  # noqa: E731
    ctg = boundary_cost_to_go(nodes, values, following, dense, 0, 8, np.float64)
    x = rng.uniform(-0.1, 1.1, 500)
    inside, index, weight = locate(nodes, x, np.float64)
    gathered = np.where(inside, ctg.gather(index, weight), BIG)
    np.testing.assert_array_equal(gathered, ctg.at(x))


def test_nearest_feasible_states():
    nodes = np.linspace(0.0, 1.0, 6)  # cells of 0.2
    wlo = np.array([2.0, 0.5, 0.0, 2.0, 0.0, 0.0])  # feasible [0.3, 0.6] and [0.8, 1.0]
    whi = np.array([-1.0, 1.0, 1.0, -1.0, 1.0, 0.0])
    zeros = np.zeros(6)
    ctg = BoundaryCostToGo(nodes, zeros, wlo, whi, (zeros, zeros, zeros, zeros))
    y = np.array([-0.5, 0.1, 0.35, 0.7, 0.9, 1.0, 1.5])
    np.testing.assert_allclose(ctg.next_feasible(y), [0.3, 0.3, 0.35, 0.8, 0.9, 1.0, np.inf])
    np.testing.assert_allclose(ctg.prev_feasible(y), [-np.inf, -np.inf, 0.35, 0.6, 0.9, 1.0, 1.0])
    assert ctg.feasible_intervals() == [
        (0.30000000000000004, 0.6000000000000001),
        (0.8, 1.0),
    ] or np.allclose(ctg.feasible_intervals(), [(0.3, 0.6), (0.8, 1.0)])
