"""The DP's forward pass: the best of all decision sequences on a tiny cycle, and its
decisions mapped to engine on/off, ratio and regeneration."""

import numpy as np

from psfhv_opt.strategies import dp


def test_forward_pass_matches_exhaustive_enumeration(params, tiny_cycle, full_model_candidates):
    """On a fine SOC grid the DP policy is the best of all (R+2+H)^n decision sequences."""
    ratio_grid, soc0 = 5, 0.6
    result = dp.solve(
        params,
        tiny_cycle,
        soc0,
        soc_grid=601,
        ratio_grid=ratio_grid,
        soc_final_tol=0.01,
        dtype="float64",
    )
    problem = dp.build_problem(params, tiny_cycle, soc0, ratio_grid=ratio_grid, soc_final_tol=0.01)
    socs, costs = np.array([soc0]), np.array([0.0])
    for k in range(problem.n_steps):
        fuel, soc_next, ok = full_model_candidates(
            params, problem.demand, k, socs, problem.ratio_nodes
        )
        ok = ok & (soc_next >= 0) & (soc_next <= 1)
        costs = np.where(ok, costs[:, None] + fuel, np.inf).ravel()
        socs = soc_next.ravel()
    best = float(np.min(costs + problem.terminal_cost_g(socs)))
    dp_cost = result.summary["fuel_g"] + float(problem.terminal_cost_g(result.summary["soc_final"]))
    assert result.summary["status"] in ("ok", "soc_window_missed")
    assert dp_cost >= best - 1e-9  # no sequence beats the optimum: checks the replayed fuel
    assert dp_cost <= best + 1e-6 * max(best, 1.0)


def test_forward_pass_holds_the_flywheel_where_that_is_best(params, full_model_candidates):
    """A launch at 2.5 m/s^2 from SOC 0.03 (too little for the flywheel to drive it): the
    DP policy is the best of all decision sequences, held mode and starts from rest
    included, and it brakes the flywheel to rest and holds it."""
    from psfhv_opt.cycles import DriveCycle
    from psfhv_opt.powertrain import Mode

    speed = np.array([0.0, 2.5, 5.0, 7.5])
    cycle = DriveCycle("launch", np.arange(speed.size, dtype=float), speed, 0.0)
    soc0, options = 0.03, dict(soc_final=0.5, soc_final_tol=0.5, ratio_grid=5)
    result = dp.solve(params, cycle, soc0, soc_grid=3001, dtype="float64", **options)
    problem = dp.build_problem(params, cycle, soc0, **options)
    socs, costs = np.array([soc0]), np.array([0.0])
    for k in range(problem.n_steps):
        fuel, soc_next, ok = full_model_candidates(
            params, problem.demand, k, socs, problem.ratio_nodes
        )
        ok = ok & (soc_next >= 0) & (soc_next <= 1)
        costs = np.where(ok, costs[:, None] + fuel, np.inf).ravel()
        socs = soc_next.ravel()
    best = float(np.min(costs))
    assert result.summary["status"] == "ok", result.summary["message"]
    assert result.summary["fuel_g"] >= best - 1e-9
    assert result.summary["fuel_g"] <= best + 1e-6 * best
    assert (result.timeseries["mode"] == Mode.ENGINE_DRIVE_HELD).any()
    assert result.summary["energy_mj"]["flywheel_brake"] > 0


def test_decisions_map_the_chosen_candidates(params, udds):
    problem = dp.build_problem(params, udds.head(200), 0.5, soc_grid=61, ratio_grid=11)
    values = dp.backward(problem, workers=1)
    engine_on, n_ratio, regen, soc = dp.forward(problem, values, 0.5)
    assert soc.size == problem.n_steps + 1 and soc[0] == 0.5
    assert np.all(np.isnan(n_ratio[~engine_on])) and np.all(regen[engine_on] == 1.0)
    assert np.all(np.isin(n_ratio[engine_on], problem.ratio_nodes))
    assert engine_on.any() and (~engine_on).any()
    assert set(np.unique(regen)) <= {0.0, 1.0}
