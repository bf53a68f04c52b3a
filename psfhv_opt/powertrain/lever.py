"""The lever at given speeds, the transmission losses, who supplies them, and the power
columns of an evaluation (the bookkeeping every analysis shares)."""

from __future__ import annotations

from dataclasses import dataclass

from psfhv_opt import kinematics
from psfhv_opt.backend import NUMPY
from psfhv_opt.components import flywheel as flywheel_model
from psfhv_opt.components.transmission import cvt_efficiency
from psfhv_opt.params import PSFHV

__all__ = [
    "POWER_KEYS",
    "F2_EPS",
    "transmission_loss_per_torque",
    "lever_state",
    "engine_off_lever_state",
    "NodeSupply",
    "node_supply",
    "engine_power_w",
    "flywheel_power_engine_off_w",
    "ring_torque_at_engine_power_nm",
    "ring_torque_at_flywheel_power_nm",
    "spin_loss_w",
    "lever_powers",
    "order_columns",
    "all_of",
]

F2_EPS = 1e-9  # below this |f2| the engine node is treated as decoupled (N = N_en)

#: Power columns [W] of an evaluation, as returned by :func:`evaluate_engine_on` and
#: :func:`evaluate_engine_off`.
POWER_KEYS = (
    "pwr_fuel_w",
    "pwr_engine_w",
    "pwr_loss_engine_w",
    "pwr_fw_w",
    "pwr_spin_w",
    "pwr_loss_pgs_w",
    "pwr_loss_cvt_w",
    "pwr_loss_fd_w",
    "pwr_brake_w",
    "pwr_aux_w",
    "pwr_c3_w",
    "pwr_wheel_w",
    "pwr_fw_brake_w",
)


def transmission_loss_per_torque(
    params: PSFHV, n_ratio, omega_e, omega_c2, omega_c3, f1, f3, f2_omega_e, *, xp=NUMPY
):
    """Transmission loss per unit |tau| [W/(N m)], split into (PGS, CVT).

    Speeds [rad/s]; ``f2_omega_e`` is f2 * omega_e [rad/s] in product form. Public so that
    every analysis (cycle model, performance runs) charges losses by the same rule.
    """
    design, trans = params.design, params.transmission
    if trans.loss_model == "lumped":
        out_per_tau = xp.abs(f3 * omega_c3)
        eta_cvt = cvt_efficiency(trans, n_ratio, xp=xp)
        return (
            (1.0 - trans.pgs_efficiency) * out_per_tau,
            trans.pgs_efficiency * (1.0 - eta_cvt) * out_per_tau,
        )
    _, omega_r = kinematics.sun_ring_speeds(design.k1, design.k2, omega_e, omega_c2, xp=xp)
    throughput = 0.5 * (xp.abs(f2_omega_e) + xp.abs(f1 * omega_c2) + xp.abs(f3 * omega_c3))
    pgs = (1.0 - trans.pgs_efficiency) * throughput
    cvt = (1.0 - cvt_efficiency(trans, n_ratio, xp=xp)) * xp.abs(n_ratio * omega_r)
    return pgs, cvt


def lever_state(
    params: PSFHV, omega_c3_rad_s, omega_c2_rad_s, n_ratio, omega_e_rad_s=None, *, xp=NUMPY
) -> dict:
    """The lever at given node speeds [rad/s] and CVT ratio N [-], independent of the torque.

    Returns ``f1``, ``f2``, ``f3`` [-], ``f2_omega_e`` = f3 w_c3 - f1 w_c2 [rad/s] (the
    product form: N near N_en never divides by zero), ``omega_e`` [rad/s] and the
    transmission loss per unit |tau|, ``loss_pgs`` and ``loss_cvt`` [W/(N m)]. Without
    ``omega_e_rad_s`` the engine speed follows from the lever (the backward model), with
    ``coupled`` (|f2| > 1e-9) saying where it is defined, and the CVT map reads N clamped
    to its range (an out-of-range candidate is infeasible anyway). The forward acceleration
    run passes its engine-speed state instead; its N is a state within the range, read as is.
    """
    design = params.design
    f1, f2, f3 = kinematics.lever_coefficients(design.k1, design.k2, design.k3, n_ratio, xp=xp)
    f2_omega_e = f3 * omega_c3_rad_s - f1 * omega_c2_rad_s
    state = {"f1": f1, "f2": f2, "f3": f3, "f2_omega_e": f2_omega_e}
    if omega_e_rad_s is None:
        state["coupled"] = xp.abs(f2) > F2_EPS
        omega_e_rad_s = f2_omega_e / xp.where(state["coupled"], f2, F2_EPS)
        n_ratio = xp.clip(n_ratio, design.n_min, design.n_max)
    state["omega_e"] = omega_e_rad_s
    state["loss_pgs"], state["loss_cvt"] = transmission_loss_per_torque(
        params, n_ratio, omega_e_rad_s, omega_c2_rad_s, omega_c3_rad_s, f1, f3, f2_omega_e, xp=xp
    )
    return state


