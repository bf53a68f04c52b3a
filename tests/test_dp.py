"""Dynamic programming: equals brute force on tiny problems, beats ECMS, replays consistently."""

import importlib.util
import json

import numpy as np
import pytest

from psfhv_opt import powertrain as pt
from psfhv_opt.cli import main
from psfhv_opt.cycles import DriveCycle
from psfhv_opt.result import JSON_KEYS
from psfhv_opt.strategies import dp, run_strategy

HAS_ECMS = importlib.util.find_spec("psfhv_opt.strategies.ecms") is not None


@pytest.fixture(scope="module")
def tiny_cycle():
    """Four steps: launch, acceleration, braking, stop (speeds in m/s)."""
    return DriveCycle("tiny", np.arange(5.0), np.array([0.0, 3.0, 6.0, 4.0, 0.0]), 0.0)


def _candidates_full_model(params, demand, k, soc, ratio_nodes):
    """Fuel [g], next SOC and feasibility, shape soc.shape + (R + 2,), via the full
    evaluate_* functions: engine on at each ratio, then off with regen 1 and regen 0."""
    soc = np.asarray(soc, dtype=float)[..., None]
    w2 = pt.omega_c2_rad_s_from_soc(params, soc)
    args = (demand.omega_c3_rad_s[k], demand.torque_c3_nm[k], demand.pwr_wheel_w[k], w2)
    parts = [pt.evaluate_engine_on(params, *args, ratio_nodes)]
    parts += [pt.evaluate_engine_off(params, *args, regen) for regen in (1.0, 0.0)]
    shape = soc.shape[:-1]
    grab = lambda key: np.concatenate(  # noqa: E731
        [np.broadcast_to(o[key], shape + (np.shape(o[key])[-1],)) for o in parts], axis=-1)
    dt = demand.dt_s[k]
    return grab("fuel_rate_g_s") * dt, soc + grab("soc_rate_per_s") * dt, grab("feasible")


def _brute_force_value(params, problem, k, soc):
    """Cost-to-go [g] of step k at ``soc`` by enumerating the decision tree with DP's own
    grids (``problem.nodes_at``) and linear interpolation between nodes."""
    nodes = problem.nodes_at(k + 1)
    h = nodes[1] - nodes[0]
    fuel, soc_next, ok = _candidates_full_model(params, problem.demand, k, soc,
                                                problem.ratio_nodes)
    best = dp.BIG
    for f, s, feasible in zip(fuel, soc_next, ok):
        if not feasible or not nodes[0] <= s <= nodes[-1]:
            continue
        if k == problem.n_steps - 1:
            cost = f + float(problem.terminal_cost_g(s))
        else:
            i = min(int((s - nodes[0]) / h), nodes.size - 2)
            w = (s - nodes[i]) / h
            lo = _brute_force_value(params, problem, k + 1, nodes[i])
            hi = _brute_force_value(params, problem, k + 1, nodes[i + 1])
            cost = f + lo + w * (hi - lo)
        best = min(best, cost)
    return min(best, dp.BIG)


def test_value_function_equals_brute_force_tree(params, tiny_cycle):
    """Same grids, same interpolation: enumerate every decision sequence as a tree."""
    problem = dp.build_problem(params, tiny_cycle, 0.6, soc_grid=6, ratio_grid=4, soc_min=0.3,
                               soc_max=0.9, soc_final_tol=0.02, endgame_steps=0,
                               dtype="float64")
    values = dp.backward(problem, workers=2)
    expected = np.array([_brute_force_value(params, problem, 0, s)
                         for s in problem.nodes_at(0)])
    assert np.any(expected < 1e29) and np.any(values[0] < 1e29)
    np.testing.assert_allclose(values[0], expected, rtol=1e-9, atol=1e-9)
    # float32 recursion on the same problem: same value where feasible, to float32 accuracy
    problem32 = dp.build_problem(params, tiny_cycle, 0.6, soc_grid=6, ratio_grid=4, soc_min=0.3,
                                 soc_max=0.9, soc_final_tol=0.02, endgame_steps=0)
    finite = expected < 1e29
    np.testing.assert_allclose(dp.backward(problem32)[0][finite], expected[finite], rtol=1e-4)


def test_fine_grid_at_rest_and_dominance_equal_brute_force(params):
    """A stop on the fine grid, where only the least-fuel engine-on ratio is kept."""
    cycle = DriveCycle("stop-go", np.arange(4.0), np.array([0.0, 0.0, 4.0, 0.0]), 0.0)
    problem = dp.build_problem(params, cycle, 0.6, soc_grid=6, ratio_grid=4, soc_min=0.3,
                               soc_max=0.9, soc_final_tol=0.02, endgame_steps=0,
                               dtype="float64")
    assert problem.at_rest[0] and problem.fine_steps[0] and not problem.fine_steps[1]
    values = dp.backward(problem)
    fine = problem.nodes_at(0)
    picks = np.linspace(0, fine.size - 1, 7).astype(int)
    expected = np.array([_brute_force_value(params, problem, 0, fine[i]) for i in picks])
    assert np.any(expected < 1e29)
    np.testing.assert_allclose(values[0][picks], expected, rtol=1e-9, atol=1e-9)


