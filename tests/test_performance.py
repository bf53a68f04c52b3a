"""Performance analyses: torque map, top speed, gradeability, full-throttle acceleration."""

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from psfhv_opt import kinematics, performance
from psfhv_opt.cli import main
from psfhv_opt.components import engine as engine_model
from psfhv_opt.params import GRAVITY_M_S2

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def lumped_flat(params):
    """Paper-style lumped losses with a ratio-independent CVT efficiency."""
    return dataclasses.replace(params, transmission=dataclasses.replace(
        params.transmission, loss_model="lumped", cvt_efficiency_log_curvature=0.0))


@pytest.fixture(scope="module")
def runs_to_100(params):
    return {soc: performance.acceleration_run(params, soc, speed_final_kmh=101.0, dt_s=0.01)
            for soc in (0.0, 0.25, 0.5, 0.75, 1.0)}


@pytest.fixture(scope="module")
def run_half(params):
    return performance.acceleration_run(params, 0.5, speed_final_kmh=160.0, dt_s=0.01)


def test_solve_eq12_external_flywheel_torque_satisfies_the_rows():
    k1, k2, k3 = 0.37, 0.66, 0.33
    f1, f2, f3 = kinematics.lever_coefficients(k1, k2, k3, 0.7)
    lam = kinematics.lambda_coefficient(k1, k2, 800.0, 300.0)
    dw2, dwe, dw3, tau = kinematics.solve_eq12(f1, f2, f3, 1.91, 0.18, 33.8, 150.0, 80.0, lam, 0.5,
                                               torque_fw_nm=-3.0)
    matrix = kinematics.eq12_matrix(f1, f2, f3, 1.91, 0.18, 33.8)
    np.testing.assert_allclose(matrix @ np.array([dw2, dwe, dw3, tau]),
                               [-3.0, 150.0, -80.0, lam * 0.5], rtol=1e-9, atol=1e-9)


# --- torque map -----------------------------------------------------------------------------

def test_torque_map_at_zero_soc_is_engine_drive_within_engine_power(params):
    speeds = np.linspace(5.0, 60.0, 12)
    tmap = performance.max_output_torque(params, speeds, 0.0)
    assert set(np.unique(tmap["mode"])) <= {performance.MAP_MODES.index("engine_drive")}
    omega_wheel = speeds / params.vehicle.wheel_radius_m
    omega = np.linspace(params.engine.omega_idle_rad_s, params.engine.omega_max_rad_s, 2000)
    pwr_max_w = float(np.max(engine_model.wot_torque_nm(params.engine, omega) * omega))
    assert np.all(tmap["torque_wheel_max_nm"] * omega_wheel <= pwr_max_w)
    assert np.all(tmap["torque_wheel_max_nm"] > 0)


def test_flywheel_raises_the_low_speed_torque_and_soc_orders_it(params):
    speeds = np.array([5.0, 15.0])
    low = performance.max_output_torque(params, speeds, 0.0)["torque_wheel_max_nm"]
    mid = performance.max_output_torque(params, speeds, 0.5)["torque_wheel_max_nm"]
    full = performance.max_output_torque(params, speeds, 1.0)
    assert np.all(mid > low) and np.all(full["torque_wheel_max_nm"] > mid)
    assert np.all(full["mode"] == performance.MAP_MODES.index("flywheel_drive"))


def test_flywheel_drive_is_impossible_once_the_flywheel_is_too_slow(params):
    # flywheel drive needs f1(N_min) w_c2 >= f3 w_c3; at SOC 0.05 and 150 km/h it is not met
    tmap = performance.max_output_torque(params, np.array([150 / 3.6]), 0.05)
    assert tmap["torque_wheel_flywheel_drive_nm"][0] == 0.0
    assert tmap["mode"][0] != performance.MAP_MODES.index("flywheel_drive")


def test_torque_map_rejects_bad_input(params):
    with pytest.raises(ValueError, match="soc"):
        performance.max_output_torque(params, 10.0, 1.5)
    with pytest.raises(ValueError, match="speed_mps"):
        performance.max_output_torque(params, -1.0, 0.5)
    with pytest.raises(ValueError, match="n_points"):
        performance.max_output_torque(params, 10.0, 0.5, n_points=2)


# --- top speed and gradeability -------------------------------------------------------------