def engine_off_lever_state(params: PSFHV, omega_c3_rad_s, omega_c2_rad_s, *, xp=NUMPY) -> dict:
    """The lever with the engine held at rest (w_e = 0): the CVT ratio ``n_ratio`` [-] that
    f1(N) w_c2 = f3 w_c3 asks for, and the keys of :func:`lever_state` (``f2_omega_e`` and
    ``omega_e`` are 0, ``f3`` is the scalar k3 + 1)."""
    design = params.design
    f3 = design.k3 + 1.0
    n_ratio = kinematics.cvt_ratio_for_engine_off(
        design.k1, design.k2, design.k3, omega_c3_rad_s, omega_c2_rad_s, xp=xp
    )
    f1 = kinematics.lever_f1(design.k1, design.k2, design.k3, n_ratio, xp=xp)
    zero = 0.0 * n_ratio
    # The CVT map is only defined on its range; out-of-range N is infeasible anyway.
    n_map = xp.clip(n_ratio, design.n_min, design.n_max)
    loss_pgs, loss_cvt = transmission_loss_per_torque(
        params, n_map, zero, omega_c2_rad_s, omega_c3_rad_s, f1, f3, zero, xp=xp
    )
    return {
        "n_ratio": n_ratio,
        "f1": f1,
        "f3": f3,
        "f2_omega_e": zero,
        "omega_e": zero,
        "loss_pgs": loss_pgs,
        "loss_cvt": loss_cvt,
    }


@dataclass(frozen=True)
class NodeSupply:
    """Who supplies the transmission loss and the auxiliary load: the power [W] a node
    supplies beyond its lever power is ``*_w + *_per_tau * |tau|`` (per tau in W/(N m))."""

    engine_w: object
    engine_per_tau: object
    flywheel_w: object
    flywheel_per_tau: object


def node_supply(params: PSFHV, loss_per_tau, engine_on: bool) -> NodeSupply:
    """The booking rule of the losses (docs/model.md): the transmission loss |tau| L
    (``loss_per_tau`` L [W/(N m)]) and the auxiliary load [W] are supplied by the engine
    when it runs and by the flywheel when the engine is off. The flywheel's spin loss is
    on the flywheel always (:func:`spin_loss_w`)."""
    aux_w = params.vehicle.aux_power_w
    if engine_on:
        return NodeSupply(aux_w, loss_per_tau, 0.0, 0.0)
    return NodeSupply(0.0, 0.0, aux_w, loss_per_tau)


def engine_power_w(supply: NodeSupply, tau, abs_tau, f2_omega_e):
    """Engine power [W]: its lever power tau f2 w_e and what it supplies beyond it."""
    return tau * f2_omega_e + abs_tau * supply.engine_per_tau + supply.engine_w


def flywheel_power_engine_off_w(supply: NodeSupply, abs_tau, pwr_c3):
    """Flywheel power [W] with the engine at rest: the output's lever power and what the
    flywheel supplies beyond it."""
    return pwr_c3 + abs_tau * supply.flywheel_per_tau + supply.flywheel_w


def ring_torque_at_engine_power_nm(params: PSFHV, state: dict, pwr_engine_w):
    """The ring torque tau >= 0 [N m] at which a running engine delivers ``pwr_engine_w``
    [W] at the lever ``state`` (:func:`lever_state`): the inverse of the booking rule.
    Meaningful where f2 w_e + L > 0."""
    supply = node_supply(params, state["loss_pgs"] + state["loss_cvt"], engine_on=True)
    return (pwr_engine_w - supply.engine_w) / (state["f2_omega_e"] + supply.engine_per_tau)


def ring_torque_at_flywheel_power_nm(params: PSFHV, omega_c3_rad_s, loss_per_tau, pwr_fw_w):
    """The ring torque tau >= 0 [N m] at which the flywheel, engine off, delivers
    ``pwr_fw_w`` [W] (lever, losses and auxiliaries), at output speed [rad/s] and loss
    per torque [W/(N m)]: the inverse of the booking rule."""
    supply = node_supply(params, loss_per_tau, engine_on=False)
    return (pwr_fw_w - supply.flywheel_w) / (
        (params.design.k3 + 1.0) * omega_c3_rad_s + supply.flywheel_per_tau
    )


def spin_loss_w(params: PSFHV, omega_c2_rad_s, *, xp=NUMPY):
    """Flywheel spin loss [W] at carrier-2 speed [rad/s] (rotor at k_fw w_c2)."""
    return flywheel_model.spin_loss_w(params.flywheel, omega_c2_rad_s * params.design.k_fw, xp=xp)


def _through_final_drive(params: PSFHV, xp, pwr_c3):
    """Power [W] at the wheels for a carrier-3 power [W] (x eta_fd forward, / backward)."""
    eta_fd = params.vehicle.final_drive_efficiency
    return xp.where(pwr_c3 >= 0, pwr_c3 * eta_fd, pwr_c3 / eta_fd)


