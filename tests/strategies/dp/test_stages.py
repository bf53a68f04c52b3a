"""The DP's stages on the shared model: the pruned engine-on evaluation keeps exactly the
feasible candidates; the forward pass's one-SOC candidates equal the recursion's parts."""

import dataclasses

import numpy as np
import pytest

from psfhv_opt import powertrain as pt
from psfhv_opt.strategies import dp
from psfhv_opt.strategies.dp import stages


@pytest.mark.parametrize("loss_model", ["throughput", "lumped"])
def test_feasible_engine_on_rates_equal_the_general_model(params, udds, loss_model):
    """powertrain.engine_on_rates_feasible (the DP's pruned evaluation) keeps exactly the
    candidates evaluate_engine_on marks feasible, with its rates to 1e-12 (float64), and
    with engine_on_rates' values bit for bit (float32 too)."""
    params = dataclasses.replace(
        params, transmission=dataclasses.replace(params.transmission, loss_model=loss_model)
    )
    rng = np.random.default_rng(5)
    demand = pt.cycle_demand(params, udds)
    ratio = np.linspace(params.design.n_min - 0.05, params.design.n_max + 0.05, 37)
    braking = 0
    for k in rng.integers(0, demand.n_steps, 60):
        w3, t3 = float(demand.omega_c3_rad_s[k]), float(demand.torque_c3_nm[k])
        braking += t3 < 0
        soc = rng.uniform(0.0, 1.0, (40, 1))
        w2 = pt.omega_c2_rad_s_from_soc(params, soc)
        full = pt.evaluate_engine_on(params, w3, t3, 0.0, w2, ratio)
        index, fuel_rate, soc_rate = pt.engine_on_rates_feasible(params, w3, t3, w2, ratio)
        np.testing.assert_array_equal(index, np.flatnonzero(full["feasible"]))
        np.testing.assert_allclose(fuel_rate, full["fuel_rate_g_s"].ravel()[index], rtol=1e-12)
        np.testing.assert_allclose(soc_rate, full["soc_rate_per_s"].ravel()[index], rtol=1e-12)
        for dtype in (np.float64, np.float32):
            lean = pt.engine_on_rates(params, w3, t3, w2.astype(dtype), ratio.astype(dtype))
            got = pt.engine_on_rates_feasible(params, w3, t3, w2.astype(dtype), ratio.astype(dtype))
            shape = lean["feasible"].shape
            np.testing.assert_array_equal(got[0], np.flatnonzero(lean["feasible"]))
            np.testing.assert_array_equal(got[1], lean["fuel_rate_g_s"].ravel()[got[0]])
            np.testing.assert_array_equal(
                got[2], np.broadcast_to(lean["soc_rate_per_s"], shape).ravel()[got[0]]
            )
    assert braking > 0


def test_forward_candidates_equal_the_recursion_parts(params, udds):
    """The forward pass's one-SOC candidate evaluation gives, bit for bit, what the
    recursion's engine-on and engine-off parts give in float64 (feasible entries)."""
    problem = dp.build_problem(params, udds, 0.6, soc_grid=61, ratio_grid=21)
    rng = np.random.default_rng(2)
    for k in rng.integers(0, problem.n_steps, 200):
        soc = float(rng.uniform(0.0, 1.0))
        fuel, soc_next = stages.candidates(problem, int(k), soc)
        dense_fuel, dense_next = stages.candidates_dense(problem, int(k), np.array([soc]))
        feasible = dense_fuel[0] < dp.BIG
        np.testing.assert_array_equal(fuel < dp.BIG, feasible)
        np.testing.assert_array_equal(fuel[feasible], dense_fuel[0][feasible])
        np.testing.assert_array_equal(soc_next, dense_next[0])


def test_sparse_stage_keeps_the_feasible_candidates_of_the_dense_one(params, udds):
    """A moving step's sparse engine-on part holds exactly the dense part's feasible
    candidates, with the same fuel and next SOC (float32, the recursion's dtype); at rest
    the one kept ratio is the least-fuel feasible one."""
    problem = dp.build_problem(
        params, udds.head(120), 0.6, soc_grid=61, ratio_grid=21, soc_spacing="uniform"
    )  # the stage parts take SOC
    dtype, r = problem.dtype, problem.ratio_nodes.size
    checked_rest = checked_moving = 0
    for k in range(problem.n_steps):
        nodes = problem.nodes_at(k)
        feasible, fuel, soc_next = stages.engine_on_part(problem, k, nodes, dtype)
        feasible = np.broadcast_to(feasible, (nodes.size, r))
        on = stages.stage(problem, k)[0]
        if problem.at_rest[k]:
            best = np.where(feasible, fuel, np.inf).min(axis=1)
            ok = np.isfinite(best)
            np.testing.assert_array_equal(
                on[0][:, 0][ok & (on[0][:, 0] < dp.BIG)], best[ok & (on[0][:, 0] < dp.BIG)]
            )
            checked_rest += 1
            continue
        bounds = on[4]
        assert bounds[-1] == feasible.sum()
        np.testing.assert_array_equal(np.diff(bounds), feasible.sum(axis=1))
        np.testing.assert_array_equal(on[3], np.broadcast_to(soc_next, feasible.shape)[feasible])
        in_grid = on[0] < dp.BIG
        np.testing.assert_array_equal(on[0][in_grid], fuel[feasible][in_grid])
        checked_moving += 1
    assert checked_rest > 0 and checked_moving > 0


