"""Direct-collocation NLP: convergence, agreement with DP, failure handling, methods, CLI."""

import json

import numpy as np
import pytest

from psfhv_opt.cli import main
from psfhv_opt.result import JSON_KEYS
from psfhv_opt.strategies import nlp, run_strategy

SOC_INITIAL = 0.4  # DP is charge-sustaining on the first 200 s of UDDS from here


@pytest.fixture(scope="module")
def short(udds):
    return udds.head(200)


@pytest.fixture(scope="module")
def dp_short(params, short):
    result = run_strategy("dp", params, short, SOC_INITIAL)
    assert result.ok, result.summary["message"]
    return result


@pytest.fixture(scope="module")
def nlp_short(params, short, dp_short):
    # The same terminal SOC as DP reached (inside DP's +-1e-3 window): the same constraints.
    return nlp.solve(params, short, SOC_INITIAL, schedule=dp_short,
                     soc_final=dp_short.summary["soc_final"])


def test_converges_on_short_udds(nlp_short):
    s = nlp_short.summary
    assert s["ipopt_status"] == "Solve_Succeeded"
    assert s["status"] == "ok", s["message"]
    assert 0 < s["iterations"] <= 100


def test_resimulated_fuel_within_one_percent_of_dp(nlp_short, dp_short):
    fuel_nlp, fuel_dp = nlp_short.summary["fuel_g"], dp_short.summary["fuel_g"]
    # A continuous N on DP's own schedule can only help, up to Ipopt's local optimality.
    assert fuel_nlp <= 1.01 * fuel_dp
    assert fuel_nlp >= 0.9 * fuel_dp  # a large gain would mean the two models differ


def test_euler_transcription_is_the_simulated_model(nlp_short, dp_short):
    s = nlp_short.summary
    # Explicit Euler in the NLP is simulate's own step: objective = re-simulated fuel.
    assert s["soc_mismatch_max"] < 1e-6
    assert s["nlp_fuel_g"] == pytest.approx(s["fuel_g"], rel=1e-6)
    assert s["soc_final"] == pytest.approx(dp_short.summary["soc_final"], abs=1e-6)


def test_schedule_is_kept_and_limits_hold(params, nlp_short, dp_short):
    frame, base = nlp_short.timeseries, dp_short.timeseries
    np.testing.assert_array_equal(frame["engine_on"].to_numpy(), base["engine_on"].to_numpy())
    on = frame["engine_on"].to_numpy(bool)
    rpm = frame["speed_e_rpm"].to_numpy()[on]
    assert rpm.min() >= params.engine.speed_idle_rpm
    assert rpm.max() <= params.engine.speed_max_rpm
    ratio = frame["n_ratio"].to_numpy()
    assert np.all(np.abs(np.diff(ratio)) <= params.design.dn_max_per_s + 1e-9)
    regen = frame["regen_fraction"].to_numpy()
    assert np.all((regen >= 0.0) & (regen <= 1.0))


def test_summary_carries_solver_fields(nlp_short):
    s = nlp_short.summary
    for key in JSON_KEYS + ("ipopt_status", "iterations", "nlp_fuel_g", "soc_mismatch_max",
                            "schedule_fuel_g"):
        assert key in s, key
    assert s["strategy"] == "nlp"


def test_impossible_terminal_soc_returns_a_failed_result(params, short, dp_short):
    # Drain the flywheel completely with the engine held to DP's schedule: the engine-off
    # steps near the end then cannot drive the car, whatever N does.
    result = nlp.solve(params, short, SOC_INITIAL, schedule=dp_short, soc_final=0.0, max_iter=80)
    assert not result.ok
    assert result.summary["status"] in ("infeasible", "not_converged")
    assert result.summary["ipopt_status"] not in ("Solve_Succeeded",)
    assert "Ipopt" in result.summary["message"]
    assert len(result.timeseries) >= 1


def test_iteration_limit_returns_not_converged(params, short, dp_short):
    # max_iter holds per Ipopt solve; a cold start's smoothed first solve is one more.
    for warm, solves in ((True, 1), (False, 2)):
        result = nlp.solve(params, short, SOC_INITIAL, schedule=dp_short, warm_start=warm,
                           max_iter=1, soc_final=dp_short.summary["soc_final"])
        assert result.summary["status"] == "not_converged"
        assert result.summary["ipopt_status"] == "Maximum_Iterations_Exceeded"
        assert result.summary["iterations"] == solves