def test_top_speed_matches_an_independent_power_balance(lumped_flat):
    p = lumped_flat
    top = performance.top_speed(p)["top_speed_kmh"] / 3.6
    omega = np.linspace(p.engine.omega_idle_rad_s, p.engine.omega_max_rad_s, 20001)
    pwr_max_w = float(np.max(engine_model.wot_torque_nm(p.engine, omega) * omega))
    # lumped loss (1 - eta) P_out on top of P_out: P_out = (P_engine - aux) / (2 - eta)
    eta = p.transmission.pgs_efficiency * p.transmission.cvt_efficiency_peak
    pwr_wheel_w = (pwr_max_w - p.vehicle.aux_power_w) / (2.0 - eta) * p.vehicle.final_drive_efficiency
    v = p.vehicle
    a3 = 0.5 * v.air_density_kg_m3 * v.drag_coefficient * v.frontal_area_m2
    a1 = v.rolling_coefficient * v.mass_kg * GRAVITY_M_S2
    roots = np.roots([a3, 0.0, a1, -pwr_wheel_w])
    v_balance = float(max(r.real for r in roots if abs(r.imag) < 1e-9))
    assert top == pytest.approx(v_balance, rel=2e-3)


def test_default_top_speed_is_power_limited_and_plausible(params):
    top = performance.top_speed(params)
    assert 150.0 < top["top_speed_kmh"] < 300.0
    assert top["pwr_wheel_kw"] < params.engine.power_max_w / 1e3
    assert top["speed_e_rpm"] <= params.engine.speed_max_rpm


def test_gradeability_load_equals_available_torque(params):
    grade = performance.gradeability(params, 15.0)
    speed = 15.0 / 3.6
    load = performance.load_torque_wheel_nm(params, speed, grade["steady_pct"])
    assert float(load) == pytest.approx(grade["torque_wheel_steady_nm"], rel=1e-6)
    # adhesion: mu_a f M g cos = M g (sin + mu_r cos) + aero, so tan(theta) < mu_a f - mu_r
    t = performance.Traction()
    upper = 100 * (t.adhesion_coefficient * t.driven_axle_load_fraction
                   - params.vehicle.rolling_coefficient)
    assert 0.0 < grade["adhesion_pct"] < upper
    assert grade["with_flywheel_pct"] >= grade["steady_pct"]


def test_gradeability_is_unbounded_with_lumped_losses(lumped_flat):
    # the lumped model has no recirculation loss, and f2 -> 0 at N_en multiplies torque freely
    assert math.isinf(performance.gradeability(lumped_flat, 15.0)["steady_pct"])


def test_traction_rejects_bad_values():
    with pytest.raises(ValueError, match="adhesion_coefficient"):
        performance.Traction(adhesion_coefficient=0.0)


# --- acceleration ---------------------------------------------------------------------------

def test_zero_soc_run_never_uses_flywheel_power(runs_to_100):
    frame = runs_to_100[0.0].timeseries
    assert np.all(frame["pwr_fw_w"] == 0.0)
    assert np.all(frame["omega_c2_rad_s"] == 0.0)
    assert set(frame["phase"]) == {"engine_only"}
    assert runs_to_100[0.0].summary["flywheel_energy_used_kj"] == 0.0


def test_higher_initial_soc_is_never_slower(runs_to_100):
    times = [runs_to_100[soc].summary["t_0_100_s"] for soc in sorted(runs_to_100)]
    assert all(t is not None for t in times)
    assert all(later <= earlier for earlier, later in zip(times, times[1:]))
    assert times[-1] < times[0]


def test_run_starts_in_flywheel_drive_then_assist_then_engine(run_half):
    phases = run_half.timeseries["phase"].to_numpy()
    order = [phases[0]] + [b for a, b in zip(phases, phases[1:]) if a != b]
    assert order == ["flywheel_drive", "assist", "engine_only"]
    assert run_half.summary["status"] == "ok"
    assert run_half.summary["t_0_160_s"] > run_half.summary["t_0_100_s"]


def test_acceleration_run_conserves_energy(run_half):
    s = run_half.summary
    supplied = s["fuel_kj"] + s["starter_kj"] + s["flywheel_energy_used_kj"]
    assert abs(s["energy_residual_kj"]) <= 0.01 * supplied
    for key in ("engine_loss_kj", "transmission_loss_kj", "final_drive_loss_kj", "spin_loss_kj",
                "rolling_kj", "aero_kj"):
        assert s[key] >= 0.0
    mass = 1734.0
    assert s["vehicle_kinetic_kj"] == pytest.approx(0.5 * mass * (s["speed_end_kmh"] / 3.6) ** 2 / 1e3)


def test_run_respects_shift_rate_traction_and_kinematics(params, run_half):
    frame = run_half.timeseries
    d = params.design
    assert np.all(np.abs(frame["dn_per_s"]) <= d.dn_max_per_s + 1e-9)
    assert np.all(frame["n_ratio"].between(d.n_min - 1e-6, d.n_max + 1e-6))
    limit = performance.Traction().force_max_n(params)
    assert np.all(frame["force_wheel_n"] <= limit * (1 + 1e-6))
    assert np.all(frame["speed_e_rpm"] <= params.engine.speed_max_rpm + 1e-6)
    f1, f2, f3 = kinematics.lever_coefficients(d.k1, d.k2, d.k3, frame["n_ratio"].to_numpy())
    w3 = frame["speed_mps"].to_numpy() * d.k_fd / params.vehicle.wheel_radius_m
    residual = f3 * w3 - f1 * frame["omega_c2_rad_s"].to_numpy() - f2 * frame["omega_e_rad_s"].to_numpy()
    assert np.max(np.abs(residual)) < 0.01 * np.max(f3 * w3)


