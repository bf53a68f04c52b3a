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


def _finish(params: PSFHV, xp, out: dict, pwr_wheel):
    """Shared bookkeeping: final drive, brake, spin loss, SOC rate."""
    eta_fd = params.vehicle.final_drive_efficiency
    pwr_c3 = out["pwr_c3_w"]
    pwr_trans_wheel = xp.where(pwr_c3 >= 0, pwr_c3 * eta_fd, pwr_c3 / eta_fd)
    out["pwr_loss_fd_w"] = pwr_c3 - pwr_trans_wheel
    out["pwr_wheel_w"] = pwr_wheel + 0.0 * pwr_c3
    out["pwr_brake_w"] = pwr_trans_wheel - pwr_wheel
    omega_fw = out["omega_c2_rad_s"] * params.design.k_fw
    out["pwr_spin_w"] = flywheel_model.spin_loss_w(params.flywheel, omega_fw, xp=xp)
    out["soc_rate_per_s"] = -(out["pwr_fw_w"] + out["pwr_spin_w"]) / params.flywheel.energy_max_j
    return out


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
    f1, f2, f3 = kinematics.lever_coefficients(design.k1, design.k2, design.k3, n_ratio, xp=xp)
    f2_omega_e = f3 * omega_c3_rad_s - f1 * omega_c2_rad_s
    coupled = xp.abs(f2) > _F2_EPS
    omega_e = f2_omega_e / xp.where(coupled, f2, _F2_EPS)
    omega_e_map = xp.clip(omega_e, eng.omega_idle_rad_s, eng.omega_max_rad_s)
    n_map = xp.clip(n_ratio, design.n_min, design.n_max)
    loss_pgs, loss_cvt = transmission_loss_per_torque(params, n_map, omega_e, omega_c2_rad_s,
                                                      omega_c3_rad_s, f1, f3, f2_omega_e, xp=xp)
    loss_per_tau = loss_pgs + loss_cvt
    tau_demand = ring_torque_demand_nm(params, torque_c3_nm, f3=_first_column(xp, f3))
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
    pwr_engine = tau * f2_omega_e + abs_tau * loss_per_tau + aux_w
    torque_e = pwr_engine / omega_e_map  # omega_e_map >= idle > 0
    ok = _all(xp, omega_e >= eng.omega_idle_rad_s, omega_e <= eng.omega_max_rad_s,
              torque_e >= torque_motoring - _TORQUE_TOL_NM,
              _all(xp, n_ratio >= design.n_min - 1e-12, n_ratio <= design.n_max + 1e-12,
                   coupled))
    return {"f1": f1, "f3": f3, "f2_omega_e": f2_omega_e, "omega_e": omega_e,
            "omega_e_map": omega_e_map, "loss_pgs": loss_pgs, "loss_cvt": loss_cvt, "tau": tau,
            "abs_tau": abs_tau, "pwr_engine": pwr_engine, "torque_e": torque_e,
            "torque_motoring": torque_motoring, "ok": ok}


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
    aux_w = params.vehicle.aux_power_w
    core = _engine_on_core(params, xp, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s, n_ratio)
    tau, abs_tau, pwr_fuel = core["tau"], core["abs_tau"], core["pwr_fuel"]
    if xp.is_numpy and np.shape(tau) != np.shape(core["f2_omega_e"]):
        # Every candidate its own entry (the lever part keeps one column when none brakes).
        zero = 0.0 * core["f2_omega_e"]
        tau, abs_tau = tau + zero, abs_tau + zero
    out = {
        "engine_on": 1.0 + 0.0 * tau,
        "n_ratio": n_ratio + 0.0 * tau,
        "omega_c2_rad_s": omega_c2_rad_s + 0.0 * tau,
        "omega_e_rad_s": core["omega_e"],
        "torque_e_nm": core["torque_e"],
        "tau_nm": tau,
        "pwr_fuel_w": pwr_fuel,
        "fuel_rate_g_s": pwr_fuel / params.fuel.lower_heating_value_j_per_kg * 1e3,
        "pwr_engine_w": core["pwr_engine"],
        "pwr_loss_engine_w": pwr_fuel - core["pwr_engine"],
        "pwr_fw_w": tau * core["f1"] * omega_c2_rad_s,
        "pwr_loss_pgs_w": abs_tau * core["loss_pgs"],
        "pwr_loss_cvt_w": abs_tau * core["loss_cvt"],
        "pwr_aux_w": aux_w + 0.0 * tau,
        "pwr_c3_w": tau * core["f3"] * omega_c3_rad_s,
        "feasible": core["feasible"],
    }
    out = _finish(params, xp, out, pwr_wheel_w)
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
    pwr_spin = flywheel_model.spin_loss_w(params.flywheel, omega_c2_rad_s * params.design.k_fw)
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
    design = params.design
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
    pwr_spin = flywheel_model.spin_loss_w(params.flywheel, omega_c2_rad_s * design.k_fw)
    soc_rate = -(tau * f1 * omega_c2_rad_s + pwr_spin) / params.flywheel.energy_max_j
    fuel_rate = np.take(pwr_fuel, feasible) / params.fuel.lower_heating_value_j_per_kg * 1e3
    return index, fuel_rate, np.take(soc_rate, index)


