"""Feasibility and performance analyses of the paper's Sec. 4.2-4.3.

* :func:`max_output_torque` - the maximum transmission output torque over vehicle speed
  and flywheel SOC, and the mode that delivers it (Eqs. 22-27, Figs. 13-14).
* :func:`load_torque_wheel_nm` - the road-load torque for a grade (Eq. 28, Fig. 15).
* :func:`top_speed` and :func:`gradeability` - drivability and gradeability (Sec. 4.3).
* :func:`acceleration_run` - full-throttle acceleration as a forward, time-stepped
  integration of the Eq. 12 dynamics (Figs. 16-17).

Everything evaluates the shared physics: the lever and Eq. 12 of
:mod:`psfhv_opt.kinematics`, the component maps, and the loss conventions of
:mod:`psfhv_opt.powertrain` (transmission loss = |tau| * L(N, speeds), supplied by the
engine when it runs and by the flywheel when the engine is off; the 700 W auxiliary load
likewise; final drive x eta forward). Torques called ``wheel`` are after the final drive
(the paper's tau_tr); ``c3`` torques are at carrier 3. Units are in the names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.optimize import brentq

from psfhv_opt import kinematics
from psfhv_opt import powertrain as pt
from psfhv_opt.backend import NUMPY
from psfhv_opt.components import engine as engine_model
from psfhv_opt.components import flywheel as flywheel_model
from psfhv_opt.components.road_load import grade_angle_rad, road_load_forces_n, tractive_force_n
from psfhv_opt.params import GRAVITY_M_S2, PSFHV, RPM_TO_RAD_S

__all__ = [
    "Traction",
    "MAP_MODES",
    "max_output_torque",
    "load_torque_wheel_nm",
    "max_wheel_torque_steady_nm",
    "top_speed",
    "gradeability",
    "AccelerationRun",
    "acceleration_run",
    "LAUNCH_PHASES",
    "launch_rates",
    "traction_torque_c3_nm",
    "max_power_speed_rad_s",
    "acceleration_sweep",
    "performance_report",
]

#: Mode codes of the torque map (index into this tuple).
MAP_MODES = ("none", "engine_drive", "assist", "recharge", "flywheel_drive")
_F_EPS = 1e-9
_MPS_PER_KMH = 1.0 / 3.6


@dataclass(frozen=True)
class Traction:
    """Tyre adhesion limit of the driven axle (assumption P1, docs/assumptions.md).

    The paper gives none; without it the flywheel drive near N_fn multiplies torque
    without bound. F_wheel <= adhesion_coefficient * driven_axle_load_fraction * M g cos(theta).
    """

    adhesion_coefficient: float = 0.9  # dry asphalt
    driven_axle_load_fraction: float = 0.6  # front-drive midsize sedan, static

    def __post_init__(self) -> None:
        for name, lo, hi in (("adhesion_coefficient", 0.05, 2.0),
                             ("driven_axle_load_fraction", 0.05, 1.0)):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"traction.{name} = {value!r}: allowed range is [{lo}, {hi}]")

    def force_max_n(self, params: PSFHV, grade_rad: float = 0.0) -> float:
        """Largest wheel force the tyres transmit [N] (static axle load, no weight transfer)."""
        return (self.adhesion_coefficient * self.driven_axle_load_fraction
                * params.vehicle.mass_kg * GRAVITY_M_S2 * math.cos(grade_rad))


# --- shared helpers -------------------------------------------------------------------------

def _loss_per_tau_w_per_nm(params: PSFHV, n_ratio, omega_e, omega_c2, omega_c3, xp=NUMPY):
    """Transmission loss per unit |tau| [W/(N m)]: the powertrain module's own rule."""
    d = params.design
    f1, _, f3 = kinematics.lever_coefficients(d.k1, d.k2, d.k3, n_ratio, xp=xp)
    f2_omega_e = f3 * omega_c3 - f1 * omega_c2
    pgs, cvt = pt.transmission_loss_per_torque(params, n_ratio, omega_e, omega_c2, omega_c3, f1,
                                               f3, f2_omega_e, xp=xp)
    return pgs + cvt


def _omega_c3_rad_s(params: PSFHV, speed_mps):
    return params.design.k_fd * np.asarray(speed_mps, dtype=float) / params.vehicle.wheel_radius_m


def _wheel_from_c3_nm(params: PSFHV, torque_c3_nm):
    return torque_c3_nm * params.design.k_fd * params.vehicle.final_drive_efficiency


def _spin_w(params: PSFHV, omega_c2, xp=NUMPY):
    return flywheel_model.spin_loss_w(params.flywheel, omega_c2 * params.design.k_fw, xp=xp)


def _check_soc(name: str, soc) -> np.ndarray:
    soc = np.asarray(soc, dtype=float)
    if soc.size == 0 or not np.all(np.isfinite(soc)) or np.any(soc < 0) or np.any(soc > 1):
        raise ValueError(f"{name} = {soc.tolist()!r}: SOC must lie in [0, 1]")
    return soc


def _check_speed(name: str, speed, lo: float = 0.0) -> np.ndarray:
    speed = np.asarray(speed, dtype=float)
    if speed.size == 0 or not np.all(np.isfinite(speed)) or np.any(speed < lo) or np.any(speed > 150):
        raise ValueError(f"{name} = {speed.tolist()!r}: allowed range is ({lo}, 150] m/s")
    return speed


# --- torque map (Eqs. 22-27) ----------------------------------------------------------------

