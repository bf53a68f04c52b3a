"""Tuned ECMS, the strategy ``ecms``: the constant equivalence factor s [-] whose pass
returns to the target SOC (:mod:`~psfhv_opt.strategies.ecms.tuning`), or a given s; if
no s lands within the tolerance, the regeneration trim of the pass that ends high
(:mod:`~psfhv_opt.strategies.ecms.trim`)."""

from __future__ import annotations

import time

from psfhv_opt import powertrain as pt
from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import PSFHV
from psfhv_opt.result import Result, Status
from psfhv_opt.strategies.ecms.candidates import DEFAULT_RATIO_POINTS, ratio_grid
from psfhv_opt.strategies.ecms.linearised import PassCache
from psfhv_opt.strategies.ecms.passes import METHODS, EcmsPass, from_batched, pass_replay, run_pass
from psfhv_opt.strategies.ecms.trim import TRIM_MAX_SOC, trim_regen
from psfhv_opt.strategies.ecms.tuning import (
    DEFAULT_BRACKET,
    S_LIMITS,
    S_RESOLUTION,
    PassTuner,
    find_equivalence_factor,
)

__all__ = ["solve"]


#: How s is tuned: one pass per iterate of the Illinois search (numpy), or batches of
#: passes at many s at once (compiled, :func:`psfhv_opt.compiled.ecms.find_factor_batched`).
TUNINGS = ("sequential", "batched")


def _check_inputs(soc_initial, soc_tol, equivalence_factor, method, soc_target, bracket):
    if not isinstance(soc_initial, (int, float)) or not 0.0 <= soc_initial <= 1.0:
        raise ValueError(f"soc_initial = {soc_initial!r}: allowed range is [0, 1]")
    if not isinstance(soc_tol, (int, float)) or not 0.0 < soc_tol <= 0.1:
        raise ValueError(f"soc_tol = {soc_tol!r}: allowed range is (0, 0.1]")
    if equivalence_factor is not None and not (
        isinstance(equivalence_factor, (int, float)) and 0.0 <= equivalence_factor <= S_LIMITS[1]
    ):
        raise ValueError(
            f"equivalence_factor = {equivalence_factor!r}: allowed range is "
            f"[0, {S_LIMITS[1]:g}] or None (tune for charge sustenance)"
        )
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: allowed values are 'fast' and 'exact'")
    if soc_target is not None and not (
        isinstance(soc_target, (int, float)) and 0.0 <= soc_target <= 1.0
    ):
        raise ValueError(f"soc_target = {soc_target!r}: allowed range is [0, 1]")
    lo, hi = bracket
    if not S_LIMITS[0] <= lo < hi <= S_LIMITS[1]:
        raise ValueError(
            f"bracket = {bracket!r}: needs {S_LIMITS[0]:g} <= lo < hi <= {S_LIMITS[1]:g}"
        )


def solve(
    params: PSFHV,
    cycle: DriveCycle,
    soc_initial: float,
    *,
    equivalence_factor: float | None = None,
    soc_tol: float = 1e-3,
    soc_target: float | None = None,
    ratio_points: int = DEFAULT_RATIO_POINTS,
    method: str = "fast",
    bracket: tuple[float, float] = DEFAULT_BRACKET,
    max_iterations: int = 60,
    progress: bool = False,
    tuning: str = "sequential",
) -> Result:
    """ECMS on ``cycle`` from ``soc_initial`` [-]; returns the replayed Result.

    ``equivalence_factor`` s [-] fixes the factor; ``None`` tunes it so that
    |SOC_final - soc_target| <= ``soc_tol`` [-] (``soc_target`` defaults to
    ``soc_initial``). Failures are results: status ``infeasible`` (a step with no
    admissible candidate, named in the message) or ``failed`` (no s sustains the charge).
    ``tuning="batched"`` searches s with batches of compiled exact passes (the extra
    ``fast``; ``method`` then does not apply): a valid s, not necessarily the sequential
    search's (docs/ecms.md).
    """
    start = time.perf_counter()
    _check_inputs(soc_initial, soc_tol, equivalence_factor, method, soc_target, tuple(bracket))
    if tuning not in TUNINGS:
        raise ValueError(f"tuning = {tuning!r}: allowed values are {', '.join(TUNINGS)}")
    grid = ratio_grid(params, ratio_points)
    target = soc_initial if soc_target is None else float(soc_target)
    demand = pt.cycle_demand(params, cycle)
    cache = PassCache()

    def one_pass(s: float) -> EcmsPass:
        return run_pass(params, demand, soc_initial, s, grid, method=method, cache=cache)

    tuner = PassTuner(one_pass, target, progress)
    rounds = None
    try:
        if equivalence_factor is None and tuning == "batched":
            from psfhv_opt.compiled import ecms as compiled_ecms

            batched = compiled_ecms.find_factor_batched(
                params,
                cycle,
                soc_initial,
                target,
                grid,
                bracket=tuple(bracket),
                tol=soc_tol,
                limits=S_LIMITS,
                resolution=S_RESOLUTION,
            )
            s, converged, message = batched.s, batched.converged, batched.message
            tuner.passes[s] = from_batched(params, demand, batched.passes, batched.index, grid)
            tuner.history.extend(batched.history)
            rounds = batched.rounds
        elif equivalence_factor is None:
            search = find_equivalence_factor(
                tuner,
                tuple(bracket),
                tol=soc_tol,
                limits=S_LIMITS,
                max_iter=max_iterations,
                resolution=S_RESOLUTION,
                is_proxy=tuner.is_proxy,
            )
            s, converged, message = search.s, search.converged, search.message
        else:
            s, converged, message = float(equivalence_factor), True, ""
            tuner(s)
    finally:
        tuner.close()
    chosen = tuner.passes[s]
    extra = {
        "equivalence_factor": s,
        "tuned": equivalence_factor is None,
        "tuning_iterations": len(tuner.history),
        "tuning_history": [[a, b] for a, b in tuner.history],
        "soc_target": target,
        "soc_tol": soc_tol,
        "ratio_points": int(ratio_points),
        "ecms_method": "exact (compiled)" if rounds is not None else method,
        "ecms_tuning": tuning if equivalence_factor is None else "none",
        "linearisations": cache.linearisations,
        "exact_blocks": cache.exact_blocks,
    }
    if rounds is not None:
        extra["tuning_rounds"] = rounds
    if not chosen.ok:
        run = pass_replay(params, cycle, chosen, soc_initial)
        return run.result(strategy="ecms", diagnostics=extra, started_s=start)
    regen, trajectory = None, chosen.soc
    extra.update(regen_trim_depth_steps=0.0, regen_trim_steps=0)
    if not converged and 0.0 < chosen.soc_final - target <= TRIM_MAX_SOC:
        trim = trim_regen(params, demand, chosen, target, soc_tol)
        if trim is not None:
            regen, trajectory = trim.regen, trim.soc
            extra.update(
                regen_trim_depth_steps=trim.depth_steps,
                regen_trim_steps=int(trim.steps.size),
                soc_final_untrimmed=chosen.soc_final,
            )
            converged, message = True, ""
    run = pass_replay(params, cycle, chosen, soc_initial, regen=regen, soc_trajectory=trajectory)
    failed = run.ok and not converged
    return run.result(
        strategy="ecms",
        status=Status.FAILED if failed else None,
        message=message if failed else None,
        diagnostics=extra,
        soc_final_target=target,
        started_s=start,
    )
