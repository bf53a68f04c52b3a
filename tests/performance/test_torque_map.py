"""The torque map (Eqs. 22-27), the road load and the steady wheel torque."""

import numpy as np
import pytest

from psfhv_opt import performance
from psfhv_opt.components import engine as engine_model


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
