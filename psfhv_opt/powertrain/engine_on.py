"""Engine on at a CVT ratio N: the engine speed follows from the lever, the engine
torque from the power balance.

One body in two parts: the lever and loss part (``_engine_on_lever``, with
:func:`~psfhv_opt.powertrain.lever.lever_state`) and the engine maps at given operating
points (``_engine_on_maps``). The full and lean evaluations run the maps on every
candidate; :func:`engine_on_rates_feasible` runs them only where the lever part leaves a
candidate feasible.
"""

from __future__ import annotations

import numpy as np

from psfhv_opt import kinematics
from psfhv_opt.backend import NUMPY
from psfhv_opt.components import engine as engine_model
from psfhv_opt.params import PSFHV, RPM_TO_RAD_S
from psfhv_opt.powertrain.demand import ring_torque_demand_nm
from psfhv_opt.powertrain.lever import (
    F2_EPS,
    all_of,
    engine_power_w,
    lever_powers,
    lever_state,
    node_supply,
    order_columns,
    ring_torque_at_engine_power_nm,
    spin_loss_w,
)

__all__ = [
    "TORQUE_TOL_NM",
    "evaluate_engine_on",
    "engine_on_rates",
    "engine_on_rates_feasible",
    "engine_on_fuel_bound",
    "fuel_bound_holds",
    "fuel_bound_applies",
    "omega_c2_from_rest_rad_s",
]

TORQUE_TOL_NM = 1e-6


def _braking_tau(xp, aux_w, tau_demand, f2_omega_e, loss_per_tau, torque_motoring, omega_e_map):
    """Ring-3 torque [N m] of a braking engine-on candidate (tau_demand < 0).

    The transmission regenerates down to the fuel-cut engine torque; the friction brake
    takes the rest (the branch fmax). The cut power is <= 0 by construction (motoring
    torque < 0, auxiliaries >= 0): its clamp only guards.
    """
    absorb = f2_omega_e - loss_per_tau  # [W per N m of ring torque] the engine node takes
    absorb_safe = xp.where(absorb > 0, absorb, 1.0)
    # tau = max(tau_demand, tau_cut) with tau_cut = cut power / absorb, compared as powers
    # (the same values), so that the branch's argument stays finite as absorb -> 0; where
    # the engine node absorbs nothing (absorb <= 0, a branch too) the ring takes no torque.
    power_cut = xp.clip(torque_motoring * omega_e_map - aux_w, None, 0.0)
    regenerating = xp.fmax(tau_demand * absorb_safe, power_cut) / absorb_safe
    return xp.select(absorb, regenerating, 0.0 * tau_demand)


def _first_column(xp, f3):
    """f3 = k3 + 1 for every N: its first column holds every value (numpy; fewer divisions)."""
    return f3[..., :1] if xp.is_numpy and np.ndim(f3) > 0 else f3


def _numeric(x) -> bool:
    return isinstance(x, (int, float, np.ndarray, np.generic))


def _idle_at_rest(params: PSFHV, xp, lever: dict, omega_c3_rad_s, omega_c2_rad_s):
    """A decoupled engine (N = N_en, f2 = 0) with the car and the flywheel at rest turns
    freely on the lever: it idles (the held mode at standstill, which carries the
    auxiliaries with an empty flywheel). Returns (engine speed [rad/s], coupled flag).

    Numeric speeds and JAX's traced arrays (the compiled DP and ECMS, which must make
    the numpy model's decisions) are tested; CasADi expressions are not (the NLP's free
    flywheel, a symbol: its held mode at standstill is a mode of its own). In numpy the
    test runs only when some N is decoupled and some row rests.
    """
    coupled, omega_e = lever["coupled"], lever["omega_e"]
    if xp.name == "jax":
        at_rest = xp.logical_and(omega_c3_rad_s <= 0, omega_c2_rad_s <= 0)
    elif not (_numeric(omega_c3_rad_s) and _numeric(omega_c2_rad_s)):
        return omega_e, coupled
    else:
        at_rest = np.logical_and(np.asarray(omega_c3_rad_s) <= 0, np.asarray(omega_c2_rad_s) <= 0)
        if not at_rest.any() or (xp.is_numpy and np.all(coupled)):
            return omega_e, coupled
    idling = xp.where(coupled, False, at_rest)
    return (
        xp.where(idling, params.engine.omega_idle_rad_s, omega_e),
        xp.logical_or(coupled, idling),
    )


