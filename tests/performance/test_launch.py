"""The full-throttle acceleration run (Figs. 16-17) and the minimum-time launch study."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from psfhv_opt import kinematics, performance
from psfhv_opt import powertrain as pt

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def runs_to_100(params):
    return {
        soc: performance.acceleration_run(params, soc, speed_final_kmh=101.0, dt_s=0.01)
        for soc in (0.0, 0.25, 0.5, 0.75, 1.0)
    }


@pytest.fixture(scope="module")
def run_half(params):
    return performance.acceleration_run(params, 0.5, speed_final_kmh=160.0, dt_s=0.01)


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
    for key in (
        "engine_loss_kj",
        "transmission_loss_kj",
        "final_drive_loss_kj",
        "spin_loss_kj",
        "rolling_kj",
        "aero_kj",
    ):
        assert s[key] >= 0.0
    mass = 1734.0
    assert s["vehicle_kinetic_kj"] == pytest.approx(
        0.5 * mass * (s["speed_end_kmh"] / 3.6) ** 2 / 1e3
    )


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
    residual = (
        f3 * w3 - f1 * frame["omega_c2_rad_s"].to_numpy() - f2 * frame["omega_e_rad_s"].to_numpy()
    )
    assert np.max(np.abs(residual)) < 0.01 * np.max(f3 * w3)


def test_acceleration_rejects_bad_input(params):
    with pytest.raises(ValueError, match="soc_initial"):
        performance.acceleration_run(params, -0.1)
    with pytest.raises(ValueError, match="dt_s"):
        performance.acceleration_run(params, 0.5, dt_s=1.0)


@pytest.mark.xfail(
    strict=True,
    reason=(
        "known limit (docs/performance.md): from 2-10 % SOC the flywheel launch ends before the "
        "engine can start at N_en, so 0-100 km/h is up to 0.19 s slower than from 0 %; the "
        "minimum-time OCP (studies/launch_ocp.py) keeps the exception, so it is a limit of the "
        "physics under Assumption 5 (engine start only at N_en), not of the policy"
    ),
)
def test_higher_initial_soc_is_never_slower_at_low_soc(params):
    times = [
        performance.acceleration_run(params, soc, speed_final_kmh=100.0).summary["t_0_100_s"]
        for soc in (0.0, 0.05, 0.1, 0.15)
    ]
    assert all(later <= earlier for earlier, later in zip(times, times[1:]))


def test_launch_ocp_quick_mode_beats_the_rule_and_keeps_the_low_soc_exception(tmp_path):
    """The minimum-time launch OCP (coarse grid): it is at least as fast as the rule-based
    run, its open-loop replay agrees and closes the energy balance, and SOC 10 % stays
    slower than SOC 0 % (the physics limit behind the xfail test above)."""
    import pandas as pd

    out = tmp_path / "launch_ocp"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "studies" / "launch_ocp.py"), "--quick", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    table = pd.read_csv(out / "launch_ocp.csv").set_index("soc_initial")
    assert (table["ocp_status"] == "ok").all()
    assert (table["t_0_100_ocp_s"] <= table["t_0_100_rule_s"] + 0.05).all()
    assert ((table["t_0_100_ocp_replay_s"] - table["t_0_100_ocp_s"]).abs() < 0.1).all()
    assert (table["energy_residual_rel"].abs() < 0.01).all()
    assert table.loc[0.1, "t_0_100_ocp_s"] > table.loc[0.0, "t_0_100_ocp_s"]
    assert (out / "launch_ocp.png").stat().st_size > 0


def test_power_columns_are_the_shared_bookkeeping(params, run_half):
    """Each row's powers are powertrain.lever_powers at the row's state and ring torque,
    for the engine on or off as in its phase; the columns include POWER_KEYS."""
    frame = run_half.timeseries
    assert set(pt.POWER_KEYS) - {"pwr_brake_w"} <= set(frame.columns)
    for phase in performance.LAUNCH_PHASES:
        row = frame[frame["phase"] == phase].iloc[len(frame[frame["phase"] == phase]) // 2]
        w2, we, w3, n_ratio, tau = (
            float(row[k])
            for k in ("omega_c2_rad_s", "omega_e_rad_s", "omega_c3_rad_s", "n_ratio", "tau_nm")
        )
        state = pt.lever_state(params, w3, w2, n_ratio, omega_e_rad_s=we)
        want = pt.lever_powers(params, state, tau, w3, w2, engine_on=phase != "flywheel_drive")
        for key in (
            "pwr_fw_w",
            "pwr_loss_pgs_w",
            "pwr_loss_cvt_w",
            "pwr_aux_w",
            "pwr_c3_w",
            "pwr_loss_fd_w",
            "pwr_spin_w",
        ):
            assert float(row[key]) == pytest.approx(float(want[key]), rel=1e-12, abs=1e-9), key
        assert row["speed_mps"] == pytest.approx(float(pt.vehicle_speed_mps(params, w3)))
