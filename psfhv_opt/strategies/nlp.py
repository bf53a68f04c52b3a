"""Direct-collocation NLP (CasADi + Ipopt) over the CVT ratio, its shift rate, the engine
torque and the flywheel SOC, for a fixed engine on/off schedule.

The drive cycle is transcribed on its own steps (1 s on the EPA cycles). Per step k:

* states: flywheel SOC ``soc`` [-] at the step boundaries, and the CVT ratio ``N_k`` [-],
  held over the step (the backward model's zero-order hold, as in
  :func:`psfhv_opt.simulation.simulate`);
* controls: the shift rate ``dn_k`` [1/s] with N_{k+1} = N_k + dt_k dn_k, the engine torque
  ``torque_e_k`` [N m] and, in engine-off braking, the share ``regen_k`` [-] the flywheel
  takes;
* dynamics: dSOC/dt and the fuel rate come from :func:`psfhv_opt.powertrain.evaluate_engine_on`
  and :func:`~psfhv_opt.powertrain.evaluate_engine_off` on CasADi symbols, collocated by the
  trapezoidal rule (default), Hermite-Simpson, Radau IIA, or explicit Euler (the exact
  discretisation of ``simulate``);
* the engine torque is not free in the quasi-static backward model: the lever fixes it from
  (N, SOC, demand). It is a control tied to the shared model by an equality path
  constraint, which turns the WOT and motoring limits into plain constraints on a variable.

The on/off schedule (and which steps brake) comes from DP (default) or ECMS, or any
Result passed as ``schedule``; its trajectory is the warm start. The solution is
re-simulated with :func:`~psfhv_opt.simulation.simulate` on the true model, and that is the
fuel the Result reports. See ``docs/nlp.md``.
"""

from __future__ import annotations

import contextlib
import functools
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
from tqdm import tqdm

from psfhv_opt import kinematics
from psfhv_opt import powertrain as pt
from psfhv_opt._backend import smooth_abs
from psfhv_opt.components import engine as engine_model
from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import PSFHV
from psfhv_opt.result import Result
from psfhv_opt.simulation import simulate

__all__ = ["METHODS", "SCHEDULES", "Transcription", "build_transcription", "solve"]

#: Collocation methods for the SOC dynamics within a step.
METHODS = ("trapezoidal", "hermite-simpson", "radau", "euler")
#: Strategies that can supply the on/off schedule by name.
SCHEDULES = ("dp", "ecms", "adaptive-ecms")

_TORQUE_SCALE_NM = 100.0  # torque variables and torque rows are in units of 100 N m
_SPEED_SCALE_RAD_S = 100.0
# SOC defects are written in kJ of flywheel energy, so that Ipopt's constraint tolerance
# means a fraction of a joule per step instead of 1e-4 of a full flywheel.
_DEFECT_SCALE = 1e-3
_RATIO_ABOVE_N_EN = 1e-3
_TORQUE_TOL_ROW = 1e-8  # [100 N m], below simulate's 1e-6 N m tolerance
# DP reports a missed terminal window as its own status; its decisions are still a valid
# schedule, and the NLP then enforces soc_final itself.
_SCHEDULE_USABLE = ("ok", "soc_window_missed")
_IPOPT_STATUS_OK = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


def _collocation_weights(degree: int):
    """Radau IIA points tau_1..d (tau_d = 1), derivative matrix C and quadrature weights B.

    ``C[r, j]`` is the derivative at tau_j of the Lagrange basis r over (0, tau_1..tau_d);
    ``B[j]`` integrates the basis over tau_1..tau_d on [0, 1].
    """
    tau = np.array([0.0] + list(ca.collocation_points(degree, "radau")))
    C = np.zeros((degree + 1, degree + 1))
    for r in range(degree + 1):
        basis = np.poly1d([1.0])
        for s in range(degree + 1):
            if s != r:
                basis *= np.poly1d([1.0, -tau[s]]) / (tau[r] - tau[s])
        derivative = np.polyder(basis)
        for j in range(degree + 1):
            C[r, j] = derivative(tau[j])
    B = np.zeros(degree + 1)
    for j in range(1, degree + 1):
        basis = np.poly1d([1.0])
        for s in range(1, degree + 1):
            if s != j:
                basis *= np.poly1d([1.0, -tau[s]]) / (tau[j] - tau[s])
        integral = np.polyint(basis)
        B[j] = integral(1.0) - integral(0.0)
    return tau, C, B


