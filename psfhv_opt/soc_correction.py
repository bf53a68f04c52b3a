"""Fuel at equal final SOC: the correction for a run that ends away from its initial SOC.

A strategy that drives a cycle from SOC_0 to SOC_f != SOC_0 has spent (or stored)
flywheel energy that a charge-sustaining run has not. Its fuel is brought to equal final
SOC by DP's value of that energy, with one of two methods (named in every output):

* ``dp-rerun`` (the default): F + D(SOC_0 -> SOC_0) - D(SOC_0 -> SOC_f), with D [g] the
  fuel of a DP run over the same cycle to each final SOC, replayed like every strategy's:
  what ending at SOC_f is worth to DP. For a strategy on DP's candidate set, F >=
  D(SOC_0 -> SOC_f) (DP is optimal up to its grid), so the corrected fuel is never below
  DP's. DP has no "engine drive, flywheel held" candidates (docs/ecms.md, E8): an ECMS
  that uses them can end below DP, and then the negative gap measures what DP lacks, not
  an error of the correction. One DP run per final SOC (plus one to SOC_0).
* ``dp-cost-to-go``: F + V_0(SOC_f) - V_0(SOC_0), where V_0 [g] is DP's cost-to-go at the
  first step for the problem back to SOC_0: the extra fuel the optimum needs to drive the
  cycle once more from SOC_f. One backward pass serves every row, and it agrees with the
  rerun for small differences; for large ones it can be far smaller (launch-reserve ECMS
  on HWFET, 0.60 -> 0.27: 16.6 g against the rerun's 32.9 g, which put a causal law 0.6 %
  *below* DP), because starting a cycle low is cheap where the optimum runs low anyway,
  while ending high needs charging. Where V_0(SOC_f) is infeasible it falls back to the
  rerun.
"""

from __future__ import annotations

import math

import numpy as np

from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import PSFHV
from psfhv_opt.simulation import SOC_TOL

__all__ = ["EqualSocCorrection", "METHODS", "NOT_NEEDED", "PLAUSIBLE_G", "RERUN_SOC_TOL"]

#: Correction methods; the first is the default.
METHODS = ("dp-rerun", "dp-cost-to-go")
#: [-] how far a DP run's replayed final SOC may lie from the SOC it was run to.
RERUN_SOC_TOL = 0.005
#: Method named for a run that ends at its initial SOC to within ``tol`` (no correction).
NOT_NEEDED = "none (ends at its initial SOC)"
_DP_KEYS = (
    "soc_grid",
    "ratio_grid",
    "soc_min",
    "soc_max",
    "soc_final_tol",
    "soc_penalty_g",
    "endgame_steps",
    "fine_at_rest",
    "dtype",
    "workers",
    "soc_spacing",
)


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
    # the cell holding soc (the nodes need not be equally spaced in SOC: docs/dp.md, "Grid")
    i = min(max(int(np.searchsorted(nodes, soc, side="right")) - 1, 0), nodes.size - 2)
    return bool(value.values[i] < PLAUSIBLE_G and value.values[i + 1] < PLAUSIBLE_G)