def test_held_part_is_the_held_model_and_lands_on_soc_0_exactly(params, udds):
    """The held candidates of a stage: powertrain.evaluate_held at the step's held ratios
    (engine speeds placed by held_ratio), feasible from every node the flywheel brake can
    stop, and the next SOC exactly 0: the grid's first node, weight 0 (no interpolation
    with a neighbour, whatever its value)."""
    problem = dp.build_problem(params, udds, 0.6, soc_grid=101, ratio_grid=21)
    nodes = problem.nodes_at(1)
    limit = params.flywheel.brake_energy_max_j / params.flywheel.energy_max_j
    demand, checked = problem.demand, 0
    for k in (0, 25, 60, 200, 450):
        feasible, fuel, soc_next = stages.held_part(problem, k, nodes, np.float64)
        want = pt.evaluate_held(
            params,
            demand.omega_c3_rad_s[k],
            demand.torque_c3_nm[k],
            demand.pwr_wheel_w[k],
            problem.held_ratios[k][None, :],
            nodes[:, None],
            demand.dt_s[k],
        )
        np.testing.assert_array_equal(feasible, want["feasible"])
        want_fuel = np.broadcast_to(want["fuel_rate_g_s"] * demand.dt_s[k], feasible.shape)
        np.testing.assert_allclose(fuel[feasible], want_fuel[feasible], rtol=1e-12)
        assert not feasible[nodes > limit * (1 + 1e-9)].any() and feasible[0].any()
        assert np.all(soc_next == 0.0)
        inside, index, weight = dp.core.locate(nodes, soc_next, np.float64)
        assert inside.all() and np.all(index == 0) and np.all(weight == 0.0)
        checked += int(feasible.sum())
    assert checked > 100


def test_a_free_flywheel_at_soc_0_starts_from_rest_in_the_dp_candidates(params, udds):
    """At SOC 0 the engine-on candidates are evaluated as the replay does (the mean speed
    of a start from rest), in the forward pass and in the recursion's sparse part."""
    problem = dp.build_problem(
        params, udds, 0.0, soc_grid=61, ratio_grid=41, dtype="float64", soc_spacing="uniform"
    )  # the state is the SOC
    r = problem.ratio_nodes.size
    spun_up = 0
    # UDDS steps where a start from rest is feasible: braking at 30 and 32 km/h (engine
    # braking below N_fn pushes the rotor forward), cruising at 76 km/h (recharge)
    for k in (37, 51, 204, 213):
        assert not problem.at_rest[k]
        fuel, soc_next = stages.candidates(problem, k, 0.0)
        ok = fuel[:r] < dp.BIG
        for j in np.flatnonzero(ok):
            out = pt.evaluate(params, problem.demand.at(k), 0.0, True, problem.ratio_nodes[j])
            assert soc_next[j] == pytest.approx(
                out["soc_rate_per_s"].item() * problem.demand.dt_s[k], abs=1e-15
            )
            spun_up += soc_next[j] > 0
        _, _, _, sparse_next, bounds = stages.stage(problem, k)[0]
        np.testing.assert_allclose(
            np.sort(sparse_next[bounds[0] : bounds[1]]),
            np.sort(soc_next[:r][ok]),
            rtol=1e-12,
            atol=1e-15,
        )
    assert spun_up > 0  # recharge from rest (N > N_fn) spins the flywheel up


def test_the_edge_search_sees_the_held_candidates(params):
    """US06 at t = 140 s (41.8 -> 51 km/h at 2.2 m/s^2): from SOC in (0, 0.056] only the
    held candidates are feasible (the free flywheel would run empty, the engine alone
    cannot do it with it), and from 0.057 to 0.066 none is (the brake cannot stop a rotor
    above 60 kJ). With 16 nodes the cell [0, 1/15] has a feasible lower node and an
    infeasible upper one: the boundary method's edge search (the whole candidate set
    through stages.candidates_at) finds the inside feasible up to its last sample below
    the brake limit, where a search without the held candidates found the node alone."""
    import psfhv_opt

    cycle = psfhv_opt.load_cycle("US06").head(141)
    problem = dp.build_problem(
        params,
        cycle,
        0.6,
        soc_grid=16,
        ratio_grid=41,
        dtype="float64",
        endgame_steps=0,
        fine_at_rest=False,
        soc_spacing="uniform",
    )
    values = dp.backward(problem, workers=1)
    k = problem.n_steps - 1  # the next cost-to-go is the terminal cost: feasible on [0, 1]
    cost = values[k]
    h = problem.soc_nodes[1]
    assert cost.feasible[0] and not cost.feasible[1]
    limit = params.flywheel.brake_energy_max_j / params.flywheel.energy_max_j
    held = np.arange(problem.n_candidates) >= problem.n_candidates - problem.held_ratios.shape[1]
    for soc in (0.02, 0.04):
        fuel, soc_next = stages.candidates_at(problem, k, np.array([soc]))
        ok = (fuel[0] < dp.BIG) & (soc_next[0] >= 0.0)
        assert ok[held].any() and not ok[~held].any(), soc
        assert cost.at(np.array([soc]))[0] < dp.core.FEASIBLE_BELOW, soc
    lo, hi = cost.feasible_intervals()[0]
    sample = h / (problem.boundary_points + 1)
    assert lo == 0.0 and limit - sample < hi <= limit