def test_forward_pass_matches_exhaustive_enumeration(params, tiny_cycle):
    """On a fine SOC grid the DP policy is the best of all (R+2)^n decision sequences."""
    ratio_grid, soc0 = 5, 0.6
    result = dp.solve(params, tiny_cycle, soc0, soc_grid=601, ratio_grid=ratio_grid,
                      soc_final_tol=0.01, dtype="float64")
    problem = dp.build_problem(params, tiny_cycle, soc0, ratio_grid=ratio_grid,
                               soc_final_tol=0.01)
    socs, costs = np.array([soc0]), np.array([0.0])
    for k in range(problem.n_steps):
        fuel, soc_next, ok = _candidates_full_model(params, problem.demand, k, socs,
                                                    problem.ratio_nodes)
        ok = ok & (soc_next >= 0) & (soc_next <= 1)
        costs = np.where(ok, costs[:, None] + fuel, np.inf).ravel()
        socs = soc_next.ravel()
    best = float(np.min(costs + problem.terminal_cost_g(socs)))
    dp_cost = result.summary["fuel_g"] + float(problem.terminal_cost_g(result.summary["soc_final"]))
    assert result.summary["status"] in ("ok", "soc_window_missed")
    assert dp_cost >= best - 1e-9  # no sequence beats the optimum: checks the replayed fuel
    assert dp_cost <= best + 1e-6 * max(best, 1.0)


def test_forward_replay_is_consistent(params, udds):
    cycle = udds.head(400)
    result = dp.solve(params, cycle, 0.5, soc_grid=101, ratio_grid=21)
    s = result.summary
    assert s["status"] == "ok", s["message"]
    assert abs(s["soc_final"] - 0.5) <= s["soc_final_tol"]
    energy = s["energy_mj"]
    assert abs(energy["closure_residual"]) < 5e-3 * energy["fuel"]
    # the value function predicts the replayed fuel to within the interpolation error
    assert s["fuel_g"] == pytest.approx(s["dp_value_function_fuel_g"], rel=0.03)
    assert s["dp_soc_grid"] == 101 and s["dp_ratio_grid"] == 21
    ts = result.timeseries
    assert set(ts["engine_on"].unique()) == {False, True}  # both modes are used


@pytest.mark.parametrize("options, name", [
    ({"soc_grid": 1}, "soc_grid"), ({"ratio_grid": 1}, "ratio_grid"),
    ({"soc_grid": 10.5}, "soc_grid"), ({"soc_final": 1.2}, "soc_final"),
    ({"soc_min": 0.7}, "soc_initial"), ({"dtype": "float16"}, "dtype"),
    ({"soc_grids": 101}, "unknown option"),
])
def test_bad_input_raises(params, tiny_cycle, options, name):
    with pytest.raises(ValueError, match=name):
        dp.solve(params, tiny_cycle, 0.6, **options)


def test_soc_initial_out_of_range_raises(params, tiny_cycle):
    with pytest.raises(ValueError, match="soc_initial"):
        dp.solve(params, tiny_cycle, 1.5)


def test_slow_shift_rate_is_rejected(params, tiny_cycle):
    slow = params.with_design(dn_max_per_s=0.5)
    with pytest.raises(ValueError, match="dn_max_per_s"):
        dp.solve(slow, tiny_cycle, 0.6)


# Coarse grids keep the suite fast. The convergence study (docs/dp.md) shows the replayed
# DP fuel falls as the SOC grid is refined (first order in the spacing), so a coarse-grid
# DP that is already at or below ECMS bounds the converged DP too; the tolerance is the
# ratio-grid effect measured there (< 1 % from 21 to 101 points). Full resolution: -m slow.
_COARSE = {"soc_grid": 101, "ratio_grid": 21}
_COARSE_TOL = 0.01


@pytest.mark.skipif(not HAS_ECMS, reason="ECMS strategy not available")
@pytest.mark.parametrize("cycle_name", ["UDDS", "HWFET"])
def test_dp_beats_tuned_ecms(params, cycle_name, request):
    cycle = request.getfixturevalue(cycle_name.lower())
    ecms = run_strategy("ecms", params, cycle, 0.6)
    result = run_strategy("dp", params, cycle, 0.6, **_COARSE)
    assert ecms.ok and result.ok, (ecms.summary["message"], result.summary["message"])
    assert result.summary["fuel_g"] <= ecms.summary["fuel_g"] * (1.0 + _COARSE_TOL)
    tol = result.summary["soc_final_tol"]
    for r in (ecms, result):
        assert abs(r.summary["soc_final"] - 0.6) <= max(tol, 2e-3)


