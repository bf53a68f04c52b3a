"""The numbers that describe one design: its parameters, mode points, full-hybrid verdict
and derived quantities (what ``psfhv-opt info`` reports)."""

from __future__ import annotations

import numpy as np

from psfhv_opt import kinematics
from psfhv_opt.components import engine as engine_model
from psfhv_opt.params import PSFHV, RPM_TO_RAD_S

__all__ = ["design_info"]


def design_info(params: PSFHV) -> dict:
    """The design, its mode points N_en = k3/k2 and N_fn = k3/k1 [-], the full-hybrid
    verdict and derived numbers: flywheel E_max [kJ, kWh], reflected inertias [kg m^2],
    engine peak power [kW] and torque [N m], minimum BSFC [g/kWh] and where it lies
    [rpm, N m]. Units are in the keys."""
    d = params.design
    n_en, n_fn = kinematics.mode_points(d.k1, d.k2, d.k3)
    ok, reason = kinematics.design_feasibility(d)
    omega = np.linspace(params.engine.omega_idle_rad_s, params.engine.omega_max_rad_s, 400)
    wot = engine_model.wot_torque_nm(params.engine, omega)
    torque = np.linspace(5.0, wot.max(), 300)
    grid_w, grid_t = np.meshgrid(omega, torque)
    bsfc = engine_model.bsfc_g_kwh(params.engine, params.fuel, grid_w, grid_t)
    bsfc[grid_t > engine_model.wot_torque_nm(params.engine, grid_w)] = np.nan
    best = np.nanargmin(bsfc)
    return {
        "design": {
            "k1": d.k1,
            "k2": d.k2,
            "k3": d.k3,
            "k_fd": d.k_fd,
            "k_fw": d.k_fw,
            "n_min": d.n_min,
            "n_max": d.n_max,
            "dn_max_per_s": d.dn_max_per_s,
        },
        "mode_points": {"n_engine_neutral": n_en, "n_flywheel_neutral": n_fn},
        "feasible": ok,
        "feasibility_reason": reason,
        "derived": {
            "flywheel_energy_max_kj": params.flywheel.energy_max_j / 1e3,
            "flywheel_energy_max_kwh": params.flywheel.energy_max_j / 3.6e6,
            "inertia_flywheel_at_carrier2_kg_m2": params.inertia_fw_carrier_kg_m2,
            "inertia_vehicle_at_carrier3_kg_m2": params.inertia_vehicle_carrier_kg_m2,
            "speed_carrier2_max_rpm": params.flywheel.speed_max_rpm / d.k_fw,
            "engine_power_max_kw": float(np.max(wot * omega) / 1e3),
            "engine_torque_max_nm": float(wot.max()),
            "engine_bsfc_min_g_kwh": float(bsfc.flat[best]),
            "engine_bsfc_min_at_rpm": float(grid_w.flat[best] / RPM_TO_RAD_S),
            "engine_bsfc_min_at_nm": float(grid_t.flat[best]),
            "vehicle_mass_kg": params.vehicle.mass_kg,
        },
    }
