"""The ECMS oracle (``ecms-oracle``): ECMS steered by DP's costate, a non-causal diagnostic.

At each step k the equivalence factor is the slope of DP's cost-to-go V_{k+1} [g] at the
SOC actually reached,

    s_k = -(dV_{k+1}/dSOC) * LHV / (1000 * E_max)   [-]

(LHV [J/kg], E_max [J]: grams per unit SOC turned into J of fuel per J of flywheel
energy), and the candidates are restricted to DP's feasible set: a candidate competes
only if its next SOC has a finite cost-to-go (the ``candidate_filter`` of
:func:`psfhv_opt.strategies.ecms.run_pass`). Everything else is the ECMS pass: the same
candidates (81 + 16 ratios, the shift limit), the same instantaneous cost.

It needs the whole cycle ahead (DP's backward pass), so it is not a strategy a car could
run. It measures what an ideal factor buys on ECMS's candidate set: the gap between the
oracle and DP is what the candidate set and the instantaneous cost lose, the gap between
tuned ECMS and the oracle is what a constant factor loses (docs/ecms.md, "Where the gap
comes from").
"""

from __future__ import annotations

import math
import time

import numpy as np

from psfhv_opt import powertrain as pt
from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import PSFHV
from psfhv_opt.result import Result
from psfhv_opt.strategies import dp, ecms
from psfhv_opt.soc_correction import PLAUSIBLE_G
from psfhv_opt.strategies.dp.core import FEASIBLE_BELOW

__all__ = ["solve", "costate_factor", "feasible_filter", "costate_slope_g",
           "DEFAULT_SLOPE_SPAN", "S_CLIP"]

#: Half-width [-] of the SOC stencil over which the cost-to-go slope is taken. One
#: spacing of the 2401-node grid (4.2e-4) carries the interpolation's kinks; of 0.001,
#: 0.002, 0.003, 0.004, 0.005, 0.01 and 0.02, 0.003 (7 spacings) gave the least fuel at
#: equal final SOC summed over UDDS and HWFET (docs/ecms.md, docs/assumptions.md O1).
DEFAULT_SLOPE_SPAN = 0.003
#: s [-] is kept in this range: the terminal window's penalty makes the slope of the last
#: steps' cost-to-go far steeper than any fuel trade-off.
S_CLIP = (0.0, 100.0)


def _feasible_range(value: dp.CostToGo) -> tuple[float, float]:
    """Lowest and highest SOC node [-] from which the cycle can be finished (nan if none)."""
    index = np.flatnonzero(value.values < PLAUSIBLE_G)
    if index.size == 0:
        return math.nan, math.nan
    return float(value.nodes[index[0]]), float(value.nodes[index[-1]])


def costate_slope_g(value: dp.CostToGo, soc: float, span: float,
                    feasible_range: tuple[float, float] | None = None) -> float:
    """dV/dSOC [g per unit SOC] of one step's cost-to-go at ``soc`` [-]: the secant over
    [soc - span, soc + span], clipped to the feasible nodes (at least one node spacing
    wide); nan where no node is feasible."""
    lo, hi = _feasible_range(value) if feasible_range is None else feasible_range
    if not math.isfinite(lo):
        return math.nan
    spacing = float(value.nodes[1] - value.nodes[0])
    a, b = max(soc - span, lo), min(soc + span, hi)
    if b - a < spacing:  # at (or beyond) an edge of the feasible range: one spacing inside
        a, b = (lo, min(lo + spacing, hi)) if soc - lo < hi - soc else (max(hi - spacing, lo), hi)
    if b <= a:
        return 0.0
    va, vb = value.at(np.array([a, b]))
    return float((vb - va) / (b - a))


def costate_factor(params: PSFHV, values: list[dp.CostToGo], span: float = DEFAULT_SLOPE_SPAN):
    """The law s(step, soc, speed_mps, accel_mps2) [-] from DP's cost-to-go ``values``
    (one per step 0 .. n_steps, :func:`psfhv_opt.strategies.dp.backward`): the slope of
    V_{step+1} at the SOC reached, in units of s, clipped to :data:`S_CLIP`."""
    to_s = -params.fuel.lower_heating_value_j_per_kg / (1000.0 * params.flywheel.energy_max_j)
    ranges = [_feasible_range(v) for v in values]
    lo_s, hi_s = S_CLIP

    def factor(step: int, soc: float, _speed_mps: float, _accel_mps2: float) -> float:
        slope = costate_slope_g(values[step + 1], soc, span, ranges[step + 1])
        if not math.isfinite(slope):
            return hi_s
        return min(max(to_s * slope, lo_s), hi_s)

    return factor