def test_failed_schedule_is_reported_not_raised(params, short, dp_short):
    failed = type(dp_short)(dp_short.timeseries, {**dp_short.summary, "status": "infeasible",
                                                   "message": "made up for the test"})
    result = nlp.solve(params, short, SOC_INITIAL, schedule=failed)
    assert result.summary["status"] == "infeasible"
    assert "made up for the test" in result.summary["message"]
    assert result.summary["ipopt_status"] == "not_run"


def test_transcription_is_built_once_per_design_schedule_and_method(params):
    on = np.arange(30) % 3 == 0
    first = nlp.build_transcription(params, on, "euler")
    assert nlp.build_transcription(params, on.copy(), "euler") is first
    assert nlp.build_transcription(params, ~on, "euler") is not first
    assert nlp.build_transcription(params, on, "trapezoidal") is not first
    assert nlp.build_transcription(params.with_design(k3=0.34), on, "euler") is not first
    # Each step carries its own mode's rows only: engine-on limits on the 10 engine-on
    # steps, the kinematic-N tie on the 20 engine-off steps, kink rows per mode.
    size = lambda name: first.rows[name].stop - first.rows[name].start
    assert size("wot") == size("omega_e_lo") == 10
    assert size("tie_ratio_off") == 20
    assert size("branch_on") == 10 * first.n_kinks["on"]
    assert size("branch_off") == 20 * first.n_kinks["off"]


@pytest.mark.parametrize("method", ["trapezoidal", "hermite-simpson", "radau"])
def test_collocation_methods_converge_and_agree(params, udds, method):
    cycle = udds.head(60)
    base = run_strategy("dp", params, cycle, SOC_INITIAL, soc_grid=101, ratio_grid=41)
    euler = nlp.solve(params, cycle, SOC_INITIAL, schedule=base,
                      soc_final=base.summary["soc_final"])
    other = nlp.solve(params, cycle, SOC_INITIAL, schedule=base, method=method,
                      soc_final=base.summary["soc_final"])
    assert other.summary["ipopt_status"] == "Solve_Succeeded"
    # Continuous-time collocation and the Euler step model the same ODE; over 60 s of
    # gentle driving their fuel agrees closely, and the SOC mismatch is reported.
    assert other.summary["nlp_fuel_g"] == pytest.approx(euler.summary["nlp_fuel_g"], rel=0.03)
    assert 0.0 < other.summary["soc_mismatch_max"] < 0.02


def test_bad_options_raise_value_error(params, short, dp_short):
    with pytest.raises(ValueError, match="method"):
        nlp.solve(params, short, SOC_INITIAL, schedule=dp_short, method="simpson")
    with pytest.raises(ValueError, match="soc_final"):
        nlp.solve(params, short, SOC_INITIAL, schedule=dp_short, soc_final=1.5)
    with pytest.raises(ValueError, match="schedule"):
        nlp.solve(params, short, SOC_INITIAL, schedule="rules")


def test_cli_run_nlp_json(tmp_path, short, capsys):
    path = tmp_path / "udds200.csv"
    path.write_text("time_s,speed_mps\n" + "\n".join(
        f"{t},{v}" for t, v in zip(short.time_s, short.speed_mps)))
    code = main(["run", "--strategy", "nlp", "--cycle", str(path), "--soc-init",
                 str(SOC_INITIAL), "--json"])
    payload = json.loads(capsys.readouterr().out)
    for key in JSON_KEYS + ("ipopt_status", "iterations"):
        assert key in payload, key
    assert payload["strategy"] == "nlp"
    assert code == (0 if payload["status"] == "ok" else 1)
    assert isinstance(payload["iterations"], int)


def test_model_hessians_are_finite_below_the_torque_peak(params):
    # The WOT power law past the torque peak must not poison second derivatives below it.
    import casadi as ca

    for fix_branches in (False, True):
        models = nlp._model_functions(params, fix_branches=fix_branches)
        x = ca.SX.sym("x", 5)
        for mode, model in models.items():
            signs = ca.DM.ones(model.n_kinks, 1)
            for function in (model.point, model.node):
                total = ca.sum1(ca.vertcat(*function(*[x[i] for i in range(5)], signs)))
                hessian = ca.Function("h", [x], [ca.hessian(total, x)[0]])
                for soc, ratio, speed_rad_s, torque_nm in ((0.6, 0.9, 50.0, 100.0),
                                                           (0.3, 1.5, 20.0, -80.0),
                                                           (0.6, 0.9, 30.0, 60.0)):
                    value = np.array(hessian([soc, ratio, 1.0, speed_rad_s, torque_nm]))
                    assert np.all(np.isfinite(value)), (mode, fix_branches)


