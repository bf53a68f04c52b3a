"""ECMS: hand-checkable cycles, charge sustenance, energy closure, failures, round trips."""

import json
import math

import numpy as np
import pytest

from psfhv_opt import powertrain as pt
from psfhv_opt.cli import main
from psfhv_opt.components import engine as engine_model
from psfhv_opt.cycles import DriveCycle
from psfhv_opt.result import JSON_KEYS, Result
from psfhv_opt.strategies import ecms


def flat_cycle(name, speed_mps, duration_s):
    time = np.arange(0.0, duration_s + 1.0)
    return DriveCycle(name, time, np.full(time.size, float(speed_mps)), np.zeros(time.size))


def peak_engine_efficiency(params):
    """Largest brake power / fuel power over the engine's whole operating map [-]."""
    eng = params.engine
    omega = np.linspace(eng.omega_idle_rad_s, eng.omega_max_rad_s, 300)[:, None]
    torque = np.linspace(0.01, 1.0, 300)[None, :] * engine_model.wot_torque_nm(eng, omega)
    return float(np.max(omega * torque / engine_model.fuel_power_w(eng, omega, torque)))


@pytest.fixture(scope="module")
def tuned(params, udds, hwfet):
    return {"UDDS": ecms.solve(params, udds, 0.605), "HWFET": ecms.solve(params, hwfet, 0.63)}


@pytest.mark.parametrize("name", ["UDDS", "HWFET"])
def test_tuned_ecms_is_charge_sustaining(tuned, name):
    summary = tuned[name].summary
    assert summary["status"] == "ok", summary["message"]
    assert abs(summary["soc_final"] - summary["soc_initial"]) <= summary["soc_tol"]
    assert abs(summary["soc_final_error"]) <= 1e-3
    assert summary["tuning_iterations"] >= 2
    assert 0.0 < summary["equivalence_factor"] < 100.0


@pytest.mark.parametrize("name", ["UDDS", "HWFET"])
def test_energy_closes_on_the_cycle(tuned, name):
    energy = tuned[name].summary["energy_mj"]
    assert energy["fuel"] > 0
    assert abs(energy["closure_residual"]) < 5e-3 * energy["fuel"]
    # Engine work below fuel energy, and above the road work the car needed.
    road = energy["rolling"] + energy["aero"]
    assert road < energy["engine_work"] < energy["fuel"]


def test_decisions_respect_the_limits(tuned, params):
    frame = tuned["UDDS"].timeseries
    on = frame["engine_on"].to_numpy(bool)
    assert on.any() and (~on).any()
    n_ratio = frame["n_ratio"].to_numpy()
    assert np.all((n_ratio >= params.design.n_min - 1e-9) & (n_ratio <= params.design.n_max + 1e-9))
    assert np.all(np.abs(np.diff(n_ratio)) <= params.design.dn_max_per_s * frame["dt_s"].to_numpy()[1:]
                  + 1e-9)
    omega_e = frame["omega_e_rad_s"].to_numpy()[on]
    assert np.all(omega_e >= params.engine.omega_idle_rad_s - 1e-6)
    assert frame["soc_end"].between(0.0, 1.0).all()
    assert np.isfinite(frame["fuel_rate_g_s"]).all()


def test_standing_still_costs_no_fuel(params):
    # An s below idle fuel power / (aux + full-speed spin loss) makes engine-off the cheaper
    # way to carry the auxiliaries at rest.
    eng = params.engine
    idle_fuel_w = float(engine_model.fuel_power_w(
        eng, eng.omega_idle_rad_s, params.vehicle.aux_power_w / eng.omega_idle_rad_s))
    s = 0.9 * idle_fuel_w / (params.vehicle.aux_power_w + params.flywheel.spin_loss_at_max_w)
    result = ecms.solve(params, flat_cycle("still", 0.0, 60), 0.6, equivalence_factor=s)
    assert result.summary["status"] == "ok", result.summary["message"]
    assert result.summary["fuel_g"] == 0.0
    assert not result.timeseries["engine_on"].any()
    assert result.summary["soc_final"] < 0.6  # the flywheel carried aux and spin loss


