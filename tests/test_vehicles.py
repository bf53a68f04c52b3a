"""Comparison vehicles: energy balance, gear choice, DP vs ECMS, acceleration, CLI."""

import json

import numpy as np
import pytest

from psfhv_opt.cli import main
from psfhv_opt.vehicles import VEHICLES, make_vehicle
from psfhv_opt.vehicles import electric_machine as em
from psfhv_opt.vehicles.acceleration import acceleration_run
from psfhv_opt.vehicles.battery import Battery, evaluate_battery
from psfhv_opt.vehicles.common import LOSS_KEYS, wheel_demand
from psfhv_opt.vehicles.compare import ROW_KEYS
from psfhv_opt.vehicles.control import run

STRATEGY = {"conventional": "optimal-gear", "parallel_hev": "dp", "power_split_hev": "dp"}


@pytest.fixture(scope="module")
def udds_head(udds):
    return udds.head(300.0)


@pytest.mark.parametrize("name", sorted(VEHICLES))
def test_candidate_power_balance_closes(name, udds_head):
    car = make_vehicle(name)
    demand = wheel_demand(car.vehicle, udds_head)
    table = car.candidates(demand)
    feasible = np.asarray(table["feasible"])
    supplied = np.asarray(table["pwr_fuel_w"]) + np.asarray(table["pwr_batt_chem_w"])
    used = sum(np.asarray(table[k]) for k in LOSS_KEYS) + demand.pwr_wheel_w[:, None]
    scale = np.abs(supplied) + np.abs(demand.pwr_wheel_w[:, None]) + 1.0
    assert feasible.any(axis=1).all(), "every step needs at least one feasible candidate"
    assert np.max(np.abs(supplied - used)[feasible] / scale[feasible]) < 1e-9
    # losses and brake heat are sinks, never sources
    for key in LOSS_KEYS:
        assert np.min(np.asarray(table[key])[feasible]) >= -1e-6, key


@pytest.mark.parametrize("name", sorted(VEHICLES))
def test_run_energy_balance_within_half_percent(name, udds_head):
    result = run(make_vehicle(name), udds_head, STRATEGY[name])
    assert result.ok, result.summary["message"]
    energy = result.summary["energy_mj"]
    assert abs(energy["closure_residual"]) <= 0.005 * energy["fuel"]
    # with constant OCV the stored-energy change equals minus the chemical energy drawn
    assert energy["battery_delta"] == pytest.approx(-energy["battery_chemical"], abs=1e-9)


def test_optimal_gear_no_worse_than_fixed_shift(udds, hwfet):
    car = make_vehicle("conventional")
    for cycle in (udds, hwfet):
        best = run(car, cycle, "optimal-gear").summary
        fixed = run(car, cycle, "fixed-shift").summary
        assert best["status"] == fixed["status"] == "ok"
        assert best["fuel_g"] <= fixed["fuel_g"] + 1e-9


@pytest.mark.parametrize("name", ["parallel_hev", "power_split_hev"])
def test_dp_no_worse_than_ecms_and_both_charge_sustaining(name, udds_head):
    car = make_vehicle(name)
    ecms = run(car, udds_head, "ecms").summary
    dp = run(
        car,
        udds_head,
        "dp",
        soc_grid=201,
        soc_correction_factor=ecms["diagnostics"]["equivalence_factor"],
    ).summary
    assert dp["status"] == "ok", dp["message"]
    assert abs(dp["soc_final"] - dp["soc_initial"]) <= 1e-3 + 1e-9
    # ECMS on discrete candidates jumps in final SOC; accept a miss of 1 % of the window
    assert abs(ecms["soc_final"] - ecms["soc_initial"]) <= 0.01 * 0.4
    # grid tolerance: SOC interpolation on 201 nodes; 1 % of the fuel, SOC-corrected
    assert dp["fuel_g_soc_corrected"] <= ecms["fuel_g_soc_corrected"] * 1.01


def test_hybrids_use_less_fuel_than_conventional(udds_head):
    conv = run(make_vehicle("conventional"), udds_head, "optimal-gear").summary
    for name in ("parallel_hev", "power_split_hev"):
        hev = run(make_vehicle(name), udds_head, "dp", soc_grid=101).summary
        # regenerative braking and engine-off driving must pay on a stop-and-go cycle
        assert hev["fuel_g_soc_corrected"] < conv["fuel_g"]


