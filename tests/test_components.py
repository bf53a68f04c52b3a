"""Engine, CVT, flywheel and road-load component models."""

import math

import numpy as np
import pytest

from psfhv_opt.components import engine, flywheel, road_load, transmission
from psfhv_opt.params import GRAVITY_M_S2, RPM_TO_RAD_S, Vehicle


def test_wot_curve_hits_the_table_2_anchors(params):
    eng = params.engine
    omega = np.linspace(eng.omega_idle_rad_s, eng.omega_max_rad_s, 5001)
    torque = engine.wot_torque_nm(eng, omega)
    power = torque * omega
    assert torque.max() == pytest.approx(201.0, rel=1e-4)
    assert omega[torque.argmax()] / RPM_TO_RAD_S == pytest.approx(5500, abs=2)
    assert power.max() == pytest.approx(119e3, rel=1e-4)
    assert omega[power.argmax()] / RPM_TO_RAD_S == pytest.approx(6000, abs=2)
    assert np.all(torque > 0)
    assert engine.wot_torque_nm(eng, eng.omega_idle_rad_s) == pytest.approx(eng.torque_low_end_nm)


def test_fuel_map_is_physical(params):
    eng, fuel = params.engine, params.fuel
    omega = np.linspace(eng.omega_idle_rad_s, eng.omega_max_rad_s, 120)
    w, t = np.meshgrid(omega, np.linspace(-30, 201, 150))
    wot = engine.wot_torque_nm(eng, w)
    inside = (t <= wot) & (t >= engine.motoring_torque_nm(eng, w))
    rate = engine.fuel_rate_g_s(eng, fuel, w, t)
    assert np.all(rate[inside] >= 0)
    # fuel rises with torque at every speed (monotone Willans line)
    r = np.where(inside, rate, np.nan)
    assert np.all(np.nan_to_num(np.diff(r, axis=0), nan=1.0) > 0)
    # brake efficiency never exceeds the indicated efficiency cap (first law)
    with np.errstate(invalid="ignore", divide="ignore"):
        eff = np.where(inside & (t > 0), t * w / engine.fuel_power_w(eng, w, t), 0)
    assert np.nanmax(eff) < eng.indicated_efficiency_max
    # the minimum BSFC is that of a 2 L-class SI engine
    bsfc = np.where(inside & (t > 5), engine.bsfc_g_kwh(eng, fuel, w, t), np.nan)
    assert 230 <= np.nanmin(bsfc) <= 260
    # motoring at fuel cut costs nothing
    assert engine.fuel_rate_g_s(eng, fuel, w[0], engine.motoring_torque_nm(eng, w[0])) == \
        pytest.approx(np.zeros_like(w[0]), abs=1e-12)


def test_fuel_map_csv_round_trip(tmp_path, params):
    eng, fuel = params.engine, params.fuel
    rpm = np.linspace(1000, 6500, 12)
    nm = np.linspace(-20, 200, 12)
    rows = ["speed_rpm,torque_nm,fuel_g_s"]
    for s in rpm:
        for t in nm:
            rows.append(f"{s},{t},{float(engine.fuel_rate_g_s(eng, fuel, s * RPM_TO_RAD_S, t))}")
    path = tmp_path / "map.csv"
    path.write_text("\n".join(rows))
    table = engine.load_fuel_map_csv(str(path))
    # bilinear on the grid nodes reproduces the map exactly
    w, t = np.meshgrid(rpm * RPM_TO_RAD_S, nm, indexing="ij")
    np.testing.assert_allclose(table.fuel_power_w(w, t), engine.fuel_power_w(eng, w, t),
                               rtol=1e-9)
    # between nodes it stays within a few percent of the smooth model
    wm, tm = 2750 * RPM_TO_RAD_S, 95.0
    assert float(table.fuel_power_w(wm, tm)) == pytest.approx(
        float(engine.fuel_power_w(eng, wm, tm)), rel=0.03)
    import dataclasses
    mapped = dataclasses.replace(eng, fuel_map_csv=str(path))
    assert float(engine.fuel_power_w(mapped, wm, tm)) == pytest.approx(
        float(table.fuel_power_w(wm, tm)))


def test_fuel_map_csv_errors(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("speed_rpm,torque_nm\n1000,10\n")
    with pytest.raises(ValueError, match="fuel_g_s"):
        engine.load_fuel_map_csv(str(path))
    path.write_text("speed_rpm,torque_nm,fuel_g_s\n1000,10,0.1\n2000,10,0.2\n1000,20,0.3\n")
    with pytest.raises(ValueError, match="grid"):
        engine.load_fuel_map_csv(str(path))
    with pytest.raises(ValueError, match="does not exist"):
        engine.load_fuel_map_csv(str(tmp_path / "nope.csv"))


def test_cvt_efficiency_peaks_at_unity_ratio(params):
    N = np.linspace(0.5, 2.5, 201)
    eta = transmission.cvt_efficiency(params.transmission, N)
    assert N[eta.argmax()] == pytest.approx(1.0, abs=0.01)
    assert np.all((eta > 0.85) & (eta <= params.transmission.cvt_efficiency_peak))


def test_flywheel_state_conversions_are_consistent(params):
    fw = params.flywheel
    soc = np.linspace(0, 1, 11)
    omega = flywheel.omega_fw_rad_s_from_soc(fw, soc)
    np.testing.assert_allclose(flywheel.soc_from_omega_fw_rad_s(fw, omega), soc, atol=1e-15)
    energy = flywheel.energy_j_from_soc(fw, soc)
    np.testing.assert_allclose(energy, 0.5 * fw.inertia_kg_m2 * omega ** 2, rtol=1e-12)
    np.testing.assert_allclose(flywheel.soc_from_energy_j(fw, energy), soc, atol=1e-15)
    loss = flywheel.spin_loss_w(fw, omega)
    assert loss[0] == 0 and loss[-1] == pytest.approx(fw.spin_loss_at_max_w)
    assert np.all(np.diff(loss) > 0)


def test_spin_loss_curve_from_csv(tmp_path):
    import dataclasses
    from psfhv_opt.params import Flywheel
    path = tmp_path / "spin.csv"
    path.write_text("speed_rpm,spin_loss_w\n0,0\n30000,200\n60000,900\n")
    fw = Flywheel(spin_loss_csv=str(path))
    assert float(flywheel.spin_loss_w(fw, 45000 * RPM_TO_RAD_S)) == pytest.approx(550.0)
    with pytest.raises(ValueError, match="does not exist"):
        flywheel.spin_loss_w(dataclasses.replace(fw, spin_loss_csv=str(tmp_path / "x.csv")), 1.0)


def test_road_load_against_a_hand_calculation():
    vehicle = Vehicle(mass_kg=1500.0, drag_coefficient=0.3, frontal_area_m2=2.0,
                      rolling_coefficient=0.01, air_density_kg_m3=1.2)
    v, a, grade_pct = 20.0, 0.5, 5.0
    theta = math.atan(0.05)
    expected = (1500 * 0.5 + 0.01 * 1500 * GRAVITY_M_S2 * math.cos(theta)
                + 0.5 * 1.2 * 0.3 * 2.0 * 400 + 1500 * GRAVITY_M_S2 * math.sin(theta))
    force = road_load.tractive_force_n(vehicle, v, a, road_load.grade_angle_rad(grade_pct))
    assert float(force) == pytest.approx(expected, rel=1e-12)
    # at rest on the level there is no rolling resistance and no drag
    assert float(road_load.tractive_force_n(vehicle, 0.0, 0.0, 0.0)) == 0.0