@pytest.mark.parametrize("s", [2.0, 3.5])
def test_constant_speed_fuel_bounded_by_peak_efficiency(params, s):
    cycle = flat_cycle("cruise", 60 / 3.6, 200)
    result = ecms.solve(params, cycle, 0.6, equivalence_factor=s)
    assert result.summary["status"] == "ok", result.summary["message"]
    energy = result.summary["energy_mj"]
    needed = energy["rolling"] + energy["aero"] + energy["aux"] + energy["flywheel_delta"]
    assert energy["fuel"] * peak_engine_efficiency(params) >= needed


def test_fast_and_exact_methods_choose_the_same(params, udds):
    cycle = udds.head(240)
    fast = ecms.solve(params, cycle, 0.7, equivalence_factor=3.2, method="fast")
    exact = ecms.solve(params, cycle, 0.7, equivalence_factor=3.2, method="exact")
    for column in ("engine_on", "n_ratio", "tau_nm"):
        np.testing.assert_allclose(fast.timeseries[column].to_numpy(float),
                                   exact.timeseries[column].to_numpy(float), rtol=1e-9, atol=1e-9)
    assert fast.summary["fuel_g"] == pytest.approx(exact.summary["fuel_g"], rel=1e-9)


def test_unfollowable_cycle_is_reported_not_nan(params):
    # 0 -> 32 m/s in 4 s asks ~9 m/s^2 at up to 30 m/s: far beyond 119 kW; from an empty
    # flywheel only the engine can drive.
    time = np.arange(0.0, 8.0)
    speed = np.array([0.0, 0.0, 8.0, 16.0, 24.0, 32.0, 32.0, 32.0])
    cycle = DriveCycle("absurd", time, speed, np.zeros(time.size))
    result = ecms.solve(params, cycle, 0.05, equivalence_factor=3.0)
    summary = result.summary
    assert summary["status"] == "infeasible"
    assert "step" in summary["message"] and "t = " in summary["message"]
    assert math.isfinite(summary["fuel_g"])


@pytest.mark.parametrize("kwargs", [
    {"soc_initial": 1.5}, {"soc_initial": -0.1}, {"soc_tol": 0.0}, {"soc_tol": -1e-3},
    {"soc_tol": 0.5}, {"ratio_points": 1}, {"method": "newton"}, {"equivalence_factor": -1.0},
    {"bracket": (5.0, 2.0)}, {"soc_target": 2.0},
])
def test_bad_input_raises(params, kwargs):
    cycle = flat_cycle("still", 0.0, 5)
    args = {"soc_initial": 0.6, **kwargs}
    with pytest.raises(ValueError):
        ecms.solve(params, cycle, args.pop("soc_initial"), **args)


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_result_round_trip(tuned, tmp_path, suffix):
    result = tuned["HWFET"]
    path = result.save(tmp_path / f"hwfet{suffix}")
    back = Result.load(path)
    assert back.summary["fuel_g"] == pytest.approx(result.summary["fuel_g"])
    assert back.summary["equivalence_factor"] == pytest.approx(result.summary["equivalence_factor"])
    np.testing.assert_allclose(back.timeseries["fuel_rate_g_s"], result.timeseries["fuel_rate_g_s"])
    assert list(back.timeseries["mode_name"]) == list(result.timeseries["mode_name"])


def test_cli_run_json(capsys):
    code = main(["run", "--cycle", "UDDS", "--strategy", "ecms", "--json"])
    payload = json.loads(capsys.readouterr().out)
    assert code == 0
    for key in ("cycle", "strategy", "distance_km", "fuel_g", "fuel_economy_km_per_l",
                "soc_initial", "soc_final", "status", "wall_s"):
        assert key in payload
    assert set(JSON_KEYS) <= set(payload)
    assert payload["status"] == "ok" and payload["strategy"] == "ecms"
    assert payload["fuel_g"] > 0