def _model_functions(params: PSFHV, abs_epsilon: float | None = None):
    """SX functions of one collocation point and of one step's start node, from the shared model.

    point(soc, N, regen, on, w_c3, T_c3) -> (dSOC/dt [1/s], fuel rate [g/s])
    node(...) -> (dSOC/dt, fuel rate, N engine-off [-], engine torque [N m],
    f2 w_e [rad/s], f2 [-], WOT torque [N m], motoring torque [N m])
    """
    soc, ratio, regen, on, omega_c3, torque_c3 = (ca.SX.sym(name) for name in (
        "soc", "n_ratio", "regen", "on", "omega_c3", "torque_c3"))
    omega_c2 = pt.omega_c2_rad_s_from_soc(params, soc)
    pwr_wheel = 0.0 * soc  # only the brake bookkeeping uses it; SOC and fuel do not
    smoothing = smooth_abs(abs_epsilon) if abs_epsilon else contextlib.nullcontext()
    with smoothing:
        out_on = pt.evaluate_engine_on(params, omega_c3, torque_c3, pwr_wheel, omega_c2, ratio)
        out_off = pt.evaluate_engine_off(params, omega_c3, torque_c3, pwr_wheel, omega_c2, regen)
    # ``on`` is a 0/1 parameter, so the blend is exact and the NLP structure does not
    # depend on the schedule: one transcription serves every schedule of the same length.
    rate = on * out_on["soc_rate_per_s"] + (1.0 - on) * out_off["soc_rate_per_s"]
    fuel = on * out_on["fuel_rate_g_s"]
    inputs = [soc, ratio, regen, on, omega_c3, torque_c3]
    point = ca.Function("point", inputs, [rate, fuel])
    omega_e = out_on["omega_e_rad_s"]
    # The speed limits in the lever's product form f2 w_e = f3 w_c3 - f1 w_c2 (Eq. 5), so
    # that they stay well conditioned where f2 -> 0 (N -> N_en) and w_e itself blows up.
    design = params.design
    f1, f2, f3 = kinematics.lever_coefficients(design.k1, design.k2, design.k3, ratio)
    f2_omega_e = f3 * omega_c3 - f1 * omega_c2
    # The start node also gives the rate and fuel, so the model is evaluated once there.
    node = ca.Function("node", inputs, [
        rate, fuel, out_off["n_ratio"], out_on["torque_e_nm"], f2_omega_e, f2,
        engine_model.wot_torque_nm(params.engine, omega_e),
        engine_model.motoring_torque_nm(params.engine, omega_e)])
    return point, node


@dataclass
class Transcription:
    """A built NLP for one design, cycle length and method; solved many times.

    The cycle demand, the step lengths and the on/off schedule are NLP parameters; the
    bounds (schedule-dependent limits, SOC at both ends) are passed at solve time.
    """

    params: PSFHV
    n_steps: int
    method: str
    degree: int
    nlp: dict
    slices: dict
    n_x: int
    n_g: int
    rows: dict
    build_s: float
    solvers: dict

    def solver(self, ipopt_options: dict, verbose: bool = False) -> ca.Function:
        """The Ipopt solver for these options, created on first use and kept."""
        key = (tuple(sorted(ipopt_options.items())), bool(verbose))
        if key not in self.solvers:
            start = time.perf_counter()
            self.solvers[key] = ca.nlpsol(
                "psfhv_nlp", "ipopt", self.nlp,
                {"print_time": bool(verbose), "error_on_fail": False,
                 "ipopt": {"sb": "yes", "print_level": 5 if verbose else 0, **ipopt_options}})
            self.build_s += time.perf_counter() - start
        return self.solvers[key]


def _layout(n: int, method: str, degree: int) -> tuple[dict, int]:
    sizes = [("soc", n + 1), ("ratio", n), ("dn", max(n - 1, 0)), ("torque", n), ("regen", n)]
    if method == "hermite-simpson":
        sizes.append(("soc_mid", n))
    elif method == "radau":
        sizes.append(("soc_col", n * (degree - 1)))
    slices, start = {}, 0
    for name, size in sizes:
        slices[name] = slice(start, start + size)
        start += size
    return slices, start


