"""The strategy ``nlp``: the NLP on a fixed on/off schedule, solved by Ipopt with the kink
signs settled by an outer loop, and its re-simulation on the exact model.

:func:`solve` takes the schedule from DP (default), ECMS or any Result, builds (or
reuses) the :func:`~psfhv_opt.strategies.nlp.transcription.build_transcription`, reads
the kink pattern at the warm start, solves, flips the kinks the solution pushes against
and solves again, then replays N and regen through :func:`psfhv_opt.simulation.simulate`:
that fuel is the Result's. See ``docs/nlp.md``.
"""

from __future__ import annotations

import time

import numpy as np
from tqdm import tqdm

from psfhv_opt import powertrain as pt
from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import PSFHV
from psfhv_opt.result import Result, Status, summarize
from psfhv_opt.simulation import replay
from psfhv_opt.strategies.registry import run_strategy, strategy_names
from psfhv_opt.strategies.nlp.branches import kink_pattern, kinks_to_flip
from psfhv_opt.strategies.nlp.collocation import METHODS
from psfhv_opt.strategies.nlp.modes import MODES, schedule_modes
from psfhv_opt.strategies.nlp.transcription import bounds, build_transcription, initial_guess

__all__ = ["SCHEDULES", "solve", "schedule_result", "regen_from_result", "run_ipopt",
           "IPOPT_STATUS_OK", "IPOPT_DEFAULTS", "REPEAT_OPTIONS", "SCHEDULE_USABLE"]

#: Strategies that can supply the on/off schedule by name (their capability
#: ``provides_schedule``, :mod:`psfhv_opt.strategies.registry`).
SCHEDULES = strategy_names(provides_schedule=True)

# DP reports a missed terminal window as its own status; its decisions are still a valid
# schedule, and the NLP then enforces soc_final itself.
SCHEDULE_USABLE = ("ok", "soc_window_missed")
IPOPT_STATUS_OK = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
# A cold start's first solve smooths |x| ~ sqrt(x^2 + eps^2) [unit of x: rad/s, N m] and
# stops early: it only has to find the kink pattern (eps measured: docs/nlp.md).
_COLD_ABS_EPSILON = 5.0
_COLD_OPTIONS = {"tol": 1e-3, "acceptable_tol": 1e-2, "acceptable_iter": 3}
# Approximate minimum degree ordering for MUMPS suits the banded KKT matrix of a cycle
# (measured: docs/nlp.md, docs/assumptions.md).
IPOPT_DEFAULTS = {"mumps_pivot_order": 0}
# Later branch passes start at the previous optimum with its multipliers.
REPEAT_OPTIONS = {"warm_start_init_point": "yes", "mu_init": 1e-6,
                  "warm_start_bound_push": 1e-9, "warm_start_mult_bound_push": 1e-9}


def schedule_result(params, cycle, soc_initial, schedule, schedule_options, progress) -> Result:
    """The schedule's Result: ``schedule`` itself, or the run of the strategy it names."""
    if isinstance(schedule, Result):
        return schedule
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule = {schedule!r}: allowed values are {', '.join(SCHEDULES)} "
                         "or a Result")
    return run_strategy(schedule, params, cycle, soc_initial, progress=progress,
                        **(schedule_options or {}))


def regen_from_result(params: PSFHV, frame, demand: pt.StepDemand) -> np.ndarray:
    """The flywheel's share [-] of each engine-off braking step, read back from a Result."""
    if "regen_fraction" in frame:
        return np.clip(frame["regen_fraction"].to_numpy(float), 0.0, 1.0)
    tau_demand = pt.ring_torque_demand_nm(params, demand.torque_c3_nm)
    braking = tau_demand < 0
    share = np.ones(demand.n_steps)
    tau = frame["tau_nm"].to_numpy(float)
    share[braking] = tau[braking] / tau_demand[braking]
    return np.clip(share, 0.0, 1.0)