def max_output_torque(params: PSFHV, speed_mps, soc, n_points: int = 401) -> dict:
    """Maximum steady output torque at each (speed [m/s], SOC [-]) pair (broadcast), Eq. 27.

    Static means engine and output do not accelerate (Eqs. 23-25): the engine is at WOT,
    and a spinning flywheel can only give or take torque while the CVT shifts, bounded by
    the shift rate: |P_fw + P_spin| <= I_fc w_c2 |lambda| dN_max / |f1|. Candidates:
    engine drive (flywheel held at rest at SOC 0, or neutral at N_fn), assist and recharge
    (min of the engine and flywheel bounds, Eq. 26) over the CVT range, and flywheel drive
    (engine off, N from the kinematics). Losses follow :mod:`psfhv_opt.powertrain`.

    Returns arrays: ``torque_wheel_max_nm``, ``mode`` (index into :data:`MAP_MODES`),
    ``n_ratio``, ``omega_e_rad_s`` and the best torque of each mode ``torque_wheel_<mode>_nm``.
    A speed of 0 gives an unbounded flywheel-drive torque (inf), as f1 -> 0 there.
    """
    if not (isinstance(n_points, int) and n_points >= 3):
        raise ValueError(f"n_points = {n_points!r}: must be an integer >= 3")
    speed = _check_speed("speed_mps", speed_mps)
    soc = _check_soc("soc", soc)
    speed, soc = np.broadcast_arrays(speed, soc)
    d, eng = params.design, params.engine
    aux_w = params.vehicle.aux_power_w
    n_en, n_fn = kinematics.mode_points(d.k1, d.k2, d.k3)
    # near N_en the engine speed w_e = (f3 w_c3 - f1 w_c2) / f2 varies fastest: refine there
    near_en = n_en + np.geomspace(1e-5, 0.3, max(n_points // 2, 2))
    grid = np.concatenate([np.linspace(d.n_min, d.n_max, n_points), near_en,
                           [n_fn] if d.n_min <= n_fn <= d.n_max else []])
    grid = np.unique(grid[(grid >= d.n_min) & (grid <= d.n_max)])
    w3 = _omega_c3_rad_s(params, speed)[..., None]
    w2 = pt.omega_c2_rad_s_from_soc(params, soc)[..., None]
    N = grid.reshape((1,) * speed.ndim + (-1,))
    inertia_fc = params.inertia_fw_carrier_kg_m2
    dn_max = d.dn_max_per_s
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        f1, f2, f3 = kinematics.lever_coefficients(d.k1, d.k2, d.k3, N)
        f2_we = f3 * w3 - f1 * w2
        we = np.where(f2 > _F_EPS, f2_we / np.where(f2 > _F_EPS, f2, 1.0), np.nan)
        speed_ok = (f2 > _F_EPS) & (we >= eng.omega_idle_rad_s) & (we <= eng.omega_max_rad_s)
        we_map = np.clip(np.nan_to_num(we, nan=eng.omega_idle_rad_s), eng.omega_idle_rad_s,
                         eng.omega_max_rad_s)
        loss = _loss_per_tau_w_per_nm(params, N, we_map, w2, w3)
        # engine at WOT supplies lever power, losses and auxiliaries: tau (f2 w_e + L) + aux
        slope = f2_we + loss
        pwr_wot = engine_model.wot_torque_nm(eng, we_map) * we_map
        tau_eng = np.where(speed_ok & (slope > 0), (pwr_wot - aux_w) / slope, -np.inf)
        # shift-rate bound of a free, spinning flywheel (Eq. 25), net of its spin loss
        lam = kinematics.lambda_coefficient(d.k1, d.k2, w2, we_map)
        spin = _spin_w(params, w2)
        bound_w = inertia_fc * w2 * np.abs(lam) * dn_max / np.abs(f1)
        tau_fw = np.where(f1 > 0, (bound_w - spin) / (f1 * w2), (bound_w + spin) / (-f1 * w2))
        tau_fw = np.where(np.abs(f1) <= _F_EPS, np.inf, tau_fw)
        spinning = w2 > 0
        neutral = np.abs(f1) <= 1e-6
        tau_on = np.where(spinning, np.minimum(tau_eng, tau_fw), tau_eng)
        on_mode = np.where(~spinning | neutral, 1, np.where(f1 > 0, 2, 3))
        best = np.argmax(tau_on, axis=-1)[..., None]
        tau_on_best = np.take_along_axis(tau_on, best, -1)[..., 0]
        mode_on = np.take_along_axis(on_mode, best, -1)[..., 0]
        n_on = grid[best[..., 0]]
        we_on = np.take_along_axis(we, best, -1)[..., 0]
        per_mode = {}
        for code in (1, 2, 3):
            masked = np.where(on_mode == code, tau_on, -np.inf)
            per_mode[MAP_MODES[code]] = masked.max(axis=-1)
        # flywheel drive, engine off (Eq. 27, third term)
        w3s, w2s = w3[..., 0], w2[..., 0]
        n_off = kinematics.cvt_ratio_for_engine_off(d.k1, d.k2, d.k3, w3s, w2s)
        off_ok = (w2s > 0) & (n_off >= d.n_min - 1e-12) & (n_off <= d.n_max + 1e-12)
        n_off_map = np.clip(np.nan_to_num(n_off, nan=d.n_max), d.n_min, d.n_max)
        f1_off = f3[..., 0] * w3s / np.where(w2s > 0, w2s, 1.0)
        loss_off = _loss_per_tau_w_per_nm(params, n_off_map, 0.0 * w2s, w2s, w3s)
        lam_off = kinematics.lambda_coefficient(d.k1, d.k2, w2s, 0.0)
        bound_off = np.where(f1_off > _F_EPS,
                             inertia_fc * w2s * np.abs(lam_off) * dn_max / f1_off, np.inf)
        tau_off = (bound_off - _spin_w(params, w2s) - aux_w) / (f3[..., 0] * w3s + loss_off)
        tau_off = np.where(off_ok & (tau_off > 0), tau_off, -np.inf)
        per_mode["flywheel_drive"] = tau_off
    use_off = tau_off > tau_on_best
    tau_best = np.where(use_off, tau_off, tau_on_best)
    mode = np.where(use_off, 4, mode_on)
    mode = np.where(np.isfinite(tau_best) | (tau_best > 0), mode, 0)
    f3s = d.k3 + 1.0
    out = {
        "speed_mps": speed,
        "soc": soc,
        "torque_wheel_max_nm": np.where(tau_best > 0, _wheel_from_c3_nm(params, f3s * tau_best), 0.0),
        "mode": mode.astype(int),
        "n_ratio": np.where(use_off, n_off, n_on),
        "omega_e_rad_s": np.where(use_off, 0.0, we_on),
    }
    for name, tau in per_mode.items():
        out[f"torque_wheel_{name}_nm"] = np.where(tau > 0, _wheel_from_c3_nm(params, f3s * tau), 0.0)
    return out


def load_torque_wheel_nm(params: PSFHV, speed_mps, grade_percent=0.0):
    """Steady road-load torque at the wheels [N m] on a grade [%] (Eq. 28, Fig. 15)."""
    speed = np.asarray(speed_mps, dtype=float)
    force = tractive_force_n(params.vehicle, speed, 0.0, grade_angle_rad(grade_percent))
    return force * params.vehicle.wheel_radius_m


def max_wheel_torque_steady_nm(params: PSFHV, speed_mps, n_points: int = 2001):
    """Sustainable maximum wheel torque [N m]: engine at WOT, flywheel not contributing.

    At steady state a spinning flywheel cannot give torque (Eq. 25 needs a shifting CVT),
    so this is the SOC-0 engine-drive curve of the torque map (flywheel held at rest).
    """
    return max_output_torque(params, speed_mps, 0.0, n_points=n_points)["torque_wheel_max_nm"]


# --- drivability and gradeability -------------------------------------------------------------

def top_speed(params: PSFHV, grade_percent: float = 0.0, n_points: int = 2001) -> dict:
    """Top speed where the sustainable wheel torque meets the road load on a grade [%]."""
    if not (math.isfinite(grade_percent) and 0.0 <= grade_percent <= 100.0):
        raise ValueError(f"grade_percent = {grade_percent!r}: allowed range is [0, 100]")

    def surplus_nm(speed):
        return (max_wheel_torque_steady_nm(params, speed, n_points)
                - load_torque_wheel_nm(params, speed, grade_percent))

    speeds = np.linspace(0.5, 120.0, 240)
    values = surplus_nm(speeds)
    positive = np.flatnonzero(values > 0)
    if positive.size == 0:
        return {"top_speed_kmh": 0.0, "grade_percent": grade_percent, "limited_by": "none"}
    last = positive[-1]
    if last == speeds.size - 1:
        return {"top_speed_kmh": speeds[-1] * 3.6, "grade_percent": grade_percent,
                "limited_by": "speed grid end"}
    v_top = brentq(lambda v: float(surplus_nm(np.array([v]))[0]), speeds[last], speeds[last + 1],
                   xtol=1e-6)
    at = max_output_torque(params, np.array([v_top]), 0.0, n_points=n_points)
    omega_e = float(at["omega_e_rad_s"][0])
    limited_by = "engine power" if omega_e < params.engine.omega_max_rad_s * 0.999 else \
        "engine speed"
    return {"top_speed_kmh": v_top * 3.6, "grade_percent": grade_percent,
            "n_ratio": float(at["n_ratio"][0]), "speed_e_rpm": omega_e / RPM_TO_RAD_S,
            "pwr_wheel_kw": float(load_torque_wheel_nm(params, v_top, grade_percent))
            * v_top / params.vehicle.wheel_radius_m / 1e3,
            "limited_by": limited_by}


def _grade_for_force_pct(params: PSFHV, speed_mps: float, force_n: float) -> float:
    """Steepest grade [%] whose steady road load at speed stays <= force [N] (inf if none binds)."""
    vehicle = params.vehicle
    load = lambda theta: float(tractive_force_n(vehicle, speed_mps, 0.0, theta))  # noqa: E731
    theta_peak = math.atan(1.0 / vehicle.rolling_coefficient) if vehicle.rolling_coefficient > 0 \
        else math.pi / 2
    if load(0.0) > force_n:
        return 0.0
    if load(theta_peak) <= force_n:
        return math.inf
    theta = brentq(lambda t: load(t) - force_n, 0.0, theta_peak, xtol=1e-10)
    return 100.0 * math.tan(theta)


def gradeability(params: PSFHV, speed_kmh: float = 15.0, soc: float = 1.0,
                 traction: Traction | None = None) -> dict:
    """Steepest climbable grade [%] at a speed [km/h] under three limits.

    ``steady_pct``: sustained, engine only (flywheel not contributing, the paper's Fig. 15
    curve at 0 % SOC). ``with_flywheel_pct``: the instantaneous torque map at ``soc``
    (the flywheel terms last only while the CVT shifts). ``adhesion_pct``: the tyre limit of
    :class:`Traction`. ``inf`` means the torque would lift the car at any angle.
    """
    if not (math.isfinite(speed_kmh) and 0.0 < speed_kmh <= 250.0):
        raise ValueError(f"speed_kmh = {speed_kmh!r}: allowed range is (0, 250]")
    _check_soc("soc", soc)
    traction = traction or Traction()
    speed = speed_kmh * _MPS_PER_KMH
    r = params.vehicle.wheel_radius_m
    steady_nm = float(max_wheel_torque_steady_nm(params, np.array([speed]))[0])
    flywheel_nm = float(max_output_torque(params, np.array([speed]), soc)["torque_wheel_max_nm"][0])

    def adhesion_surplus(theta):
        return traction.force_max_n(params, theta) - float(
            tractive_force_n(params.vehicle, speed, 0.0, theta))

    adhesion = 100.0 * math.tan(brentq(adhesion_surplus, 0.0, 1.5)) if adhesion_surplus(0.0) > 0 \
        else 0.0
    return {"speed_kmh": speed_kmh, "soc": float(soc),
            "steady_pct": _grade_for_force_pct(params, speed, steady_nm / r),
            "with_flywheel_pct": _grade_for_force_pct(params, speed, flywheel_nm / r),
            "adhesion_pct": adhesion,
            "torque_wheel_steady_nm": steady_nm, "torque_wheel_with_flywheel_nm": flywheel_nm}


# --- full-throttle acceleration (Eq. 12, forward) -------------------------------------------------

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


def _node_loads(params: PSFHV, w2, we, w3, n_ratio, engine_on: bool, xp=NUMPY) -> dict:
    """Node loads of the shared loss rules at a state (speeds [rad/s]); numpy or CasADi.

    The transmission loss |tau| L [W] and the 700 W auxiliary load act as torques on the
    engine node when it runs and on the flywheel node when it is off; the spin loss always
    acts on the flywheel node. With tau >= 0 (full throttle) the node torques are affine in
    tau: engine u_e - c_e tau (u_e = tau_e - aux_e), flywheel u_fw - c_fw tau.
    Returns ``loss`` [W/(N m)], ``torque_load`` (road load at carrier 3 [N m]),
    ``spin_w`` [W], ``u_fw``, ``c_fw``, ``aux_e`` [N m] and ``c_e`` [-].
    """
    d, aux = params.design, params.vehicle.aux_power_w
    loss = _loss_per_tau_w_per_nm(params, n_ratio, we, w2, w3, xp)
    speed = w3 * params.vehicle.wheel_radius_m / d.k_fd
    # the road load (rolling + aero) is never negative, so this is wheel_demand's forward branch
    force_n = tractive_force_n(params.vehicle, speed, 0.0, xp=xp)
    torque_load = force_n * params.vehicle.wheel_radius_m / (d.k_fd * params.vehicle.final_drive_efficiency)
    spinning = w2 > 0
    w2_safe = xp.where(spinning, w2, 1.0)
    spin_w = xp.where(spinning, _spin_w(params, w2, xp), 0.0)
    if engine_on:
        u_fw, c_fw = xp.where(spinning, -spin_w / w2_safe, 0.0), 0.0
        aux_e, c_e = aux / we, loss / we
    else:
        u_fw = xp.where(spinning, -(spin_w + aux) / w2_safe, 0.0)
        c_fw = xp.where(spinning, loss / w2_safe, 0.0)
        aux_e, c_e = 0.0, 0.0
    return {"loss": loss, "torque_load": torque_load, "spin_w": spin_w,
            "u_fw": u_fw, "c_fw": c_fw, "aux_e": aux_e, "c_e": c_e}


def _eq12_with_losses(params: PSFHV, w2, we, n_ratio, loads: dict, torque_e_cmd, dn,
                      engine_on: bool, flywheel_free: bool, xp=NUMPY):
    """Eq. 12 with the node loads of :func:`_node_loads`, for tau >= 0; numpy or CasADi.

    ``torque_e_cmd`` is the engine brake torque [N m], ``dn`` the shift rate [1/s].
    Returns (dw_c2, dw_e, dw_c3 [rad/s^2], tau [N m]).
    """
    d = params.design
    f1, f2, f3 = kinematics.lever_coefficients(d.k1, d.k2, d.k3, n_ratio, xp=xp)
    lam = kinematics.lambda_coefficient(d.k1, d.k2, w2, we, xp=xp)
    inertia_fd = params.inertia_vehicle_carrier_kg_m2 / params.vehicle.final_drive_efficiency

    def eq12(torque_e, torque_fw):
        return kinematics.solve_eq12(
            f1, f2, f3, params.inertia_fw_carrier_kg_m2, params.engine.inertia_kg_m2, inertia_fd,
            torque_e, loads["torque_load"], lam, dn, engine_off=not engine_on,
            flywheel_off=not flywheel_free, torque_fw_nm=torque_fw, xp=xp)

    u_e = torque_e_cmd - loads["aux_e"] if engine_on else 0.0
    tau00 = eq12(0.0, 0.0)[3]
    k_e = eq12(1.0, 0.0)[3] - tau00
    k_fw = eq12(0.0, 1.0)[3] - tau00
    # Eq. 12 is linear in the node torques, and with tau >= 0 |tau| = tau: solve for tau
    # with the loss torques that depend on it, then evaluate the rows once more
    tau = ((tau00 + k_e * u_e + k_fw * loads["u_fw"])
           / (1.0 + k_e * loads["c_e"] + k_fw * loads["c_fw"]))
    return eq12(u_e - loads["c_e"] * tau, loads["u_fw"] - loads["c_fw"] * tau)


#: Phases of the acceleration run, in their order.
LAUNCH_PHASES = ("flywheel_drive", "assist", "engine_only")


def launch_rates(params: PSFHV, phase: str, omega_c2_rad_s, omega_e_rad_s, omega_c3_rad_s,
                 n_ratio, torque_e_nm, dn_per_s, *, xp=NUMPY):
    """State rates of the acceleration run in one phase of :data:`LAUNCH_PHASES`.

    flywheel_drive: engine off (w_e held at 0); assist: engine and flywheel free;
    engine_only: flywheel held at rest. Speeds [rad/s], engine brake torque [N m], shift
    rate [1/s]; numpy, or CasADi with a CasADi ``xp`` (the launch OCP). Valid for tau >= 0
    (full throttle). Returns (dw_c2, dw_e, dw_c3 [rad/s^2], tau [N m]).
    """
    if phase not in LAUNCH_PHASES:
        raise ValueError(f"phase = {phase!r}: must be one of {LAUNCH_PHASES}")
    engine_on, flywheel_free = phase != "flywheel_drive", phase != "engine_only"
    loads = _node_loads(params, omega_c2_rad_s, omega_e_rad_s, omega_c3_rad_s, n_ratio, engine_on,
                        xp)
    return _eq12_with_losses(params, omega_c2_rad_s, omega_e_rad_s, n_ratio, loads, torque_e_nm,
                             dn_per_s, engine_on, flywheel_free, xp)


def traction_torque_c3_nm(params: PSFHV, traction: Traction | None = None) -> float:
    """The largest ring-3 torque tau [N m] the tyres carry on a level road (assumption P1)."""
    traction = traction or Traction()
    d, v = params.design, params.vehicle
    return traction.force_max_n(params) * v.wheel_radius_m / (d.k_fd * v.final_drive_efficiency
                                                              * (d.k3 + 1.0))


def max_power_speed_rad_s(params: PSFHV) -> float:
    """Engine speed [rad/s] of the largest WOT power (the rev-up target of policy P2)."""
    eng = params.engine
    omega_grid = np.linspace(eng.omega_idle_rad_s, eng.omega_max_rad_s, 2001)
    return float(omega_grid[np.argmax(engine_model.wot_torque_nm(eng, omega_grid) * omega_grid)])


class _Dynamics:
    """Eq. 12 with the shared loss conventions at one state, affine in the controls (tau_e, dN).

    A thin, per-step wrapper of :func:`_node_loads` and :func:`_eq12_with_losses`. The
    vehicle row carries I_FD / eta_fd and the road load behind the final drive, so that
    eta_fd * f3 tau w_c3 = M v a + F_road v.
    """

    def __init__(self, params: PSFHV):
        self.params = params
        self.inertia_fc = params.inertia_fw_carrier_kg_m2
        self.inertia_e = params.engine.inertia_kg_m2

    def setup(self, w2, we, w3, n_ratio, engine_on: bool, flywheel_free: bool):
        d = self.params.design
        self.engine_on, self.flywheel_free = engine_on, flywheel_free
        self.state = (w2, we, w3, n_ratio)
        self.f = kinematics.lever_coefficients(d.k1, d.k2, d.k3, n_ratio)
        self.loads = {key: float(value) for key, value in
                      _node_loads(self.params, w2, we, w3, n_ratio, engine_on).items()}
        self.loss = self.loads["loss"]
        self.spin_w = self.loads["spin_w"]

    def solve(self, torque_e_cmd: float, dn: float) -> dict:
        """Accelerations and tau for engine brake torque [N m] and shift rate [1/s]."""
        w2, we, _, n_ratio = self.state
        dw2, dwe, dw3, tau = _eq12_with_losses(self.params, w2, we, n_ratio, self.loads,
                                               torque_e_cmd, dn, self.engine_on, self.flywheel_free)
        return {"dw2": float(dw2), "dwe": float(dwe), "dw3": float(dw3), "tau": float(tau)}


def _best_controls(dyn: _Dynamics, torque_e_range, dn_range, tau_max: float,
                   dwe_min: float, dwe_max: float, rev_share: float):
    """Controls (tau_e, dN) in a box that maximise dw3 (then dw_e).

    Hard constraints: 0 <= tau <= tau_max (traction) and dw_e <= dwe_max (overspeed).
    Goal: dw_e >= dwe_min (engine toward its maximum-power speed). Where the goal cannot
    be met, the engine gets ``rev_share`` of the largest rev-up rate it could have, and
    the car the rest. The outputs are affine in the controls, so each stage is a
    two-variable LP, solved on the vertices of its arrangement.
    """
    (e_lo, e_hi), (n_lo, n_hi) = torque_e_range, dn_range
    base = dyn.solve(e_lo, n_lo)
    de = dyn.solve(e_hi, n_lo) if e_hi > e_lo else base
    dn = dyn.solve(e_lo, n_hi) if n_hi > n_lo else base
    span_e, span_n = e_hi - e_lo, n_hi - n_lo

    def affine(key):
        ge = (de[key] - base[key]) / span_e if span_e > 0 else 0.0
        gn = (dn[key] - base[key]) / span_n if span_n > 0 else 0.0
        return base[key], ge, gn

    lines = {key: affine(key) for key in ("tau", "dwe", "dw3")}

    def value(key, x):
        c0, ce, cn = lines[key]
        return c0 + ce * (x[0] - e_lo) + cn * (x[1] - n_lo)

    def vertices(levels):
        points = [(e, n) for e in (e_lo, e_hi) for n in (n_lo, n_hi)]
        for key, level in levels:
            c0, ce, cn = lines[key]
            for e in (e_lo, e_hi):
                if abs(cn) > 1e-12:
                    points.append((e, n_lo + (level - c0 - ce * (e - e_lo)) / cn))
            for n in (n_lo, n_hi):
                if abs(ce) > 1e-12:
                    points.append((e_lo + (level - c0 - cn * (n - n_lo)) / ce, n))
        for i, (key_a, level_a) in enumerate(levels):
            for key_b, level_b in levels[i + 1:]:
                (a0, ae, an), (b0, be, bn) = lines[key_a], lines[key_b]
                det = ae * bn - an * be
                if abs(det) > 1e-12:
                    rhs_a, rhs_b = level_a - a0, level_b - b0
                    points.append((e_lo + (rhs_a * bn - an * rhs_b) / det,
                                   n_lo + (ae * rhs_b - rhs_a * be) / det))
        tol = 1e-7
        return [(min(max(e, e_lo), e_hi), min(max(n, n_lo), n_hi)) for e, n in points
                if e_lo - tol <= e <= e_hi + tol and n_lo - tol <= n <= n_hi + tol]

    slack_tau = 1e-6 * (1.0 + abs(tau_max))
    hard_levels = [(k, v) for k, v in (("tau", tau_max), ("tau", 0.0), ("dwe", dwe_max))
                   if math.isfinite(v)]

    def is_hard(x):
        return (-slack_tau <= value("tau", x) <= tau_max + slack_tau
                and value("dwe", x) <= dwe_max + 1e-6)

    def best(lower):
        levels = hard_levels + ([("dwe", lower)] if math.isfinite(lower) else [])
        ok = [x for x in vertices(levels) if is_hard(x) and value("dwe", x) >= lower - 1e-6]
        return max(ok, key=lambda x: (round(value("dw3", x), 9), value("dwe", x))) if ok else None

    choice = best(dwe_min)
    if choice is not None:
        return choice
    hard = [x for x in vertices(hard_levels) if is_hard(x)]
    if not hard:
        return min(vertices(hard_levels), key=lambda x: max(
            value("tau", x) - tau_max, -value("tau", x), value("dwe", x) - dwe_max))
    dwe_best = max(value("dwe", x) for x in hard)
    lower = rev_share * dwe_best if dwe_best > 0 else dwe_best
    return best(lower) or max(hard, key=lambda x: value("dwe", x))


def acceleration_run(params: PSFHV, soc_initial: float, *, speed_final_kmh: float = 160.0,
                     dt_s: float = 0.01, t_max_s: float = 60.0, traction: Traction | None = None,
                     engine_speed_time_constant_s: float = 0.25, rev_share: float = 0.5,
                     progress: bool = False, controls=None) -> AccelerationRun:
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
    soc_initial = float(_check_soc("soc_initial", soc_initial))
    for name, value, lo, hi in (("speed_final_kmh", speed_final_kmh, 1.0, 300.0),
                                ("dt_s", dt_s, 1e-4, 0.1), ("t_max_s", t_max_s, 1.0, 600.0),
                                ("engine_speed_time_constant_s", engine_speed_time_constant_s,
                                 0.01, 10.0), ("rev_share", rev_share, 0.0, 1.0)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
            raise ValueError(f"{name} = {value!r}: allowed range is [{lo}, {hi}]")
    traction = traction or Traction()
    p, d, eng = params, params.design, params.engine
    kinematics.check_design(d)
    n_en, n_fn = kinematics.mode_points(d.k1, d.k2, d.k3)
    we_target = max_power_speed_rad_s(p)
    r, k_fd, eta_fd = p.vehicle.wheel_radius_m, d.k_fd, p.vehicle.final_drive_efficiency
    f3 = d.k3 + 1.0
    tau_trac = traction_torque_c3_nm(p, traction)
    dyn = _Dynamics(p)
    inertia_fc, inertia_e = dyn.inertia_fc, dyn.inertia_e
    mass = p.vehicle.mass_kg

    w2 = float(pt.omega_c2_rad_s_from_soc(p, soc_initial))
    w3 = 0.0
    if w2 > 0:
        phase, we, n_ratio = "flywheel_drive", 0.0, n_fn
    else:
        phase, we, n_ratio = "engine_only", eng.omega_idle_rad_s, n_en
    energy_start_j = 0.0
    rows = []
    n_steps = int(round(t_max_s / dt_s))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=int(speed_final_kmh), desc=f"acceleration SOC {soc_initial:.2f}",
                   unit="km/h", leave=False)
    status, message = "ok", ""
    t = 0.0
    t_phase_start, phase_prev = 0.0, phase
    for _ in range(n_steps):
        speed = w3 * r / k_fd
        if speed * 3.6 >= speed_final_kmh:
            break
        if phase == "flywheel_drive" and n_ratio <= n_en + 1e-9:
            # f2 = 0 here: the engine node is decoupled and can start without a speed jump
            phase, n_ratio, we = "assist", n_en, eng.omega_idle_rad_s
            energy_start_j += 0.5 * inertia_e * we ** 2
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
            torque_e, dn = controls(phase, t - t_phase_start, {
                "omega_c2_rad_s": w2, "omega_e_rad_s": we, "omega_c3_rad_s": w3, "n_ratio": n_ratio})
            torque_e = min(max(float(torque_e), 0.0), torque_wot)
            dn = min(max(float(dn), dn_lo), dn_hi)
        elif engine_on:
            torque_wot = float(engine_model.wot_torque_nm(eng, we))
            dwe_min = (we_target - we) / engine_speed_time_constant_s
            dwe_max = (eng.omega_max_rad_s - we) / engine_speed_time_constant_s
            torque_e, dn = _best_controls(dyn, (0.0, torque_wot), (dn_lo, dn_hi), tau_trac,
                                          dwe_min, dwe_max, rev_share)
        else:
            torque_wot, torque_e = 0.0, 0.0
            _, dn = _best_controls(dyn, (0.0, 0.0), (dn_lo, dn_hi), tau_trac, -np.inf, np.inf, 0.0)
        sol = dyn.solve(torque_e, dn)
        tau = sol["tau"]
        loss_w = abs(tau) * dyn.loss
        pwr_c3 = f3 * tau * w3
        pwr_fuel = float(engine_model.fuel_power_w(eng, we, torque_e)) if engine_on else 0.0
        f1 = dyn.f[0]
        forces = road_load_forces_n(p.vehicle, speed, 0.0)
        rows.append({
            "time_s": t, "dt_s": dt_s, "speed_mps": speed, "speed_kmh": speed * 3.6,
            "accel_mps2": sol["dw3"] * r / k_fd, "omega_c2_rad_s": w2,
            "omega_fw_rad_s": w2 * d.k_fw, "speed_fw_rpm": w2 * d.k_fw / RPM_TO_RAD_S,
            "soc": float(flywheel_model.soc_from_omega_fw_rad_s(p.flywheel, w2 * d.k_fw)),
            "omega_e_rad_s": we, "speed_e_rpm": we / RPM_TO_RAD_S, "n_ratio": n_ratio,
            "dn_per_s": dn, "engine_on": engine_on, "phase": phase,
            "torque_e_nm": torque_e, "torque_e_wot_nm": torque_wot, "tau_nm": tau,
            "force_wheel_n": eta_fd * k_fd * f3 * tau / r,
            "pwr_fuel_w": pwr_fuel, "pwr_engine_w": torque_e * we,
            "pwr_loss_engine_w": pwr_fuel - torque_e * we if engine_on else 0.0,
            "pwr_fw_w": tau * f1 * w2, "pwr_spin_w": dyn.spin_w,
            "pwr_loss_transmission_w": loss_w, "pwr_aux_w": p.vehicle.aux_power_w,
            "pwr_c3_w": pwr_c3, "pwr_loss_fd_w": (1.0 - eta_fd) * pwr_c3,
            "pwr_rolling_w": float(forces["rolling"]) * speed, "pwr_aero_w": float(forces["aero"]) * speed,
            "energy_vehicle_j": 0.5 * mass * speed ** 2, "energy_engine_j": 0.5 * inertia_e * we ** 2,
            "energy_fw_j": 0.5 * inertia_fc * w2 ** 2,
        })
        w2 = w2 + sol["dw2"] * dt_s
        we = we + sol["dwe"] * dt_s if engine_on else 0.0
        w3 = max(w3 + sol["dw3"] * dt_s, 0.0)
        n_ratio = n_ratio + dn * dt_s
        t += dt_s
        if phase == "assist" and w2 < 0.0:
            w2 = 0.0
        if engine_on and not (0.5 * eng.omega_idle_rad_s <= we <= 1.05 * eng.omega_max_rad_s):
            status = "infeasible"
            message = f"engine speed {we / RPM_TO_RAD_S:.0f} rpm left its range at t = {t:.2f} s"
            break
        if bar is not None:
            bar.n = min(int(w3 * r / k_fd * 3.6), int(speed_final_kmh))
            bar.refresh()
    else:
        status, message = "timeout", f"{speed_final_kmh} km/h not reached within {t_max_s} s"
    if bar is not None:
        bar.close()
    frame = pd.DataFrame(rows)
    speed_end = w3 * r / k_fd
    ends = {"energy_vehicle_j": 0.5 * mass * speed_end ** 2,
            "energy_engine_j": 0.5 * inertia_e * we ** 2, "energy_fw_j": 0.5 * inertia_fc * w2 ** 2}
    frame["mode"] = pt.classify_mode(frame["speed_mps"], frame["engine_on"], frame["pwr_c3_w"],
                                     frame["pwr_fw_w"])
    frame["mode_name"] = [pt.Mode(m).name.lower() for m in frame["mode"]]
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
        if fw_drive.size else 0.0,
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


def acceleration_sweep(params: PSFHV, socs=(0.0, 0.5, 1.0), progress: bool = False,
                       **options) -> tuple[pd.DataFrame, dict[float, AccelerationRun]]:
    """Run :func:`acceleration_run` for each initial SOC; returns (summary table, runs)."""
    socs = [float(s) for s in _check_soc("socs", socs).ravel()]
    runs = {}
    iterator = socs
    if progress:
        from tqdm import tqdm

        iterator = tqdm(socs, desc="acceleration runs", unit="run")
    for soc in iterator:
        runs[soc] = acceleration_run(params, soc, **options)
    table = pd.DataFrame([run.summary for run in runs.values()])
    return table, runs


def performance_report(params: PSFHV, socs=(0.0, 0.5, 1.0), progress: bool = False,
                       table: pd.DataFrame | None = None, **options) -> dict:
    """Top speed, gradeability at 15 km/h and 0-100 / 0-160 km/h times (the CLI's JSON).

    ``table`` reuses an :func:`acceleration_sweep` table instead of running the sweep.
    Unbounded values (inf) are reported as None.
    """
    top = top_speed(params)
    grade = gradeability(params, 15.0)
    if table is None:
        table, _ = acceleration_sweep(params, socs, progress=progress, **options)
    fin = lambda x: x if x is None or math.isfinite(x) else None  # noqa: E731
    return {
        "top_speed_kmh": top["top_speed_kmh"],
        "top_speed": top,
        "gradeability_pct_at_15kmh": fin(grade["steady_pct"]),
        "gradeability": {key: fin(value) if isinstance(value, float) else value
                         for key, value in grade.items()},
        "acceleration": [
            {"soc_initial": float(row.soc_initial), "t_0_100_s": row.t_0_100_s,
             "t_0_160_s": row.t_0_160_s, "status": row.status,
             "energy_residual_rel": float(row.energy_residual_rel)}
            for row in table.itertuples()],
    }


def performance_metrics(params: PSFHV, soc_initial: float, *, dt_s: float = 0.05,
                        progress: bool = False) -> dict:
    """Per-design metrics for sweeps: 0-100 / 0-160 km/h [s] from ``soc_initial`` [-], top
    speed [km/h] and steady gradeability at 15 km/h [%], with status and message.

    The acceleration run uses a coarser ``dt_s`` than the analysis default (0.01 s) to stay
    cheap inside a sweep; never raises for a design that runs (failures become the status).
    """
    run = acceleration_run(params, soc_initial, dt_s=dt_s)
    top = top_speed(params)
    grade = gradeability(params, 15.0)
    fin = lambda x: math.nan if x is None or not math.isfinite(x) else float(x)  # noqa: E731
    return {
        "time_0_100_kmh_s": fin(run.summary["t_0_100_s"]),
        "time_0_160_kmh_s": fin(run.summary["t_0_160_s"]),
        "top_speed_kmh": fin(top["top_speed_kmh"]),
        "gradeability_pct_at_15kmh": fin(grade["steady_pct"]),
        "soc_initial": float(soc_initial),
        "status": run.summary["status"],
        "message": run.summary["message"],
    }


# --- figures --------------------------------------------------------------------------------

def _pyplot():
    import matplotlib.pyplot as plt

    return plt


def plot_torque_map(params: PSFHV, path, speeds_kmh=None, socs=None,
                    traction: Traction | None = None):
    """Fig. 13: maximum wheel torque over speed and SOC (log colour) and selected SOC curves."""
    from matplotlib.colors import LogNorm

    plt = _pyplot()
    traction = traction or Traction()
    speeds_kmh = np.linspace(2.0, 240.0, 120) if speeds_kmh is None else np.asarray(speeds_kmh)
    socs = np.linspace(0.0, 1.0, 41) if socs is None else np.asarray(socs)
    tmap = max_output_torque(params, speeds_kmh[:, None] * _MPS_PER_KMH, socs[None, :])
    torque = np.where(tmap["torque_wheel_max_nm"] > 0, tmap["torque_wheel_max_nm"], np.nan)
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(12, 4.8))
    mesh = ax0.pcolormesh(speeds_kmh, socs * 100, torque.T, shading="auto", cmap="viridis",
                          norm=LogNorm(vmin=max(np.nanmin(torque), 100.0), vmax=np.nanmax(torque)))
    fig.colorbar(mesh, ax=ax0, label="maximum wheel torque [N m] (log scale)")
    limit_nm = traction.force_max_n(params) * params.vehicle.wheel_radius_m
    contour = ax0.contour(speeds_kmh, socs * 100, torque.T, levels=[limit_nm], colors="w",
                          linestyles="--")
    ax0.clabel(contour, fmt={limit_nm: "tyre limit"}, fontsize=8)
    ax0.set(xlabel="vehicle speed [km/h]", ylabel="flywheel SOC [%]",
            title="Max. transmission output torque (Eq. 27)")
    for soc in (0.0, 0.25, 0.5, 0.75, 1.0):
        row = max_output_torque(params, speeds_kmh * _MPS_PER_KMH, soc)["torque_wheel_max_nm"]
        ax1.plot(speeds_kmh, np.where(row > 0, row, np.nan), label=f"SOC {soc:.0%}")
    ax1.axhline(limit_nm, color="k", ls="--", lw=1, label="tyre adhesion limit")
    ax1.set_yscale("log")
    ax1.set(xlabel="vehicle speed [km/h]", ylabel="maximum wheel torque [N m]",
            title="Torque curves by SOC")
    ax1.grid(True, which="both", alpha=0.3)
    ax1.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_mode_map(params: PSFHV, path, speeds_kmh=None, socs=None):
    """Fig. 14: the mode that delivers the maximum torque over speed and SOC."""
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Patch

    plt = _pyplot()
    speeds_kmh = np.linspace(2.0, 240.0, 120) if speeds_kmh is None else np.asarray(speeds_kmh)
    socs = np.linspace(0.0, 1.0, 41) if socs is None else np.asarray(socs)
    tmap = max_output_torque(params, speeds_kmh[:, None] * _MPS_PER_KMH, socs[None, :])
    colors = ["#dddddd", "#1f77b4", "#2ca02c", "#d62728", "#ff7f0e"]
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    ax.pcolormesh(speeds_kmh, socs * 100, tmap["mode"].T, shading="auto",
                  cmap=ListedColormap(colors), norm=BoundaryNorm(np.arange(-0.5, 5.5), 5))
    present = np.unique(tmap["mode"])
    ax.legend(handles=[Patch(color=colors[m], label=MAP_MODES[m].replace("_", " ")) for m in present],
              loc="upper right", fontsize=8, framealpha=0.9)
    ax.set(xlabel="vehicle speed [km/h]", ylabel="flywheel SOC [%]",
           title="Mode delivering the maximum output torque (Fig. 14)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_load_curves(params: PSFHV, path, grades_percent=(0, 10, 20, 30, 40, 50, 60),
                     traction: Traction | None = None):
    """Fig. 15: road-load torque for several grades against the SOC-0 maximum wheel torque."""
    plt = _pyplot()
    traction = traction or Traction()
    speeds_kmh = np.linspace(1.0, 250.0, 250)
    speeds = speeds_kmh * _MPS_PER_KMH
    fig, ax = plt.subplots(figsize=(10, 5))
    steady = max_wheel_torque_steady_nm(params, speeds, n_points=801)
    ax.plot(speeds_kmh, np.where(steady > 0, steady, np.nan), "k", lw=2.2,
            label="PS-FHV max. wheel torque, SOC 0 %")
    cmap = plt.get_cmap("viridis")
    for i, grade in enumerate(grades_percent):
        ax.plot(speeds_kmh, load_torque_wheel_nm(params, speeds, grade),
                color=cmap(i / max(len(grades_percent) - 1, 1)), lw=1.2, label=f"load, {grade} % grade")
    limit_nm = traction.force_max_n(params) * params.vehicle.wheel_radius_m
    ax.axhline(limit_nm, color="gray", ls="--", lw=1, label="tyre adhesion limit (level)")
    top = top_speed(params)["top_speed_kmh"]
    ax.axvline(top, color="r", ls=":", lw=1, label=f"top speed {top:.0f} km/h")
    ax.axvline(15.0, color="b", ls=":", lw=1, label="15 km/h (gradeability)")
    ax.set(xlabel="vehicle speed [km/h]", ylabel="wheel torque [N m]",
           title="Load torque and PS-FHV output (Fig. 15)", ylim=(0, 1.15 * np.nanmax(steady)))
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, ncol=1, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_acceleration_traces(runs: dict, path):
    """Fig. 16: speed, flywheel speed, engine speed, CVT ratio and mode against time."""
    plt = _pyplot()
    fig, axes = plt.subplots(5, 1, figsize=(8, 11), sharex=True)
    phase_codes = {"flywheel_drive": 0, "assist": 1, "engine_only": 2}
    columns = (("speed_kmh", "vehicle speed [km/h]"), ("speed_fw_rpm", "flywheel speed [rpm]"),
               ("speed_e_rpm", "engine speed [rpm]"), ("n_ratio", "CVT ratio N [-]"))
    for soc, run in runs.items():
        frame = run.timeseries
        label = f"initial SOC {soc:.0%}"
        for ax, (column, ylabel) in zip(axes, columns):
            ax.plot(frame["time_s"], frame[column], label=label)
            ax.set_ylabel(ylabel)
        axes[4].step(frame["time_s"], frame["phase"].map(phase_codes), where="post", label=label)
    axes[4].set_yticks(list(phase_codes.values()), [k.replace("_", " ") for k in phase_codes])
    axes[4].set_ylabel("mode")
    axes[4].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[0].set_title("Full-throttle acceleration (Fig. 16)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_acceleration_times(tables: dict, path):
    """Fig. 17: 0-100 and 0-160 km/h times against initial SOC; one table per label."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    styles = ["-", "--", ":"]
    for i, (label, table) in enumerate(tables.items()):
        ls = styles[i % len(styles)]
        ax.plot(table["soc_initial"] * 100, table["t_0_100_s"], "o" + ls, color="C0",
                label=f"0-100 km/h, {label}")
        ax.plot(table["soc_initial"] * 100, table["t_0_160_s"], "s" + ls, color="C3",
                label=f"0-160 km/h, {label}")
    ax.set(xlabel="initial flywheel SOC [%]", ylabel="time [s]",
           title="Acceleration time against initial SOC (Fig. 17)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_figures(params: PSFHV, outdir, runs: dict, tables: dict) -> list:
    """Write the five figures of the performance analysis into ``outdir``; returns paths."""
    from pathlib import Path

    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    return [plot_torque_map(params, outdir / "torque_map.png"),
            plot_mode_map(params, outdir / "mode_map.png"),
            plot_load_curves(params, outdir / "load_curves.png"),
            plot_acceleration_traces(runs, outdir / "acceleration_traces.png"),
            plot_acceleration_times(tables, outdir / "acceleration_times.png")]