@pytest.mark.slow
@pytest.mark.skipif(not HAS_ECMS, reason="ECMS strategy not available")
@pytest.mark.parametrize("cycle_name", ["UDDS", "HWFET"])
def test_dp_beats_tuned_ecms_full_resolution(params, cycle_name, request):
    cycle = request.getfixturevalue(cycle_name.lower())
    ecms = run_strategy("ecms", params, cycle, 0.6)
    result = run_strategy("dp", params, cycle, 0.6)
    assert result.ok
    assert result.summary["fuel_g"] <= ecms.summary["fuel_g"] * 1.003
    assert abs(result.summary["soc_final"] - 0.6) <= result.summary["soc_final_tol"]


def _short_cycle_csv(tmp_path, udds):
    cycle = udds.head(150)
    path = tmp_path / "short.csv"
    rows = "\n".join(f"{t},{v}" for t, v in zip(cycle.time_s, cycle.speed_mps))
    path.write_text("time_s,speed_mps\n" + rows + "\n")
    return path


def test_cli_run_dp_json_has_the_strategy_keys(tmp_path, capsys, udds):
    path = _short_cycle_csv(tmp_path, udds)
    code = main(["run", "--strategy", "dp", "--cycle", str(path), "--soc-grid", "51",
                 "--ratio-grid", "11", "--json"])
    payload = json.loads(capsys.readouterr().out)
    assert code == 0
    assert set(JSON_KEYS) <= set(payload)
    assert payload["strategy"] == "dp" and payload["status"] == "ok"
    if HAS_ECMS:
        main(["run", "--strategy", "ecms", "--cycle", str(path), "--json"])
        ecms = json.loads(capsys.readouterr().out)
        assert set(JSON_KEYS) & set(ecms) == set(JSON_KEYS) & set(payload)


def test_cli_compare_lists_every_strategy(tmp_path, capsys, udds):
    path = _short_cycle_csv(tmp_path, udds)
    code = main(["compare", "--cycle", str(path), "--soc-grid", "51", "--ratio-grid", "11",
                 "--json"])
    payload = json.loads(capsys.readouterr().out)
    assert code == 0
    rows = {row["strategy"]: row for row in payload["rows"]}
    assert {"ecms", "adaptive-ecms", "dp"} <= set(rows)
    assert rows["dp"]["status"] == "ok" and rows["dp"]["gap_to_dp_pct"] == 0.0
    for row in rows.values():
        if row["status"] == "ok":
            assert row["fuel_g"] > 0 and row["wall_s"] >= 0


def test_grid_convergence_study_quick_mode(run_quick_study):
    import pandas as pd

    tmp_path = run_quick_study("dp_grid_convergence")
    assert (tmp_path / "convergence.png").stat().st_size > 0
    soc = pd.read_csv(tmp_path / "soc_grid.csv")
    ratio = pd.read_csv(tmp_path / "ratio_grid.csv")
    assert list(soc["soc_grid"]) == [26, 51, 101] and (soc["status"] == "ok").all()
    # the ratio grids are nested (6 in 11 in 21 points), so on one SOC grid the optimal
    # value can only fall as candidates are added
    values = ratio["value_function_fuel_g"].to_numpy()
    assert list(ratio["ratio_grid"]) == [6, 11, 21]
    assert np.all(np.diff(values) <= 1e-3 * values[:-1])


@pytest.mark.parametrize("loss_model", ["throughput", "lumped"])
def test_feasible_engine_on_rates_equal_the_general_model(params, udds, loss_model):
    """powertrain.engine_on_rates_feasible (the DP's pruned evaluation) keeps exactly the
    candidates evaluate_engine_on marks feasible, with its rates to 1e-12 (float64), and
    with engine_on_rates' values bit for bit (float32 too)."""
    import dataclasses

    params = dataclasses.replace(params, transmission=dataclasses.replace(
        params.transmission, loss_model=loss_model))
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
            got = pt.engine_on_rates_feasible(params, w3, t3, w2.astype(dtype),
                                              ratio.astype(dtype))
            shape = lean["feasible"].shape
            np.testing.assert_array_equal(got[0], np.flatnonzero(lean["feasible"]))
            np.testing.assert_array_equal(got[1], lean["fuel_rate_g_s"].ravel()[got[0]])
            np.testing.assert_array_equal(
                got[2], np.broadcast_to(lean["soc_rate_per_s"], shape).ravel()[got[0]])
    assert braking > 0