def test_adaptive_ecms_stays_near_target(params, hwfet):
    from psfhv_opt.strategies import adaptive_ecms

    result = adaptive_ecms.solve(params, hwfet, 0.63)
    summary = result.summary
    assert summary["status"] == "ok", summary["message"]
    # Documented tolerance of the causal feedback (docs/ecms.md): 0.15 of SOC.
    assert abs(summary["soc_final_error"]) <= 0.15
    assert summary["equivalence_factor_min"] <= adaptive_ecms.DEFAULT_S0 \
        <= summary["equivalence_factor_max"]
    energy = summary["energy_mj"]
    assert abs(energy["closure_residual"]) < 5e-3 * energy["fuel"]


def test_adaptive_ecms_rejects_bad_gain(params):
    from psfhv_opt.strategies import adaptive_ecms

    with pytest.raises(ValueError, match="gain"):
        adaptive_ecms.solve(params, flat_cycle("still", 0.0, 5), 0.6, gain=-1.0)


def test_ratio_grid_reaches_close_to_engine_neutral(params):
    grid = ecms.ratio_grid(params, 81)
    n_en = params.design.k3 / params.design.k2
    above = grid[grid > n_en]
    assert above.min() - n_en < 0.05 * (params.design.n_max - params.design.n_min) / 80
    assert grid.min() >= params.design.n_min and grid.max() <= params.design.n_max
    with pytest.raises(ValueError, match="ratio_points"):
        ecms.ratio_grid(params, 1)


def test_table3_study_quick_mode(run_quick_study):
    import pandas as pd

    tmp_path = run_quick_study("table3")
    frame = pd.read_csv(tmp_path / "table3.csv")
    assert len(frame) == 4
    assert set(frame["loss_model"]) == {"throughput", "lumped"}
    assert set(frame["paper_km_per_l"]) == {19.8, 15.1}
    ok = frame["status"] == "ok"
    assert ok.any()
    assert (abs(frame.loc[ok, "soc_final_pct"] - frame.loc[ok, "soc_initial_pct"]) <= 0.1 + 1e-9).all()
    # The lumped model charges no recirculating power, so it can only use less fuel.
    by = frame.set_index(["loss_model", "cycle"])["fuel_economy_km_per_l"]
    for cycle in frame["cycle"].unique():
        assert by[("lumped", cycle)] > by[("throughput", cycle)]
    assert "paper" in (tmp_path / "table3.md").read_text()


def exact_pass_decisions(params, cycle, soc_initial, s):
    """A step-by-step ECMS pass at factor s on a 41-ratio grid, and its decisions."""
    demand = pt.cycle_demand(params, cycle)
    grid = ecms.ratio_grid(params, 41)
    chosen = ecms._run_pass(params, demand, soc_initial, s, grid, "exact",
                            {"linearisations": 0, "exact_blocks": 0})
    assert chosen.ok
    engine_on, n_ratio, regen = ecms._decode(grid, chosen.choice)
    return demand, chosen, engine_on, np.nan_to_num(n_ratio, nan=1.0), regen


def step_loop_soc(params, demand, soc_initial, engine_on, n_ratio, regen):
    """The reference replay: SOC [-] step by step through powertrain.evaluate, up to the
    first infeasible step (or SOC outside [0, 1]); returns (soc list, that step or None)."""
    soc = [soc_initial]
    for k in range(demand.n_steps):
        out = pt.evaluate(params, demand.at(k), soc[-1], engine_on[k], n_ratio[k], regen[k])
        if not bool(out["feasible"]) or not -1e-9 <= soc[-1] <= 1 + 1e-9:
            return soc, k
        soc.append(soc[-1] + float(out["soc_rate_per_s"]) * float(demand.dt_s[k]))
    return soc, None


def test_vectorised_replay_matches_step_by_step(params, udds):
    from psfhv_opt import simulation

    cycle = udds.head(200)
    _, chosen, engine_on, n_ratio, regen = exact_pass_decisions(params, cycle, 0.7, 3.2)
    loop = simulation.simulate(params, cycle, 0.7, engine_on, n_ratio, regen)
    fast = simulation.simulate(params, cycle, 0.7, engine_on, n_ratio, regen,
                               soc_trajectory=chosen.soc)
    assert loop.summary["status"] == fast.summary["status"] == "ok"
    for column in ("soc", "soc_end", "fuel_rate_g_s", "pwr_fw_w", "pwr_brake_w", "n_ratio"):
        np.testing.assert_allclose(fast.timeseries[column], loop.timeseries[column],
                                   rtol=1e-9, atol=1e-6)
    # A trajectory the decisions do not reproduce falls back to the loop: same answer.
    wrong = simulation.simulate(params, cycle, 0.7, engine_on, n_ratio, regen,
                                soc_trajectory=chosen.soc + 0.01)
    assert wrong.summary["fuel_g"] == pytest.approx(loop.summary["fuel_g"], rel=1e-12)


