"""The strategy ``nlp``: convergence, agreement with DP, the outer kink loop, failure
handling, the CLI and the study built on it."""

import json

import numpy as np
import pytest

from psfhv_opt.cli import main
from psfhv_opt.result import JSON_KEYS
from psfhv_opt.strategies import nlp, run_strategy


def test_converges_on_short_udds(nlp_short):
    s = nlp_short.summary
    assert s["diagnostics"]["ipopt_status"] == "Solve_Succeeded"
    assert s["status"] == "ok", s["message"]
    assert 0 < s["diagnostics"]["iterations"] <= 100


def test_resimulated_fuel_within_one_percent_of_dp(nlp_short, dp_short):
    fuel_nlp, fuel_dp = nlp_short.summary["fuel_g"], dp_short.summary["fuel_g"]
    # A continuous N on DP's own schedule can only help, up to Ipopt's local optimality.
    assert fuel_nlp <= 1.01 * fuel_dp
    assert fuel_nlp >= 0.9 * fuel_dp  # a large gain would mean the two models differ


def test_euler_transcription_is_the_simulated_model(nlp_short, dp_short):
    s = nlp_short.summary
    # Explicit Euler in the NLP is simulate's own step: objective = re-simulated fuel.
    assert s["diagnostics"]["soc_mismatch_max"] < 1e-6
    assert s["diagnostics"]["nlp_fuel_g"] == pytest.approx(s["fuel_g"], rel=1e-6)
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
    for key in JSON_KEYS:
        assert key in s, key
    for key in ("ipopt_status", "iterations", "nlp_fuel_g", "soc_mismatch_max", "schedule_fuel_g"):
        assert key in nlp_short.diagnostics, key
    assert s["strategy"] == "nlp"


def test_impossible_terminal_soc_returns_a_failed_result(params, short, dp_short, soc_short):
    # Drain the flywheel completely with the engine held to DP's schedule: the engine-off
    # steps near the end then cannot drive the car, whatever N does.
    result = nlp.solve(params, short, soc_short, schedule=dp_short, soc_final=0.0, max_iter=80)
    assert not result.ok
    assert result.summary["status"] in ("infeasible", "not_converged")
    assert result.diagnostics["ipopt_status"] not in ("Solve_Succeeded",)
    assert "Ipopt" in result.summary["message"]
    assert len(result.timeseries) >= 1


def test_iteration_limit_returns_not_converged(params, short, dp_short, soc_short):
    # max_iter holds per Ipopt solve; a cold start's smoothed first solve is one more.
    for warm, solves in ((True, 1), (False, 2)):
        result = nlp.solve(
            params,
            short,
            soc_short,
            schedule=dp_short,
            warm_start=warm,
            max_iter=1,
            soc_final=dp_short.summary["soc_final"],
        )
        assert result.summary["status"] == "not_converged"
        assert result.diagnostics["ipopt_status"] == "Maximum_Iterations_Exceeded"
        assert result.diagnostics["iterations"] == solves


def test_failed_schedule_is_reported_not_raised(params, short, dp_short, soc_short):
    failed = type(dp_short)(
        dp_short.timeseries,
        {**dp_short.summary, "status": "infeasible", "message": "made up for the test"},
    )
    result = nlp.solve(params, short, soc_short, schedule=failed)
    assert result.summary["status"] == "infeasible"
    assert "made up for the test" in result.summary["message"]
    assert result.diagnostics["ipopt_status"] == "not_run"


def test_bad_options_raise_value_error(params, short, dp_short, soc_short):
    with pytest.raises(ValueError, match="method"):
        nlp.solve(params, short, soc_short, schedule=dp_short, method="simpson")
    with pytest.raises(ValueError, match="soc_final"):
        nlp.solve(params, short, soc_short, schedule=dp_short, soc_final=1.5)
    with pytest.raises(ValueError, match="schedule"):
        nlp.solve(params, short, soc_short, schedule="rules")
    with pytest.raises(ValueError, match="branch_passes"):
        nlp.solve(params, short, soc_short, schedule=dp_short, branch_passes=0)