def _failed_schedule(params: PSFHV, cycle: DriveCycle, base: Result, source: str,
                     start: float) -> Result:
    """The NLP's Result when its schedule failed: the schedule's run, under its status."""
    status = Status(base.summary.get("status", Status.ERROR))
    return Result(base.timeseries, summarize(
        params, base.timeseries, cycle=cycle.name, strategy="nlp",
        status=Status.ERROR if status is Status.OK else status,
        message=f"on/off schedule from {source} failed: {base.summary.get('message', '')}",
        started_s=start, diagnostics={"ipopt_status": "not_run", "iterations": 0,
                                      "nlp_schedule": source}))


def solve(params: PSFHV, cycle: DriveCycle, soc_initial: float, *, schedule="dp",
          schedule_options: dict | None = None, soc_final: float | None = None,
          method: str = "euler", degree: int = 3, warm_start: bool = True,
          max_iter: int = 300, tol: float = 1e-6, margin_omega_e_rad_s: float = 1.0,
          margin_ratio: float = 1e-3, margin_torque_nm: float = 0.5, margin_soc: float = 1e-6,
          margin_shift_per_s: float = 1e-3, abs_epsilon: float | None = None,
          fix_branches: bool = True, branch_passes: int = 3, ipopt_options: dict | None = None,
          expand: bool = False, verbose: bool = False, progress: bool = False) -> Result:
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
    margins = {"omega_e_rad_s": margin_omega_e_rad_s, "ratio": margin_ratio,
               "torque_nm": margin_torque_nm, "soc": margin_soc, "shift_per_s": margin_shift_per_s}
    for name, value in margins.items():
        if not (np.isfinite(value) and 0.0 <= value <= 0.1 * (100.0 if "rad_s" in name
                                                               or "nm" in name else 1.0)):
            raise ValueError(f"margin_{name} = {value!r}: must be finite and >= 0 (and small)")
    source = schedule if isinstance(schedule, str) else str(schedule.summary.get("strategy",
                                                                                "result"))

    # --- on/off schedule and warm start -----------------------------------------------
    bar = tqdm(total=3, desc="NLP", unit="phase", disable=not progress, leave=False)
    bar.set_postfix_str(f"schedule from {source}")
    base = schedule_result(params, cycle, soc_initial, schedule, schedule_options, progress)
    bar.update()
    if base.summary.get("status") not in SCHEDULE_USABLE:
        bar.close()
        return _failed_schedule(params, cycle, base, source, start)
    demand = pt.cycle_demand(params, cycle)
    frame = base.timeseries
    n = demand.n_steps
    if len(frame) != n:
        raise ValueError(f"schedule has {len(frame)} steps but cycle {cycle.name!r} has {n}")
    # Engine-on steps with carrier 2 at rest are the held mode (the flywheel brake's, or a
    # free flywheel that stays at rest); the NLP holds their SOC at 0.
    held = frame["mode"].to_numpy() == pt.Mode.ENGINE_DRIVE_HELD
    # engine-on steps that start a free flywheel from rest (the replay's start from rest)
    from_rest = frame["engine_on"].to_numpy(bool) & ~held & \
        (frame["soc"].to_numpy(float) <= pt.SOC_REST)
    schedule_steps = schedule_modes(frame["engine_on"].to_numpy(bool), held, from_rest)
    on = schedule_steps != "off"
    regen = regen_from_result(params, frame, demand)

    # --- build (cached) and solve -------------------------------------------------------
    tr = build_transcription(params, schedule_steps, method, degree, abs_epsilon,
                             margin_omega_e_rad_s, fix_branches)
    lbx, ubx, lbg, ubg = bounds(tr, demand, soc_initial, soc_final, margins)
    x0 = initial_guess(tr, frame, regen, soc_initial, soc_final, demand.dt_s, warm_start)
    x0 = np.clip(x0, lbx, ubx)
    p_base = np.concatenate([demand.omega_c3_rad_s, demand.torque_c3_nm, demand.dt_s])
    # Kinks that are not sign-fixed (fix_branches=False) can keep the dual error from
    # reaching tol at the optimum; ten consecutive iterates at 1e-5 are then accepted.
    opts = {"max_iter": max_iter, "tol": tol, "acceptable_tol": 1e-5, "acceptable_iter": 10,
            **IPOPT_DEFAULTS, **(ipopt_options or {})}
    bar.set_postfix_str(f"Ipopt, {tr.n_x} variables")
    solve_start = time.perf_counter()
    modes = [m for m in tr.kinks_numeric]
    passes, iterations, flips_total, lam, unsettled = [], 0, 0, None, 0
    if modes and not warm_start:
        # A flat cold guess lies in no sensible kink pattern (N = N_fn + 0.1 everywhere
        # would hold every engine-on step on the recharging side); a first solve with a
        # smoothed |x| finds the region, and its solution is read like a warm start.
        smooth = build_transcription(params, schedule_steps, method, degree, _COLD_ABS_EPSILON,
                                     margin_omega_e_rad_s, False)
        smooth_bounds = bounds(smooth, demand, soc_initial, soc_final, margins)
        run = run_ipopt(smooth, {**opts, **_COLD_OPTIONS}, verbose, x0, p_base, *smooth_bounds,
                        expand=expand)
        iterations += run["iterations"]
        passes.append(run)
        x0 = np.clip(run["x"], lbx, ubx)
    kinks = {m: kink_pattern(tr, m, x0, p_base, lbx, ubx) for m in modes}
    for index in range(branch_passes if modes else 1):
        # a mode without steps still has its kinks' row scales in p (unused)
        p = np.concatenate([p_base] + [np.concatenate([kinks[m].signs.ravel(order="F"),
                                                       kinks[m].scale])
                                       if m in kinks else np.zeros(tr.n_kinks[m]
                                                                   * (tr.index[m].size + 1))
                                       for m in MODES])
        for m in modes:
            lbg[tr.rows[f"branch_{m}"]] = np.where(kinks[m].active.ravel(order="F"), 0.0,
                                                   -np.inf)
        run = run_ipopt(tr, opts if index == 0 else {**opts, **REPEAT_OPTIONS}, verbose,
                        x0, p, lbx, ubx, lbg, ubg, lam, expand)
        iterations += run["iterations"]
        passes.append(run)
        if not modes or run["status"] not in IPOPT_STATUS_OK:
            break
        changed, updated = 0, {}
        for m in modes:
            # Active kink rows the solution pushes against: crossing them lowers the fuel.
            shape = (tr.n_kinks[m], tr.index[m].size)
            lam_branch = run["lam_g"][tr.rows[f"branch_{m}"]].reshape(shape, order="F")
            g_branch = run["g"][tr.rows[f"branch_{m}"]].reshape(shape, order="F")
            flip = kinks_to_flip(kinks[m], g_branch, lam_branch)
            updated[m] = kink_pattern(tr, m, run["x"], p_base, lbx, ubx, keep=kinks[m],
                                      flip=flip)
            changed += int(np.count_nonzero(updated[m].signs != kinks[m].signs))
        if changed == 0 or index + 1 == branch_passes:
            unsettled = changed  # sign changes the pass limit left unsolved
            break
        flips_total += changed
        kinks, x0, lam = updated, run["x"], (run["lam_x"], run["lam_g"])
    final = passes[-1]
    ipopt_status, ipopt_message, x_opt, objective = (final["status"], final["message"],
                                                     final["x"], final["f"])
    solve_s = time.perf_counter() - solve_start
    bar.update()
    bar.set_postfix_str(f"re-simulate ({ipopt_status})")

    # --- post-processing: re-simulate the controls on the true model ------------------
    s = tr.slices
    # Ipopt may leave a bound by its relaxation (1e-8 relative); simulate checks exactly.
    ratio_opt = np.clip(x_opt[s["ratio"]], params.design.n_min, params.design.n_max)
    regen_opt = np.clip(x_opt[s["regen"]], 0.0, 1.0)
    soc_nlp = x_opt[s["soc"]]
    converged = ipopt_status in IPOPT_STATUS_OK
    extra = {
        "ipopt_status": ipopt_status,
        "iterations": iterations,
        "nlp_fuel_g": objective,
        "nlp_method": method,
        "nlp_warm_start": bool(warm_start),
        "nlp_schedule": source,
        "schedule_fuel_g": float(base.summary["fuel_g"]),
        "nlp_build_s": tr.build_s,
        "nlp_solve_s": solve_s,
        "nlp_n_variables": tr.n_x,
        "nlp_n_constraints": tr.n_g,
        "nlp_fix_branches": bool(modes),
        "nlp_branch_passes": len(passes),
        "nlp_pass_iterations": ",".join(str(r["iterations"]) for r in passes),
        "nlp_kinks_flipped": flips_total,
        "nlp_kinks_unsettled": unsettled,
        "nlp_kink_rows_active": sum(int(np.count_nonzero(k.active)) for k in kinks.values()),
    }
    run = replay(params, cycle, soc_initial, on, ratio_opt, regen_opt,
                 soc_trajectory=soc_nlp if method == "euler" else None, flywheel_held=held)
    frame = run.frame
    replayed = len(frame)
    frame["regen_fraction"] = regen_opt[:replayed]
    frame["soc_nlp"] = soc_nlp[:replayed]
    frame["n_ratio_nlp"] = ratio_opt[:replayed]
    # Collocated SOC against the Euler re-simulation, over the steps that were replayed.
    soc_sim = np.append(frame["soc"].to_numpy(float), frame["soc_end"].to_numpy(float)[-1:])
    mismatch = soc_sim - soc_nlp[:soc_sim.size]
    extra.update(soc_mismatch_max=float(np.max(np.abs(mismatch))),
                 soc_mismatch_final=float(mismatch[-1]))
    status, message = None, None
    if not converged:
        status = (Status.INFEASIBLE if ipopt_status == "Infeasible_Problem_Detected"
                  else Status.NOT_CONVERGED)
        message = ipopt_message
        if message == "":
            message = f"Ipopt: {ipopt_status} after {final['iterations']} iterations"
            if len(passes) > 1:
                message += f" (branch pass {len(passes)})"
        if not run.ok:
            message += f"; re-simulation of the last iterate: {run.message}"
    elif not run.ok:
        message = "Ipopt converged but the re-simulation failed: " + run.message
    result = run.result(strategy="nlp", status=status, message=message, diagnostics=extra,
                        soc_final_target=soc_final, started_s=start)
    bar.update()
    bar.close()
    return result