@functools.lru_cache(maxsize=8)
def build_transcription(params: PSFHV, n_steps: int, method: str = "trapezoidal",
                        degree: int = 3, abs_epsilon: float | None = None,
                        margin_speed: float = 1.0) -> Transcription:
    """Build (and cache by design, length and method) the collocated NLP and its Ipopt solver."""
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: allowed values are {', '.join(METHODS)}")
    if not isinstance(n_steps, int) or n_steps < 1:
        raise ValueError(f"n_steps = {n_steps!r}: must be an integer >= 1")
    if not isinstance(degree, int) or not 2 <= degree <= 6:
        raise ValueError(f"degree = {degree!r}: allowed range is 2..6 (Radau points per step)")
    start = time.perf_counter()
    n = n_steps
    point, node = _model_functions(params, abs_epsilon)
    point_map, node_map = point.map(n, "thread", 2), node.map(n, "thread", 2)
    slices, n_x = _layout(n, method, degree)

    # --- decision variables ------------------------------------------------------------
    x = ca.MX.sym("x", n_x)
    block = lambda name: x[slices[name]].T  # noqa: E731  (row vectors, one entry per step)
    soc, ratio, dn = block("soc"), block("ratio"), block("dn")
    torque_nm = _TORQUE_SCALE_NM * block("torque")
    regen = block("regen")
    p = ca.MX.sym("p", 4 * n)
    omega_c3, torque_c3, dt, on = (p[i * n:(i + 1) * n].T for i in range(4))
    step_args = (ratio, regen, on, omega_c3, torque_c3)
    soc_start, soc_end = soc[:, :n], soc[:, 1:]
    energy_kj = params.flywheel.energy_max_j * _DEFECT_SCALE

    # --- objective and dynamics (collocated SOC, exact N integrator) ------------------
    (rate_start, fuel_start, n_off, torque_model_nm, f2_omega_e, f2, torque_wot_nm,
     torque_motoring_nm) = node_map(soc_start, *step_args)
    defects = []
    if method == "euler":
        fuel_g = ca.sum2(dt * fuel_start)
        defects.append(soc_end - soc_start - dt * rate_start)
    elif method == "trapezoidal":
        rate_end, fuel_end = point_map(soc_end, *step_args)
        fuel_g = ca.sum2(0.5 * dt * (fuel_start + fuel_end))
        defects.append(soc_end - soc_start - 0.5 * dt * (rate_start + rate_end))
    elif method == "hermite-simpson":
        soc_mid = block("soc_mid")
        rate_end, fuel_end = point_map(soc_end, *step_args)
        rate_mid, fuel_mid = point_map(soc_mid, *step_args)
        fuel_g = ca.sum2(dt / 6.0 * (fuel_start + 4.0 * fuel_mid + fuel_end))
        defects.append(soc_mid - 0.5 * (soc_start + soc_end) - dt / 8.0 * (rate_start - rate_end))
        defects.append(soc_end - soc_start - dt / 6.0 * (rate_start + 4.0 * rate_mid + rate_end))
    else:
        _, C, B = _collocation_weights(degree)
        interior = ca.reshape(block("soc_col"), degree - 1, n)  # column k: step k's points
        points = [soc_start] + [interior[j, :] for j in range(degree - 1)] + [soc_end]
        fuel_g = 0
        for j in range(1, degree + 1):
            rate_j, fuel_j = point_map(points[j], *step_args)
            slope = sum(C[r, j] * points[r] for r in range(degree + 1))
            defects.append(slope - dt * rate_j)
            fuel_g = fuel_g + B[j] * ca.sum2(dt * fuel_j)
    rows, g = {}, []

    def add(name, expr):
        begin = sum(int(e.numel()) for e in g)
        g.append(ca.vec(expr))
        rows[name] = slice(begin, begin + int(expr.numel()))

    add("defects", energy_kj * ca.vertcat(*defects))
    if n > 1:
        add("shift", ratio[:, 1:] - ratio[:, :-1] - dt[:, :-1] * dn)

    # --- path constraints (at the start of each step, where simulate checks them) -----
    eng = params.engine
    add("tie_ratio_off", ratio - n_off)
    add("tie_torque", (torque_nm - torque_model_nm) / _TORQUE_SCALE_NM)
    add("omega_e_lo", (f2_omega_e - f2 * (eng.omega_idle_rad_s + margin_speed)) / _SPEED_SCALE_RAD_S)
    add("omega_e_hi", (f2 * (eng.omega_max_rad_s - margin_speed) - f2_omega_e) / _SPEED_SCALE_RAD_S)
    add("wot", (torque_nm - torque_wot_nm) / _TORQUE_SCALE_NM)
    add("motoring", (torque_nm - torque_motoring_nm) / _TORQUE_SCALE_NM)
    g_all = ca.vertcat(*g)

    # --- solver (built once per Ipopt option set; bounds and parameters at solve time) --
    # The graph stays MX around the mapped SX step functions: derivatives are mapped too,
    # so creating the solver costs little even for a full cycle.
    nlp = {"x": x, "p": p, "f": fuel_g, "g": g_all}
    return Transcription(params, n, method, degree, nlp, slices, n_x, int(g_all.numel()),
                         rows, time.perf_counter() - start, {})