def test_cli_run_nlp_json(tmp_path, short, capsys, soc_short):
    path = tmp_path / "udds200.csv"
    path.write_text(
        "time_s,speed_mps\n" + "\n".join(f"{t},{v}" for t, v in zip(short.time_s, short.speed_mps))
    )
    code = main(
        ["run", "--strategy", "nlp", "--cycle", str(path), "--soc-init", str(soc_short), "--json"]
    )
    payload = json.loads(capsys.readouterr().out)
    for key in JSON_KEYS:
        assert key in payload, key
    assert "ipopt_status" in payload["diagnostics"]
    assert payload["strategy"] == "nlp"
    assert code == (0 if payload["status"] == "ok" else 1)
    assert isinstance(payload["diagnostics"]["iterations"], int)


def test_study_quick_mode_writes_the_table(tmp_path, soc_short):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[3] / "studies" / "nlp_full_cycles.py"
    spec = importlib.util.spec_from_file_location("nlp_full_cycles", path)
    study = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(study)
    table = study.run(quick=True, soc_initial=soc_short, out=tmp_path, progress=False)
    assert (tmp_path / "summary.csv").is_file()
    assert set(table["strategy"]) == {
        "ecms",
        "dp",
        "nlp[dp]",
        "nlp[dp] cold",
        "nlp[dp] exact-abs",
        "nlp[ecms]",
    }
    assert len(table) == 12 and set(table["cycle"]) == {"UDDS", "HWFET"}
    nlp_rows = table[table["strategy"].str.startswith("nlp")]
    assert nlp_rows["status"].notna().all() and nlp_rows["ipopt_status"].notna().all()
    assert (table["fuel_g"] > 0).all()


def test_sign_fixing_reaches_the_exact_models_optimum_on_short_udds(
    params, short, dp_short, nlp_short, soc_short
):
    # On 200 s the exact-|x| NLP converges too; fixing the kinks' signs must not cost fuel
    # (it only changes the derivatives Ipopt sees), and its rows must be in use.
    exact = nlp.solve(
        params,
        short,
        soc_short,
        schedule=dp_short,
        fix_branches=False,
        soc_final=dp_short.summary["soc_final"],
    )
    assert exact.diagnostics["ipopt_status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert nlp_short.diagnostics["nlp_fix_branches"] and not exact.diagnostics["nlp_fix_branches"]
    assert nlp_short.diagnostics["nlp_kink_rows_active"] > 0
    assert nlp_short.summary["fuel_g"] <= exact.summary["fuel_g"] * (1.0 + 1e-3)


def test_cold_start_converges_on_short_udds(params, short, dp_short, soc_short):
    cold = nlp.solve(
        params,
        short,
        soc_short,
        schedule=dp_short,
        warm_start=False,
        soc_final=dp_short.summary["soc_final"],
    )
    s = cold.summary
    assert s["status"] == "ok", s["message"]
    assert s["diagnostics"]["ipopt_status"] == "Solve_Succeeded"
    # The smoothed first solve and at least one sign-fixed solve.
    assert len(s["diagnostics"]["nlp_pass_iterations"].split(",")) >= 2
    assert s["fuel_g"] <= 1.01 * dp_short.summary["fuel_g"]


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, head_s",
    [
        ("UDDS", None),
        ("HWFET", None),
        ("WLTC", None),
        ("NEDC", None),
        ("US06", 573.0),
        ("RW_TSDC_42648", None),
        ("RW_CMAP_URBAN", None),
        ("RW_CMAP_SUBURBAN", None),
        ("RW_CMAP_MOTORWAY", None),
    ],
)
def test_full_cycle_converges_on_dps_schedule(params, name, head_s):
    """Issue 23: wherever DP is feasible the NLP ends in Ipopt's success, at most 0.1 %
    above DP at DP's own final SOC (DP: minutes per cycle, hence slow)."""
    from psfhv_opt.cycles import load_cycle

    cycle = load_cycle(name)
    cycle = cycle if head_s is None else cycle.head(head_s)
    base = run_strategy("dp", params, cycle, 0.6)
    assert base.summary["status"] in ("ok", "soc_window_missed"), base.summary["message"]
    result = nlp.solve(params, cycle, 0.6, schedule=base, soc_final=base.summary["soc_final"])
    s = result.summary
    assert s["diagnostics"]["ipopt_status"] == "Solve_Succeeded", s["message"]
    assert s["status"] == "ok", s["message"]
    assert s["diagnostics"]["iterations"] <= 300
    assert s["fuel_g"] <= 1.001 * base.summary["fuel_g"]


