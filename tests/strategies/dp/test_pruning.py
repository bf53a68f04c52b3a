"""Fewer candidates, same answer: the numpy recursion evaluates only the engine-on
candidates whose fuel lower bound (from the lever) plus cost-to-go may beat a total the
node reaches already (DPProblem.prune_candidates), and every value stays the same."""

import dataclasses

import numpy as np
import pytest

from psfhv_opt import powertrain as pt
from psfhv_opt.kernels import dp as kernels
from psfhv_opt.strategies import dp
from psfhv_opt.strategies.dp import recursion
from psfhv_opt.strategies.dp.cost_to_go import BoundaryCostToGo


def _values(problem):
    return [np.asarray(v.values) for v in recursion.backward_states(problem, workers=1)]


@pytest.mark.parametrize("spacing", ["speed", "uniform"])
def test_the_pruned_recursion_gives_the_full_sets_values_to_the_bit(params, udds, spacing):
    """A UDDS slice with launches, braking and stops: every step's cost-to-go at every
    node is the full candidate set's, while fewer candidates are evaluated (a slice of
    launches and braking, whose braking steps are evaluated whole)."""
    cycle = udds.head(60)
    options = dict(
        soc_grid=41, ratio_grid=21, soc_spacing=spacing, endgame_steps=2, soc_final_tol=0.02
    )
    full = dp.build_problem(params, cycle, 0.6, **options)
    pruned = dp.build_problem(params, cycle, 0.6, prune_candidates=True, **options)
    for got, want in zip(_values(pruned), _values(full)):
        np.testing.assert_array_equal(got, want)
    counts = pruned.evaluations
    assert counts["engine_on_evaluated"] < 0.8 * counts["engine_on_grid"]
    assert full.evaluations["engine_on_evaluated"] == full.evaluations["engine_on_grid"]


def test_the_fuel_bound_lies_below_every_feasible_candidate(params, udds):
    """On every moving step of a UDDS slice that does not brake: the bound is at most the
    fuel rate the recursion evaluates, and the SOC rates are the same numbers."""
    problem = dp.build_problem(params, udds.head(200), 0.6, soc_grid=41, ratio_grid=51)
    assert not problem.prune_candidates  # opt-in
    cset, f32 = problem.candidate_set(np.float32), np.float32
    soc = problem.soc_nodes[1:, None].astype(f32)  # above rest: the flywheel is free
    d, checked = problem.demand, 0
    for k in range(problem.n_steps):
        w3, t3 = f32(d.omega_c3_rad_s[k]), f32(d.torque_c3_nm[k])
        bound = cset.engine_on_bound(params, w3, t3, soc)
        if bound is None:
            assert t3 < 0 or w3 <= 0
            continue
        index, fuel_rate, soc_rate = cset.engine_on_feasible(params, w3, t3, soc)
        np.testing.assert_array_equal(bound[0].reshape(-1)[index], soc_rate)
        assert np.all(bound[1].reshape(-1)[index] <= fuel_rate)
        assert np.all(bound[1].reshape(-1)[index] > 0.5 * fuel_rate)  # and not a loose one
        checked += index.size
    assert checked > 10_000


def test_a_tabulated_fuel_map_has_no_bound(params):
    """The bound is the Willans model's; a tabulated map evaluates every candidate."""
    engine = dataclasses.replace(params.engine, fuel_map_csv="map.csv")
    tabulated = dataclasses.replace(params, engine=engine)
    cset = pt.CandidateSet.for_ratios(params, np.linspace(0.5, 2.0, 5))
    soc = np.full((3, 1), 0.5)
    assert cset.engine_on_bound(tabulated, 100.0, 50.0, soc) is None
    assert cset.engine_on_bound(params, 100.0, -50.0, soc) is None  # braking
    assert cset.engine_on_bound(params, 100.0, 50.0, soc) is not None


def test_a_subset_of_candidates_keeps_its_values(params, udds):
    """engine_on_rates_feasible on a subset gives the whole grid's values there."""
    problem = dp.build_problem(params, udds.head(120), 0.6, soc_grid=31, ratio_grid=41)
    f32, d = np.float32, problem.demand
    ratio = problem.ratio_nodes.astype(f32)
    omega_c2 = pt.omega_c2_rad_s_from_soc(params, problem.soc_nodes[1:, None].astype(f32))
    subset = np.arange(omega_c2.size * ratio.size)[::3]
    for k in np.flatnonzero(~problem.at_rest)[::7]:
        demand = f32(d.omega_c3_rad_s[k]), f32(d.torque_c3_nm[k])
        index, fuel, rate = pt.engine_on_rates_feasible(params, *demand, omega_c2, ratio)
        got = pt.engine_on_rates_feasible(params, *demand, omega_c2, ratio, candidates=subset)
        keep = np.isin(index, subset)
        for a, b in zip(got, (index[keep], fuel[keep], rate[keep])):
            np.testing.assert_array_equal(a, b)


def test_each_cells_least_value_bounds_the_cost_to_go_inside_it():
    """cell_minima: the monotone cubic never dips below its cell's smaller end."""
    rng = np.random.default_rng(3)
    nodes = np.linspace(0.0, 1.0, 40)
    values = np.cumsum(rng.normal(0.0, 1.0, nodes.size)) + 50.0
    values[[5, 6, 30]] = kernels.BIG  # infeasible nodes: cells that hold one node or none
    a, b, c, d, wlo, whi = kernels.cubic_cells(values)
    # an edge cell: linear from an edge inside it (w = 0.3) up to its upper node
    a[4], b[4], c[4], d[4], wlo[4], whi[4] = 40.0, values[5 - 1] - 40.0, 0.0, 0.0, 0.3, 1.0
    cost = BoundaryCostToGo(nodes, values, wlo, whi, (a, b, c, d))
    weight = rng.uniform(0.0, 1.0, 4000)
    index = rng.integers(0, nodes.size - 1, weight.size)
    inside = np.where(
        (weight >= cost.wlo[index]) & (weight <= cost.whi[index]),
        cost.gather(index, weight),
        np.inf,
    )
    lower = cost.gather_lower(index)
    assert np.all(lower <= inside + 1e-9)
    assert np.any(lower < kernels.BIG) and np.any(lower >= kernels.FEASIBLE_BELOW)


def test_solve_with_pruning_replays_the_same_fuel_on_one_worker(params, udds):
    """dp.solve(prune_candidates=True): one worker, the full set's fuel, fewer evaluations."""
    options = dict(soc_grid=41, ratio_grid=21, soc_final_tol=0.02, backend="numpy", workers=2)
    full = dp.solve(params, udds.head(40), 0.6, **options).summary
    pruned = dp.solve(params, udds.head(40), 0.6, prune_candidates=True, **options).summary
    assert pruned["fuel_g"] == full["fuel_g"]
    d_pruned = pruned["diagnostics"]
    assert d_pruned["dp_workers"] == 1
    assert d_pruned["dp_engine_on_evaluated"] < d_pruned["dp_engine_on_grid"]
