"""The Eq. 12 dynamics of the acceleration run with the powertrain's loss rules, and the
controls that maximise the acceleration at a state (policy P2).

The node loads come from the shared model: the transmission loss per unit torque from
:func:`psfhv_opt.powertrain.lever_state`, who supplies it and the auxiliary load from
:func:`~psfhv_opt.powertrain.node_supply`, the road load behind the final drive from
:func:`~psfhv_opt.powertrain.final_drive_demand`, the spin loss from
:func:`~psfhv_opt.powertrain.spin_loss_w`. The "engine_only" phase holds the flywheel
at rest (Eq. 17, ``flywheel_off``): the powertrain's held mode.
"""

from __future__ import annotations

import math

import numpy as np

from psfhv_opt import kinematics
from psfhv_opt import powertrain as pt
from psfhv_opt.backend import NUMPY
from psfhv_opt.components import engine as engine_model
from psfhv_opt.components.road_load import tractive_force_n
from psfhv_opt.params import PSFHV
from psfhv_opt.performance.common import Traction

__all__ = [
    "LAUNCH_PHASES",
    "node_loads",
    "eq12_with_losses",
    "launch_rates",
    "traction_torque_c3_nm",
    "max_power_speed_rad_s",
    "LaunchDynamics",
    "best_controls",
]

#: Phases of the acceleration run, in their order.
LAUNCH_PHASES = ("flywheel_drive", "assist", "engine_only")


def node_loads(params: PSFHV, w2, we, w3, n_ratio, engine_on: bool, xp=NUMPY) -> dict:
    """Node loads of the shared loss rules at a state (speeds [rad/s]); numpy or CasADi.

    The transmission loss |tau| L [W] and the auxiliary load act as torques on the node
    that supplies them (:func:`powertrain.node_supply`: the engine when it runs, the
    flywheel when it is off); the spin loss always acts on the flywheel node. With
    tau >= 0 (full throttle) the node torques are affine in tau: engine u_e - c_e tau
    (u_e = tau_e - aux_e), flywheel u_fw - c_fw tau. Returns ``loss`` [W/(N m)],
    ``torque_load`` (road load at carrier 3 [N m]), ``spin_w`` [W], ``u_fw``, ``c_fw``,
    ``aux_e`` [N m] and ``c_e`` [-].
    """
    state = pt.lever_state(params, w3, w2, n_ratio, omega_e_rad_s=we, xp=xp)
    loss = state["loss_pgs"] + state["loss_cvt"]
    speed = pt.vehicle_speed_mps(params, w3, xp=xp)
    radius = params.vehicle.wheel_radius_m
    # the road load (rolling + aero) is never negative: the final drive's forward branch
    force_n = tractive_force_n(params.vehicle, speed, 0.0, xp=xp)
    _, torque_load = pt.final_drive_demand(params, speed / radius, force_n * radius, xp=xp)
    spinning = w2 > 0
    w2_safe = xp.where(spinning, w2, 1.0)
    spin_w = xp.where(spinning, pt.spin_loss_w(params, w2, xp=xp), 0.0)
    supply = pt.node_supply(params, loss, engine_on)
    # a node torque is the power it supplies over its speed; a node at rest supplies none
    u_fw = xp.where(spinning, -(spin_w + supply.flywheel_w) / w2_safe, 0.0)
    c_fw = xp.where(spinning, supply.flywheel_per_tau / w2_safe, 0.0)
    aux_e, c_e = (supply.engine_w / we, supply.engine_per_tau / we) if engine_on else (0.0, 0.0)
    return {
        "loss": loss,
        "torque_load": torque_load,
        "spin_w": spin_w,
        "u_fw": u_fw,
        "c_fw": c_fw,
        "aux_e": aux_e,
        "c_e": c_e,
    }


