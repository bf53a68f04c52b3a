"""The strategy ``nlp``: the NLP on a fixed on/off schedule, solved by Ipopt with the kink
signs settled by an outer loop, and its re-simulation on the exact model.

:func:`solve` takes the schedule from DP (default), ECMS or any Result, builds (or
reuses) the :func:`~psfhv_opt.strategies.nlp.transcription.build_transcription`, reads
the kink pattern at the warm start, solves, flips the kinks the solution pushes against
and solves again, then replays N and regen through :func:`psfhv_opt.simulation.replay`:
that fuel is the Result's. See ``docs/nlp.md``.
"""

from __future__ import annotations

import time

import numpy as np
from tqdm import tqdm

from psfhv_opt import powertrain as pt
from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import PSFHV
from psfhv_opt.result import Result, Status
from psfhv_opt.simulation import replay
from psfhv_opt.strategies.nlp.collocation import METHODS
from psfhv_opt.strategies.nlp.ipopt import (
    IPOPT_DEFAULTS,
    IPOPT_STATUS_OK,
    WARM_START_OPTIONS,
    kink_blocks,
    run_ipopt,
    solve_branch_fixed,
)
from psfhv_opt.strategies.nlp.schedule import (
    SCHEDULE_USABLE,
    SCHEDULES,
    failed_schedule,
    regen_from_result,
    schedule_result,
    schedule_steps,
)
from psfhv_opt.strategies.nlp.transcription import bounds, build_transcription, initial_guess

__all__ = ["SCHEDULES", "solve"]

# A cold start's first solve smooths |x| ~ sqrt(x^2 + eps^2) [unit of x: rad/s, N m] and
# stops early: it only has to find the kink pattern (eps measured: docs/nlp.md).
_COLD_ABS_EPSILON = 5.0
_COLD_OPTIONS = {"tol": 1e-3, "acceptable_tol": 1e-2, "acceptable_iter": 3}
# The multipliers take their full step whatever the primal step (Ipopt's default ties them
# to it): with DP's 2001-node schedules, US06 (0-573 s) and RW_CMAP_SUBURBAN stopped at
# the acceptable level (165 and 58 iterations) while the filter cut the primal steps to
# 1e-6 and the dual infeasibility stayed at ~4e-6; with the full step both end at Ipopt's
# success in 53 and 35 iterations at the same tol and fuel (docs/nlp.md). A re-solve from
# the acceptable point with its multipliers ended Error_In_Step_Computation there.
_MULTIPLIER_STEP = {"alpha_for_y": "full"}