class EqualSocCorrection:
    """The equal-final-SOC fuel of runs over one cycle from one initial SOC.

    ``dp_options`` are :func:`psfhv_opt.strategies.dp.solve`'s grid options (the final
    SOC is set here); ``dp_values`` reuses a backward pass to ``soc_initial``. DP runs
    only when a run needs it, and once. ``tol`` [-]: runs that end within it of
    ``soc_initial`` are not corrected. ``method`` is one of :data:`METHODS`.
    """

    def __init__(
        self,
        params: PSFHV,
        cycle: DriveCycle,
        soc_initial: float,
        *,
        dp_options: dict | None = None,
        dp_values: list | None = None,
        tol: float = 1e-3,
        method: str = METHODS[0],
    ) -> None:
        if method not in METHODS:
            raise ValueError(f"method = {method!r}: allowed values are {', '.join(METHODS)}")
        self.method = method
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
        self._results: dict = {}  # final SOC [-] -> DP's Result (dp_run)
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

    def dp_run(self, soc_final: float):
        """DP's Result from ``soc_initial`` to ``soc_final`` [-] (+-0.001) on the grids of
        ``dp_options``, run once per final SOC (the runs :meth:`dp_value_to_g` uses)."""
        from psfhv_opt.strategies import dp

        if soc_final not in self._results:
            self.dp_runs += 1
            self._results[soc_final] = dp.solve(
                self.params, self.cycle, self.soc_initial, soc_final=soc_final, **self.dp_options
            )
        return self._results[soc_final]

    def reuse(self, reference) -> None:
        """Take ``reference``, DP's Result from ``soc_initial`` back to ``soc_initial`` on
        the same grids as ``dp_options`` (a comparison's reference run), as
        D(SOC_0 -> SOC_0), so that it is not run again. ValueError if it is not a DP run
        from this initial SOC."""
        summary = reference.summary
        if summary.get("strategy") != "dp":
            raise ValueError(f"reuse: a DP run is needed, not {summary.get('strategy')!r}")
        if abs(float(summary["soc_initial"]) - self.soc_initial) > 1e-12:
            raise ValueError(
                f"reuse: the run starts at SOC {summary['soc_initial']}, "
                f"the correction at {self.soc_initial}"
            )
        self._results[self.soc_initial] = reference

    def dp_value_to_g(self, soc_final: float) -> float:
        """D [g]: the fuel of DP's run from ``soc_initial`` to ``soc_final`` [-] (+-0.001),
        replayed like every strategy's fuel; inf where DP is infeasible or misses the
        window (one DP run per final SOC, :meth:`dp_run`)."""
        # a replay that ends on a bound carries the admissibility test's round-off
        # (an ECMS with the flywheel held at rest ends at -1.7e-16)
        if -SOC_TOL <= soc_final < 0.0 or 1.0 < soc_final <= 1.0 + SOC_TOL:
            soc_final = min(max(soc_final, 0.0), 1.0)
        summary = self.dp_run(soc_final).summary
        # a replay just outside DP's +-0.001 window (a coarse grid) still counts within
        # RERUN_SOC_TOL, issue 18's tolerance for "equal final SOC"
        ok = (
            summary["status"] in ("ok", "soc_window_missed")
            and abs(summary["soc_final"] - soc_final) <= RERUN_SOC_TOL
        )
        return float(summary["fuel_g"]) if ok else math.inf

    def correct(self, fuel_g: float, soc_final: float) -> dict:
        """``fuel_equal_soc_g`` [g], ``soc_correction_g`` [g] (what was added) and
        ``soc_correction_method`` for a run that used ``fuel_g`` [g] and ended at
        ``soc_final`` [-]; nan and the reason where neither method applies."""
        out = {
            "fuel_equal_soc_g": math.nan,
            "soc_correction_g": math.nan,
            "soc_correction_method": "",
        }
        if not (math.isfinite(fuel_g) and math.isfinite(soc_final)):
            out["soc_correction_method"] = "none (no fuel or final SOC)"
            return out
        # a run that ends on an empty (held) flywheel may end a round-off below 0
        # (simulation.SOC_TOL); DP's window is in [0, 1]
        soc_final = min(max(float(soc_final), 0.0), 1.0)
        if abs(soc_final - self.soc_initial) <= self.tol:
            out.update(
                fuel_equal_soc_g=float(fuel_g),
                soc_correction_g=0.0,
                soc_correction_method=NOT_NEEDED,
            )
            return out
        if self.method == "dp-cost-to-go":
            value0 = self.cost_to_go()
            if _feasible_at(value0, soc_final) and _feasible_at(value0, self.soc_initial):
                v_final, v_initial = (float(v) for v in value0.at([soc_final, self.soc_initial]))
                out.update(
                    fuel_equal_soc_g=float(fuel_g) + v_final - v_initial,
                    soc_correction_g=v_final - v_initial,
                    soc_correction_method="dp-cost-to-go",
                )
                return out
        # both ends from runs on the same grids (a given cost-to-go may be on others)
        d_initial = self.dp_value_to_g(self.soc_initial)
        d_final = self.dp_value_to_g(float(soc_final))
        if not (d_initial < PLAUSIBLE_G and d_final < PLAUSIBLE_G):
            out["soc_correction_method"] = "none (DP infeasible at the initial or final SOC)"
            return out
        delta, method = d_initial - d_final, "dp-rerun"
        out.update(
            fuel_equal_soc_g=float(fuel_g) + delta,
            soc_correction_g=delta,
            soc_correction_method=method,
        )
        return out
