"""The ECMS oracle (``ecms-oracle``): ECMS's pass steered by DP's cost-to-go, a non-causal
diagnostic, in two kinds.

* ``kind="policy"`` (the default; the bound): DP's own policy replayed through ECMS's
  pass. At each step the admissible candidate with the least fuel over the step +
  V_{k+1}(SOC_next) [g] (DP's cost-to-go at the next SOC reached,
  :mod:`psfhv_opt.strategies.controlled`), on ECMS's candidate set with DP's ratios added
  (:func:`policy_ratio_nodes`). It sees every candidate a causal law on the pass sees and
  the whole cycle ahead, so at the same final SOC it is at most what any of them burns,
  up to DP's grid (docs/ecms.md, "An oracle that bounds").
* ``kind="costate"`` (PMP on DP's costate): ECMS with a factor from DP's costate.

The costate kind: at each step k the equivalence factor is the slope of DP's cost-to-go
V_{k+1} [g] at the SOC actually reached,

    s_k = -(dV_{k+1}/dSOC) * LHV / (1000 * E_max)   [-]

(LHV [J/kg], E_max [J]: grams per unit SOC turned into J of fuel per J of flywheel
energy), and the candidates are restricted to DP's feasible set: a candidate competes
only if its next SOC has a finite cost-to-go (the ``candidate_filter`` of
:func:`psfhv_opt.strategies.ecms.run_pass`). Everything else is the ECMS pass: the same
candidates (81 + 16 ratios, the shift limit), the same instantaneous cost.

Both need the whole cycle ahead (DP's backward pass), so neither is a strategy a car could
run. The costate kind measures what an ideal factor buys in ECMS's form (the instantaneous
cost P_fuel + s P_storage): the gap between it and the policy kind is what that form
costs with a perfect factor; the policy kind's gap to DP is what ECMS's candidate set
costs against DP's (docs/ecms.md).
"""

from __future__ import annotations

import math
import time

import numpy as np

from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import PSFHV
from psfhv_opt.result import Result
from psfhv_opt.strategies import dp, ecms
from psfhv_opt.soc_correction import PLAUSIBLE_G
from psfhv_opt.strategies.controlled import Candidates, StepState, run_controller
from psfhv_opt.strategies.dp.core import FEASIBLE_BELOW

__all__ = [
    "solve",
    "costate_factor",
    "feasible_filter",
    "costate_slope_g",
    "PolicyOracle",
    "policy_ratio_nodes",
    "DEFAULT_SLOPE_SPAN",
    "S_CLIP",
    "KINDS",
]

#: The oracle's kinds; the first is the default.
KINDS = ("policy", "costate")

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


def costate_slope_g(
    value: dp.CostToGo, soc: float, span: float, feasible_range: tuple[float, float] | None = None
) -> float:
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


class PolicyOracle:
    """DP's policy as a controller (:mod:`psfhv_opt.strategies.controlled`): of a step's
    admissible candidates, the one with the least fuel over the step + V_{k+1}(SOC_next)
    [g], ``values`` DP's cost-to-go (one per step 0 .. n_steps); ties to the first."""

    def __init__(self, values: list) -> None:
        self.values = values

    def choose(self, state: StepState, candidates: Candidates) -> int:
        # an admissible next SOC may lie a round-off outside [0, 1] (the flywheel brake
        # empties the rotor to -1e-16, simulation.SOC_TOL): it is on the grid's end node
        soc_next = np.clip(candidates.soc_next, 0.0, 1.0)
        to_go = self.values[state.step + 1].at(soc_next)
        return int(np.argmin(candidates.fuel_g + to_go))


def policy_ratio_nodes(params: PSFHV, ratio_points: int, ratio_grid: int) -> np.ndarray:
    """The policy kind's engine-on ratios [-]: ECMS's (:func:`ecms.ratio_grid`, the causal
    laws') and DP's (``ratio_grid`` uniform on [N_min, N_max]) together. On ECMS's alone a
    state DP reaches through one of its own ratios can be out of reach, and its
    cost-to-go then steers the pass into a state it cannot leave (UDDS at 2401 nodes:
    step 844, SOC 0.054, every candidate of ECMS's set landing 5670 g above DP's value;
    docs/ecms.md). On the union DP's own choice is always among the candidates (the shift
    limit does not bind at 1 s steps, docs/dp.md), and a superset of the laws' candidates
    keeps the bound."""
    design = params.design
    return np.union1d(
        ecms.ratio_grid(params, ratio_points),
        np.linspace(design.n_min, design.n_max, int(ratio_grid)),
    )