def _standstill_charging_tau(params: PSFHV, xp, lever: dict, omega_c3_rad_s, omega_e_map, tau):
    """With ``vehicle.standstill_charging`` (A16), the ring torque of an engine-on
    candidate at standstill: the wheel brakes hold the output, and the engine charges the
    flywheel (recharge, f1 < 0) at the onset of full-load enrichment, within 0.3 % of its
    best BSFC up to 3500 rpm. Elsewhere ``tau`` [N m] as given."""
    if not params.vehicle.standstill_charging or (
        _numeric(omega_c3_rad_s) and not np.any(np.asarray(omega_c3_rad_s) <= 0)
    ):
        return tau
    eng = params.engine
    torque_e = eng.enrichment_onset * engine_model.wot_torque_nm(eng, omega_e_map, xp=xp)
    slope = lever["f2_omega_e"] + lever["loss_pgs"] + lever["loss_cvt"]
    # charging needs the engine node driven by the spinning flywheel side (f2 w_e > 0)
    charging = all_of(xp, omega_c3_rad_s <= 0, lever["f1"] < 0, slope > 0)
    state = {**lever, "f2_omega_e": xp.where(charging, lever["f2_omega_e"], 1.0)}
    tau_charge = ring_torque_at_engine_power_nm(params, state, torque_e * omega_e_map)
    return xp.where(all_of(xp, charging, tau_charge > 0), tau_charge, tau)


def _engine_on_lever(params: PSFHV, xp, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s, n_ratio):
    """Engine on, first part: lever, engine speed, losses, ring torque (braking branch
    included), engine power and torque, and every limit except the WOT curve (``ok``).

    The engine-map inputs are clamped (``omega_e_map``) so that infeasible candidates stay
    finite. Shared by the full, lean and pruned evaluations.
    """
    design, eng, aux_w = params.design, params.engine, params.vehicle.aux_power_w
    lever = lever_state(params, omega_c3_rad_s, omega_c2_rad_s, n_ratio, xp=xp)
    lever["omega_e"], lever["coupled"] = _idle_at_rest(
        params, xp, lever, omega_c3_rad_s, omega_c2_rad_s
    )
    f2_omega_e, omega_e = lever["f2_omega_e"], lever["omega_e"]
    omega_e_map = xp.clip(omega_e, eng.omega_idle_rad_s, eng.omega_max_rad_s)
    loss_per_tau = lever["loss_pgs"] + lever["loss_cvt"]
    tau_demand = ring_torque_demand_nm(params, torque_c3_nm, f3=_first_column(xp, lever["f3"]))
    torque_motoring = engine_model.motoring_torque_nm(eng, omega_e_map, xp=xp)
    if not xp.is_numpy:
        tau = xp.where(
            tau_demand < 0,
            _braking_tau(
                xp, aux_w, tau_demand, f2_omega_e, loss_per_tau, torque_motoring, omega_e_map
            ),
            tau_demand,
        )
    elif not (braking := np.asarray(tau_demand < 0)).any():
        tau = tau_demand  # no candidate brakes: the demand, in its (smaller) shape
    else:
        tau_braking = _braking_tau(
            xp, aux_w, tau_demand, f2_omega_e, loss_per_tau, torque_motoring, omega_e_map
        )
        tau = tau_braking if braking.all() else np.where(braking, tau_braking, tau_demand)
    tau = _standstill_charging_tau(params, xp, lever, omega_c3_rad_s, omega_e_map, tau)
    abs_tau = xp.abs(tau)
    pwr_engine = engine_power_w(
        node_supply(params, loss_per_tau, engine_on=True), tau, abs_tau, f2_omega_e
    )
    torque_e = pwr_engine / omega_e_map  # omega_e_map >= idle > 0
    ok = all_of(
        xp,
        omega_e >= eng.omega_idle_rad_s,
        omega_e <= eng.omega_max_rad_s,
        torque_e >= torque_motoring - TORQUE_TOL_NM,
        all_of(
            xp, n_ratio >= design.n_min - 1e-12, n_ratio <= design.n_max + 1e-12, lever["coupled"]
        ),
    )
    return {
        **lever,
        "omega_e_map": omega_e_map,
        "tau": tau,
        "abs_tau": abs_tau,
        "pwr_engine": pwr_engine,
        "torque_e": torque_e,
        "torque_motoring": torque_motoring,
        "ok": ok,
    }