def feasible_filter(values: list[dp.CostToGo]):
    """The candidate filter allow(step, soc, soc_next): next SOCs [-] from which DP can
    still finish the cycle (a physical cost-to-go V_{step+1}, below
    :data:`psfhv_opt.soc_correction.PLAUSIBLE_G`: an interpolation that mixes in an
    infeasible node is not)."""
    def allow(step: int, _soc: float, soc_next: np.ndarray) -> np.ndarray:
        return values[step + 1].at(soc_next) < PLAUSIBLE_G

    return allow


def solve(params: PSFHV, cycle: DriveCycle, soc_initial: float, *,
          span: float = DEFAULT_SLOPE_SPAN, mask: bool = True,
          ratio_points: int = ecms.DEFAULT_RATIO_POINTS, method: str = "fast",
          soc_grid: int = dp.DEFAULT_SOC_GRID, ratio_grid: int = dp.DEFAULT_RATIO_GRID,
          dp_values: list | None = None, progress: bool = False) -> Result:
    """The ECMS oracle on ``cycle`` from ``soc_initial`` [-] back to it.

    DP's backward pass (``soc_grid`` x ``ratio_grid``, final SOC window +-0.001 around
    ``soc_initial``) gives the cost-to-go; pass ``dp_values`` to reuse one. ``span`` [-]
    is the half-width of the slope stencil; ``mask=False`` drops the feasible-set filter
    (to measure what it buys). The summary adds the s range, the filter releases and
    ``dp_value_function_fuel_g``.
    """
    start = time.perf_counter()
    if not (isinstance(span, (int, float)) and 0.0 < span <= 0.2):
        raise ValueError(f"span = {span!r}: allowed range is (0, 0.2]")
    if not (isinstance(soc_initial, (int, float)) and 0.0 <= soc_initial <= 1.0):
        raise ValueError(f"soc_initial = {soc_initial!r}: allowed range is [0, 1]")
    if dp_values is None:
        problem = dp.build_problem(params, cycle, soc_initial, soc_grid=soc_grid,
                                   ratio_grid=ratio_grid)
        dp_values = dp.backward(problem, progress=progress)
    elif len(dp_values) != cycle.n_steps + 1:
        raise ValueError(f"dp_values has {len(dp_values)} steps: the cycle needs "
                         f"{cycle.n_steps + 1}")
    t_dp = time.perf_counter() - start
    demand = pt.cycle_demand(params, cycle)
    grid = ecms.ratio_grid(params, ratio_points)
    chosen = ecms.run_pass(params, demand, soc_initial, costate_factor(params, dp_values, span),
                           grid, method=method, progress=progress, desc="ECMS oracle",
                           candidate_filter=feasible_filter(dp_values) if mask else None)
    used = chosen.factor[np.isfinite(chosen.factor)]
    v0 = dp_values[0].value_at(soc_initial)
    extra = {
        "oracle_slope_span": float(span), "oracle_mask": bool(mask),
        "ratio_points": int(ratio_points), "ecms_method": method,
        "dp_soc_grid": int(dp_values[0].nodes.size) if dp_values else 0,
        "dp_value_function_fuel_g": v0 if v0 < FEASIBLE_BELOW else math.inf,
        "dp_backward_s": t_dp,
        "filter_released_steps": int(chosen.filter_released),
        "equivalence_factor_min": float(used.min()) if used.size else math.nan,
        "equivalence_factor_max": float(used.max()) if used.size else math.nan,
        "equivalence_factor_median": float(np.median(used)) if used.size else math.nan,
    }
    run = ecms.pass_replay(params, cycle, chosen, soc_initial,
                           soc_trajectory=chosen.soc if chosen.ok else None)
    return run.result(strategy="ecms-oracle", diagnostics=extra, soc_final_target=soc_initial,
                      started_s=start)
