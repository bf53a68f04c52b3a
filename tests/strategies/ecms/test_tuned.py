"""Tuned ECMS (the strategy ``ecms``): hand-checkable cycles, charge sustenance, energy
closure, failures, the CLI and the studies built on it."""

import json
import math

import numpy as np
import pytest

from psfhv_opt.cli import main
from psfhv_opt.components import engine as engine_model
from psfhv_opt.result import JSON_KEYS
from psfhv_opt.strategies import ecms


def peak_engine_efficiency(params):
    """Largest brake power / fuel power over the engine's whole operating map [-]."""
    eng = params.engine
    omega = np.linspace(eng.omega_idle_rad_s, eng.omega_max_rad_s, 300)[:, None]
    torque = np.linspace(0.01, 1.0, 300)[None, :] * engine_model.wot_torque_nm(eng, omega)
    return float(np.max(omega * torque / engine_model.fuel_power_w(eng, omega, torque)))


@pytest.mark.parametrize("name", ["UDDS", "HWFET"])
def test_tuned_ecms_is_charge_sustaining(tuned, name):
    summary = tuned[name].summary
    assert summary["status"] == "ok", summary["message"]
    assert abs(summary["soc_final"] - summary["soc_initial"]) <= summary["diagnostics"]["soc_tol"]
    assert abs(summary["soc_final_error"]) <= 1e-3
    assert summary["diagnostics"]["tuning_iterations"] >= 2
    assert 0.0 < summary["diagnostics"]["equivalence_factor"] < 100.0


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
    assert np.all(
        np.abs(np.diff(n_ratio)) <= params.design.dn_max_per_s * frame["dt_s"].to_numpy()[1:] + 1e-9
    )
    omega_e = frame["omega_e_rad_s"].to_numpy()[on]
    assert np.all(omega_e >= params.engine.omega_idle_rad_s - 1e-6)
    assert frame["soc_end"].between(0.0, 1.0).all()
    assert np.isfinite(frame["fuel_rate_g_s"]).all()


def test_standing_still_costs_no_fuel(params, flat_cycle):
    # An s below idle fuel power / (aux + full-speed spin loss) makes engine-off the cheaper
    # way to carry the auxiliaries at rest.
    eng = params.engine
    idle_fuel_w = float(
        engine_model.fuel_power_w(
            eng, eng.omega_idle_rad_s, params.vehicle.aux_power_w / eng.omega_idle_rad_s
        )
    )
    s = 0.9 * idle_fuel_w / (params.vehicle.aux_power_w + params.flywheel.spin_loss_at_max_w)
    result = ecms.solve(params, flat_cycle("still", 0.0, 60), 0.6, equivalence_factor=s)
    assert result.summary["status"] == "ok", result.summary["message"]
    assert result.summary["fuel_g"] == 0.0
    assert not result.timeseries["engine_on"].any()
    assert result.summary["soc_final"] < 0.6  # the flywheel carried aux and spin loss


@pytest.mark.parametrize("s", [2.0, 3.5])
def test_constant_speed_fuel_bounded_by_peak_efficiency(params, flat_cycle, s):
    cycle = flat_cycle("cruise", 60 / 3.6, 200)
    result = ecms.solve(params, cycle, 0.6, equivalence_factor=s)
    assert result.summary["status"] == "ok", result.summary["message"]
    energy = result.summary["energy_mj"]
    needed = energy["rolling"] + energy["aero"] + energy["aux"] + energy["flywheel_delta"]
    assert energy["fuel"] * peak_engine_efficiency(params) >= needed


def test_unfollowable_cycle_is_reported_not_nan(params, absurd_launch):
    # from an almost empty flywheel only the engine can drive, and it cannot follow
    result = ecms.solve(params, absurd_launch, 0.05, equivalence_factor=3.0)
    summary = result.summary
    assert summary["status"] == "infeasible"
    assert "step" in summary["message"] and "t = " in summary["message"]
    assert math.isfinite(summary["fuel_g"])


@pytest.mark.parametrize(
    "kwargs",
    [
        {"soc_initial": 1.5},
        {"soc_initial": -0.1},
        {"soc_tol": 0.0},
        {"soc_tol": -1e-3},
        {"soc_tol": 0.5},
        {"ratio_points": 1},
        {"method": "newton"},
        {"equivalence_factor": -1.0},
        {"bracket": (5.0, 2.0)},
        {"soc_target": 2.0},
        {"tuning": "parallel"},
    ],
)
def test_bad_input_raises(params, flat_cycle, kwargs):
    cycle = flat_cycle("still", 0.0, 5)
    args = {"soc_initial": 0.6, **kwargs}
    with pytest.raises(ValueError):
        ecms.solve(params, cycle, args.pop("soc_initial"), **args)


def test_cli_run_json(capsys):
    code = main(["run", "--cycle", "UDDS", "--strategy", "ecms", "--json"])
    payload = json.loads(capsys.readouterr().out)
    assert code == 0
    for key in (
        "cycle",
        "strategy",
        "distance_km",
        "fuel_g",
        "fuel_economy_km_per_l",
        "soc_initial",
        "soc_final",
        "status",
        "wall_s",
    ):
        assert key in payload
    assert set(JSON_KEYS) <= set(payload)
    assert payload["status"] == "ok" and payload["strategy"] == "ecms"
    assert payload["fuel_g"] > 0


def test_table3_study_quick_mode(run_quick_study):
    import pandas as pd

    tmp_path = run_quick_study("table3")
    frame = pd.read_csv(tmp_path / "table3.csv")
    assert len(frame) == 4
    assert set(frame["loss_model"]) == {"throughput", "lumped"}
    assert set(frame["paper_km_per_l"]) == {19.8, 15.1}
    ok = frame["status"] == "ok"
    assert ok.any()
    assert (
        abs(frame.loc[ok, "soc_final_pct"] - frame.loc[ok, "soc_initial_pct"]) <= 0.1 + 1e-9
    ).all()
    # The lumped model charges no recirculating power, so it can only use less fuel.
    by = frame.set_index(["loss_model", "cycle"])["fuel_economy_km_per_l"]
    for cycle in frame["cycle"].unique():
        assert by[("lumped", cycle)] > by[("throughput", cycle)]
    assert "paper" in (tmp_path / "table3.md").read_text()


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
