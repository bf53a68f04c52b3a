"""Engine off (w_e = 0): N follows from f1(N) w_c2 = f3 w_c3; the flywheel supplies all."""

from __future__ import annotations

import numpy as np

from psfhv_opt.backend import NUMPY
from psfhv_opt.params import PSFHV
from psfhv_opt.powertrain.demand import ring_torque_demand_nm
from psfhv_opt.powertrain.lever import (
    all_of,
    engine_off_lever_state,
    flywheel_power_engine_off_w,
    lever_powers,
    node_supply,
    order_columns,
    spin_loss_w,
)

__all__ = ["evaluate_engine_off", "engine_off_rates"]


def _engine_off_core(
    params: PSFHV, xp, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s, regen_fraction
):
    """The engine-off quantities every caller needs (shared by the full and lean paths)."""
    design = params.design
    lever = engine_off_lever_state(params, omega_c3_rad_s, omega_c2_rad_s, xp=xp)
    n_ratio = lever["n_ratio"]
    tau_demand = ring_torque_demand_nm(params, torque_c3_nm)
    tau = xp.where(tau_demand < 0, regen_fraction * tau_demand, tau_demand)
    # A flywheel at rest holds the engine at rest only while the car stands still.
    feasible = all_of(
        xp,
        n_ratio >= design.n_min - 1e-12,
        n_ratio <= design.n_max + 1e-12,
        xp.logical_or(omega_c2_rad_s > 0, omega_c3_rad_s <= 0),
    )
    return {**lever, "zero": lever["f2_omega_e"], "tau": tau, "feasible": feasible}


def _engine_off_flywheel_power_w(params: PSFHV, xp, core: dict, omega_c3_rad_s):
    """The flywheel power [W] of an engine-off core (the lean path's only power)."""
    supply = node_supply(params, core["loss_pgs"] + core["loss_cvt"], engine_on=False)
    pwr_c3 = core["tau"] * core["f3"] * omega_c3_rad_s
    return flywheel_power_engine_off_w(supply, xp.abs(core["tau"]), pwr_c3)


def evaluate_engine_off(
    params: PSFHV,
    omega_c3_rad_s,
    torque_c3_nm,
    pwr_wheel_w,
    omega_c2_rad_s,
    regen_fraction=1.0,
    *,
    xp=NUMPY,
) -> dict:
    """Engine off (w_e = 0): N follows from f1(N) w_c2 = f3 w_c3; the flywheel supplies all.

    ``regen_fraction`` in [0, 1] is the share of a braking torque the flywheel takes; the
    friction brake takes the rest. ``feasible`` is False where the needed N leaves the CVT
    range (the flywheel is too slow for the car speed).
    """
    core = _engine_off_core(
        params, xp, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s, regen_fraction
    )
    zero = core["zero"]
    powers = lever_powers(
        params,
        core,
        core["tau"],
        omega_c3_rad_s,
        omega_c2_rad_s,
        engine_on=False,
        pwr_wheel_w=pwr_wheel_w,
        xp=xp,
    )
    out = {
        "engine_on": zero,
        "n_ratio": core["n_ratio"],
        "omega_c2_rad_s": powers.pop("omega_c2_rad_s"),
        "omega_e_rad_s": zero,
        "torque_e_nm": zero,
        "tau_nm": core["tau"],
        "pwr_fuel_w": zero,
        "fuel_rate_g_s": zero,
        "pwr_engine_w": powers.pop("pwr_engine_w"),
        "pwr_loss_engine_w": zero,
    }
    out.update(order_columns(powers, core["feasible"]))
    if xp.is_numpy:
        out["feasible"] = np.asarray(core["feasible"], dtype=bool)
        out["engine_on"] = np.asarray(out["engine_on"], dtype=bool)
    return out


def engine_off_rates(
    params: PSFHV, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s, regen_fraction=1.0, *, xp=NUMPY
) -> dict:
    """Only what an optimiser needs from engine-off candidates (broadcasting; numpy or
    traced).

    Returns ``soc_rate_per_s`` [1/s], ``n_ratio`` [-] and ``feasible`` (bool), with the
    same values as :func:`evaluate_engine_off` (no fuel: the engine is off), without the
    power bookkeeping.
    """
    core = _engine_off_core(
        params, xp, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s, regen_fraction
    )
    omega_c2 = omega_c2_rad_s + core["zero"]
    pwr_fw = _engine_off_flywheel_power_w(params, xp, core, omega_c3_rad_s)
    pwr_spin = spin_loss_w(params, omega_c2, xp=xp)
    feasible = core["feasible"]
    return {
        "soc_rate_per_s": -(pwr_fw + pwr_spin) / params.flywheel.energy_max_j,
        "n_ratio": core["n_ratio"],
        "feasible": np.asarray(feasible, dtype=bool) if xp.is_numpy else feasible,
    }