def test_newton_replay_matches_the_step_loop(params, udds):
    demand, chosen, engine_on, n_ratio, regen = exact_pass_decisions(params, udds.head(300),
                                                                     0.7, 3.2)
    regen = regen.copy()
    regen[np.flatnonzero(~engine_on)[::3]] = 0.4  # decisions no pass made: a new trajectory
    soc, stop = step_loop_soc(params, demand, 0.7, engine_on, n_ratio, regen)
    assert stop is None
    newton, ok = ecms._replay_soc(params, demand, 0, 0.7, engine_on, n_ratio, regen)
    assert ok
    np.testing.assert_allclose(newton, soc, rtol=0, atol=1e-11)
    assert np.max(np.abs(newton - chosen.soc)) > 1e-4  # the guess really was wrong


def test_regen_trim_lands_the_final_soc(params, hwfet):
    """HWFET from 63 %: no s lands within 0.1 %-points; the trim of the last braking
    steps does, and costs no fuel beyond the untrimmed pass (energy goes to the brakes)."""
    result = ecms.solve(params, hwfet, 0.63)
    summary = result.summary
    assert summary["status"] == "ok", summary["message"]
    assert summary["regen_trim_steps"] > 0
    assert summary["soc_final_untrimmed"] - 0.63 > 1e-3
    assert abs(summary["soc_final"] - 0.63) <= 1e-3
    untrimmed = ecms.solve(params, hwfet, 0.63,
                           equivalence_factor=summary["equivalence_factor"])
    assert untrimmed.summary["soc_final"] == pytest.approx(summary["soc_final_untrimmed"],
                                                           abs=1e-9)
    assert summary["fuel_g"] == pytest.approx(untrimmed.summary["fuel_g"], rel=1e-9)
    assert summary["energy_mj"]["brake_heat"] > untrimmed.summary["energy_mj"]["brake_heat"]


def test_ecms_ratio_grid_study_quick_mode(run_quick_study):
    import pandas as pd

    tmp_path = run_quick_study("ecms_ratio_grid")
    frame = pd.read_csv(tmp_path / "ratio_grid.csv")
    assert list(frame["ratio_points"]) == [21, 41]
    # More uniform points, more engine-on candidates (the 16 near N_en come with every grid).
    assert frame["candidates_engine_on"].is_monotonic_increasing
    assert (frame["candidates_engine_on"] >= frame["ratio_points"]).all()
    assert frame["fixed_s_fuel_soc_corrected_vs_finest_pct"].iloc[-1] == 0.0
    assert (frame["tuned_status"] == "ok").all()
    assert ((frame["tuned_soc_final"] - 0.6).abs() <= 1e-3 + 1e-12).all()
    assert (tmp_path / "ratio_grid.png").stat().st_size > 10_000


def test_newton_replay_stops_where_the_step_loop_does(params, udds):
    """With the regeneration cut so deep that a later fixed decision no longer fits the
    slower flywheel, the vectorised replay reports the same first infeasible step and the
    same SOC up to it as the step loop."""
    demand, chosen, engine_on, n_ratio, regen = exact_pass_decisions(params, udds.head(400),
                                                                     0.35, 3.0)
    regen = np.where(np.asarray(demand.torque_c3_nm) < 0, 0.0, regen)  # no regeneration at all
    soc, stop = step_loop_soc(params, demand, 0.35, engine_on, n_ratio, regen)
    assert stop is not None, "the test needs a cut that turns infeasible"
    newton, ok = ecms._replay_soc(params, demand, 0, 0.35, engine_on, n_ratio, regen,
                                  guess=chosen.soc)
    assert not ok
    assert newton.size == len(soc)
    np.testing.assert_allclose(newton, soc, rtol=0, atol=1e-11)