def _engine_off_core(params: PSFHV, xp, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s,
                     regen_fraction):
    """The engine-off quantities every caller needs (shared by the full and lean paths)."""
    design, aux_w = params.design, params.vehicle.aux_power_w
    f3 = design.k3 + 1.0
    n_ratio = kinematics.cvt_ratio_for_engine_off(design.k1, design.k2, design.k3,
                                                  omega_c3_rad_s, omega_c2_rad_s, xp=xp)
    f1 = kinematics.lever_f1(design.k1, design.k2, design.k3, n_ratio, xp=xp)
    zero = 0.0 * n_ratio
    # The CVT map is only defined on its range; out-of-range N is infeasible anyway.
    n_map = xp.clip(n_ratio, design.n_min, design.n_max)
    loss_pgs, loss_cvt = transmission_loss_per_torque(params, n_map, zero, omega_c2_rad_s,
                                                      omega_c3_rad_s, f1, f3, zero, xp=xp)
    tau_demand = ring_torque_demand_nm(params, torque_c3_nm)
    tau = xp.where(tau_demand < 0, regen_fraction * tau_demand, tau_demand)
    abs_tau = xp.abs(tau)
    # A flywheel at rest holds the engine at rest only while the car stands still.
    feasible = _all(xp, n_ratio >= design.n_min - 1e-12, n_ratio <= design.n_max + 1e-12,
                    xp.logical_or(omega_c2_rad_s > 0, omega_c3_rad_s <= 0))
    pwr_c3 = tau * f3 * omega_c3_rad_s
    return {"n_ratio": n_ratio, "zero": zero, "loss_pgs": loss_pgs, "loss_cvt": loss_cvt,
            "tau": tau, "abs_tau": abs_tau, "feasible": feasible, "pwr_c3": pwr_c3,
            "pwr_fw": pwr_c3 + abs_tau * (loss_pgs + loss_cvt) + aux_w}


def evaluate_engine_off(params: PSFHV, omega_c3_rad_s, torque_c3_nm, pwr_wheel_w,
                        omega_c2_rad_s, regen_fraction=1.0, *, xp=NUMPY) -> dict:
    """Engine off (w_e = 0): N follows from f1(N) w_c2 = f3 w_c3; the flywheel supplies all.

    ``regen_fraction`` in [0, 1] is the share of a braking torque the flywheel takes; the
    friction brake takes the rest. ``feasible`` is False where the needed N leaves the CVT
    range (the flywheel is too slow for the car speed).
    """
    aux_w = params.vehicle.aux_power_w
    core = _engine_off_core(params, xp, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s,
                            regen_fraction)
    zero, abs_tau = core["zero"], core["abs_tau"]
    out = {
        "engine_on": zero,
        "n_ratio": core["n_ratio"],
        "omega_c2_rad_s": omega_c2_rad_s + zero,
        "omega_e_rad_s": zero,
        "torque_e_nm": zero,
        "tau_nm": core["tau"],
        "pwr_fuel_w": zero,
        "fuel_rate_g_s": zero,
        "pwr_engine_w": zero,
        "pwr_loss_engine_w": zero,
        "pwr_fw_w": core["pwr_fw"],
        "pwr_loss_pgs_w": abs_tau * core["loss_pgs"],
        "pwr_loss_cvt_w": abs_tau * core["loss_cvt"],
        "pwr_aux_w": aux_w + zero,
        "pwr_c3_w": core["pwr_c3"],
        "feasible": core["feasible"],
    }
    out = _finish(params, xp, out, pwr_wheel_w)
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
    pwr_spin = flywheel_model.spin_loss_w(params.flywheel, omega_c2 * params.design.k_fw)
    return {"soc_rate_per_s": -(core["pwr_fw"] + pwr_spin) / params.flywheel.energy_max_j,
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
