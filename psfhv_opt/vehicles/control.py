"""Strategies for the comparison vehicles, all on a vehicle's candidate table.

* ``optimal-gear`` (conventional): per step, the feasible gear with the least fuel power.
* ``fixed-shift`` (conventional): the gear of a speed-threshold shift schedule; where that
  gear is infeasible, the highest feasible lower gear, else the lowest feasible one.
* ``ecms`` (HEVs): per step, the admissible candidate with the least
  P_fuel + s * P_batt_chem [W] (the ECMS pass body of
  :mod:`psfhv_opt.strategies.ecms.step_loop`); s [-] is tuned by the ECMS root-finder
  :func:`psfhv_opt.strategies.ecms.tuning.find_equivalence_factor` so that the final
  SOC returns to the initial one within ``soc_tol``.
* ``dp`` (HEVs): the DP core :mod:`psfhv_opt.strategies.dp.core` over the battery SOC, charge
  sustaining: final SOC within ``soc_final_tol`` of the initial one (linear penalty
  ``soc_penalty_g`` per unit SOC outside).

The decisions are replayed by :func:`psfhv_opt.vehicles.common.replay`.
"""

from __future__ import annotations

import time

import numpy as np

from psfhv_opt.cycles import DriveCycle
from psfhv_opt.result import Result
from psfhv_opt.strategies.dp import core as dp_core
from psfhv_opt.strategies.ecms.step_loop import StepCandidates, choose_steps
from psfhv_opt.strategies.ecms.tuning import find_equivalence_factor
from psfhv_opt.vehicles.common import replay, wheel_demand

__all__ = ["STRATEGIES", "run", "ecms_pass", "tune_equivalence_factor"]

STRATEGIES = {
    "conventional": ("optimal-gear", "fixed-shift"),
    "parallel_hev": ("dp", "ecms"),
    "power_split_hev": ("dp", "ecms"),
}
_S_LIMITS = (0.05, 50.0)
#: Relative bracket width [-] at which the search for s stops: the battery's final SOC
#: is smooth enough in s to narrow the bracket this far.
_S_RESOLUTION = 1e-9
_SOC_WINDOW_TOL = 1e-12  # [-]: a pass may end this far outside the battery window
#: Equivalence factor [-] that converts a DP run's small SOC miss into fuel when no ECMS
#: factor is given: 1 / (0.33 engine x 0.9 electric path) (docs/assumptions.md).
DEFAULT_SOC_CORRECTION = 3.0


def _no_battery_choice(table: dict, preferred=None) -> tuple[np.ndarray, bool]:
    feasible = np.asarray(table["feasible"], dtype=bool)
    fuel = np.where(feasible, table["pwr_fuel_w"], np.inf)
    choice = np.argmin(fuel, axis=1)
    if preferred is not None:
        n, n_gears = feasible.shape
        gears = np.arange(n_gears)[None, :]
        lower = feasible & (gears <= preferred[:, None])
        highest_lower = np.where(
            lower.any(axis=1), n_gears - 1 - np.argmax(lower[:, ::-1], axis=1), -1
        )
        lowest = np.argmax(feasible, axis=1)
        choice = np.where(highest_lower >= 0, highest_lower, lowest)
    return choice, bool(feasible.any(axis=1).all())


def ecms_pass(
    table: dict, dt_s: np.ndarray, soc_initial: float, soc_bounds: tuple[float, float], s: float
) -> tuple[np.ndarray, np.ndarray, int]:
    """One ECMS pass at equivalence factor s [-] on a candidate table, through the ECMS pass
    body :func:`psfhv_opt.strategies.ecms.step_loop.choose_steps`; returns (choice[n],
    soc[n + 1] (nan after a stop), first step without an admissible candidate or -1).

    Steps from a stop on take candidate 0: none of the stuck step's candidates is
    admissible, so :func:`~psfhv_opt.vehicles.common.replay` reports that step.
    """
    fuel = np.asarray(table["pwr_fuel_w"])
    chem = np.asarray(table["pwr_batt_chem_w"])
    rate = np.asarray(table["soc_rate_per_s"])
    feasible = np.asarray(table["feasible"], dtype=bool)
    lo, hi = soc_bounds

    def candidates(k: int, soc: float, _carry: float) -> StepCandidates:
        soc_next = soc + rate[k] * dt_s[k]
        window = (soc_next >= lo - _SOC_WINDOW_TOL) & (soc_next <= hi + _SOC_WINDOW_TOL)
        return StepCandidates(fuel[k], chem[k], soc_next, feasible[k] & window)

    chosen = choose_steps(range(dt_s.size), soc_initial, candidates, lambda _k, _soc: s)
    return np.maximum(chosen.choice, 0), chosen.soc, chosen.stopped_at