def run_ipopt(tr, opts: dict, verbose: bool, x0, p, lbx, ubx, lbg, ubg, lam=None,
              expand: bool = False) -> dict:
    """One Ipopt solve of a transcription ``tr`` (anything with ``solver``, ``n_x``,
    ``n_g``); never raises (a CasADi error becomes the status ``Exception``)."""
    run = {"status": "Exception", "iterations": 0, "message": "", "x": x0, "f": np.nan,
           "g": np.zeros(tr.n_g), "lam_g": np.zeros(tr.n_g), "lam_x": np.zeros(tr.n_x)}
    try:
        solver = tr.solver(opts, verbose, expand)
        kwargs = {} if lam is None else {"lam_x0": lam[0], "lam_g0": lam[1]}
        sol = solver(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, **kwargs)
        stats = solver.stats()
        run.update(status=str(stats.get("return_status", "unknown")),
                   iterations=max(int(stats.get("iter_count", 0)), 0),
                   x=np.asarray(sol["x"], dtype=float).ravel(), f=float(sol["f"]),
                   g=np.asarray(sol["g"], dtype=float).ravel(),
                   lam_g=np.asarray(sol["lam_g"], dtype=float).ravel(),
                   lam_x=np.asarray(sol["lam_x"], dtype=float).ravel())
    except RuntimeError as exc:
        run["message"] = f"CasADi/Ipopt raised: {str(exc).splitlines()[0] if str(exc) else exc}"
    return run
