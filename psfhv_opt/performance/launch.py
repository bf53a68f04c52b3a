"""Full-throttle acceleration from rest (paper Figs. 16-17): a forward, time-stepped
integration of the Eq. 12 dynamics (:mod:`psfhv_opt.performance.dynamics`).

The loop integrates the states; the power columns of the time series are then built in
one call of the shared bookkeeping, :func:`psfhv_opt.powertrain.lever_powers` (the
columns of :data:`psfhv_opt.powertrain.POWER_KEYS`), at the states and ring torques the
run went through. Units are in the column names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from psfhv_opt import kinematics
from psfhv_opt import powertrain as pt
from psfhv_opt.components import engine as engine_model
from psfhv_opt.components import flywheel as flywheel_model
from psfhv_opt.components.road_load import road_load_forces_n
from psfhv_opt.params import PSFHV, RPM_TO_RAD_S
from psfhv_opt.performance.common import Traction, check_soc
from psfhv_opt.performance.dynamics import (
    LaunchDynamics,
    best_controls,
    max_power_speed_rad_s,
    traction_torque_c3_nm,
)
from psfhv_opt.result import Status

__all__ = ["AccelerationRun", "acceleration_run", "crossing_time_s", "launch_timeseries"]


@dataclass
class AccelerationRun:
    """A full-throttle run: ``timeseries`` (one row per step, units in columns) and ``summary``."""

    timeseries: pd.DataFrame
    summary: dict


def crossing_time_s(time_s, speed_kmh, target_kmh: float):
    """First time [s] the speed [km/h] reaches ``target_kmh`` (linear between samples), or None."""
    time_s, speed_kmh = np.asarray(time_s, float), np.asarray(speed_kmh, float)
    above = np.flatnonzero(speed_kmh >= target_kmh)
    if above.size == 0:
        return None
    k = int(above[0])
    if k == 0:
        return float(time_s[0])
    t0, t1, v0, v1 = time_s[k - 1], time_s[k], speed_kmh[k - 1], speed_kmh[k]
    return float(t0 + (target_kmh - v0) / (v1 - v0) * (t1 - t0))


def launch_timeseries(params: PSFHV, states: dict) -> pd.DataFrame:
    """The time series of a run from its per-step states (arrays): ``time_s``, ``dt_s``,
    ``omega_c2_rad_s``, ``omega_e_rad_s``, ``omega_c3_rad_s`` [rad/s], ``n_ratio``,
    ``dn_per_s``, ``phase``, ``torque_e_nm``, ``torque_e_wot_nm``, ``tau_nm`` [N m],
    ``accel_mps2``.

    The powers are the shared bookkeeping at each state (:func:`powertrain.lever_powers`,
    with the engine-speed state): the lever, the losses and who supplies them, the final
    drive. The engine's own columns are its brake power tau_e w_e (which includes the
    power that revs it up) and the fuel at its brake torque.
    """
    p, d = params, params.design
    frame = pd.DataFrame(states)
    w2, we, w3, n_ratio, tau = (
        frame[key].to_numpy(float)
        for key in ("omega_c2_rad_s", "omega_e_rad_s", "omega_c3_rad_s", "n_ratio", "tau_nm")
    )
    on = frame["phase"].to_numpy() != "flywheel_drive"
    frame["engine_on"] = on
    speed = pt.vehicle_speed_mps(p, w3)
    frame["speed_mps"] = speed
    frame["speed_kmh"] = speed * 3.6
    frame["omega_fw_rad_s"] = w2 * d.k_fw
    frame["speed_fw_rpm"] = w2 * d.k_fw / RPM_TO_RAD_S
    frame["soc"] = flywheel_model.soc_from_omega_fw_rad_s(p.flywheel, w2 * d.k_fw)
    frame["speed_e_rpm"] = we / RPM_TO_RAD_S
    frame["force_wheel_n"] = pt.wheel_torque_nm(p, (d.k3 + 1.0) * tau) / p.vehicle.wheel_radius_m
    state = pt.lever_state(p, w3, w2, n_ratio, omega_e_rad_s=we)
    on_powers = pt.lever_powers(p, state, tau, w3, w2, engine_on=True)
    off_powers = pt.lever_powers(p, state, tau, w3, w2, engine_on=False)
    powers = {key: np.where(on, on_powers[key], off_powers[key]) for key in on_powers}
    torque_e = frame["torque_e_nm"].to_numpy(float)
    pwr_fuel = np.zeros_like(we)
    pwr_fuel[on] = engine_model.fuel_power_w(p.engine, we[on], torque_e[on])
    frame["pwr_fuel_w"] = pwr_fuel
    frame["pwr_engine_w"] = torque_e * we
    frame["pwr_loss_engine_w"] = np.where(on, pwr_fuel - torque_e * we, 0.0)
    for key in (
        "pwr_fw_w",
        "pwr_spin_w",
        "pwr_loss_pgs_w",
        "pwr_loss_cvt_w",
        "pwr_aux_w",
        "pwr_c3_w",
        "pwr_loss_fd_w",
        "pwr_wheel_w",
        "pwr_fw_brake_w",
    ):
        frame[key] = powers[key]
    frame["pwr_loss_transmission_w"] = powers["pwr_loss_pgs_w"] + powers["pwr_loss_cvt_w"]
    forces = road_load_forces_n(p.vehicle, speed, 0.0)
    frame["pwr_rolling_w"] = forces["rolling"] * speed
    frame["pwr_aero_w"] = forces["aero"] * speed
    frame["energy_vehicle_j"] = 0.5 * p.vehicle.mass_kg * speed**2
    frame["energy_engine_j"] = 0.5 * p.engine.inertia_kg_m2 * we**2
    frame["energy_fw_j"] = 0.5 * p.inertia_fw_carrier_kg_m2 * w2**2
    # the engine_only phase holds carrier 2 at rest: the cycle model's held mode
    frame["mode"] = pt.classify_mode(
        speed, on, frame["pwr_c3_w"], frame["pwr_fw_w"], omega_c2_rad_s=w2
    )
    frame["mode_name"] = [pt.Mode(m).name.lower() for m in frame["mode"]]
    return frame


#: Allowed time step of the acceleration runs [s].
DT_RANGE_S = (1e-4, 0.1)


def check_dt_s(dt_s: float) -> float:
    """``dt_s`` [s] if it lies in :data:`DT_RANGE_S`; ValueError otherwise."""
    _check_options(dt_s=(dt_s, *DT_RANGE_S))
    return float(dt_s)


def _check_options(**values) -> None:
    for name, (value, lo, hi) in values.items():
        if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
            raise ValueError(f"{name} = {value!r}: allowed range is [{lo}, {hi}]")


def acceleration_run(
    params: PSFHV,
    soc_initial: float,
    *,
    speed_final_kmh: float = 160.0,
    dt_s: float = 0.01,
    t_max_s: float = 60.0,
    traction: Traction | None = None,
    engine_speed_time_constant_s: float = 0.25,
    rev_share: float = 0.5,
    progress: bool = False,
    controls=None,
) -> AccelerationRun:
    """Full-throttle acceleration from rest on a level road, forward Euler on Eq. 12.

    Policy (assumption P2): with SOC > 0 the car starts in flywheel drive (engine off,
    N = N_fn at rest) and the CVT shifts down at the rate that maximises acceleration up to
    the traction limit, until N reaches N_en; there the engine, decoupled (f2 = 0), starts
    instantly at idle (paper Assumption 5; its inertia energy is booked as starter work)
    and the run goes on in assist until the flywheel is at rest; then engine only with the
    flywheel held. At SOC 0 it is engine only from the start (flywheel held, N = N_en,
    engine at idle). With the engine on, the engine runs at WOT and (tau_e, dN) maximise
    the acceleration subject to |dN| <= dn_max, the CVT range, the traction limit and
    d(w_e)/dt >= (w_e* - w_e)/T, which holds the engine at its maximum-power speed w_e*.

    ``controls``, if given, replaces the LP: ``controls(phase, time_in_phase_s, state)``
    returns (tau_e [N m], dN [1/s]) for the phase name and the state dict (``omega_c2_rad_s``,
    ``omega_e_rad_s``, ``omega_c3_rad_s``, ``n_ratio``); they are clipped to [0, WOT] and
    the shift-rate box, but not to the traction limit (open-loop replay of an optimal
    control, see studies/launch_ocp.py). The phase switches are the same.

    Returns an :class:`AccelerationRun`; ``summary`` has ``t_0_100_s``, ``t_0_160_s``
    (None if not reached), the energy terms [kJ] and the balance residual.
    """
    soc_initial = float(check_soc("soc_initial", soc_initial))
    _check_options(
        speed_final_kmh=(speed_final_kmh, 1.0, 300.0),
        dt_s=(dt_s, *DT_RANGE_S),
        t_max_s=(t_max_s, 1.0, 600.0),
        engine_speed_time_constant_s=(engine_speed_time_constant_s, 0.01, 10.0),
        rev_share=(rev_share, 0.0, 1.0),
    )
    traction = traction or Traction()
    p, d, eng = params, params.design, params.engine
    kinematics.check_design(d)
    n_en, n_fn = kinematics.mode_points(d.k1, d.k2, d.k3)
    we_target = max_power_speed_rad_s(p)
    tau_trac = traction_torque_c3_nm(p, traction)
    dyn = LaunchDynamics(p)

    w2 = float(pt.omega_c2_rad_s_from_soc(p, soc_initial))
    w3 = 0.0
    if w2 > 0:
        phase, we, n_ratio = "flywheel_drive", 0.0, n_fn
    else:
        phase, we, n_ratio = "engine_only", eng.omega_idle_rad_s, n_en
    energy_start_j = 0.0
    keys = (
        "time_s",
        "dt_s",
        "omega_c2_rad_s",
        "omega_e_rad_s",
        "omega_c3_rad_s",
        "n_ratio",
        "dn_per_s",
        "phase",
        "torque_e_nm",
        "torque_e_wot_nm",
        "tau_nm",
        "accel_mps2",
    )
    states = {key: [] for key in keys}
    n_steps = int(round(t_max_s / dt_s))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=int(speed_final_kmh),
            desc=f"acceleration SOC {soc_initial:.2f}",
            unit="km/h",
            leave=False,
        )
    status, message = Status.OK, ""
    t = 0.0
    t_phase_start, phase_prev = 0.0, phase
    for _ in range(n_steps):
        speed = float(pt.vehicle_speed_mps(p, w3))
        if speed * 3.6 >= speed_final_kmh:
            break
        if phase == "flywheel_drive" and n_ratio <= n_en + 1e-9:
            # f2 = 0 here: the engine node is decoupled and can start without a speed jump
            phase, n_ratio, we = "assist", n_en, eng.omega_idle_rad_s
            energy_start_j += 0.5 * eng.inertia_kg_m2 * we**2
        if phase == "assist" and w2 <= 0.0:
            phase, w2 = "engine_only", 0.0
        if phase != phase_prev:
            t_phase_start, phase_prev = t, phase
        engine_on = phase != "flywheel_drive"
        dyn.setup(w2, we, w3, n_ratio, engine_on=engine_on, flywheel_free=phase != "engine_only")
        # below N_en the engine node would have to turn backwards (f2 < 0)
        dn_lo = max(-d.dn_max_per_s, (max(n_en, d.n_min) - n_ratio) / dt_s)
        dn_hi = min(d.dn_max_per_s, (d.n_max - n_ratio) / dt_s)
        dn_lo = min(dn_lo, dn_hi)
        if controls is not None:
            torque_wot = float(engine_model.wot_torque_nm(eng, we)) if engine_on else 0.0
            torque_e, dn = controls(
                phase,
                t - t_phase_start,
                {
                    "omega_c2_rad_s": w2,
                    "omega_e_rad_s": we,
                    "omega_c3_rad_s": w3,
                    "n_ratio": n_ratio,
                },
            )
            torque_e = min(max(float(torque_e), 0.0), torque_wot)
            dn = min(max(float(dn), dn_lo), dn_hi)
        elif engine_on:
            torque_wot = float(engine_model.wot_torque_nm(eng, we))
            dwe_min = (we_target - we) / engine_speed_time_constant_s
            dwe_max = (eng.omega_max_rad_s - we) / engine_speed_time_constant_s
            torque_e, dn = best_controls(
                dyn, (0.0, torque_wot), (dn_lo, dn_hi), tau_trac, dwe_min, dwe_max, rev_share
            )
        else:
            torque_wot, torque_e = 0.0, 0.0
            _, dn = best_controls(dyn, (0.0, 0.0), (dn_lo, dn_hi), tau_trac, -np.inf, np.inf, 0.0)
        sol = dyn.solve(torque_e, dn)
        for key, value in zip(
            keys,
            (
                t,
                dt_s,
                w2,
                we,
                w3,
                n_ratio,
                dn,
                phase,
                torque_e,
                torque_wot,
                sol["tau"],
                float(pt.vehicle_speed_mps(p, sol["dw3"])),
            ),
        ):
            states[key].append(value)
        w2 = w2 + sol["dw2"] * dt_s
        we = we + sol["dwe"] * dt_s if engine_on else 0.0
        w3 = max(w3 + sol["dw3"] * dt_s, 0.0)
        n_ratio = n_ratio + dn * dt_s
        t += dt_s
        if phase == "assist" and w2 < 0.0:
            w2 = 0.0
        if engine_on and not (0.5 * eng.omega_idle_rad_s <= we <= 1.05 * eng.omega_max_rad_s):
            status = Status.INFEASIBLE
            message = f"engine speed {we / RPM_TO_RAD_S:.0f} rpm left its range at t = {t:.2f} s"
            break
        if bar is not None:
            bar.n = min(int(pt.vehicle_speed_mps(p, w3) * 3.6), int(speed_final_kmh))
            bar.refresh()
    else:
        status, message = Status.TIMEOUT, f"{speed_final_kmh} km/h not reached within {t_max_s} s"
    if bar is not None:
        bar.close()
    frame = launch_timeseries(p, states)
    speed_end = float(pt.vehicle_speed_mps(p, w3))
    ends = {
        "energy_vehicle_j": 0.5 * p.vehicle.mass_kg * speed_end**2,
        "energy_engine_j": 0.5 * eng.inertia_kg_m2 * we**2,
        "energy_fw_j": 0.5 * p.inertia_fw_carrier_kg_m2 * w2**2,
    }
    summary = _acceleration_summary(p, frame, ends, energy_start_j, soc_initial, status, message)
    return AccelerationRun(frame, summary)


def _acceleration_summary(params, frame, ends, energy_start_j, soc_initial, status, message):
    dt = frame["dt_s"].to_numpy(float)
    integral_kj = lambda col: float(np.sum(frame[col].to_numpy(float) * dt)) / 1e3  # noqa: E731
    delta_kj = {key: (ends[key] - float(frame[key].iloc[0])) / 1e3 for key in ends}
    fuel_kj = integral_kj("pwr_fuel_w")
    sinks = {
        "engine_loss_kj": integral_kj("pwr_loss_engine_w"),
        "transmission_loss_kj": integral_kj("pwr_loss_transmission_w"),
        "final_drive_loss_kj": integral_kj("pwr_loss_fd_w"),
        "spin_loss_kj": integral_kj("pwr_spin_w"),
        "aux_kj": integral_kj("pwr_aux_w"),
        "rolling_kj": integral_kj("pwr_rolling_w"),
        "aero_kj": integral_kj("pwr_aero_w"),
        "vehicle_kinetic_kj": delta_kj["energy_vehicle_j"],
        "engine_kinetic_kj": delta_kj["energy_engine_j"],
        "flywheel_delta_kj": delta_kj["energy_fw_j"],
    }
    energy_in_kj = fuel_kj + energy_start_j / 1e3
    residual_kj = energy_in_kj - sum(sinks.values())
    supplied_kj = energy_in_kj + max(-sinks["flywheel_delta_kj"], 0.0)
    time_s = frame["time_s"].to_numpy(float)
    speed_kmh = frame["speed_kmh"].to_numpy(float)
    t_end = time_s[-1] + dt[-1]
    speed_end_kmh = math.sqrt(2.0 * ends["energy_vehicle_j"] / params.vehicle.mass_kg) * 3.6
    time_all = np.append(time_s, t_end)
    speed_all = np.append(speed_kmh, speed_end_kmh)
    phases = frame["phase"].to_numpy()
    fw_drive = time_s[phases == "flywheel_drive"]
    return {
        "soc_initial": soc_initial,
        "t_0_100_s": crossing_time_s(time_all, speed_all, 100.0),
        "t_0_160_s": crossing_time_s(time_all, speed_all, 160.0),
        "speed_end_kmh": speed_end_kmh,
        "t_flywheel_drive_end_s": float(fw_drive[-1] + dt[0]) if fw_drive.size else 0.0,
        "speed_flywheel_drive_end_kmh": float(speed_kmh[phases == "flywheel_drive"][-1])
        if fw_drive.size
        else 0.0,
        "soc_final": float(flywheel_model.soc_from_energy_j(params.flywheel, ends["energy_fw_j"])),
        "fuel_kj": fuel_kj,
        "starter_kj": energy_start_j / 1e3,
        **sinks,
        "energy_residual_kj": residual_kj,
        "energy_residual_rel": residual_kj / supplied_kj if supplied_kj > 0 else 0.0,
        "flywheel_energy_used_kj": float(-sinks["flywheel_delta_kj"]),
        "status": status,
        "message": message,
    }
