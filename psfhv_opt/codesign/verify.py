"""Checks of a co-designed design with the tools that do not share the NLP's
approximations: DP on a fine grid (and the fixed-design NLP on DP's schedule) for the fuel,
the performance analyses of ``psfhv-opt performance`` for the constraints, the exact lever
screen."""

from __future__ import annotations

import math
import time

import numpy as np

from psfhv_opt import kinematics, performance
from psfhv_opt.params import PSFHV
from psfhv_opt.strategies import nlp, run_strategy
from psfhv_opt.codesign.config import CodesignConfig
from psfhv_opt.codesign.problem import fuel_l_per_100km

__all__ = ["evaluate", "fuel_check", "performance_check", "verify_design"]


def evaluate(
    config: CodesignConfig, params: PSFHV, cycles: dict, dp_options: dict | None = None
) -> dict:
    """DP (``config.verify_dp`` grid unless given) and the fixed-design NLP on DP's
    schedule: cycle name -> (DP Result, NLP Result)."""
    dp_options = config.verify_dp if dp_options is None else dp_options
    out = {}
    for name, cycle in cycles.items():
        dp = run_strategy("dp", params, cycle, config.soc_initial, **dp_options)
        out[name] = (dp, nlp.solve(params, cycle, config.soc_initial, schedule=dp))
    return out


def fuel_check(
    config: CodesignConfig,
    params: PSFHV,
    terms,
    dp_options: dict | None = None,
    results: dict | None = None,
) -> dict:
    """DP (``config.verify_dp`` grid unless given) and the fixed-design NLP on DP's schedule
    on every cycle of the objective; fuels [g, L/100 km], statuses and the combined fuel.
    ``results`` (from :func:`evaluate`) reuses runs already made."""
    dp_options = config.verify_dp if dp_options is None else dp_options
    results = dict(results or {})
    missing = {t.name: t.cycle for t in terms if t.name not in results}
    results.update(evaluate(config, params, missing, dp_options))
    cycles, dp_combined, nlp_combined, ok = {}, 0.0, 0.0, True
    for term in terms:
        dp, opt = results[term.name]
        row = {
            "dp_fuel_g": dp.summary["fuel_g"],
            "dp_status": dp.summary["status"],
            "dp_fuel_l_per_100km": dp.summary["fuel_l_per_100km"],
            "nlp_fuel_g": opt.summary["fuel_g"],
            "nlp_status": opt.summary["status"],
            "nlp_fuel_l_per_100km": fuel_l_per_100km(
                params, opt.summary["fuel_g"], term.distance_km
            ),
            "nlp_iterations": opt.diagnostics.get("iterations", 0),
            "soc_final_dp": dp.summary["soc_final"],
            "soc_final_nlp": opt.summary["soc_final"],
            "fuel_economy_km_per_l": opt.summary["fuel_economy_km_per_l"],
        }
        ok &= row["nlp_status"] == "ok" and row["dp_status"] in ("ok", "soc_window_missed")
        cycles[term.name] = row
        dp_combined += term.weight * row["dp_fuel_l_per_100km"]
        nlp_combined += term.weight * row["nlp_fuel_l_per_100km"]
    return {
        "cycles": cycles,
        "dp_combined_l_per_100km": dp_combined,
        "nlp_combined_l_per_100km": nlp_combined,
        "dp_options": dict(dp_options),
        "ok": ok,
    }


def performance_check(
    config: CodesignConfig, params: PSFHV, reference_0_100_s: float | None, dt_s: float = 0.01
) -> dict:
    """The constraints through :func:`psfhv_opt.performance.performance_report` (what
    ``psfhv-opt performance`` prints) and the lever screen; margins >= 0 hold."""
    c = config.constraints
    report = performance.performance_report(params, socs=(c.launch_soc,), dt_s=dt_s)
    ok_screen, reason = kinematics.design_feasibility(params.design)
    d = params.design
    n_en, n_fn = kinematics.mode_points(d.k1, d.k2, d.k3)
    out = {
        "lever_screen": ok_screen,
        "lever_screen_reason": reason,
        "n_engine_neutral": n_en,
        "n_flywheel_neutral": n_fn,
        "margin_n_en_above_n_min": n_en - d.n_min,
        "margin_n_fn_below_n_max": d.n_max - n_fn,
        "top_speed_kmh": report["top_speed_kmh"],
    }
    # what the car can climb: min(powertrain, tyre adhesion), as `psfhv-opt performance`
    grades = (
        report["gradeability"]
        if c.gradeability_speed_kmh == 15.0
        else performance.gradeability(params, c.gradeability_speed_kmh)
    )
    grade = grades["gradeability_pct"]
    grade = math.inf if grade is None else grade
    out["gradeability_pct"] = grade
    out["gradeability_limited_by"] = grades["limited_by"]
    out["gradeability_powertrain_pct"] = grades["steady_pct"]
    out["gradeability_adhesion_pct"] = grades["adhesion_pct"]
    t_launch = report["acceleration"][0]["t_0_100_s"]
    out["t_0_100_s"] = t_launch
    out["t_0_100_reference_s"] = reference_0_100_s
    margins = {"lever_screen": min(out["margin_n_en_above_n_min"], out["margin_n_fn_below_n_max"])}
    if c.top_speed_kmh is not None:
        margins["top_speed_kmh"] = out["top_speed_kmh"] - c.top_speed_kmh
    if c.gradeability_pct is not None:
        margins["gradeability_pct"] = grade - c.gradeability_pct
    if c.launch_0_100 is not None and reference_0_100_s is not None:
        margins["t_0_100_s"] = (reference_0_100_s - t_launch) if t_launch is not None else -math.inf
    out["margins"] = margins
    out["ok"] = bool(ok_screen and all(v >= -1e-9 for v in margins.values()))
    return out


def verify_design(
    config: CodesignConfig,
    theta,
    terms,
    reference_0_100_s: float | None,
    dp_options: dict | None = None,
    results: dict | None = None,
) -> dict:
    """Fuel (DP + NLP at ``config.verify_dp``) and performance checks of the design theta;
    ``results`` as in :func:`fuel_check`."""
    start = time.perf_counter()
    params = config.space.params(np.asarray(theta, dtype=float))
    out = {
        "design": config.space.as_dict(theta),
        "fuel": fuel_check(config, params, terms, dp_options, results),
        "performance": performance_check(config, params, reference_0_100_s),
    }
    out["ok"] = bool(out["fuel"]["ok"] and out["performance"]["ok"])
    out["wall_s"] = time.perf_counter() - start
    return out