def test_expanded_graph_gives_the_same_solution(params, udds, soc_short):
    cycle = udds.head(60)
    base = run_strategy("dp", params, cycle, soc_short, soc_grid=101, ratio_grid=41)
    options = {"schedule": base, "soc_final": base.summary["soc_final"]}
    mx = nlp.solve(params, cycle, soc_short, **options)
    sx = nlp.solve(params, cycle, soc_short, expand=True, **options)
    assert mx.summary["status"] == sx.summary["status"] == "ok"
    assert sx.summary["fuel_g"] == pytest.approx(mx.summary["fuel_g"], rel=1e-6)


def test_regen_share_is_read_back_from_a_result_without_the_column(params, dp_short, short):
    from psfhv_opt import powertrain as pt
    from psfhv_opt.strategies.nlp.schedule import regen_from_result

    frame = dp_short.timeseries.drop(columns=["regen_fraction"], errors="ignore")
    demand = pt.cycle_demand(params, short)
    share = regen_from_result(params, frame, demand)
    tau_demand = pt.ring_torque_demand_nm(params, demand.torque_c3_nm)
    braking = tau_demand < 0
    # tau = share * tau_demand on braking steps (engine off), 1 elsewhere.
    np.testing.assert_array_equal(share[~braking], 1.0)
    assert np.all((share >= 0.0) & (share <= 1.0))
    off = braking & ~frame["engine_on"].to_numpy(bool)
    np.testing.assert_allclose(
        share[off] * tau_demand[off], frame["tau_nm"].to_numpy()[off], rtol=1e-9, atol=1e-9
    )


def test_a_failed_pass_after_flips_keeps_the_converged_one(
    params, short, dp_short, soc_short, nlp_short, monkeypatch
):
    """Issue 23: a branch pass after flips that fails does not replace the solution before
    it; the Result says so (``nlp_note``) and counts the flips as unsettled."""
    import dataclasses

    from psfhv_opt.strategies.nlp import ipopt

    real = ipopt.run_ipopt
    calls = []

    def first_real_then_fail(*args, **kwargs):
        calls.append(1)
        run = real(*args, **kwargs)
        if len(calls) > 1:  # the pass after the flips
            run = {**run, "status": "Maximum_Iterations_Exceeded", "x": 0.0 * run["x"]}
        return run

    real_pattern = ipopt.kink_pattern

    def one_sign_flipped(*args, keep=None, flip=None, **kwargs):
        kinks = real_pattern(*args, keep=keep, flip=flip, **kwargs)
        if keep is None:
            return kinks
        signs = kinks.signs.copy()
        signs.flat[0] *= -1.0  # a sign that the solution wants flipped: a second pass
        return dataclasses.replace(kinks, signs=signs)

    monkeypatch.setattr(ipopt, "kink_pattern", one_sign_flipped)
    monkeypatch.setattr(ipopt, "run_ipopt", first_real_then_fail)
    result = nlp.solve(
        params, short, soc_short, schedule=dp_short, soc_final=dp_short.summary["soc_final"]
    )
    d = result.diagnostics
    assert len(calls) == 2 and d["nlp_branch_passes"] == 2
    assert result.summary["status"] == "ok", result.summary["message"]
    assert d["ipopt_status"] == "Solve_Succeeded"
    assert "the converged pass 1 is kept" in d["nlp_note"]
    assert d["nlp_kinks_unsettled"] > 0
    assert result.summary["fuel_g"] == pytest.approx(nlp_short.summary["fuel_g"], rel=1e-9)
