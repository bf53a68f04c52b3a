"""The maximum output torque over vehicle speed and flywheel SOC, and the mode that
delivers it (paper Eqs. 22-27, Figs. 13-14), and the road-load torque (Eq. 28, Fig. 15).

The lever, the engine speed and the losses are :func:`psfhv_opt.powertrain.lever_state`
and :func:`~psfhv_opt.powertrain.engine_off_lever_state`; the largest ring torque at a
given engine or flywheel power inverts the powertrain's booking rule
(:func:`~psfhv_opt.powertrain.ring_torque_at_engine_power_nm`). Torques called
``wheel`` are after the final drive (the paper's tau_tr).
"""

from __future__ import annotations

import numpy as np

from psfhv_opt import kinematics
from psfhv_opt import powertrain as pt
from psfhv_opt.components import engine as engine_model
from psfhv_opt.components.road_load import grade_angle_rad, tractive_force_n
from psfhv_opt.params import PSFHV
from psfhv_opt.performance.common import check_soc, check_speed

__all__ = ["MAP_MODES", "max_output_torque", "load_torque_wheel_nm", "max_wheel_torque_steady_nm"]

#: Mode codes of the torque map (index into this tuple).
MAP_MODES = ("none", "engine_drive", "assist", "recharge", "flywheel_drive")
_F_EPS = 1e-9


def _ratio_grid(params: PSFHV, n_points: int) -> np.ndarray:
    """CVT ratios [-]: uniform, refined near N_en (where w_e = (f3 w_c3 - f1 w_c2)/f2
    varies fastest), and N_fn."""
    d = params.design
    n_en, n_fn = kinematics.mode_points(d.k1, d.k2, d.k3)
    near_en = n_en + np.geomspace(1e-5, 0.3, max(n_points // 2, 2))
    grid = np.concatenate(
        [
            np.linspace(d.n_min, d.n_max, n_points),
            near_en,
            [n_fn] if d.n_min <= n_fn <= d.n_max else [],
        ]
    )
    return np.unique(grid[(grid >= d.n_min) & (grid <= d.n_max)])


def _engine_on_torques(params: PSFHV, grid, w3, w2):
    """Engine at WOT over the ratio grid: the ring torque the engine allows, the flywheel's
    shift-rate bound (Eq. 25), each candidate's mode code, and the engine speed."""
    d, eng = params.design, params.engine
    N = grid.reshape((1,) * (np.ndim(w3) - 1) + (-1,))
    state = pt.lever_state(params, w3, w2, N)
    f1, f2 = state["f1"], state["f2"]
    we = np.where(f2 > _F_EPS, state["omega_e"], np.nan)
    speed_ok = (f2 > _F_EPS) & (we >= eng.omega_idle_rad_s) & (we <= eng.omega_max_rad_s)
    we_map = np.clip(
        np.nan_to_num(we, nan=eng.omega_idle_rad_s), eng.omega_idle_rad_s, eng.omega_max_rad_s
    )
    slope = state["f2_omega_e"] + state["loss_pgs"] + state["loss_cvt"]
    pwr_wot = engine_model.wot_torque_nm(eng, we_map) * we_map
    tau_eng = np.where(
        speed_ok & (slope > 0), pt.ring_torque_at_engine_power_nm(params, state, pwr_wot), -np.inf
    )
    # shift-rate bound of a free, spinning flywheel (Eq. 25), net of its spin loss
    lam = kinematics.lambda_coefficient(d.k1, d.k2, w2, we_map)
    spin = pt.spin_loss_w(params, w2)
    bound_w = params.inertia_fw_carrier_kg_m2 * w2 * np.abs(lam) * d.dn_max_per_s / np.abs(f1)
    tau_fw = np.where(f1 > 0, (bound_w - spin) / (f1 * w2), (bound_w + spin) / (-f1 * w2))
    tau_fw = np.where(np.abs(f1) <= _F_EPS, np.inf, tau_fw)
    spinning = w2 > 0
    tau_on = np.where(spinning, np.minimum(tau_eng, tau_fw), tau_eng)
    on_mode = np.where(~spinning | (np.abs(f1) <= 1e-6), 1, np.where(f1 > 0, 2, 3))
    return tau_on, on_mode, we


def _flywheel_drive_torque(params: PSFHV, w3s, w2s):
    """Engine off (Eq. 27, third term): the ring torque of the flywheel's shift-rate bound,
    and the kinematic N."""
    d = params.design
    off = pt.engine_off_lever_state(params, w3s, w2s)
    n_off = off["n_ratio"]
    off_ok = (w2s > 0) & (n_off >= d.n_min - 1e-12) & (n_off <= d.n_max + 1e-12)
    f1_off = off["f3"] * w3s / np.where(w2s > 0, w2s, 1.0)
    lam_off = kinematics.lambda_coefficient(d.k1, d.k2, w2s, 0.0)
    bound_off = np.where(
        f1_off > _F_EPS,
        params.inertia_fw_carrier_kg_m2 * w2s * np.abs(lam_off) * d.dn_max_per_s / f1_off,
        np.inf,
    )
    tau_off = pt.ring_torque_at_flywheel_power_nm(
        params, w3s, off["loss_pgs"] + off["loss_cvt"], bound_off - pt.spin_loss_w(params, w2s)
    )
    return np.where(off_ok & (tau_off > 0), tau_off, -np.inf), n_off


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
    speed = check_speed("speed_mps", speed_mps)
    soc = check_soc("soc", soc)
    speed, soc = np.broadcast_arrays(speed, soc)
    grid = _ratio_grid(params, n_points)
    w3 = pt.wheel_demand(params, speed, 0.0).omega_c3_rad_s[..., None]
    w2 = pt.omega_c2_rad_s_from_soc(params, soc)[..., None]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        tau_on, on_mode, we = _engine_on_torques(params, grid, w3, w2)
        best = np.argmax(tau_on, axis=-1)[..., None]
        tau_on_best = np.take_along_axis(tau_on, best, -1)[..., 0]
        mode_on = np.take_along_axis(on_mode, best, -1)[..., 0]
        n_on = grid[best[..., 0]]
        we_on = np.take_along_axis(we, best, -1)[..., 0]
        per_mode = {
            MAP_MODES[code]: np.where(on_mode == code, tau_on, -np.inf).max(axis=-1)
            for code in (1, 2, 3)
        }
        tau_off, n_off = _flywheel_drive_torque(params, w3[..., 0], w2[..., 0])
        per_mode["flywheel_drive"] = tau_off
    use_off = tau_off > tau_on_best
    tau_best = np.where(use_off, tau_off, tau_on_best)
    mode = np.where(use_off, 4, mode_on)
    mode = np.where(np.isfinite(tau_best) | (tau_best > 0), mode, 0)
    f3 = params.design.k3 + 1.0

    def wheel_nm(tau):
        return np.where(tau > 0, pt.wheel_torque_nm(params, f3 * tau), 0.0)

    out = {
        "speed_mps": speed,
        "soc": soc,
        "torque_wheel_max_nm": wheel_nm(tau_best),
        "mode": mode.astype(int),
        "n_ratio": np.where(use_off, n_off, n_on),
        "omega_e_rad_s": np.where(use_off, 0.0, we_on),
    }
    for name, tau in per_mode.items():
        out[f"torque_wheel_{name}_nm"] = wheel_nm(tau)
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