def _engine_on_maps(params: PSFHV, xp, omega_e_map, torque_e, torque_motoring):
    """Engine on, second part: WOT torque [N m] and fuel power [W] at these operating points
    (engine speed [rad/s] within [idle, max], brake torque and motoring torque [N m])."""
    eng = params.engine
    torque_wot = engine_model.wot_torque_nm(eng, omega_e_map, xp=xp)
    torque_e_map = xp.clip(torque_e, torque_motoring, torque_wot)
    pwr_fuel = engine_model.fuel_power_w(
        eng,
        omega_e_map,
        torque_e_map,
        torque_wot_nm=torque_wot,
        torque_friction_nm=-torque_motoring,
        xp=xp,
    )
    return torque_wot, pwr_fuel


def _engine_on_core(params: PSFHV, xp, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s, n_ratio):
    """Both parts on every candidate, and the feasibility flag."""
    core = _engine_on_lever(params, xp, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s, n_ratio)
    torque_wot, core["pwr_fuel"] = _engine_on_maps(
        params, xp, core["omega_e_map"], core["torque_e"], core["torque_motoring"]
    )
    core["feasible"] = xp.logical_and(core["ok"], core["torque_e"] <= torque_wot + TORQUE_TOL_NM)
    return core


def evaluate_engine_on(
    params: PSFHV,
    omega_c3_rad_s,
    torque_c3_nm,
    pwr_wheel_w,
    omega_c2_rad_s,
    n_ratio,
    *,
    pwr_fw_brake_w=None,
    xp=NUMPY,
) -> dict:
    """Engine-on candidates at CVT ratio N [-]; returns a dict of arrays (units in keys).

    The engine speed follows from the lever (product form f2 w_e = f3 w_c3 - f1 w_c2, so
    N near N_en never blows up), and the engine torque from the power balance. ``feasible``
    is False where N, engine speed or engine torque leave their limits.
    ``pwr_fw_brake_w`` [W]: the flywheel brake's dissipation (the held mode,
    :func:`~psfhv_opt.powertrain.held.evaluate_held`).
    """
    core = _engine_on_core(params, xp, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s, n_ratio)
    tau, abs_tau, pwr_fuel = core["tau"], core["abs_tau"], core["pwr_fuel"]
    if xp.is_numpy and np.shape(tau) != np.shape(core["f2_omega_e"]):
        # Every candidate its own entry (the lever part keeps one column when none brakes).
        zero = 0.0 * core["f2_omega_e"]
        tau, abs_tau = tau + zero, abs_tau + zero
    powers = lever_powers(
        params,
        core,
        tau,
        omega_c3_rad_s,
        omega_c2_rad_s,
        engine_on=True,
        pwr_wheel_w=pwr_wheel_w,
        abs_tau_nm=abs_tau,
        pwr_fw_brake_w=pwr_fw_brake_w,
        xp=xp,
    )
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
    out.update(order_columns(powers, core["feasible"]))
    if xp.is_numpy:
        out["feasible"] = np.asarray(core["feasible"], dtype=bool)
        out["engine_on"] = np.asarray(out["engine_on"], dtype=bool)
    return out


def engine_on_rates(
    params: PSFHV, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s, n_ratio, *, xp=NUMPY
) -> dict:
    """Only what an optimiser needs from engine-on candidates (broadcasting; numpy or
    traced).

    Returns ``fuel_rate_g_s`` [g/s], ``soc_rate_per_s`` [1/s] and ``feasible`` (bool),
    with the same values as :func:`evaluate_engine_on`, without the power bookkeeping.
    The spin loss is evaluated on ``omega_c2_rad_s`` before broadcasting (it depends on
    the flywheel speed alone).
    """
    core = _engine_on_core(params, xp, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s, n_ratio)
    pwr_spin = spin_loss_w(params, omega_c2_rad_s, xp=xp)
    pwr_fw = core["tau"] * core["f1"] * omega_c2_rad_s
    feasible = core["feasible"]
    return {
        "fuel_rate_g_s": core["pwr_fuel"] / params.fuel.lower_heating_value_j_per_kg * 1e3,
        "soc_rate_per_s": -(pwr_fw + pwr_spin) / params.flywheel.energy_max_j,
        "feasible": np.asarray(feasible, dtype=bool) if xp.is_numpy else feasible,
    }