def eq12_with_losses(
    params: PSFHV,
    w2,
    we,
    n_ratio,
    loads: dict,
    torque_e_cmd,
    dn,
    engine_on: bool,
    flywheel_free: bool,
    xp=NUMPY,
):
    """Eq. 12 with the node loads of :func:`node_loads`, for tau >= 0; numpy or CasADi.

    ``torque_e_cmd`` is the engine brake torque [N m], ``dn`` the shift rate [1/s].
    Returns (dw_c2, dw_e, dw_c3 [rad/s^2], tau [N m]).
    """
    d = params.design
    f1, f2, f3 = kinematics.lever_coefficients(d.k1, d.k2, d.k3, n_ratio, xp=xp)
    lam = kinematics.lambda_coefficient(d.k1, d.k2, w2, we, xp=xp)
    inertia_fd = params.inertia_vehicle_carrier_kg_m2 / params.vehicle.final_drive_efficiency

    def eq12(torque_e, torque_fw):
        return kinematics.solve_eq12(
            f1,
            f2,
            f3,
            params.inertia_fw_carrier_kg_m2,
            params.engine.inertia_kg_m2,
            inertia_fd,
            torque_e,
            loads["torque_load"],
            lam,
            dn,
            engine_off=not engine_on,
            flywheel_off=not flywheel_free,
            torque_fw_nm=torque_fw,
            xp=xp,
        )

    u_e = torque_e_cmd - loads["aux_e"] if engine_on else 0.0
    tau00 = eq12(0.0, 0.0)[3]
    k_e = eq12(1.0, 0.0)[3] - tau00
    k_fw = eq12(0.0, 1.0)[3] - tau00
    # Eq. 12 is linear in the node torques, and with tau >= 0 |tau| = tau: solve for tau
    # with the loss torques that depend on it, then evaluate the rows once more
    tau = (tau00 + k_e * u_e + k_fw * loads["u_fw"]) / (
        1.0 + k_e * loads["c_e"] + k_fw * loads["c_fw"]
    )
    return eq12(u_e - loads["c_e"] * tau, loads["u_fw"] - loads["c_fw"] * tau)


def launch_rates(
    params: PSFHV,
    phase: str,
    omega_c2_rad_s,
    omega_e_rad_s,
    omega_c3_rad_s,
    n_ratio,
    torque_e_nm,
    dn_per_s,
    *,
    xp=NUMPY,
):
    """State rates of the acceleration run in one phase of :data:`LAUNCH_PHASES`.

    flywheel_drive: engine off (w_e held at 0); assist: engine and flywheel free;
    engine_only: flywheel held at rest. Speeds [rad/s], engine brake torque [N m], shift
    rate [1/s]; numpy, or CasADi with a CasADi ``xp`` (the launch OCP). Valid for tau >= 0
    (full throttle). Returns (dw_c2, dw_e, dw_c3 [rad/s^2], tau [N m]).
    """
    if phase not in LAUNCH_PHASES:
        raise ValueError(f"phase = {phase!r}: must be one of {LAUNCH_PHASES}")
    engine_on, flywheel_free = phase != "flywheel_drive", phase != "engine_only"
    loads = node_loads(
        params, omega_c2_rad_s, omega_e_rad_s, omega_c3_rad_s, n_ratio, engine_on, xp
    )
    return eq12_with_losses(
        params,
        omega_c2_rad_s,
        omega_e_rad_s,
        n_ratio,
        loads,
        torque_e_nm,
        dn_per_s,
        engine_on,
        flywheel_free,
        xp,
    )


def traction_torque_c3_nm(params: PSFHV, traction: Traction | None = None) -> float:
    """The largest ring-3 torque tau [N m] the tyres carry on a level road (assumption P1)."""
    traction = traction or Traction()
    torque_wheel_nm = traction.force_max_n(params) * params.vehicle.wheel_radius_m
    _, torque_c3_nm = pt.final_drive_demand(params, 0.0, torque_wheel_nm)
    return float(pt.ring_torque_demand_nm(params, torque_c3_nm))


def max_power_speed_rad_s(params: PSFHV) -> float:
    """Engine speed [rad/s] of the largest WOT power (the rev-up target of policy P2)."""
    eng = params.engine
    omega_grid = np.linspace(eng.omega_idle_rad_s, eng.omega_max_rad_s, 2001)
    return float(omega_grid[np.argmax(engine_model.wot_torque_nm(eng, omega_grid) * omega_grid)])