def _schedule_result(params, cycle, soc_initial, schedule, schedule_options, progress) -> Result:
    if isinstance(schedule, Result):
        return schedule
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule = {schedule!r}: allowed values are {', '.join(SCHEDULES)} "
                         "or a Result")
    from psfhv_opt.strategies import run_strategy

    return run_strategy(schedule, params, cycle, soc_initial, progress=progress,
                        **(schedule_options or {}))


def _regen_from_result(params: PSFHV, frame, demand: pt.StepDemand) -> np.ndarray:
    """The flywheel's share [-] of each engine-off braking step, read back from a Result."""
    if "regen_fraction" in frame:
        return np.clip(frame["regen_fraction"].to_numpy(float), 0.0, 1.0)
    f3 = params.design.k3 + 1.0
    tau_demand = demand.torque_c3_nm / f3
    braking = tau_demand < 0
    share = np.ones(demand.n_steps)
    tau = frame["tau_nm"].to_numpy(float)
    share[braking] = tau[braking] / tau_demand[braking]
    return np.clip(share, 0.0, 1.0)


def _bounds(tr: Transcription, demand: pt.StepDemand, on: np.ndarray, soc_initial: float,
            soc_final: float, margins: dict):
    """lbx, ubx, lbg, ubg for one schedule (numbers, so the solver is not rebuilt)."""
    params, n, s = tr.params, tr.n_steps, tr.slices
    design, eng = params.design, params.engine
    inf = np.inf
    lbx, ubx = np.full(tr.n_x, -inf), np.full(tr.n_x, inf)
    soc_lo, soc_hi = margins["soc"], 1.0 - margins["soc"]
    for name in ("soc", "soc_mid", "soc_col"):
        if name in s:
            lbx[s[name]], ubx[s[name]] = soc_lo, soc_hi
    lbx[s["soc"].start] = ubx[s["soc"].start] = soc_initial
    lbx[s["soc"].stop - 1] = ubx[s["soc"].stop - 1] = soc_final
    m_ratio = margins["ratio"]
    # Engine on needs f2 > 0 (N above N_en), or the speed rows in product form flip sign.
    n_en, _ = kinematics.mode_points(design.k1, design.k2, design.k3)
    lbx[s["ratio"]] = np.where(on, max(design.n_min, n_en + _RATIO_ABOVE_N_EN),
                               design.n_min + m_ratio)
    ubx[s["ratio"]] = np.where(on, design.n_max, design.n_max - m_ratio)
    dn_max = max(design.dn_max_per_s - margins["shift_per_s"], 0.0)
    lbx[s["dn"]], ubx[s["dn"]] = -dn_max, dn_max
    wot_peak = eng.torque_max_nm * 1.5 / _TORQUE_SCALE_NM
    lbx[s["torque"]] = np.where(on, -wot_peak, 0.0)
    ubx[s["torque"]] = np.where(on, wot_peak, 0.0)
    braking_off = (~on) & (demand.torque_c3_nm < 0)
    lbx[s["regen"]] = np.where(braking_off, 0.0, 1.0)
    ubx[s["regen"]] = 1.0

    lbg, ubg = np.zeros(tr.n_g), np.zeros(tr.n_g)
    rows = tr.rows
    free = lambda mask, lo, hi: (np.where(mask, lo, -inf), np.where(mask, hi, inf))  # noqa: E731
    lbg[rows["tie_ratio_off"]], ubg[rows["tie_ratio_off"]] = free(~on, 0.0, 0.0)
    lbg[rows["tie_torque"]], ubg[rows["tie_torque"]] = free(on, 0.0, 0.0)
    for name in ("omega_e_lo", "omega_e_hi"):
        lbg[rows[name]], ubg[rows[name]] = free(on, 0.0, inf)
    m_torque = margins["torque_nm"] / _TORQUE_SCALE_NM
    lbg[rows["wot"]], ubg[rows["wot"]] = free(on, -inf, -m_torque)
    # No margin here: braking with the engine on sits at the fuel-cut torque by design.
    lbg[rows["motoring"]], ubg[rows["motoring"]] = free(on, -_TORQUE_TOL_ROW, inf)
    return lbx, ubx, lbg, ubg


