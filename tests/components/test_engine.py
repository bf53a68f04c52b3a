"""The engine model: the WOT curve through Table 2's anchors, a physical fuel map, map CSV files."""

import numpy as np
import pytest

from psfhv_opt.components import engine
from psfhv_opt.params import RPM_TO_RAD_S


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
    assert engine.fuel_rate_g_s(
        eng, fuel, w[0], engine.motoring_torque_nm(eng, w[0])
    ) == pytest.approx(np.zeros_like(w[0]), abs=1e-12)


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
    np.testing.assert_allclose(table.fuel_power_w(w, t), engine.fuel_power_w(eng, w, t), rtol=1e-9)
    # between nodes it stays within a few percent of the smooth model
    wm, tm = 2750 * RPM_TO_RAD_S, 95.0
    assert float(table.fuel_power_w(wm, tm)) == pytest.approx(
        float(engine.fuel_power_w(eng, wm, tm)), rel=0.03
    )
    import dataclasses

    mapped = dataclasses.replace(eng, fuel_map_csv=str(path))
    assert float(engine.fuel_power_w(mapped, wm, tm)) == pytest.approx(
        float(table.fuel_power_w(wm, tm))
    )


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