def solve(
    params: PSFHV,
    cycle: DriveCycle,
    soc_initial: float,
    *,
    schedule="dp",
    schedule_options: dict | None = None,
    soc_final: float | None = None,
    method: str = "euler",
    degree: int = 3,
    warm_start: bool = True,
    max_iter: int = 300,
    tol: float = 1e-6,
    margin_omega_e_rad_s: float = 0.01,
    margin_ratio: float = 1e-5,
    margin_torque_nm: float = 0.01,
    margin_soc: float = 1e-6,
    margin_shift_per_s: float = 1e-3,
    abs_epsilon: float | None = None,
    fix_branches: bool = True,
    branch_passes: int = 3,
    ipopt_options: dict | None = None,
    expand: bool = False,
    verbose: bool = False,
    progress: bool = False,
) -> Result:
    """Optimise N, its rate, the engine torque and regeneration for a fixed on/off schedule.

    ``schedule`` is a strategy name (``dp``, ``ecms``, ``adaptive-ecms``; run with
    ``schedule_options``) or a Result whose ``engine_on`` column is used. ``soc_final``
    [-] defaults to ``soc_initial`` (charge sustaining). Margins keep the NLP slightly
    inside the limits [rad/s, -, N m, -, 1/s] that the Euler re-simulation checks exactly.

    ``fix_branches`` (default; ignored with ``abs_epsilon``) fixes the side of every kink
    of the model (|x| and the braking branch) per step from the start point and keeps the
    NLP on it by a row; after a solve, kinks whose row is active with a multiplier pushing
    across are flipped and the NLP is solved again, warm, up to ``branch_passes`` solves in
    all, until no sign changes. A cold start (``warm_start=False``) first solves with a
    smoothed |x| to find the pattern. ``max_iter`` holds per Ipopt solve; ``iterations``
    is their sum. ``expand`` (see ``Transcription.solver``) pays off when the same
    schedule is solved again. Solver failures never raise: the Result carries the status and Ipopt's
    message.
    """
    start = time.perf_counter()
    if not 0.0 <= soc_initial <= 1.0:
        raise ValueError(f"soc_initial = {soc_initial!r}: allowed range is [0, 1]")
    soc_final = soc_initial if soc_final is None else soc_final
    if not 0.0 <= soc_final <= 1.0:
        raise ValueError(f"soc_final = {soc_final!r}: allowed range is [0, 1]")
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: allowed values are {', '.join(METHODS)}")
    if not isinstance(max_iter, int) or max_iter < 0:
        raise ValueError(f"max_iter = {max_iter!r}: must be an integer >= 0")
    if not isinstance(branch_passes, int) or not 1 <= branch_passes <= 20:
        raise ValueError(f"branch_passes = {branch_passes!r}: allowed range is 1..20")
    margins = {
        "omega_e_rad_s": margin_omega_e_rad_s,
        "ratio": margin_ratio,
        "torque_nm": margin_torque_nm,
        "soc": margin_soc,
        "shift_per_s": margin_shift_per_s,
    }
    for name, value in margins.items():
        if not (
            np.isfinite(value)
            and 0.0 <= value <= 0.1 * (100.0 if "rad_s" in name or "nm" in name else 1.0)
        ):
            raise ValueError(f"margin_{name} = {value!r}: must be finite and >= 0 (and small)")
    source = (
        schedule if isinstance(schedule, str) else str(schedule.summary.get("strategy", "result"))
    )

    # --- on/off schedule and warm start -----------------------------------------------
    bar = tqdm(total=3, desc="NLP", unit="phase", disable=not progress, leave=False)
    bar.set_postfix_str(f"schedule from {source}")
    base = schedule_result(params, cycle, soc_initial, schedule, schedule_options, progress)
    bar.update()
    if base.summary.get("status") not in SCHEDULE_USABLE:
        bar.close()
        return failed_schedule(params, cycle, base, source, start)
    demand = pt.cycle_demand(params, cycle)
    frame = base.timeseries
    n = demand.n_steps
    if len(frame) != n:
        raise ValueError(f"schedule has {len(frame)} steps but cycle {cycle.name!r} has {n}")
    steps, held = schedule_steps(frame)
    regen = regen_from_result(params, frame, demand)

    # --- build (cached) and solve -------------------------------------------------------
    tr = build_transcription(
        params, steps, method, degree, abs_epsilon, margin_omega_e_rad_s, fix_branches
    )
    soc_schedule = np.append(frame["soc"].to_numpy(float), frame["soc_end"].to_numpy(float)[-1:])
    lbx, ubx, lbg, ubg = bounds(
        tr, demand, soc_initial, soc_final, margins, soc_schedule=soc_schedule
    )
    x0 = initial_guess(tr, frame, regen, soc_initial, soc_final, demand.dt_s, warm_start)
    x0 = np.clip(x0, lbx, ubx)
    p_base = np.concatenate([demand.omega_c3_rad_s, demand.torque_c3_nm, demand.dt_s])
    # Kinks that are not sign-fixed (fix_branches=False) can keep the dual error from
    # reaching tol at the optimum; ten consecutive iterates at 1e-5 are then accepted.
    opts = {
        "max_iter": max_iter,
        "tol": tol,
        "acceptable_tol": 1e-5,
        "acceptable_iter": 10,
        **IPOPT_DEFAULTS,
        **_MULTIPLIER_STEP,
    }
    warm_opts = {**opts, **WARM_START_OPTIONS, **(ipopt_options or {})}
    opts.update(ipopt_options or {})
    bar.set_postfix_str(f"Ipopt, {tr.n_x} variables")
    solve_start = time.perf_counter()
    blocks = kink_blocks(tr)
    cold = []
    if blocks and not warm_start:
        # A flat cold guess lies in no sensible kink pattern (N = N_fn + 0.1 everywhere
        # would hold every engine-on step on the recharging side); a first solve with a
        # smoothed |x| finds the region, and its solution is read like a warm start.
        smooth = build_transcription(
            params, steps, method, degree, _COLD_ABS_EPSILON, margin_omega_e_rad_s, False
        )
        smooth_bounds = bounds(
            smooth, demand, soc_initial, soc_final, margins, soc_schedule=soc_schedule
        )
        cold.append(
            run_ipopt(
                smooth,
                {**opts, **_COLD_OPTIONS},
                verbose,
                x0,
                p_base,
                *smooth_bounds,
                expand=expand,
            )
        )
        x0 = np.clip(cold[-1]["x"], lbx, ubx)
    p = np.concatenate([p_base, np.zeros(tr.kink_layout.size)])
    # the sign-fixed solves start at the schedule's trajectory or the smoothed solution
    fixed = solve_branch_fixed(
        tr,
        blocks,
        lambda x: {"": p_base},
        x0,
        p,
        lbx,
        ubx,
        lbg,
        ubg,
        warm_opts,
        branch_passes,
        verbose=verbose,
        expand=expand,
    )
    passes = cold + fixed.runs
    solve_s = time.perf_counter() - solve_start
    bar.update()
    bar.set_postfix_str(f"re-simulate ({passes[-1]['status']})")
    extra = {
        "nlp_method": method,
        "nlp_warm_start": bool(warm_start),
        "nlp_schedule": source,
        "schedule_fuel_g": float(base.summary["fuel_g"]),
        "nlp_build_s": tr.build_s,
        "nlp_solve_s": solve_s,
        "nlp_n_variables": tr.n_x,
        "nlp_n_constraints": tr.n_g,
        "nlp_fix_branches": bool(blocks),
        "nlp_kinks_flipped": fixed.flipped,
        "nlp_kinks_unsettled": fixed.unsettled,
        "nlp_kink_rows_active": fixed.rows_active,
    }
    if fixed.failed_after:
        extra["nlp_note"] = (
            f"branch pass {len(passes)} (after flipping "
            f"{fixed.unsettled} kinks) ended {passes[-1]['status']}; "
            f"the converged pass {len(cold) + fixed.kept + 1} is kept"
        )
    result = replay_solution(
        params, cycle, soc_initial, soc_final, tr, fixed.final, passes, held, extra, start
    )
    bar.update()
    bar.close()
    return result


