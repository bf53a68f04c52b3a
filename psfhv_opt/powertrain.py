"""The backward, quasi-static PS-FHV model (MODEL.md section 4), written once.

Every function here takes the array namespace ``xp`` (:mod:`psfhv_opt.backend`, default
numpy): numpy arrays (many candidates at once, for ECMS and DP) or CasADi symbols (the
NLP). Inputs broadcast against each other. The design ratios (k1, k2, k3, k_fd, k_fw) and
the flywheel inertia may be CasADi symbols too (:meth:`psfhv_opt.params.PSFHV.symbolic`).
The lean functions (``*_rates*``) and :func:`evaluate` are numpy only.

Sign and loss conventions (docs/model.md):

* ``tau_nm`` is the internal torque on ring 3; the output gets f3*tau, the engine node
  supplies f2*tau and the flywheel node f1*tau (lossless lever).
* Transmission losses are ``|tau| * L(N, speeds)``: (1 - eta_pgs) times the lever
  throughput (half the sum of absolute port powers) plus (1 - eta_cvt(N)) times the power
  through the CVT, |tau * N * omega_r| (``loss_model="throughput"``), or the paper's
  lumped (1 - eta_pgs eta_cvt) |P_out| (``loss_model="lumped"``). They are always >= 0 and
  are supplied by the engine when it runs, by the flywheel when the engine is off.
* The final drive multiplies power by eta_fd when it flows to the wheels and divides by it
  when it flows back.
* The 700 W auxiliary load is drawn from the engine when it runs and from the flywheel
  when the engine is off.
* Friction brakes take, in braking, what the powertrain does not: with the engine off the
  flywheel takes ``regen_fraction`` of the braking torque; with the engine on the
  transmission regenerates down to the engine's fuel-cut (motoring) torque.
* Flywheel: dE/dt = -(pwr_fw_w + pwr_spin_w), evaluated at the start of each step.

Engine on is one body in two parts: the lever and loss part (``_engine_on_lever``) and the
engine maps at given operating points (``_engine_on_maps``). The full and lean
evaluations run the maps on every candidate; :func:`engine_on_rates_feasible` runs them
only where the lever part leaves a candidate feasible.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from psfhv_opt import kinematics
from psfhv_opt.backend import NUMPY
from psfhv_opt.components import engine as engine_model
from psfhv_opt.components import flywheel as flywheel_model
from psfhv_opt.components.road_load import grade_angle_rad, road_demand
from psfhv_opt.components.transmission import cvt_efficiency
from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import PSFHV

__all__ = [
    "Mode",
    "StepDemand",
    "wheel_demand",
    "final_drive_demand",
    "cycle_demand",
    "ring_torque_demand_nm",
    "omega_c2_rad_s_from_soc",
    "evaluate_engine_on",
    "engine_on_rates",
    "engine_on_rates_feasible",
    "evaluate_engine_off",
    "engine_off_rates",
    "transmission_loss_per_torque",
    "lever_state",
    "engine_off_lever_state",
    "NodeSupply",
    "node_supply",
    "ring_torque_at_engine_power_nm",
    "ring_torque_at_flywheel_power_nm",
    "lever_powers",
    "wheel_torque_nm",
    "vehicle_speed_mps",
    "spin_loss_w",
    "evaluate",
    "classify_mode",
    "POWER_KEYS",
]

_F2_EPS = 1e-9  # below this |f2| the engine node is treated as decoupled (N = N_en)
_TORQUE_TOL_NM = 1e-6


class Mode(enum.IntEnum):
    """Driving mode of one step (paper Figs. 6-7, plus braking and standstill)."""

    STANDSTILL = 0  # engine off, car at rest; the flywheel carries the auxiliaries
    FLYWHEEL_DRIVE = 1  # engine off, flywheel drives
    REGEN = 2  # engine off, braking into the flywheel
    ASSIST = 3  # engine on, flywheel also drives
    ENGINE_DRIVE = 4  # engine on, flywheel (nearly) neutral
    RECHARGE = 5  # engine on, flywheel absorbs
    ENGINE_BRAKING = 6  # engine on while the car brakes


#: Power columns [W] of an evaluation, as returned by :func:`evaluate_engine_on` and
#: :func:`evaluate_engine_off`.
POWER_KEYS = (
    "pwr_fuel_w", "pwr_engine_w", "pwr_loss_engine_w", "pwr_fw_w", "pwr_spin_w",
    "pwr_loss_pgs_w", "pwr_loss_cvt_w", "pwr_loss_fd_w", "pwr_brake_w", "pwr_aux_w",
    "pwr_c3_w", "pwr_wheel_w",
)


@dataclass(frozen=True)
class StepDemand:
    """What the wheels ask of the powertrain over each step (arrays of equal length).

    From :func:`cycle_demand` with a symbolic k_fd (:meth:`PSFHV.symbolic`, a CasADi
    ``xp``), ``omega_c3_rad_s`` and ``torque_c3_nm`` are CasADi columns and the rest stays
    numpy (:meth:`at` is for numeric demands).
    """

    dt_s: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    grade_rad: np.ndarray
    omega_c3_rad_s: np.ndarray  # output (carrier 3) speed
    torque_c3_nm: np.ndarray  # transmission output torque with final-drive loss, no brake
    pwr_wheel_w: np.ndarray  # power the tyres need, T_wheel * omega_wheel
    pwr_inertia_w: np.ndarray
    pwr_rolling_w: np.ndarray
    pwr_aero_w: np.ndarray
    pwr_grade_w: np.ndarray

    @property
    def n_steps(self) -> int:
        return int(np.size(self.dt_s))

    def at(self, k) -> "StepDemand":
        """The demand at step index k (an int or an index array)."""
        return StepDemand(**{name: np.asarray(getattr(self, name))[k]
                             for name in self.__dataclass_fields__})


def wheel_demand(params: PSFHV, speed_mps, accel_mps2, grade_rad=0.0, dt_s=1.0, *,
                 xp=NUMPY) -> StepDemand:
    """Wheel and carrier-3 speed and torque demands for given motion [SI units].

    The motion is numeric; with a CasADi ``xp`` and a symbolic k_fd, ``omega_c3_rad_s``
    and ``torque_c3_nm`` are CasADi column vectors and every other field stays numpy.
    """
    road = road_demand(params.vehicle, speed_mps, accel_mps2, grade_rad)
    shape = np.broadcast(road.speed_mps, np.asarray(accel_mps2), np.asarray(grade_rad),
                         np.asarray(dt_s)).shape
    full = lambda x: np.broadcast_to(np.asarray(x, dtype=float), shape).copy()  # noqa: E731
    omega_c3, torque_c3 = final_drive_demand(params, full(road.omega_wheel_rad_s),
                                             full(road.torque_wheel_nm), xp=xp)
    return StepDemand(
        dt_s=full(dt_s), speed_mps=full(road.speed_mps), accel_mps2=full(accel_mps2),
        grade_rad=full(grade_rad), omega_c3_rad_s=omega_c3, torque_c3_nm=torque_c3,
        pwr_wheel_w=full(road.pwr_wheel_w), pwr_inertia_w=full(road.pwr_inertia_w),
        pwr_rolling_w=full(road.pwr_rolling_w), pwr_aero_w=full(road.pwr_aero_w),
        pwr_grade_w=full(road.pwr_grade_w))


def final_drive_demand(params: PSFHV, omega_wheel_rad_s, torque_wheel_nm, *, xp=NUMPY):
    """Carrier-3 speed [rad/s] and torque [N m] for a wheel speed [rad/s] and torque [N m].

    omega_c3 = k_fd omega_wheel; the torque carries the final-drive loss, divided by
    eta_fd when the wheels are driven and multiplied by it when they drive (braking).
    """
    k_fd, eta_fd = params.design.k_fd, params.vehicle.final_drive_efficiency
    torque = torque_wheel_nm
    return (k_fd * omega_wheel_rad_s,
            xp.where(torque >= 0, torque / (k_fd * eta_fd), torque * eta_fd / k_fd))


def cycle_demand(params: PSFHV, cycle: DriveCycle, *, xp=NUMPY) -> StepDemand:
    """Per-step demands of a drive cycle (mean speed, mean acceleration per step)."""
    return wheel_demand(params, cycle.step_speed_mps, cycle.step_accel_mps2,
                        grade_angle_rad(cycle.step_grade_percent), cycle.dt_s, xp=xp)


def ring_torque_demand_nm(params: PSFHV, torque_c3_nm, f3=None, *, xp=NUMPY):
    """The ring-3 torque tau [N m] the wheels ask for, T_c3 / f3 (f3 = k3 + 1 for every N).

    ``f3`` [-] may pass in the lever's f3 in the candidates' precision (float32 in DP), so
    that tau has that precision too.
    """
    return torque_c3_nm / (params.design.k3 + 1.0 if f3 is None else f3)


def omega_c2_rad_s_from_soc(params: PSFHV, soc, *, xp=NUMPY):
    """Carrier-2 speed [rad/s] at flywheel SOC [-]."""
    return flywheel_model.omega_fw_rad_s_from_soc(params.flywheel, soc, xp=xp) / params.design.k_fw


def transmission_loss_per_torque(params: PSFHV, n_ratio, omega_e, omega_c2, omega_c3, f1, f3,
                                 f2_omega_e, *, xp=NUMPY):
    """Transmission loss per unit |tau| [W/(N m)], split into (PGS, CVT).

    Speeds [rad/s]; ``f2_omega_e`` is f2 * omega_e [rad/s] in product form. Public so that
    every analysis (cycle model, performance runs) charges losses by the same rule.
    """
    design, trans = params.design, params.transmission
    if trans.loss_model == "lumped":
        out_per_tau = xp.abs(f3 * omega_c3)
        eta_cvt = cvt_efficiency(trans, n_ratio, xp=xp)
        return ((1.0 - trans.pgs_efficiency) * out_per_tau,
                trans.pgs_efficiency * (1.0 - eta_cvt) * out_per_tau)
    _, omega_r = kinematics.sun_ring_speeds(design.k1, design.k2, omega_e, omega_c2, xp=xp)
    throughput = 0.5 * (xp.abs(f2_omega_e) + xp.abs(f1 * omega_c2) + xp.abs(f3 * omega_c3))
    pgs = (1.0 - trans.pgs_efficiency) * throughput
    cvt = (1.0 - cvt_efficiency(trans, n_ratio, xp=xp)) * xp.abs(n_ratio * omega_r)
    return pgs, cvt


def lever_state(params: PSFHV, omega_c3_rad_s, omega_c2_rad_s, n_ratio, omega_e_rad_s=None,
                *, xp=NUMPY) -> dict:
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
        state["coupled"] = xp.abs(f2) > _F2_EPS
        omega_e_rad_s = f2_omega_e / xp.where(state["coupled"], f2, _F2_EPS)
        n_ratio = xp.clip(n_ratio, design.n_min, design.n_max)
    state["omega_e"] = omega_e_rad_s
    state["loss_pgs"], state["loss_cvt"] = transmission_loss_per_torque(
        params, n_ratio, omega_e_rad_s, omega_c2_rad_s, omega_c3_rad_s, f1, f3, f2_omega_e, xp=xp)
    return state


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


def _engine_power_w(supply: NodeSupply, tau, abs_tau, f2_omega_e):
    """Engine power [W]: its lever power tau f2 w_e and what it supplies beyond it."""
    return tau * f2_omega_e + abs_tau * supply.engine_per_tau + supply.engine_w


def _flywheel_power_engine_off_w(supply: NodeSupply, abs_tau, pwr_c3):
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
    return (pwr_fw_w - supply.flywheel_w) / ((params.design.k3 + 1.0) * omega_c3_rad_s
                                             + supply.flywheel_per_tau)


def wheel_torque_nm(params: PSFHV, torque_c3_nm, *, xp=NUMPY):
    """Wheel torque [N m] from a carrier-3 torque [N m]: x k_fd, and x eta_fd when the
    transmission drives the wheels, / eta_fd when they drive it (the inverse of
    :func:`final_drive_demand`)."""
    k_fd, eta_fd = params.design.k_fd, params.vehicle.final_drive_efficiency
    return xp.where(torque_c3_nm >= 0, torque_c3_nm * k_fd * eta_fd, torque_c3_nm * k_fd / eta_fd)


def vehicle_speed_mps(params: PSFHV, omega_c3_rad_s, *, xp=NUMPY):
    """Vehicle speed [m/s] at output (carrier-3) speed [rad/s]: w_c3 r / k_fd."""
    return omega_c3_rad_s * params.vehicle.wheel_radius_m / params.design.k_fd


def spin_loss_w(params: PSFHV, omega_c2_rad_s, *, xp=NUMPY):
    """Flywheel spin loss [W] at carrier-2 speed [rad/s] (rotor at k_fw w_c2)."""
    return flywheel_model.spin_loss_w(params.flywheel, omega_c2_rad_s * params.design.k_fw, xp=xp)


def _through_final_drive(params: PSFHV, xp, pwr_c3):
    """Power [W] at the wheels for a carrier-3 power [W] (x eta_fd forward, / backward)."""
    eta_fd = params.vehicle.final_drive_efficiency
    return xp.where(pwr_c3 >= 0, pwr_c3 * eta_fd, pwr_c3 / eta_fd)


def _finish(params: PSFHV, xp, out: dict, pwr_wheel):
    """Shared bookkeeping: final drive, brake, spin loss, SOC rate. Without a wheel power
    [W] (``None``) the wheels take all the transmission gives (no friction brake)."""
    pwr_c3 = out["pwr_c3_w"]
    pwr_trans_wheel = _through_final_drive(params, xp, pwr_c3)
    out["pwr_loss_fd_w"] = pwr_c3 - pwr_trans_wheel
    if pwr_wheel is None:
        pwr_wheel = pwr_trans_wheel
    out["pwr_wheel_w"] = pwr_wheel + 0.0 * pwr_c3
    out["pwr_brake_w"] = pwr_trans_wheel - pwr_wheel
    out["pwr_spin_w"] = spin_loss_w(params, out["omega_c2_rad_s"], xp=xp)
    out["soc_rate_per_s"] = -(out["pwr_fw_w"] + out["pwr_spin_w"]) / params.flywheel.energy_max_j
    return out


def lever_powers(params: PSFHV, state: dict, tau_nm, omega_c3_rad_s, omega_c2_rad_s, *,
                 engine_on: bool, pwr_wheel_w=None, abs_tau_nm=None, xp=NUMPY) -> dict:
    """The power columns of :data:`POWER_KEYS` but fuel [W], for ring torque ``tau_nm``
    [N m] at the lever ``state`` (:func:`lever_state`), with the booking rule of
    :func:`node_supply`; plus ``omega_c2_rad_s``, ``soc_rate_per_s`` [1/s].

    ``pwr_engine_w`` is the engine's lever power and what it supplies. Engine on, the
    flywheel's lever power is tau f1 w_c2; engine off (w_e = 0) it is the output's,
    tau f3 w_c3. ``pwr_wheel_w`` [W] (the demand) sets the friction brake; ``None``: no
    brake. ``abs_tau_nm`` passes |tau| in when the caller has it (one |.| branch per
    evaluation for the NLP).
    """
    aux_w = params.vehicle.aux_power_w
    tau = tau_nm
    abs_tau = xp.abs(tau) if abs_tau_nm is None else abs_tau_nm
    loss_per_tau = state["loss_pgs"] + state["loss_cvt"]
    supply = node_supply(params, loss_per_tau, engine_on)
    pwr_c3 = tau * state["f3"] * omega_c3_rad_s
    if engine_on:
        zero = 0.0 * tau
        pwr_engine = _engine_power_w(supply, tau, abs_tau, state["f2_omega_e"])
        pwr_fw = tau * state["f1"] * omega_c2_rad_s
    else:
        zero = 0.0 * state["f2_omega_e"]  # the shape of the kinematic N
        pwr_engine = zero
        pwr_fw = _flywheel_power_engine_off_w(supply, abs_tau, pwr_c3)
    out = {
        "omega_c2_rad_s": omega_c2_rad_s + zero,
        "pwr_engine_w": pwr_engine,
        "pwr_fw_w": pwr_fw,
        "pwr_loss_pgs_w": abs_tau * state["loss_pgs"],
        "pwr_loss_cvt_w": abs_tau * state["loss_cvt"],
        "pwr_aux_w": aux_w + zero,
        "pwr_c3_w": pwr_c3,
    }
    return _finish(params, xp, out, pwr_wheel_w)


def _in_order(powers: dict, feasible) -> dict:
    """The columns of :func:`lever_powers` after the fuel columns, in the evaluations'
    order: lever and losses, the feasibility flag, then final drive, brake, spin, SOC."""
    head = ("pwr_fw_w", "pwr_loss_pgs_w", "pwr_loss_cvt_w", "pwr_aux_w", "pwr_c3_w")
    return {**{key: powers[key] for key in head}, "feasible": feasible,
            **{key: value for key, value in powers.items() if key not in head}}


def _braking_tau(xp, aux_w, tau_demand, f2_omega_e, loss_per_tau, torque_motoring, omega_e_map):
    """Ring-3 torque [N m] of a braking engine-on candidate (tau_demand < 0).

    The transmission regenerates down to the fuel-cut engine torque; the friction brake
    takes the rest (the branch fmax). tau_cut <= 0 by construction (motoring torque < 0,
    auxiliaries >= 0): its clamp only guards.
    """
    absorb = f2_omega_e - loss_per_tau
    absorb_safe = xp.where(absorb > 0, absorb, 1.0)
    tau_cut = xp.where(absorb > 0, (torque_motoring * omega_e_map - aux_w) / absorb_safe, 0.0)
    return xp.fmax(tau_demand, xp.clip(tau_cut, None, 0.0))


def _all(xp, first, *flags):
    """Every flag holds (elementwise; numpy bool, or 0/1 expressions)."""
    for flag in flags:
        first = xp.logical_and(first, flag)
    return first


def _first_column(xp, f3):
    """f3 = k3 + 1 for every N: its first column holds every value (numpy; fewer divisions)."""
    return f3[..., :1] if xp.is_numpy and np.ndim(f3) > 0 else f3


def _engine_on_lever(params: PSFHV, xp, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s, n_ratio):
    """Engine on, first part: lever, engine speed, losses, ring torque (braking branch
    included), engine power and torque, and every limit except the WOT curve (``ok``).

    The engine-map inputs are clamped (``omega_e_map``) so that infeasible candidates stay
    finite. Shared by the full, lean and pruned evaluations.
    """
    design, eng, aux_w = params.design, params.engine, params.vehicle.aux_power_w
    lever = lever_state(params, omega_c3_rad_s, omega_c2_rad_s, n_ratio, xp=xp)
    f2_omega_e, omega_e = lever["f2_omega_e"], lever["omega_e"]
    omega_e_map = xp.clip(omega_e, eng.omega_idle_rad_s, eng.omega_max_rad_s)
    loss_per_tau = lever["loss_pgs"] + lever["loss_cvt"]
    tau_demand = ring_torque_demand_nm(params, torque_c3_nm, f3=_first_column(xp, lever["f3"]))
    torque_motoring = engine_model.motoring_torque_nm(eng, omega_e_map, xp=xp)
    if not xp.is_numpy:
        tau = xp.where(tau_demand < 0, _braking_tau(xp, aux_w, tau_demand, f2_omega_e,
                                                    loss_per_tau, torque_motoring, omega_e_map),
                       tau_demand)
    elif not (braking := np.asarray(tau_demand < 0)).any():
        tau = tau_demand  # no candidate brakes: the demand, in its (smaller) shape
    else:
        tau_braking = _braking_tau(xp, aux_w, tau_demand, f2_omega_e, loss_per_tau,
                                   torque_motoring, omega_e_map)
        tau = tau_braking if braking.all() else np.where(braking, tau_braking, tau_demand)
    abs_tau = xp.abs(tau)
    pwr_engine = _engine_power_w(node_supply(params, loss_per_tau, engine_on=True), tau, abs_tau,
                                 f2_omega_e)
    torque_e = pwr_engine / omega_e_map  # omega_e_map >= idle > 0
    ok = _all(xp, omega_e >= eng.omega_idle_rad_s, omega_e <= eng.omega_max_rad_s,
              torque_e >= torque_motoring - _TORQUE_TOL_NM,
              _all(xp, n_ratio >= design.n_min - 1e-12, n_ratio <= design.n_max + 1e-12,
                   lever["coupled"]))
    return {**lever, "omega_e_map": omega_e_map, "tau": tau, "abs_tau": abs_tau,
            "pwr_engine": pwr_engine, "torque_e": torque_e, "torque_motoring": torque_motoring,
            "ok": ok}


def _engine_on_maps(params: PSFHV, xp, omega_e_map, torque_e, torque_motoring):
    """Engine on, second part: WOT torque [N m] and fuel power [W] at these operating points
    (engine speed [rad/s] within [idle, max], brake torque and motoring torque [N m])."""
    eng = params.engine
    torque_wot = engine_model.wot_torque_nm(eng, omega_e_map, xp=xp)
    torque_e_map = xp.clip(torque_e, torque_motoring, torque_wot)
    pwr_fuel = engine_model.fuel_power_w(eng, omega_e_map, torque_e_map, torque_wot_nm=torque_wot,
                                         torque_friction_nm=-torque_motoring, xp=xp)
    return torque_wot, pwr_fuel


def _engine_on_core(params: PSFHV, xp, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s, n_ratio):
    """Both parts on every candidate, and the feasibility flag."""
    core = _engine_on_lever(params, xp, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s, n_ratio)
    torque_wot, core["pwr_fuel"] = _engine_on_maps(params, xp, core["omega_e_map"],
                                                   core["torque_e"], core["torque_motoring"])
    core["feasible"] = xp.logical_and(core["ok"], core["torque_e"] <= torque_wot + _TORQUE_TOL_NM)
    return core


def evaluate_engine_on(params: PSFHV, omega_c3_rad_s, torque_c3_nm, pwr_wheel_w,
                       omega_c2_rad_s, n_ratio, *, xp=NUMPY) -> dict:
    """Engine-on candidates at CVT ratio N [-]; returns a dict of arrays (units in keys).

    The engine speed follows from the lever (product form f2 w_e = f3 w_c3 - f1 w_c2, so
    N near N_en never blows up), and the engine torque from the power balance. ``feasible``
    is False where N, engine speed or engine torque leave their limits.
    """
    core = _engine_on_core(params, xp, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s, n_ratio)
    tau, abs_tau, pwr_fuel = core["tau"], core["abs_tau"], core["pwr_fuel"]
    if xp.is_numpy and np.shape(tau) != np.shape(core["f2_omega_e"]):
        # Every candidate its own entry (the lever part keeps one column when none brakes).
        zero = 0.0 * core["f2_omega_e"]
        tau, abs_tau = tau + zero, abs_tau + zero
    powers = lever_powers(params, core, tau, omega_c3_rad_s, omega_c2_rad_s, engine_on=True,
                          pwr_wheel_w=pwr_wheel_w, abs_tau_nm=abs_tau, xp=xp)
    out = {
        "engine_on": 1.0 + 0.0 * tau,
        "n_ratio": n_ratio + 0.0 * tau,
        "omega_c2_rad_s": powers.pop("omega_c2_rad_s"),
        "omega_e_rad_s": core["omega_e"],
        "torque_e_nm": core["torque_e"],
        "tau_nm": tau,
        "pwr_fuel_w": pwr_fuel,
        "fuel_rate_g_s": pwr_fuel / params.fuel.lower_heating_value_j_per_kg * 1e3,
        "pwr_engine_w": powers.pop("pwr_engine_w"),
    }
    out["pwr_loss_engine_w"] = pwr_fuel - out["pwr_engine_w"]
    out.update(_in_order(powers, core["feasible"]))
    if xp.is_numpy:
        out["feasible"] = np.asarray(core["feasible"], dtype=bool)
        out["engine_on"] = np.asarray(out["engine_on"], dtype=bool)
    return out


def engine_on_rates(params: PSFHV, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s,
                    n_ratio) -> dict:
    """Only what an optimiser needs from engine-on candidates (numpy; broadcasting).

    Returns ``fuel_rate_g_s`` [g/s], ``soc_rate_per_s`` [1/s] and ``feasible`` (bool),
    with the same values as :func:`evaluate_engine_on`, without the power bookkeeping.
    The spin loss is evaluated on ``omega_c2_rad_s`` before broadcasting (it depends on
    the flywheel speed alone).
    """
    core = _engine_on_core(params, NUMPY, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s, n_ratio)
    pwr_spin = spin_loss_w(params, omega_c2_rad_s)
    pwr_fw = core["tau"] * core["f1"] * omega_c2_rad_s
    return {
        "fuel_rate_g_s": core["pwr_fuel"] / params.fuel.lower_heating_value_j_per_kg * 1e3,
        "soc_rate_per_s": -(pwr_fw + pwr_spin) / params.flywheel.energy_max_j,
        "feasible": np.asarray(core["feasible"], dtype=bool),
    }


def engine_on_rates_feasible(params: PSFHV, omega_c3_rad_s, torque_c3_nm,
                             omega_c2_rad_s, n_ratio):
    """The feasible engine-on candidates on a flywheel-speed x ratio grid (numpy).

    For one step (the DP): ``omega_c3_rad_s`` [rad/s] and ``torque_c3_nm`` [N m] are the
    step's scalars, ``omega_c2_rad_s`` [rad/s] has shape (S, 1) and ``n_ratio`` [-] shape
    (R,); the dtype of these arrays is the working precision. For many steps (ECMS):
    ``omega_c3_rad_s``, ``torque_c3_nm`` and ``omega_c2_rad_s`` are columns of shape (S, 1),
    one row per (step, SOC). Returns ``(index, fuel_rate_g_s,
    soc_rate_per_s)``: the ascending flat indices into the (S, R) grid of the candidates
    that :func:`engine_on_rates` marks feasible, and their rates [g/s], [1/s], with the
    same values (the same body, with the engine maps evaluated at fewer points).

    Why it is faster: the WOT curve and the fuel map (a power and a log per element) are
    evaluated only where the lever part leaves the candidate feasible and the torque lies
    below torque_max_nm (the peak of the WOT curve), about half the grid on UDDS; when
    the step does not brake, the ring torque is one scalar.
    """
    omega_c2_rad_s = np.asarray(omega_c2_rad_s)
    lever = _engine_on_lever(params, NUMPY, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s,
                             np.asarray(n_ratio))
    # The WOT curve peaks at torque_max_nm: above it (+ tolerance) nothing is feasible.
    maybe = np.logical_and(lever["ok"],
                           lever["torque_e"] <= params.engine.torque_max_nm + _TORQUE_TOL_NM)
    index = np.flatnonzero(maybe)
    tau, f1 = lever["tau"], lever["f1"]
    omega_e_map, torque_e, torque_motoring = (np.take(lever[key], index) for key in (
        "omega_e_map", "torque_e", "torque_motoring"))
    del lever, maybe  # the full-grid arrays go before the maps run: a smaller working set
    torque_wot, pwr_fuel = _engine_on_maps(params, NUMPY, omega_e_map, torque_e, torque_motoring)
    feasible = np.flatnonzero(torque_e <= torque_wot + _TORQUE_TOL_NM)
    index = np.take(index, feasible)
    pwr_spin = spin_loss_w(params, omega_c2_rad_s)
    soc_rate = -(tau * f1 * omega_c2_rad_s + pwr_spin) / params.flywheel.energy_max_j
    fuel_rate = np.take(pwr_fuel, feasible) / params.fuel.lower_heating_value_j_per_kg * 1e3
    return index, fuel_rate, np.take(soc_rate, index)


def engine_off_lever_state(params: PSFHV, omega_c3_rad_s, omega_c2_rad_s, *, xp=NUMPY) -> dict:
    """The lever with the engine held at rest (w_e = 0): the CVT ratio ``n_ratio`` [-] that
    f1(N) w_c2 = f3 w_c3 asks for, and the keys of :func:`lever_state` (``f2_omega_e`` and
    ``omega_e`` are 0, ``f3`` is the scalar k3 + 1)."""
    design = params.design
    f3 = design.k3 + 1.0
    n_ratio = kinematics.cvt_ratio_for_engine_off(design.k1, design.k2, design.k3,
                                                  omega_c3_rad_s, omega_c2_rad_s, xp=xp)
    f1 = kinematics.lever_f1(design.k1, design.k2, design.k3, n_ratio, xp=xp)
    zero = 0.0 * n_ratio
    # The CVT map is only defined on its range; out-of-range N is infeasible anyway.
    n_map = xp.clip(n_ratio, design.n_min, design.n_max)
    loss_pgs, loss_cvt = transmission_loss_per_torque(params, n_map, zero, omega_c2_rad_s,
                                                      omega_c3_rad_s, f1, f3, zero, xp=xp)
    return {"n_ratio": n_ratio, "f1": f1, "f3": f3, "f2_omega_e": zero, "omega_e": zero,
            "loss_pgs": loss_pgs, "loss_cvt": loss_cvt}


def _engine_off_core(params: PSFHV, xp, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s,
                     regen_fraction):
    """The engine-off quantities every caller needs (shared by the full and lean paths)."""
    design = params.design
    lever = engine_off_lever_state(params, omega_c3_rad_s, omega_c2_rad_s, xp=xp)
    n_ratio = lever["n_ratio"]
    tau_demand = ring_torque_demand_nm(params, torque_c3_nm)
    tau = xp.where(tau_demand < 0, regen_fraction * tau_demand, tau_demand)
    # A flywheel at rest holds the engine at rest only while the car stands still.
    feasible = _all(xp, n_ratio >= design.n_min - 1e-12, n_ratio <= design.n_max + 1e-12,
                    xp.logical_or(omega_c2_rad_s > 0, omega_c3_rad_s <= 0))
    return {**lever, "zero": lever["f2_omega_e"], "tau": tau, "feasible": feasible}


def _engine_off_flywheel_power_w(params: PSFHV, xp, core: dict, omega_c3_rad_s):
    """The flywheel power [W] of an engine-off core (the lean path's only power)."""
    supply = node_supply(params, core["loss_pgs"] + core["loss_cvt"], engine_on=False)
    pwr_c3 = core["tau"] * core["f3"] * omega_c3_rad_s
    return _flywheel_power_engine_off_w(supply, xp.abs(core["tau"]), pwr_c3)


def evaluate_engine_off(params: PSFHV, omega_c3_rad_s, torque_c3_nm, pwr_wheel_w,
                        omega_c2_rad_s, regen_fraction=1.0, *, xp=NUMPY) -> dict:
    """Engine off (w_e = 0): N follows from f1(N) w_c2 = f3 w_c3; the flywheel supplies all.

    ``regen_fraction`` in [0, 1] is the share of a braking torque the flywheel takes; the
    friction brake takes the rest. ``feasible`` is False where the needed N leaves the CVT
    range (the flywheel is too slow for the car speed).
    """
    core = _engine_off_core(params, xp, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s,
                            regen_fraction)
    zero = core["zero"]
    powers = lever_powers(params, core, core["tau"], omega_c3_rad_s, omega_c2_rad_s,
                          engine_on=False, pwr_wheel_w=pwr_wheel_w, xp=xp)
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
    out.update(_in_order(powers, core["feasible"]))
    if xp.is_numpy:
        out["feasible"] = np.asarray(core["feasible"], dtype=bool)
        out["engine_on"] = np.asarray(out["engine_on"], dtype=bool)
    return out


def engine_off_rates(params: PSFHV, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s,
                     regen_fraction=1.0) -> dict:
    """Only what an optimiser needs from engine-off candidates (numpy; broadcasting).

    Returns ``soc_rate_per_s`` [1/s], ``n_ratio`` [-] and ``feasible`` (bool), with the
    same values as :func:`evaluate_engine_off` (no fuel: the engine is off), without the
    power bookkeeping.
    """
    core = _engine_off_core(params, NUMPY, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s,
                            regen_fraction)
    omega_c2 = omega_c2_rad_s + core["zero"]
    pwr_fw = _engine_off_flywheel_power_w(params, NUMPY, core, omega_c3_rad_s)
    pwr_spin = spin_loss_w(params, omega_c2)
    return {"soc_rate_per_s": -(pwr_fw + pwr_spin) / params.flywheel.energy_max_j,
            "n_ratio": core["n_ratio"], "feasible": np.asarray(core["feasible"], dtype=bool)}


def evaluate(params: PSFHV, demand: StepDemand, soc, engine_on, n_ratio,
             regen_fraction=1.0) -> dict:
    """Evaluate decisions (engine on/off, N where on) at SOC [-]; numpy only, broadcasting.

    Where the engine is off, ``n_ratio`` is ignored and the kinematic N is returned.
    """
    omega_c2 = omega_c2_rad_s_from_soc(params, np.asarray(soc, dtype=float))
    args = (demand.omega_c3_rad_s, demand.torque_c3_nm, demand.pwr_wheel_w, omega_c2)
    on = evaluate_engine_on(params, *args, np.asarray(n_ratio, dtype=float))
    off = evaluate_engine_off(params, *args, regen_fraction)
    mask = np.asarray(engine_on, dtype=bool)
    return {key: np.where(mask, on[key], off[key]) for key in on}


def classify_mode(speed_mps, engine_on, pwr_c3_w, pwr_fw_w, pwr_aux_w=0.0, rtol: float = 0.02):
    """:class:`Mode` codes from the evaluated powers (numpy).

    With the engine on, the flywheel counts as neutral while |P_fw| <= rtol * |P_c3| + 50 W.
    """
    speed = np.asarray(speed_mps, dtype=float)
    on = np.asarray(engine_on, dtype=bool)
    pwr_c3 = np.asarray(pwr_c3_w, dtype=float)
    pwr_fw = np.asarray(pwr_fw_w, dtype=float)
    neutral = np.abs(pwr_fw) <= rtol * np.abs(pwr_c3) + 50.0
    return np.select(
        [~on & (speed <= 0), ~on & (pwr_c3 >= 0), ~on, pwr_c3 < 0, neutral, pwr_fw > 0],
        [Mode.STANDSTILL, Mode.FLYWHEEL_DRIVE, Mode.REGEN, Mode.ENGINE_BRAKING,
         Mode.ENGINE_DRIVE, Mode.ASSIST],
        default=Mode.RECHARGE,
    ).astype(np.int8)