def engine_on_rates_feasible(
    params: PSFHV, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s, n_ratio, candidates=None
):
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

    ``candidates``: ascending flat indices into the (S, R) grid; only those are evaluated
    (the rest count as infeasible), with the values they have on the whole grid.
    """
    omega_c2_rad_s, n_ratio = np.asarray(omega_c2_rad_s), np.asarray(n_ratio)
    if candidates is not None:
        # only these (node, ratio) pairs, as flat 1-D arrays: every operation is
        # elementwise, so each keeps the value it has on the whole grid
        candidates = np.asarray(candidates, dtype=np.int64)
        n_on = n_ratio.shape[-1]
        row, column = candidates // n_on, candidates % n_on
        pick = lambda a: a if np.ndim(a) == 0 else np.asarray(a).reshape(-1)[row]  # noqa: E731
        omega_c3_rad_s, torque_c3_nm = pick(omega_c3_rad_s), pick(torque_c3_nm)
        omega_c2_rad_s, n_ratio = pick(omega_c2_rad_s), n_ratio[column]
    lever = _engine_on_lever(params, NUMPY, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s, n_ratio)
    # The WOT curve peaks at torque_max_nm: above it (+ tolerance) nothing is feasible.
    maybe = np.logical_and(
        lever["ok"], lever["torque_e"] <= params.engine.torque_max_nm + TORQUE_TOL_NM
    )
    index, grid_shape = np.flatnonzero(maybe), maybe.shape
    tau, f1 = lever["tau"], lever["f1"]
    omega_e_map, torque_e, torque_motoring = (
        np.take(lever[key], index) for key in ("omega_e_map", "torque_e", "torque_motoring")
    )
    del lever, maybe  # the full-grid arrays go before the maps run: a smaller working set
    torque_wot, pwr_fuel = _engine_on_maps(params, NUMPY, omega_e_map, torque_e, torque_motoring)
    feasible = np.flatnonzero(torque_e <= torque_wot + TORQUE_TOL_NM)
    index = np.take(index, feasible)
    soc_rate = _free_soc_rate(params, tau, f1, omega_c2_rad_s)
    fuel_rate = np.take(pwr_fuel, feasible) / params.fuel.lower_heating_value_j_per_kg * 1e3
    soc_rate = np.take(np.broadcast_to(soc_rate, grid_shape), index)
    return (index if candidates is None else candidates[index]), fuel_rate, soc_rate


def _free_soc_rate(params: PSFHV, tau, f1, omega_c2_rad_s, *, xp=NUMPY):
    """SOC rate [1/s] of a free flywheel at carrier-2 speed [rad/s] under the ring torque
    tau [N m] at lever coefficient f1 [-] (the lever power and the spin loss)."""
    pwr_spin = spin_loss_w(params, omega_c2_rad_s, xp=xp)
    return -(tau * f1 * omega_c2_rad_s + pwr_spin) / params.flywheel.energy_max_j


#: Relative margin [-] of :func:`engine_on_fuel_bound` below the lower bound itself (of
#: the fuel, and of the sum of the power's terms): it covers the rounding of the bound
#: and of the float32 evaluation it bounds (about 1e-6 relative each).
FUEL_BOUND_MARGIN = 1e-4
#: Relative widening [-] of the engine-speed limits in :func:`engine_on_fuel_bound`.
SPEED_MARGIN = 1e-5


def fuel_bound_holds(params: PSFHV) -> bool:
    """Whether :func:`engine_on_fuel_bound` holds for this engine at all (the analytic
    fuel model with a non-negative efficiency curvature below the best efficiency and a
    non-negative enrichment gain); a step must also not brake (:func:`fuel_bound_applies`)."""
    eng = params.engine
    return not (
        eng.fuel_map_csv
        or eng.indicated_efficiency_log_curvature < 0
        # (r - 1) / max(r, 1) lies in (-1, 1): the efficiency bound stays positive
        or eng.indicated_efficiency_max <= eng.indicated_efficiency_log_curvature
        or eng.enrichment_gain < 0
    )


def fuel_bound_applies(omega_c3_rad_s, torque_c3_nm):
    """Whether a step's demand admits :func:`engine_on_fuel_bound`: it does not brake
    (carrier-3 torque >= 0 [N m]) and moves (carrier-3 speed > 0 [rad/s]); numpy or traced
    (then a traced flag)."""
    return (torque_c3_nm >= 0) & (omega_c3_rad_s > 0)


def engine_on_fuel_bound(
    params: PSFHV, omega_c3_rad_s, torque_c3_nm, omega_c2_rad_s, n_ratio, *, xp=NUMPY
):
    """What the lever alone says of the engine-on candidates of a step that does not brake
    (``torque_c3_nm`` >= 0 [N m] and ``omega_c3_rad_s`` > 0 [rad/s] scalars,
    ``omega_c2_rad_s`` (S, 1) [rad/s] a free flywheel, ``n_ratio`` (R,) [-] or any shape
    broadcasting with it, in the working precision), at a few operations per candidate:
    ``(soc_rate_per_s, fuel_lower_g_s)``, (S, R) each (numpy or traced by JAX: the
    compiled DP prunes with the same expressions).

    * ``soc_rate_per_s`` [1/s]: the values :func:`engine_on_rates_feasible` gives (the same
      expression on the same operands: without braking the ring torque is the demand);
    * ``fuel_lower_g_s`` [g/s] (in the working precision): at most the fuel rate that
      :func:`engine_on_rates_feasible` gives where the candidate is feasible, +inf where
      the engine speed lies outside [idle, max] or the engine is decoupled (infeasible).
      It drops what only adds fuel: the transmission loss (>= 0), the efficiency's fall
      away from its best speed below the bound ln(r)^2 >= ((r - 1) / max(r, 1))^2, the
      enrichment (>= 1) and the WOT clamp (to within its torque tolerance), and keeps
      :data:`FUEL_BOUND_MARGIN` below that.

    None where no such bound holds (:func:`fuel_bound_holds`) or, in numpy, the step
    brakes (:func:`fuel_bound_applies`; a traced caller tests that flag itself): then
    every candidate must be evaluated.
    """
    eng, design = params.engine, params.design
    if not fuel_bound_holds(params):
        return None
    if xp.is_numpy:
        if not (torque_c3_nm >= 0 and omega_c3_rad_s > 0):
            return None
        omega_c2_rad_s, n_ratio = np.asarray(omega_c2_rad_s), np.asarray(n_ratio)
    # the lever's own expressions on the same operands (lever_state): the same values
    f1, f2, f3 = kinematics.lever_coefficients(design.k1, design.k2, design.k3, n_ratio, xp=xp)
    tau = ring_torque_demand_nm(params, torque_c3_nm, f3=_first_column(xp, f3), xp=xp)
    soc_rate = _free_soc_rate(params, tau, f1, omega_c2_rad_s, xp=xp)
    f2_omega_e = f3 * omega_c3_rad_s - f1 * omega_c2_rad_s
    coupled = xp.abs(f2) > F2_EPS
    omega_e = f2_omega_e / xp.where(coupled, f2, F2_EPS)
    speed_ok = all_of(
        xp,
        coupled,
        omega_e >= eng.omega_idle_rad_s * (1.0 - SPEED_MARGIN),
        omega_e <= eng.omega_max_rad_s * (1.0 + SPEED_MARGIN),
    )
    omega_e = xp.clip(omega_e, eng.omega_idle_rad_s, eng.omega_max_rad_s)
    pwr_lever = tau * f2_omega_e
    if xp.is_numpy:
        pwr_lever = pwr_lever.reshape(np.shape(f2_omega_e))
    pwr_friction = (engine_model.friction_torque_nm(eng, omega_e, xp=xp) - TORQUE_TOL_NM) * omega_e
    aux_w = params.vehicle.aux_power_w
    # the indicated power less the transmission loss, with room for the rounding of a sum
    # whose terms may cancel
    pwr_indicated = pwr_lever + (aux_w + pwr_friction)
    room = FUEL_BOUND_MARGIN * (xp.abs(pwr_lever) + (abs(aux_w) + xp.abs(pwr_friction)))
    r = omega_e * (1.0 / (eng.speed_best_efficiency_rpm * RPM_TO_RAD_S))
    q = (r - 1.0) / xp.fmax(r, 1.0)
    efficiency = eng.indicated_efficiency_max - eng.indicated_efficiency_log_curvature * (q * q)
    per_w = (1.0 - FUEL_BOUND_MARGIN) * 1e3 / params.fuel.lower_heating_value_j_per_kg
    fuel = xp.fmax(pwr_indicated - room, 0.0) / efficiency * per_w
    return soc_rate, xp.where(speed_ok, fuel, np.inf)


def omega_c2_from_rest_rad_s(
    params: PSFHV, omega_c3_rad_s, torque_c3_nm, n_ratio, dt_s, iterations: int = 12, *, xp=NUMPY
):
    """Carrier-2 speed [rad/s] at which an engine-on step that starts with the flywheel at
    rest and free is evaluated (numpy or JAX; the shapes broadcast like the evaluations').

    The lever pushes carrier 2 with -f1 tau; a free rotor at rest accelerates from it
    (recharge from rest, N > N_fn in traction; engine braking below N_fn), or, pushed
    backwards, stays at rest against the flywheel brake (speed 0: the held mode). The
    step is evaluated at the mean speed w of a start at constant torque, the end speed
    being 2 w: the energy the step stores, dt (-f1 tau w - P_spin(w)), is then the
    rotor's kinetic energy at its end, I_fc (2 w)^2 / 2. That fixes w by
    2 I_fc w = dt (-f1 tau(w) - P_spin(w) / w), solved by ``iterations`` secant steps
    (tau depends on w only in braking; P_spin / w barely). The NLP's release mode writes
    the same rule as w = w(SOC_end) / 2.

    Where the equation has no root (in braking the ring torque can jump to 0 as the
    rotor speeds up: the engine node then absorbs nothing) no start from rest is
    consistent, and the speed is nan: every evaluation at it is infeasible.
    """
    n_ratio = np.asarray(n_ratio) if xp.is_numpy else n_ratio
    dt = np.asarray(dt_s, dtype=float) if xp.is_numpy else dt_s
    inertia = params.inertia_fw_carrier_kg_m2
    tiny = 1e-6  # [rad/s]: the spin loss per carrier speed is read from here up

    def target(omega):
        lever = _engine_on_lever(params, xp, omega_c3_rad_s, torque_c3_nm, omega, n_ratio)
        safe = xp.fmax(omega, tiny)
        push_nm = -lever["f1"] * lever["tau"] - spin_loss_w(params, safe, xp=xp) / safe
        return xp.fmax(push_nm, 0.0) * (dt / (2.0 * inertia))

    # secant steps on h(w) = target(w) - w from the exact traction value, damped to a
    # halfway step where the secant is flat or leaves w >= 0
    def secant_step(_i, state):
        previous, h_previous, omega = state
        h = target(omega) - omega
        slope = (h - h_previous) / xp.where(omega != previous, omega - previous, 1.0)
        steep = xp.abs(slope) > 1e-12
        secant = omega - h / xp.where(steep, slope, -1.0)
        step = xp.where(xp.logical_and(steep, secant >= 0.0), secant, omega + 0.5 * h)
        return omega, h, step

    previous = 0.0 * n_ratio
    h_previous = target(previous) - previous
    omega = previous + h_previous
    state = (previous, h_previous, omega)
    if not xp.is_numpy:  # a traced loop keeps the shapes of its state
        shape = np.broadcast_shapes(
            *(np.shape(x) for x in (omega_c3_rad_s, torque_c3_nm, n_ratio, dt, omega))
        )
        state = tuple(xp.broadcast_to(x, shape) for x in state)
    _, _, omega = xp.fori(iterations, secant_step, state)
    # [rad/s]: the residual of a root (the rule then books the kinetic energy to 1e-9)
    converged = xp.abs(target(omega) - omega) <= 1e-10 * (1.0 + omega)
    return xp.where(converged, omega, np.nan)