def replay_solution(
    params: PSFHV,
    cycle: DriveCycle,
    soc_initial: float,
    soc_final: float,
    tr,
    final: dict,
    passes: list,
    held: np.ndarray,
    extra: dict,
    started_s: float | None = None,
) -> Result:
    """The Result of the Ipopt solve ``final`` (one of ``passes``, all the solves made):
    its N and regen replayed by :func:`~psfhv_opt.simulation.replay` on the exact model
    (that fuel is the Result's), with Ipopt's status, the iterations and the SOC mismatch
    in the diagnostics. ``started_s`` (a ``time.perf_counter()`` reading) starts the
    Result's ``wall_s``."""
    ipopt_status, ipopt_message, x_opt = final["status"], final["message"], final["x"]
    s = tr.slices
    # Ipopt may leave a bound by its relaxation (1e-8 relative); the replay checks exactly.
    ratio_opt = np.clip(x_opt[s["ratio"]], params.design.n_min, params.design.n_max)
    regen_opt = np.clip(x_opt[s["regen"]], 0.0, 1.0)
    soc_nlp = x_opt[s["speed"]] ** 2
    extra = {
        "ipopt_status": ipopt_status,
        "iterations": sum(r["iterations"] for r in passes),
        "nlp_fuel_g": final["f"],
        **extra,
        "nlp_branch_passes": len(passes),
        "nlp_pass_iterations": ",".join(str(r["iterations"]) for r in passes),
    }
    run = replay(
        params,
        cycle,
        soc_initial,
        tr.engine_on,
        ratio_opt,
        regen_opt,
        soc_trajectory=soc_nlp if tr.method == "euler" else None,
        flywheel_held=held,
    )
    frame = run.frame
    replayed = len(frame)
    frame["regen_fraction"] = regen_opt[:replayed]
    frame["soc_nlp"] = soc_nlp[:replayed]
    frame["n_ratio_nlp"] = ratio_opt[:replayed]
    # Collocated SOC against the Euler re-simulation, over the steps that were replayed.
    soc_sim = np.append(frame["soc"].to_numpy(float), frame["soc_end"].to_numpy(float)[-1:])
    mismatch = soc_sim - soc_nlp[: soc_sim.size]
    extra.update(
        soc_mismatch_max=float(np.max(np.abs(mismatch))), soc_mismatch_final=float(mismatch[-1])
    )
    status, message = None, None
    if ipopt_status not in IPOPT_STATUS_OK:
        status = (
            Status.INFEASIBLE
            if ipopt_status == "Infeasible_Problem_Detected"
            else Status.NOT_CONVERGED
        )
        message = ipopt_message
        if message == "":
            message = f"Ipopt: {ipopt_status} after {final['iterations']} iterations"
            if len(passes) > 1:
                message += f" (branch pass {len(passes)})"
        if not run.ok:
            message += f"; re-simulation of the last iterate: {run.message}"
    elif not run.ok:
        message = "Ipopt converged but the re-simulation failed: " + run.message
    return run.result(
        strategy="nlp",
        status=status,
        message=message,
        diagnostics=extra,
        soc_final_target=soc_final,
        started_s=started_s,
    )