def tune_equivalence_factor(
    table: dict,
    dt_s: np.ndarray,
    soc_initial: float,
    soc_bounds: tuple[float, float],
    soc_tol: float = 1e-3,
    bracket: tuple[float, float] = (1.0, 5.0),
    max_iter: int = 60,
):
    """s [-] with |SOC_final - SOC_initial| <= soc_tol, by the ECMS root-finder
    :func:`psfhv_opt.strategies.ecms.tuning.find_equivalence_factor`.

    Returns (s, choice, soc, passes). A pass stopped at a window edge counts as ending
    at the SOC it stopped at. If no s lands within ``soc_tol`` (the final SOC jumps with
    s), the pass that finished the cycle nearest the target is returned.
    """
    passes: dict[float, tuple] = {}

    def error(s: float) -> float:
        if s not in passes:
            passes[s] = ecms_pass(table, dt_s, soc_initial, soc_bounds, s)
        _, soc, stuck = passes[s]
        return (soc[-1] if stuck < 0 else soc[stuck]) - soc_initial

    # A stuck pass's error is not flagged as a mere sign (is_proxy): that keeps the
    # comparison vehicles' results of before the root-finders were merged (docs/vehicles.md).
    search = find_equivalence_factor(
        error, bracket, tol=soc_tol, limits=_S_LIMITS, max_iter=max_iter, resolution=_S_RESOLUTION
    )
    s = search.s
    finished = [x for x, (_, _, stuck) in passes.items() if stuck < 0]
    if not search.converged and finished:
        s = min(finished, key=lambda x: abs(error(x)))
    choice, soc, _ = passes[s]
    return s, choice, soc, len(passes)


def run(
    vehicle,
    cycle: DriveCycle,
    strategy: str,
    soc_initial: float | None = None,
    *,
    soc_grid: int = 201,
    soc_final_tol: float = 1e-3,
    soc_penalty_g: float = 1e4,
    soc_tol: float = 1e-3,
    soc_correction_factor: float | None = None,
    progress: bool = False,
    **_options,
) -> Result:
    """Run ``strategy`` (see :data:`STRATEGIES`) for one comparison vehicle on a cycle.

    HEV summaries add ``fuel_g_soc_corrected``: the fuel plus the fuel-equivalent of the
    battery's net chemical energy, s * E / LHV, with s = ``soc_correction_factor``
    (default: the tuned ECMS factor, or :data:`DEFAULT_SOC_CORRECTION` for DP).
    """
    start = time.perf_counter()
    allowed = STRATEGIES.get(vehicle.name, ())
    if strategy not in allowed:
        raise ValueError(
            f"strategy = {strategy!r} for vehicle {vehicle.name!r}: allowed values "
            f"are {', '.join(allowed)}"
        )
    demand = wheel_demand(vehicle.vehicle, cycle)
    table = vehicle.candidates(demand)
    battery = vehicle.battery
    if battery is None:
        soc_initial = 0.0
        preferred = (
            vehicle.scheduled_gear_index(demand.speed_mps) if strategy == "fixed-shift" else None
        )
        choice, _ = _no_battery_choice(table, preferred)
        return replay(
            vehicle,
            demand,
            table,
            choice,
            0.0,
            cycle_name=cycle.name,
            strategy=strategy,
            start_time=start,
        )
    soc_initial = (
        round(0.5 * (battery.soc_min + battery.soc_max), 12) if soc_initial is None else soc_initial
    )
    if not battery.soc_min <= soc_initial <= battery.soc_max:
        raise ValueError(
            f"soc_initial = {soc_initial!r}: allowed range is "
            f"[{battery.soc_min}, {battery.soc_max}] (the battery window)"
        )
    bounds = (battery.soc_min, battery.soc_max)
    if strategy == "ecms":
        s, choice, _, iterations = tune_equivalence_factor(
            table, demand.dt_s, soc_initial, bounds, soc_tol
        )
        extra = {"equivalence_factor": s, "ecms_iterations": iterations, "soc_tol": soc_tol}
    else:
        if not isinstance(soc_grid, int) or soc_grid < 3:
            raise ValueError(f"soc_grid = {soc_grid!r}: must be an integer >= 3")
        dt = demand.dt_s
        fuel_g = np.asarray(table["pwr_fuel_w"]) / vehicle.fuel.lower_heating_value_j_per_kg * 1e3
        rate = np.asarray(table["soc_rate_per_s"])
        feasible = np.asarray(table["feasible"], dtype=bool)

        def stage(k, x):
            return (fuel_g[k][None, :] * dt[k], x + rate[k][None, :] * dt[k], feasible[k][None, :])

        nodes = np.linspace(battery.soc_min, battery.soc_max, soc_grid)
        terminal = dp_core.window_penalty(soc_initial, soc_final_tol, soc_penalty_g)
        # Linear cost-to-go: the battery stage does not depend on the SOC and the feasible
        # set is the whole window, so 201 nodes are converged (docs/vehicles.md)
        solution = dp_core.solve(
            demand.n_steps,
            nodes,
            stage,
            terminal,
            soc_initial,
            cost_to_go="linear",
            progress=progress,
            desc=f"DP {vehicle.name}",
        )
        choice = solution.choice
        extra = {
            "dp_soc_grid": soc_grid,
            "dp_value_function_fuel_g": solution.value_at_initial,
            "soc_final_tol": soc_final_tol,
            "dp_candidates": int(feasible.shape[1]),
        }
    if soc_correction_factor is None:
        soc_correction_factor = extra.get("equivalence_factor", DEFAULT_SOC_CORRECTION)
    return replay(
        vehicle,
        demand,
        table,
        choice,
        soc_initial,
        cycle_name=cycle.name,
        strategy=strategy,
        start_time=start,
        diagnostics=extra,
        soc_correction_factor=soc_correction_factor,
        soc_final_tol=soc_tol if strategy == "ecms" else soc_final_tol,
    )