def test_acceleration_rejects_bad_input(params):
    with pytest.raises(ValueError, match="soc_initial"):
        performance.acceleration_run(params, -0.1)
    with pytest.raises(ValueError, match="dt_s"):
        performance.acceleration_run(params, 0.5, dt_s=1.0)


# --- CLI and study --------------------------------------------------------------------------

def test_cli_performance_json_has_the_keys(capsys):
    assert main(["performance", "--json", "--dt", "0.02"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["top_speed_kmh"] > 0
    assert report["gradeability_pct_at_15kmh"] > 0
    rows = report["acceleration"]
    assert [row["soc_initial"] for row in rows] == [0.0, 0.5, 1.0]
    for row in rows:
        assert set(row) >= {"soc_initial", "t_0_100_s", "t_0_160_s"}
        assert row["t_0_100_s"] < row["t_0_160_s"]


def test_cli_performance_bad_input_exits_2(capsys, tmp_path):
    assert main(["performance", "--dt", "5"]) == 2
    assert "dt_s" in capsys.readouterr().err
    assert main(["performance", "--design", str(tmp_path / "missing.toml")]) == 2


def test_study_quick_mode_writes_figures_and_table(tmp_path):
    out = tmp_path / "performance"
    proc = subprocess.run([sys.executable, str(ROOT / "studies" / "performance.py"), "--quick",
                           "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    for name in ("torque_map.png", "mode_map.png", "load_curves.png", "acceleration_traces.png",
                 "acceleration_times.png", "performance_table.csv"):
        assert (out / name).stat().st_size > 0


@pytest.mark.xfail(strict=True, reason=(
    "known limit (docs/performance.md): from 2-10 % SOC the flywheel launch ends before the "
    "engine can start at N_en, so 0-100 km/h is up to 0.19 s slower than from 0 %; the "
    "minimum-time OCP (studies/launch_ocp.py) keeps the exception, so it is a limit of the "
    "physics under Assumption 5 (engine start only at N_en), not of the policy"))
def test_higher_initial_soc_is_never_slower_at_low_soc(params):
    times = [performance.acceleration_run(params, soc, speed_final_kmh=100.0).summary["t_0_100_s"]
             for soc in (0.0, 0.05, 0.1, 0.15)]
    assert all(later <= earlier for earlier, later in zip(times, times[1:]))


def test_launch_rates_agree_on_numpy_and_casadi(params):
    import casadi as ca

    from psfhv_opt.backend import casadi_namespace

    state = {"flywheel_drive": (300.0, 0.0, 50.0, 0.7, 0.0, -0.3),
             "assist": (120.0, 400.0, 80.0, 0.55, 180.0, 0.1),
             "engine_only": (0.0, 600.0, 150.0, 0.6, 190.0, 0.02)}
    for phase, values in state.items():
        numeric = performance.launch_rates(params, phase, *values)
        x = ca.SX.sym("x", 6)
        symbolic = ca.Function("f", [x], [ca.vertcat(*performance.launch_rates(
            params, phase, *(x[i] for i in range(6)), xp=casadi_namespace()))])
        assert np.allclose(np.asarray(symbolic(values)).ravel(), numeric, rtol=1e-9, atol=1e-9)


def test_launch_ocp_quick_mode_beats_the_rule_and_keeps_the_low_soc_exception(tmp_path):
    """The minimum-time launch OCP (coarse grid): it is at least as fast as the rule-based
    run, its open-loop replay agrees and closes the energy balance, and SOC 10 % stays
    slower than SOC 0 % (the physics limit behind the xfail test above)."""
    import pandas as pd

    out = tmp_path / "launch_ocp"
    proc = subprocess.run([sys.executable, str(ROOT / "studies" / "launch_ocp.py"), "--quick",
                           "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    table = pd.read_csv(out / "launch_ocp.csv").set_index("soc_initial")
    assert (table["ocp_status"] == "ok").all()
    assert (table["t_0_100_ocp_s"] <= table["t_0_100_rule_s"] + 0.05).all()
    assert ((table["t_0_100_ocp_replay_s"] - table["t_0_100_ocp_s"]).abs() < 0.1).all()
    assert (table["energy_residual_rel"].abs() < 0.01).all()
    assert table.loc[0.1, "t_0_100_ocp_s"] > table.loc[0.0, "t_0_100_ocp_s"]
    assert (out / "launch_ocp.png").stat().st_size > 0