def _initial_guess(tr: Transcription, frame, regen: np.ndarray, on: np.ndarray,
                   soc_initial: float, soc_final: float, dt: np.ndarray, warm: bool) -> np.ndarray:
    """x0 from the schedule's trajectory (warm) or from flat SOC and N_fn (cold)."""
    params, n, s = tr.params, tr.n_steps, tr.slices
    design = params.design
    x0 = np.zeros(tr.n_x)
    if warm:
        soc = np.append(frame["soc"].to_numpy(float), frame["soc_end"].to_numpy(float)[-1])
        ratio = frame["n_ratio"].to_numpy(float)
        torque = np.where(on, frame["torque_e_nm"].to_numpy(float), 0.0)
    else:
        soc = np.linspace(soc_initial, soc_final, n + 1)
        _, n_fn = kinematics.mode_points(design.k1, design.k2, design.k3)
        ratio = np.full(n, np.clip(n_fn + 0.1, design.n_min, design.n_max))
        torque = np.where(on, 0.5 * params.engine.torque_max_nm, 0.0)
        regen = np.ones(n)
    soc = np.clip(soc, 0.0, 1.0)
    soc[0], soc[-1] = soc_initial, soc_final
    x0[s["soc"]] = soc
    x0[s["ratio"]] = np.clip(ratio, design.n_min, design.n_max)
    x0[s["dn"]] = np.clip(np.diff(x0[s["ratio"]]) / dt[:-1], -design.dn_max_per_s,
                          design.dn_max_per_s)
    x0[s["torque"]] = torque / _TORQUE_SCALE_NM
    x0[s["regen"]] = regen
    if "soc_mid" in s:
        x0[s["soc_mid"]] = 0.5 * (soc[:-1] + soc[1:])
    if "soc_col" in s:
        tau, _, _ = _collocation_weights(tr.degree)
        inner = tau[1:-1]
        x0[s["soc_col"]] = (soc[:-1, None] + np.outer(soc[1:] - soc[:-1], np.ones_like(inner))
                            * inner[None, :]).ravel()
    return x0


def _failed_schedule(schedule_result: Result, source: str) -> Result:
    summary = dict(schedule_result.summary)
    summary.update(strategy="nlp", status=summary.get("status", "error"),
                   message=f"on/off schedule from {source} failed: {summary.get('message', '')}",
                   ipopt_status="not_run", iterations=0)
    if summary["status"] == "ok":
        summary["status"] = "error"
    return Result(schedule_result.timeseries, summary)