def _dp_values(
    params,
    cycle,
    soc_initial,
    soc_final,
    soc_final_tol,
    soc_grid,
    ratio_grid,
    progress,
    soc_spacing=dp.DEFAULT_SOC_SPACING,
):
    problem = dp.build_problem(
        params,
        cycle,
        soc_initial,
        soc_grid=soc_grid,
        ratio_grid=ratio_grid,
        soc_final=soc_final,
        soc_final_tol=soc_final_tol,
        soc_spacing=soc_spacing,
    )
    return dp.backward(problem, progress=progress)


def solve(
    params: PSFHV,
    cycle: DriveCycle,
    soc_initial: float,
    *,
    kind: str = KINDS[0],
    soc_final: float | None = None,
    soc_final_tol: float = 1e-3,
    span: float = DEFAULT_SLOPE_SPAN,
    mask: bool = True,
    ratio_points: int = ecms.DEFAULT_RATIO_POINTS,
    method: str = "fast",
    soc_grid: int = dp.DEFAULT_SOC_GRID,
    ratio_grid: int = dp.DEFAULT_RATIO_GRID,
    soc_spacing: str = dp.DEFAULT_SOC_SPACING,
    dp_values: list | None = None,
    progress: bool = False,
) -> Result:
    """The ECMS oracle on ``cycle`` from ``soc_initial`` [-] to ``soc_final`` [-] (default
    back to ``soc_initial``).

    DP's backward pass (``soc_grid`` x ``ratio_grid`` with ``soc_spacing``, final SOC
    window +-``soc_final_tol`` around ``soc_final``) gives the cost-to-go; pass
    ``dp_values`` to reuse one (then ``soc_final`` only names the target). ``kind`` is
    one of :data:`KINDS`. The costate kind's options: ``span`` [-], the half-width of the
    slope stencil; ``mask=False`` drops the feasible-set filter (to measure what it
    buys); ``method``, the pass method.
    The summary adds ``oracle_kind``, ``dp_value_function_fuel_g`` and, for the costate
    kind, the s range and the filter releases.
    """
    start = time.perf_counter()
    if kind not in KINDS:
        raise ValueError(f"kind = {kind!r}: allowed values are {', '.join(KINDS)}")
    if soc_final is not None and not (
        isinstance(soc_final, (int, float)) and 0.0 <= soc_final <= 1.0
    ):
        raise ValueError(f"soc_final = {soc_final!r}: allowed range is [0, 1]")
    target = float(soc_initial if soc_final is None else soc_final)
    if not (isinstance(span, (int, float)) and 0.0 < span <= 0.2):
        raise ValueError(f"span = {span!r}: allowed range is (0, 0.2]")
    if not (isinstance(soc_initial, (int, float)) and 0.0 <= soc_initial <= 1.0):
        raise ValueError(f"soc_initial = {soc_initial!r}: allowed range is [0, 1]")
    if dp_values is None:
        dp_values = _dp_values(
            params,
            cycle,
            soc_initial,
            target,
            soc_final_tol,
            soc_grid,
            ratio_grid,
            progress,
            soc_spacing,
        )
    elif len(dp_values) != cycle.n_steps + 1:
        raise ValueError(
            f"dp_values has {len(dp_values)} steps: the cycle needs {cycle.n_steps + 1}"
        )
    t_dp = time.perf_counter() - start
    v0 = dp_values[0].value_at(soc_initial)
    if kind == "policy":
        nodes = policy_ratio_nodes(params, ratio_points, ratio_grid)
        extra = {
            "oracle_kind": kind,
            "ratio_points": int(ratio_points),
            "ecms_method": "exact",
            "oracle_ratio_nodes": int(nodes.size),
            "dp_soc_grid": int(dp_values[0].nodes.size),
            "dp_value_function_fuel_g": v0 if v0 < FEASIBLE_BELOW else math.inf,
            "dp_backward_s": t_dp,
        }
        return run_controller(
            PolicyOracle(dp_values),
            params,
            cycle,
            soc_initial,
            name="ecms-oracle",
            ratio_points=ratio_points,
            ratio_nodes=nodes,
            soc_final_target=target,
            diagnostics=extra,
            started_s=start,
            progress=progress,
        )
    extra = {
        "oracle_kind": kind,
        "oracle_slope_span": float(span),
        "oracle_mask": bool(mask),
        "ratio_points": int(ratio_points),
        "ecms_method": method,
        "dp_soc_grid": int(dp_values[0].nodes.size) if dp_values else 0,
        "dp_value_function_fuel_g": v0 if v0 < FEASIBLE_BELOW else math.inf,
        "dp_backward_s": t_dp,
    }
    return ecms.law_pass_result(
        params,
        cycle,
        soc_initial,
        costate_factor(params, dp_values, span),
        strategy="ecms-oracle",
        desc="ECMS oracle",
        ratio_points=ratio_points,
        method=method,
        candidate_filter=feasible_filter(dp_values) if mask else None,
        diagnostics=extra,
        soc_final_target=target,
        started_s=start,
        progress=progress,
    )