class LaunchDynamics:
    """Eq. 12 with the shared loss conventions at one state, affine in the controls (tau_e, dN).

    A thin, per-step wrapper of :func:`node_loads` and :func:`eq12_with_losses`. The
    vehicle row carries I_FD / eta_fd and the road load behind the final drive, so that
    eta_fd * f3 tau w_c3 = M v a + F_road v.
    """

    def __init__(self, params: PSFHV):
        self.params = params
        self.inertia_fc = params.inertia_fw_carrier_kg_m2
        self.inertia_e = params.engine.inertia_kg_m2

    def setup(self, w2, we, w3, n_ratio, engine_on: bool, flywheel_free: bool):
        """Fix the state (speeds [rad/s], N [-]) and the phase's held nodes."""
        self.engine_on, self.flywheel_free = engine_on, flywheel_free
        self.state = (w2, we, w3, n_ratio)
        self.loads = {
            key: float(value)
            for key, value in node_loads(self.params, w2, we, w3, n_ratio, engine_on).items()
        }

    def solve(self, torque_e_cmd: float, dn: float) -> dict:
        """Accelerations and tau for engine brake torque [N m] and shift rate [1/s]."""
        w2, we, _, n_ratio = self.state
        dw2, dwe, dw3, tau = eq12_with_losses(
            self.params,
            w2,
            we,
            n_ratio,
            self.loads,
            torque_e_cmd,
            dn,
            self.engine_on,
            self.flywheel_free,
        )
        return {"dw2": float(dw2), "dwe": float(dwe), "dw3": float(dw3), "tau": float(tau)}


def best_controls(
    dyn: LaunchDynamics,
    torque_e_range,
    dn_range,
    tau_max: float,
    dwe_min: float,
    dwe_max: float,
    rev_share: float,
):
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
            for key_b, level_b in levels[i + 1 :]:
                (a0, ae, an), (b0, be, bn) = lines[key_a], lines[key_b]
                det = ae * bn - an * be
                if abs(det) > 1e-12:
                    rhs_a, rhs_b = level_a - a0, level_b - b0
                    points.append(
                        (
                            e_lo + (rhs_a * bn - an * rhs_b) / det,
                            n_lo + (ae * rhs_b - rhs_a * be) / det,
                        )
                    )
        tol = 1e-7
        return [
            (min(max(e, e_lo), e_hi), min(max(n, n_lo), n_hi))
            for e, n in points
            if e_lo - tol <= e <= e_hi + tol and n_lo - tol <= n <= n_hi + tol
        ]

    slack_tau = 1e-6 * (1.0 + abs(tau_max))
    hard_levels = [
        (k, v) for k, v in (("tau", tau_max), ("tau", 0.0), ("dwe", dwe_max)) if math.isfinite(v)
    ]

    def is_hard(x):
        return (
            -slack_tau <= value("tau", x) <= tau_max + slack_tau
            and value("dwe", x) <= dwe_max + 1e-6
        )

    def best(lower):
        levels = hard_levels + ([("dwe", lower)] if math.isfinite(lower) else [])
        ok = [x for x in vertices(levels) if is_hard(x) and value("dwe", x) >= lower - 1e-6]
        return max(ok, key=lambda x: (round(value("dw3", x), 9), value("dwe", x))) if ok else None

    choice = best(dwe_min)
    if choice is not None:
        return choice
    hard = [x for x in vertices(hard_levels) if is_hard(x)]
    if not hard:
        return min(
            vertices(hard_levels),
            key=lambda x: max(
                value("tau", x) - tau_max, -value("tau", x), value("dwe", x) - dwe_max
            ),
        )
    dwe_best = max(value("dwe", x) for x in hard)
    lower = rev_share * dwe_best if dwe_best > 0 else dwe_best
    return best(lower) or max(hard, key=lambda x: value("dwe", x))