def solve(params: PSFHV, cycle: DriveCycle, soc_initial: float, *, schedule="dp",
          schedule_options: dict | None = None, soc_final: float | None = None,
          method: str = "euler", degree: int = 3, warm_start: bool = True,
          max_iter: int = 300, tol: float = 1e-6, margin_omega_e_rad_s: float = 1.0,
          margin_ratio: float = 1e-3, margin_torque_nm: float = 0.5, margin_soc: float = 1e-4,
          margin_shift_per_s: float = 1e-3, abs_epsilon: float | None = None, ipopt_options: dict | None = None,
          verbose: bool = False, progress: bool = False, **_ignored) -> Result:
    """Optimise N, its rate, the engine torque and regeneration for a fixed on/off schedule.

    ``schedule`` is a strategy name (``dp``, ``ecms``, ``adaptive-ecms``; run with
    ``schedule_options``) or a Result whose ``engine_on`` column is used. ``soc_final``
    [-] defaults to ``soc_initial`` (charge sustaining). Margins keep the NLP slightly
    inside the limits [rad/s, -, N m, -, 1/s] that the Euler re-simulation checks exactly.
    Solver failures never raise: the Result carries the status and Ipopt's message.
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
    base = _schedule_result(params, cycle, soc_initial, schedule, schedule_options, progress)
    bar.update()
    if base.summary.get("status") not in _SCHEDULE_USABLE:
        bar.close()
        return _failed_schedule(base, source)
    demand = pt.cycle_demand(params, cycle)
    frame = base.timeseries
    n = demand.n_steps
    if len(frame) != n:
        raise ValueError(f"schedule has {len(frame)} steps but cycle {cycle.name!r} has {n}")
    on = frame["engine_on"].to_numpy(bool)
    regen = _regen_from_result(params, frame, demand)

    # --- build (cached) and solve -------------------------------------------------------
    tr = build_transcription(params, n, method, degree, abs_epsilon, margin_omega_e_rad_s)
    lbx, ubx, lbg, ubg = _bounds(tr, demand, on, soc_initial, soc_final, margins)
    x0 = _initial_guess(tr, frame, regen, on, soc_initial, soc_final, demand.dt_s, warm_start)
    x0 = np.clip(x0, lbx, ubx)
    p = np.concatenate([demand.omega_c3_rad_s, demand.torque_c3_nm, demand.dt_s,
                        on.astype(float)])
    # Kinks of |x| in the loss model can keep the dual error from reaching tol at the
    # optimum; ten consecutive iterates at 1e-5 are then accepted (Solved_To_Acceptable_Level).
    opts = {"max_iter": max_iter, "tol": tol, "acceptable_tol": 1e-5, "acceptable_iter": 10,
            **(ipopt_options or {})}
    bar.set_postfix_str(f"Ipopt, {tr.n_x} variables")
    solve_start = time.perf_counter()
    ipopt_status, iterations, message, x_opt, objective = "Exception", 0, "", x0, np.nan
    try:
        solver = tr.solver(opts, verbose)
        sol = solver(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        stats = solver.stats()
        ipopt_status = str(stats.get("return_status", "unknown"))
        iterations = int(stats.get("iter_count", 0))
        x_opt = np.asarray(sol["x"], dtype=float).ravel()
        objective = float(sol["f"])
    except RuntimeError as exc:
        message = f"CasADi/Ipopt raised: {str(exc).splitlines()[0] if str(exc) else exc}"
    solve_s = time.perf_counter() - solve_start
    bar.update()
    bar.set_postfix_str(f"re-simulate ({ipopt_status})")

    # --- post-processing: re-simulate the controls on the true model ------------------
    s = tr.slices
    # Ipopt may leave a bound by its relaxation (1e-8 relative); simulate checks exactly.
    ratio_opt = np.clip(x_opt[s["ratio"]], params.design.n_min, params.design.n_max)
    regen_opt = np.clip(x_opt[s["regen"]], 0.0, 1.0)
    soc_nlp = x_opt[s["soc"]]
    converged = ipopt_status in _IPOPT_STATUS_OK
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
    }
    result = simulate(params, cycle, soc_initial, on, ratio_opt, regen_opt, strategy="nlp",
                      wall_s=0.0, extra=extra, soc_final_target=soc_final)
    replayed = len(result.timeseries)
    result.timeseries["regen_fraction"] = regen_opt[:replayed]
    result.timeseries["soc_nlp"] = soc_nlp[:replayed]
    result.timeseries["n_ratio_nlp"] = ratio_opt[:replayed]
    # Collocated SOC against the Euler re-simulation, over the steps that were replayed.
    soc_sim = np.append(result.timeseries["soc"].to_numpy(float),
                        result.timeseries["soc_end"].to_numpy(float)[-1:])
    mismatch = soc_sim - soc_nlp[:soc_sim.size]
    result.summary["soc_mismatch_max"] = float(np.max(np.abs(mismatch)))
    result.summary["soc_mismatch_final"] = float(mismatch[-1])
    if not converged:
        status = "infeasible" if ipopt_status == "Infeasible_Problem_Detected" else "not_converged"
        if message == "":
            message = f"Ipopt: {ipopt_status} after {iterations} iterations"
        if not result.ok:
            message += f"; re-simulation of the last iterate: {result.summary['message']}"
        result.summary.update(status=status, message=message)
    elif not result.ok:
        result.summary["message"] = ("Ipopt converged but the re-simulation failed: "
                                     + result.summary["message"])
    result.summary["wall_s"] = time.perf_counter() - start
    bar.update()
    bar.close()
    return result