def test_sparse_stage_reproduces_the_dense_recursion(params, udds):
    """The recursion over the feasible engine-on candidates only gives the same cost-to-go
    as evaluating every candidate (dense rows, BIG where infeasible), to the bit, and the
    same feasible set. (At BIG level the two may differ: the dense rows add an extrapolated
    cost-to-go to the BIG of off-grid candidates.)"""
    problem = dp.build_problem(params, udds.head(120), 0.6, soc_grid=61, ratio_grid=21)
    values = dp.backward(problem, workers=1)
    n, dtype = problem.n_steps, problem.dtype
    expected = problem.terminal_cost_g(problem.nodes_at(n)).astype(dtype)
    for k in range(n - 1, -1, -1):
        nodes = problem.nodes_at(k)
        if problem.at_rest[k]:
            expected = values[k]  # the at-rest path is unchanged; checked by the tree tests
            continue
        # backward() evaluates the engine-off part of coarse steps in blocks of steps
        off = (dp._engine_off_part(problem, k, nodes, dtype) if problem.fine_steps[k] else
               tuple(a[0] for a in dp._engine_off_part(problem, np.array([k]), nodes, dtype)))
        parts = [dp._engine_on_part(problem, k, nodes, dtype), off]
        best = None
        for feasible, fuel, soc_next in parts:
            inside, index, weight = dp._locate(problem.nodes_at(k + 1), soc_next, dtype)
            fuel = np.where(feasible & inside, fuel, dtype(dp.BIG))
            if k == n - 1:
                cost = fuel + problem.terminal_cost_g(soc_next).astype(dtype)
            else:
                cost = fuel + dp._interp(expected, index, weight)
            best = cost.min(axis=-1) if best is None else np.minimum(best, cost.min(axis=-1))
        expected = np.minimum(best, dtype(dp.BIG))
        finite = expected < 1e29
        np.testing.assert_array_equal(values[k] < 1e29, finite)
        np.testing.assert_array_equal(values[k][finite], expected[finite])
        expected = values[k]


@pytest.mark.skipif(not dp._second_process_available(2), reason="the second process is forked (Linux)")
def test_two_process_backward_equals_the_serial_one(params, udds):
    """A forked second process computing stages ahead of the recursion gives the serial
    cost-to-go to the bit (coarse steps, steps at rest and the fine endgame), and the
    same DP result."""
    problem = dp.build_problem(params, udds.head(250), 0.6, soc_grid=81, ratio_grid=21)
    serial = dp.backward(problem, workers=1)
    both = dp.backward(problem, workers=2)
    assert problem.at_rest.any() and problem.fine_steps.any()
    for k, (a, b) in enumerate(zip(serial, both)):
        assert a.dtype == b.dtype and np.array_equal(a, b), f"step {k}"
    one = dp.solve(params, udds.head(250), 0.6, soc_grid=81, ratio_grid=21, workers=1)
    two = dp.solve(params, udds.head(250), 0.6, soc_grid=81, ratio_grid=21, workers=2)
    assert one.summary["fuel_g"] == two.summary["fuel_g"]


@pytest.mark.skipif(not dp._second_process_available(2), reason="the second process is forked (Linux)")
def test_two_process_backward_reports_a_failing_worker(params, udds, monkeypatch):
    """An exception in the forked process stops the recursion with its traceback; this
    process neither hangs nor returns values."""
    import os

    problem = dp.build_problem(params, udds.head(60), 0.6, soc_grid=41, ratio_grid=11)
    stage, parent = dp._stage, os.getpid()

    def failing(problem, k, off=None, nodes=None):
        if os.getpid() != parent and k < 30:
            raise FloatingPointError("injected failure")
        return stage(problem, k, off, nodes)

    monkeypatch.setattr(dp, "_stage", failing)
    with pytest.raises(RuntimeError, match="injected failure"):
        dp.backward(problem, workers=2)


def test_forward_candidates_equal_the_recursion_parts(params, udds):
    """The forward pass's one-SOC candidate evaluation gives, bit for bit, what the
    recursion's engine-on and engine-off parts give in float64 (feasible entries)."""
    problem = dp.build_problem(params, udds, 0.6, soc_grid=61, ratio_grid=21)
    rng = np.random.default_rng(2)
    for k in rng.integers(0, problem.n_steps, 200):
        soc = float(rng.uniform(0.0, 1.0))
        fuel, soc_next = dp._candidates(problem, int(k), soc)
        parts = (dp._engine_on_part(problem, int(k), soc, np.float64),
                 dp._engine_off_part(problem, int(k), soc, np.float64))
        feasible, ref_fuel, ref_next = (np.concatenate([part[i] for part in parts], axis=-1)
                                        for i in (0, 1, 2))
        np.testing.assert_array_equal(fuel < dp.BIG, feasible)
        np.testing.assert_array_equal(fuel[feasible], ref_fuel[feasible])
        np.testing.assert_array_equal(soc_next, ref_next)
