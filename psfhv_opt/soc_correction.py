"""Fuel at equal final SOC: the correction for a run that ends away from its initial SOC.

A strategy that drives a cycle from SOC_0 to SOC_f != SOC_0 has stored (or spent) flywheel
energy that a charge-sustaining run has not. Its fuel is brought to equal final SOC by
DP's value of that energy, with one of two methods (named in every output):

* ``dp-cost-to-go``: F + V_0(SOC_f) - V_0(SOC_0), where V_0 [g] is DP's cost-to-go at
  the start of the cycle for the problem that ends back at SOC_0 (window +-0.001). It is
  the extra fuel an optimal driver needs to drive the cycle once more from SOC_f instead
  of SOC_0, i.e. to bring the flywheel back; one DP backward pass serves every row.
* ``dp-rerun``: F + D(SOC_0 -> SOC_0) - D(SOC_0 -> SOC_f), with D [g] the value of a DP
  run to each final SOC: the fuel an optimal driver saves over the same cycle by ending
  at SOC_f. Used where V_0(SOC_f) is infeasible (the cycle cannot be driven from SOC_f,
  e.g. a launch needs more flywheel energy than SOC_f holds), which the DP run to SOC_f
  never is when the strategy itself got there.

Both value the SOC difference at the optimum's marginal rate, not at the strategy's own,
so the correction neither rewards nor punishes the strategy's way of using the energy.
"""

from __future__ import annotations

import math

from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import PSFHV

__all__ = ["EqualSocCorrection", "METHODS", "NOT_NEEDED", "PLAUSIBLE_G"]

#: Correction methods, in the order they are tried.
METHODS = ("dp-cost-to-go", "dp-rerun")
#: Method named for a run that ends at its initial SOC to within ``tol`` (no correction).
NOT_NEEDED = "none (ends at its initial SOC)"
_DP_KEYS = ("soc_grid", "ratio_grid", "soc_min", "soc_max", "soc_final_tol", "soc_penalty_g",
            "endgame_steps", "fine_at_rest", "dtype", "workers")


#: Cost-to-go [g] at or above which a node counts as infeasible here. DP marks infeasible
#: nodes with 1e30 and counts values below 1e29 as feasible, but a node whose best path
#: interpolates an infeasible node with a small weight holds 1e25-1e28: no physical fuel.
PLAUSIBLE_G = 1e9


def _feasible_at(value, soc: float) -> bool:
    """Both nodes around ``soc`` [-] hold a physical cost-to-go (an interpolation with an
    infeasible node mixes in the stand-in for +inf)."""
    nodes = value.nodes
    if not nodes[0] <= soc <= nodes[-1]:
        return False
    i = min(int((soc - nodes[0]) / (nodes[1] - nodes[0])), nodes.size - 2)
    return bool(value.values[i] < PLAUSIBLE_G and value.values[i + 1] < PLAUSIBLE_G)


class EqualSocCorrection:
    """The equal-final-SOC fuel of runs over one cycle from one initial SOC.

    ``dp_options`` are :func:`psfhv_opt.strategies.dp.solve`'s grid options (the final
    SOC is set here); ``dp_values`` reuses a backward pass to ``soc_initial``. DP runs
    only when a run needs it, and once. ``tol`` [-]: runs that end within it of
    ``soc_initial`` are not corrected.
    """

    def __init__(self, params: PSFHV, cycle: DriveCycle, soc_initial: float, *,
                 dp_options: dict | None = None, dp_values: list | None = None,
                 tol: float = 1e-3) -> None:
        if not (isinstance(soc_initial, (int, float)) and 0.0 <= soc_initial <= 1.0):
            raise ValueError(f"soc_initial = {soc_initial!r}: allowed range is [0, 1]")
        if not (isinstance(tol, (int, float)) and 0.0 <= tol < 1.0):
            raise ValueError(f"tol = {tol!r}: allowed range is [0, 1)")
        options = dict(dp_options or {})
        unknown = sorted(set(options) - set(_DP_KEYS))
        if unknown:
            raise ValueError(f"dp_options {unknown}: allowed keys are {', '.join(_DP_KEYS)}")
        self.params, self.cycle, self.soc_initial = params, cycle, float(soc_initial)
        self.dp_options, self.tol = options, float(tol)
        self._values = dp_values
        self._reruns: dict[float, float] = {}
        self.dp_runs = 0  # DP runs made here (backward passes and runs to a final SOC)

    def cost_to_go(self):
        """V_0 [g], DP's cost-to-go at the first step back to ``soc_initial``
        (:class:`~psfhv_opt.strategies.dp.CostToGo`; computed on first use)."""
        from psfhv_opt.strategies import dp

        if self._values is None:
            self.dp_runs += 1
            keys = {k: v for k, v in self.dp_options.items() if k not in ("workers",)}
            problem = dp.build_problem(self.params, self.cycle, self.soc_initial, **keys)
            self._values = dp.backward(problem, workers=self.dp_options.get("workers"))
        return self._values[0]

    def dp_value_to_g(self, soc_final: float) -> float:
        """D [g]: DP's value from ``soc_initial`` to ``soc_final`` [-] (+-0.001), inf where
        infeasible (one DP run per final SOC)."""
        from psfhv_opt.strategies import dp

        if soc_final not in self._reruns:
            self.dp_runs += 1
            result = dp.solve(self.params, self.cycle, self.soc_initial, soc_final=soc_final,
                              **self.dp_options)
            self._reruns[soc_final] = float(result.summary["dp_value_function_fuel_g"])
        return self._reruns[soc_final]

    def correct(self, fuel_g: float, soc_final: float) -> dict:
        """``fuel_equal_soc_g`` [g], ``soc_correction_g`` [g] (what was added) and
        ``soc_correction_method`` for a run that used ``fuel_g`` [g] and ended at
        ``soc_final`` [-]; nan and the reason where neither method applies."""
        out = {"fuel_equal_soc_g": math.nan, "soc_correction_g": math.nan,
               "soc_correction_method": ""}
        if not (math.isfinite(fuel_g) and math.isfinite(soc_final)):
            out["soc_correction_method"] = "none (no fuel or final SOC)"
            return out
        if abs(soc_final - self.soc_initial) <= self.tol:
            out.update(fuel_equal_soc_g=float(fuel_g), soc_correction_g=0.0,
                       soc_correction_method=NOT_NEEDED)
            return out
        value0 = self.cost_to_go()
        v_final, v_initial = (float(v) for v in value0.at([soc_final, self.soc_initial]))
        if _feasible_at(value0, soc_final) and _feasible_at(value0, self.soc_initial):
            delta, method = v_final - v_initial, METHODS[0]
        else:
            d_final = self.dp_value_to_g(float(soc_final))
            if not (_feasible_at(value0, self.soc_initial) and math.isfinite(d_final)):
                out["soc_correction_method"] = "none (DP infeasible at the final SOC)"
                return out
            delta, method = v_initial - d_final, METHODS[1]
        out.update(fuel_equal_soc_g=float(fuel_g) + delta, soc_correction_g=delta,
                   soc_correction_method=method)
        return out