def _finish(params: PSFHV, xp, out: dict, pwr_wheel, pwr_fw_brake=None):
    """Shared bookkeeping: final drive, brake, spin loss, flywheel brake, SOC rate. Without
    a wheel power [W] (``None``) the wheels take all the transmission gives (no friction
    brake); without a flywheel-brake power [W] the flywheel brake is released."""
    pwr_c3 = out["pwr_c3_w"]
    pwr_trans_wheel = _through_final_drive(params, xp, pwr_c3)
    out["pwr_loss_fd_w"] = pwr_c3 - pwr_trans_wheel
    if pwr_wheel is None:
        pwr_wheel = pwr_trans_wheel
    out["pwr_wheel_w"] = pwr_wheel + 0.0 * pwr_c3
    out["pwr_brake_w"] = pwr_trans_wheel - pwr_wheel
    out["pwr_spin_w"] = spin_loss_w(params, out["omega_c2_rad_s"], xp=xp)
    energy_max_j = params.flywheel.energy_max_j
    if pwr_fw_brake is None:
        out["pwr_fw_brake_w"] = 0.0 * pwr_c3
        out["soc_rate_per_s"] = -(out["pwr_fw_w"] + out["pwr_spin_w"]) / energy_max_j
    else:
        out["pwr_fw_brake_w"] = pwr_fw_brake + 0.0 * pwr_c3
        out["soc_rate_per_s"] = (
            -(out["pwr_fw_w"] + out["pwr_spin_w"] + out["pwr_fw_brake_w"]) / energy_max_j
        )
    return out


def lever_powers(
    params: PSFHV,
    state: dict,
    tau_nm,
    omega_c3_rad_s,
    omega_c2_rad_s,
    *,
    engine_on: bool,
    pwr_wheel_w=None,
    abs_tau_nm=None,
    pwr_fw_brake_w=None,
    xp=NUMPY,
) -> dict:
    """The power columns of :data:`POWER_KEYS` but fuel [W], for ring torque ``tau_nm``
    [N m] at the lever ``state`` (:func:`lever_state`), with the booking rule of
    :func:`node_supply`; plus ``omega_c2_rad_s``, ``soc_rate_per_s`` [1/s].

    ``pwr_engine_w`` is the engine's lever power and what it supplies. Engine on, the
    flywheel's lever power is tau f1 w_c2; engine off (w_e = 0) it is the output's,
    tau f3 w_c3. ``pwr_wheel_w`` [W] (the demand) sets the friction brake; ``None``: no
    brake. ``abs_tau_nm`` passes |tau| in when the caller has it (one |.| branch per
    evaluation for the NLP). ``pwr_fw_brake_w`` [W] is what the flywheel brake dissipates
    (entering the held mode, :mod:`~psfhv_opt.powertrain.held`); the SOC rate is then
    -(P_fw + P_spin + P_fw_brake) / E_max.
    """
    aux_w = params.vehicle.aux_power_w
    tau = tau_nm
    abs_tau = xp.abs(tau) if abs_tau_nm is None else abs_tau_nm
    loss_per_tau = state["loss_pgs"] + state["loss_cvt"]
    supply = node_supply(params, loss_per_tau, engine_on)
    pwr_c3 = tau * state["f3"] * omega_c3_rad_s
    if engine_on:
        zero = 0.0 * tau
        pwr_engine = engine_power_w(supply, tau, abs_tau, state["f2_omega_e"])
        pwr_fw = tau * state["f1"] * omega_c2_rad_s
    else:
        zero = 0.0 * state["f2_omega_e"]  # the shape of the kinematic N
        pwr_engine = zero
        pwr_fw = flywheel_power_engine_off_w(supply, abs_tau, pwr_c3)
    out = {
        "omega_c2_rad_s": omega_c2_rad_s + zero,
        "pwr_engine_w": pwr_engine,
        "pwr_fw_w": pwr_fw,
        "pwr_loss_pgs_w": abs_tau * state["loss_pgs"],
        "pwr_loss_cvt_w": abs_tau * state["loss_cvt"],
        "pwr_aux_w": aux_w + zero,
        "pwr_c3_w": pwr_c3,
    }
    return _finish(params, xp, out, pwr_wheel_w, pwr_fw_brake_w)


def order_columns(powers: dict, feasible) -> dict:
    """The columns of :func:`lever_powers` after the fuel columns, in the evaluations'
    order: lever and losses, the feasibility flag, then final drive, brake, spin, SOC."""
    head = ("pwr_fw_w", "pwr_loss_pgs_w", "pwr_loss_cvt_w", "pwr_aux_w", "pwr_c3_w")
    return {
        **{key: powers[key] for key in head},
        "feasible": feasible,
        **{key: value for key, value in powers.items() if key not in head},
    }


def all_of(xp, first, *flags):
    """Every flag holds (elementwise; numpy bool, or 0/1 expressions)."""
    for flag in flags:
        first = xp.logical_and(first, flag)
    return first