def test_masses_follow_appendix_b():
    conv, par, ps = (make_vehicle(n) for n in ("conventional", "parallel_hev", "power_split_hev"))
    assert conv.mass_kg == 1221 + 331 + 114
    assert par.mass_kg == conv.mass_kg + 60 + 210
    assert ps.mass_kg == 1221 + 331 + 57 + 33 + 138


def test_battery_and_machine_losses_are_positive_both_ways():
    battery = Battery()
    out = evaluate_battery(battery, np.array([-40e3, 0.0, 40e3]))
    assert out["feasible"].all()
    assert np.all(out["pwr_loss_battery_w"] >= 0)
    assert out["pwr_batt_chem_w"][2] > 40e3 and -40e3 < out["pwr_batt_chem_w"][0] < 0
    assert not evaluate_battery(battery, 60e3)["feasible"]
    machine = make_vehicle("parallel_hev").motor
    w = 300.0
    t = float(em.torque_max_nm(machine, w))
    assert t * w == pytest.approx(machine.power_max_w)
    assert em.electrical_power_w(machine, w, t) > t * w
    assert 0 > em.electrical_power_w(machine, w, -t) > -t * w


def test_acceleration_hybrid_assist_beats_conventional():
    conv = acceleration_run(make_vehicle("conventional"), dt_s=0.1)
    par = acceleration_run(make_vehicle("parallel_hev"), dt_s=0.1)
    assert conv["t_0_100_s"] is not None and par["t_0_100_s"] is not None
    # 49 kW of motor on the same gearbox outweighs 270 kg of motor and battery
    assert par["t_0_100_s"] < conv["t_0_100_s"]
    # a 119 kW car cannot beat the tyre-limited time 100 km/h / (0.54 g)
    assert conv["t_0_100_s"] > 100 / 3.6 / (0.54 * 9.80665)


def test_bad_input_names_the_parameter(udds_head):
    with pytest.raises(ValueError, match="strategy"):
        run(make_vehicle("conventional"), udds_head, "dp")
    with pytest.raises(ValueError, match="soc_initial"):
        run(make_vehicle("parallel_hev"), udds_head, "ecms", soc_initial=0.95)
    with pytest.raises(ValueError, match="vehicle"):
        make_vehicle("truck")


def test_cli_compare_vehicles_json(capsys, tmp_path):
    code = main(["compare-vehicles", "--json", "--quick", "--plot", str(tmp_path)])
    rows = json.loads(capsys.readouterr().out)
    # exit 1 exactly when a run is not ok (the quick mode's coarse grids miss some windows)
    statuses = [v for row in rows for k, v in row.items() if k.endswith("_status")]
    assert statuses and code == (0 if all(s == "ok" for s in statuses) else 1)
    assert [r["vehicle"] for r in rows] == [
        "conventional",
        "parallel_hev",
        "power_split_hev",
        "psfhv",
    ]
    for row in rows:
        assert set(ROW_KEYS) <= set(row)
        assert row["udds_km_per_l"] > 0 and row["hwfet_km_per_l"] > 0
        assert row["t_0_100_s"] > 0 and row["t_60_120_s"] > 0
        assert set(row["losses_mj"]) == {"udds", "hwfet"}
    assert (tmp_path / "compare_vehicles_radar.png").stat().st_size > 0
    assert (tmp_path / "compare_vehicles_losses.png").stat().st_size > 0


def _load_study(name):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "studies" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_study_compare_vehicles_quick(tmp_path, capsys):
    import pandas as pd

    assert _load_study("compare_vehicles").main(["--quick", "--out", str(tmp_path)]) == 0
    table = pd.read_csv(tmp_path / "compare_vehicles.csv")
    assert list(table["vehicle"]) == ["conventional", "parallel_hev", "power_split_hev", "psfhv"]
    assert (table["udds_km_per_l_vs_conventional"].iloc[0]) == pytest.approx(1.0)
    assert (tmp_path / "compare_vehicles_radar.png").is_file()


def test_fastsim_study_skips_cleanly_without_fastsim(tmp_path, capsys):
    pytest.importorskip("pandas")
    try:
        import fastsim  # noqa: F401

        pytest.skip("fastsim is installed; the skip path is not exercised")
    except ImportError:
        pass
    assert _load_study("fastsim_crosscheck").main(["--out", str(tmp_path)]) == 0
    assert "fastsim is not installed" in capsys.readouterr().out