def test_study_quick_mode_writes_the_table(tmp_path):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "studies" / "nlp_full_cycles.py"
    spec = importlib.util.spec_from_file_location("nlp_full_cycles", path)
    study = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(study)
    table = study.run(quick=True, soc_initial=SOC_INITIAL, out=tmp_path, progress=False)
    assert (tmp_path / "summary.csv").is_file()
    assert set(table["strategy"]) == {"ecms", "dp", "nlp[dp]", "nlp[dp] cold",
                                      "nlp[dp] exact-abs", "nlp[ecms]"}
    assert len(table) == 12 and set(table["cycle"]) == {"UDDS", "HWFET"}
    nlp_rows = table[table["strategy"].str.startswith("nlp")]
    assert nlp_rows["status"].notna().all() and nlp_rows["ipopt_status"].notna().all()
    assert (table["fuel_g"] > 0).all()


def test_sign_fixed_model_equals_the_exact_model_on_its_branch(params):
    # With each kink's sign read from the exact model at a point, the sign-fixed step
    # function must give the exact model's values there (only the derivatives differ).
    import casadi as ca

    from psfhv_opt.kinematics import mode_points

    exact = nlp._model_functions(params)
    fixed = nlp._model_functions(params, fix_branches=True)
    assert exact["on"].n_kinks == exact["off"].n_kinks == 0
    assert fixed["on"].n_kinks > 0 and fixed["off"].n_kinks > 0
    n_en, _ = mode_points(params.design.k1, params.design.k2, params.design.k3)
    rng = np.random.default_rng(6)
    for _ in range(40):
        mode = "on" if rng.integers(0, 2) else "off"
        point = [rng.uniform(0.2, 0.9), rng.uniform(n_en + 0.05, params.design.n_max),
                 rng.uniform(0.0, 1.0), rng.uniform(5.0, 80.0), rng.uniform(-300.0, 300.0)]
        signs = np.ones(fixed[mode].n_kinks)
        for i in range(signs.size):  # nested kinks: read in recording order
            arguments = np.array(fixed[mode].kinks(*point, signs)[0]).ravel()
            signs[i] = 1.0 if arguments[i] >= 0 else -1.0
        want = exact[mode].node(*point, ca.DM(0, 1))[:-1]
        got = fixed[mode].node(*point, signs)[:-1]
        for value_exact, value_fixed in zip(want, got):
            assert float(value_fixed) == pytest.approx(float(value_exact), rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("loss_model, kinks", [
    # Counted at commit ae2c57b, before the namespace was passed in (the recorder then
    # patched a shared namespace and read the caller's module name); the count must stay.
    ("throughput", {"on": 6, "off": 3}), ("lumped", {"on": 3, "off": 1})])
def test_branches_the_nlp_sign_fixes_are_the_models_own(params, udds, loss_model, kinks):
    import dataclasses

    from psfhv_opt import kinematics
    from psfhv_opt import powertrain as pt

    params = dataclasses.replace(params, transmission=dataclasses.replace(
        params.transmission, loss_model=loss_model))
    models = nlp._model_functions(params, fix_branches=True)
    assert {mode: model.n_kinks for mode, model in models.items()} == kinks
    # Which they are, in the order the model evaluates them; the clamps of map inputs
    # (engine speed, N, T_e to [T_motoring, T_wot], SOC >= 0) are not among them.
    d = params.design
    soc, ratio, regen, omega_c3 = 0.6, 1.2, 0.7, 40.0
    omega_c2 = float(pt.omega_c2_rad_s_from_soc(params, soc))
    f1, f2, f3 = kinematics.lever_coefficients(d.k1, d.k2, d.k3, ratio)
    f2_omega_e = f3 * omega_c3 - f1 * omega_c2
    _, omega_r = kinematics.sun_ring_speeds(d.k1, d.k2, f2_omega_e / f2, omega_c2)
    torque_c3 = 150.0  # driving: the braking branch sits on its driving side
    on = np.array(models["on"].kinks(soc, ratio, regen, omega_c3, torque_c3,
                                     np.ones(kinks["on"]))[0]).ravel()
    if loss_model == "throughput":
        # |f2| (coupling), |f2 w_e|, |f1 w_c2|, |N w_r|, the braking fmax, |tau|
        np.testing.assert_allclose(on[[0, 1, 2, 3, 5]], [f2, f2_omega_e, f1 * omega_c2,
                                                         ratio * omega_r, torque_c3 / f3])
    else:  # |f2|, the braking fmax, |tau| (the lumped loss rests on |f3 w_c3|: no decision)
        np.testing.assert_allclose(on[[0, 2]], [f2, torque_c3 / f3])
    assert on[-2] > 0
    n_off = float(kinematics.cvt_ratio_for_engine_off(d.k1, d.k2, d.k3, omega_c3, omega_c2))
    _, omega_r_off = kinematics.sun_ring_speeds(d.k1, d.k2, 0.0, omega_c2)
    off = np.array(models["off"].kinks(soc, ratio, regen, omega_c3, -torque_c3,
                                       np.ones(kinks["off"]))[0]).ravel()
    want_off = [regen * -torque_c3 / f3]  # |tau| of the flywheel's share
    if loss_model == "throughput":
        want_off = [kinematics.lever_f1(d.k1, d.k2, d.k3, n_off) * omega_c2,
                    n_off * omega_r_off] + want_off
    np.testing.assert_allclose(off, want_off)
    # On full UDDS every step carries its own mode's kinks, and only those.
    demand = pt.cycle_demand(params, udds)
    on_steps = demand.pwr_wheel_w > 5e3
    tr = nlp.build_transcription(params, on_steps, "euler")
    for mode, steps in (("on", on_steps.sum()), ("off", (~on_steps).sum())):
        rows = tr.rows[f"branch_{mode}"]
        assert rows.stop - rows.start == kinks[mode] * steps


def test_sign_fixing_reaches_the_exact_models_optimum_on_short_udds(params, short, dp_short,
                                                                    nlp_short):
    # On 200 s the exact-|x| NLP converges too; fixing the kinks' signs must not cost fuel
    # (it only changes the derivatives Ipopt sees), and its rows must be in use.
    exact = nlp.solve(params, short, SOC_INITIAL, schedule=dp_short, fix_branches=False,
                      soc_final=dp_short.summary["soc_final"])
    assert exact.summary["ipopt_status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert nlp_short.summary["nlp_fix_branches"] and not exact.summary["nlp_fix_branches"]
    assert nlp_short.summary["nlp_kink_rows_active"] > 0
    assert nlp_short.summary["fuel_g"] <= exact.summary["fuel_g"] * (1.0 + 1e-3)


def test_cold_start_converges_on_short_udds(params, short, dp_short):
    cold = nlp.solve(params, short, SOC_INITIAL, schedule=dp_short, warm_start=False,
                     soc_final=dp_short.summary["soc_final"])
    s = cold.summary
    assert s["status"] == "ok", s["message"]
    assert s["ipopt_status"] == "Solve_Succeeded"
    # The smoothed first solve and at least one sign-fixed solve.
    assert len(s["nlp_pass_iterations"].split(",")) >= 2
    assert s["fuel_g"] <= 1.01 * dp_short.summary["fuel_g"]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["UDDS", "HWFET"])
def test_full_cycle_converges_on_dps_schedule(params, name):
    from psfhv_opt.cycles import load_cycle

    cycle = load_cycle(name)
    base = run_strategy("dp", params, cycle, 0.6)
    result = nlp.solve(params, cycle, 0.6, schedule=base, soc_final=base.summary["soc_final"])
    s = result.summary
    assert s["ipopt_status"] == "Solve_Succeeded", s["message"]
    assert s["status"] == "ok", s["message"]
    assert s["iterations"] <= 200
    assert s["fuel_g"] <= 1.01 * base.summary["fuel_g"]


def test_expanded_graph_gives_the_same_solution(params, udds):
    cycle = udds.head(60)
    base = run_strategy("dp", params, cycle, SOC_INITIAL, soc_grid=101, ratio_grid=41)
    options = {"schedule": base, "soc_final": base.summary["soc_final"]}
    mx = nlp.solve(params, cycle, SOC_INITIAL, **options)
    sx = nlp.solve(params, cycle, SOC_INITIAL, expand=True, **options)
    assert mx.summary["status"] == sx.summary["status"] == "ok"
    assert sx.summary["fuel_g"] == pytest.approx(mx.summary["fuel_g"], rel=1e-6)
