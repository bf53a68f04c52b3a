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
import sys
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
from tqdm import tqdm

from psfhv_opt import kinematics
from psfhv_opt import powertrain as pt
from psfhv_opt._backend import ops, smooth_abs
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
_KINK_SCALE_FLOOR = 1e-3  # smallest typical |argument| a kink row is scaled by
_KINK_ZERO = 1e-8  # scaled |argument| below which a kink is taken as sitting on its corner
_KINK_PUSH = 1e-6  # |multiplier| of an active kink row above which its sign is flipped
_KINK_ACTIVE = 1e-6  # scaled kink row value at or below which the row counts as active
# Later branch passes start at the previous optimum with its multipliers.
_REPEAT_OPTIONS = {"warm_start_init_point": "yes", "mu_init": 1e-6,
                   "warm_start_bound_push": 1e-9, "warm_start_mult_bound_push": 1e-9}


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


class _BranchRecorder:
    """Fix the branch of every kink of the powertrain model on CasADi symbols.

    Within the block, ``|x|`` becomes ``s * x`` for a fresh sign symbol s in {-1, +1}, and
    ``fmax(a, b)`` / ``fmin(a, b)`` become ``(a + b +- s (a - b)) / 2``, wherever the
    argument depends on a decision variable. Each recorded argument x (or a - b) is kept,
    so that the NLP can add the row ``s * x >= 0`` that keeps it in the smooth region the
    sign selects. ``fmax``/``fmin`` are only rewritten for branches (see ``_branch``) called
    from ``modules``: the component maps (WOT curve, enrichment) are C1 and stay exact.
    """

    def __init__(self, decision, modules=("psfhv_opt.powertrain",)):
        self.decision = decision
        self.modules = modules
        self.arguments: list = []
        self.signs: list = []
        self.engine_on: list = []  # the mode each kink belongs to
        self.mode_on = True
        self._ops = ops(decision)
        self._exact = {}

    def _depends(self, value) -> bool:
        return isinstance(value, ca.SX) and ca.depends_on(value, self.decision)

    def _signed(self, value):
        sign = ca.SX.sym(f"sign_{len(self.signs)}")
        self.arguments.append(value)
        self.signs.append(sign)
        self.engine_on.append(self.mode_on)
        return sign * value

    def abs(self, value):
        return self._signed(value) if self._depends(value) else self._exact["abs"](value)

    def _caller_recorded(self) -> bool:
        return sys._getframe(3).f_globals.get("__name__") in self.modules

    def _branch(self, a, b) -> bool:
        # A branch compares a decision-dependent expression with a demand (a symbol that
        # does not depend on the decisions). Against a plain number (N to the CVT range,
        # w_e to [idle, max]) or between two decision-dependent expressions (T_e to
        # [T_motoring, T_wot]) it is a clip of a map input: it stays exact, because the
        # bounds and path constraints keep the solution inside it, and the clip keeps the
        # maps finite at the infeasible iterates on the way.
        symbolic = isinstance(a, ca.SX) and isinstance(b, ca.SX)
        return (symbolic and self._depends(a) != self._depends(b)
                and self._caller_recorded())

    def fmax(self, a, b):
        if self._branch(a, b):
            return 0.5 * (a + b + self._signed(a - b))
        return self._exact["fmax"](a, b)

    def fmin(self, a, b):
        if self._branch(a, b):
            return 0.5 * (a + b - self._signed(a - b))
        return self._exact["fmin"](a, b)

    def __enter__(self):
        for name in ("abs", "fmax", "fmin"):
            self._exact[name] = getattr(self._ops, name)
            setattr(self._ops, name, getattr(self, name))
        return self

    def __exit__(self, *exc):
        for name, function in self._exact.items():
            setattr(self._ops, name, function)
        return False


def _model_functions(params: PSFHV, abs_epsilon: float | None = None, fix_branches: bool = False):
    """SX functions of one collocation point and of one step's start node, from the shared model.

    point(soc, N, regen, on, w_c3, T_c3, signs) -> (dSOC/dt [1/s], fuel rate [g/s])
    node(...) -> (dSOC/dt, fuel rate, N engine-off [-], engine torque [N m],
    f2 w_e [rad/s], f2 [-], WOT torque [N m], motoring torque [N m], branch arguments)

    With ``fix_branches`` the kinks are sign-fixed (:class:`_BranchRecorder`); ``signs``
    and the branch arguments then have one entry per kink, otherwise none.
    """
    soc, ratio, regen, on, omega_c3, torque_c3 = (ca.SX.sym(name) for name in (
        "soc", "n_ratio", "regen", "on", "omega_c3", "torque_c3"))
    omega_c2 = pt.omega_c2_rad_s_from_soc(params, soc)
    pwr_wheel = 0.0 * soc  # only the brake bookkeeping uses it; SOC and fuel do not
    if abs_epsilon and fix_branches:
        raise ValueError("abs_epsilon and fix_branches exclude each other: smooth |x| or "
                         "sign-fixed |x|, not both")
    if fix_branches:
        recorder = _BranchRecorder(ca.vertcat(soc, ratio, regen))
        context = recorder
    else:
        recorder = None
        context = smooth_abs(abs_epsilon) if abs_epsilon else contextlib.nullcontext()
    with context:
        out_on = pt.evaluate_engine_on(params, omega_c3, torque_c3, pwr_wheel, omega_c2, ratio)
        if recorder is not None:
            recorder.mode_on = False
        out_off = pt.evaluate_engine_off(params, omega_c3, torque_c3, pwr_wheel, omega_c2, regen)
    # ``on`` is a 0/1 parameter, so the blend is exact and the NLP structure does not
    # depend on the schedule: one transcription serves every schedule of the same length.
    rate = on * out_on["soc_rate_per_s"] + (1.0 - on) * out_off["soc_rate_per_s"]
    fuel = on * out_on["fuel_rate_g_s"]
    omega_e = out_on["omega_e_rad_s"]
    # The speed limits in the lever's product form f2 w_e = f3 w_c3 - f1 w_c2 (Eq. 5), so
    # that they stay well conditioned where f2 -> 0 (N -> N_en) and w_e itself blows up.
    design = params.design
    f1, f2, f3 = kinematics.lever_coefficients(design.k1, design.k2, design.k3, ratio)
    f2_omega_e = f3 * omega_c3 - f1 * omega_c2
    outputs = [rate, fuel, out_off["n_ratio"], out_on["torque_e_nm"], f2_omega_e, f2,
               engine_model.wot_torque_nm(params.engine, omega_e),
               engine_model.motoring_torque_nm(params.engine, omega_e)]
    engine_on_kinks = np.zeros(0, dtype=bool)
    signs, arguments = ca.SX.sym("signs", 0, 1), ca.SX(0, 1)
    if recorder is not None and recorder.signs:
        # Kinks that reach no output (e.g. inside the ``feasible`` flag) are dropped.
        every = ca.vertcat(*outputs)
        used = [i for i, s in enumerate(recorder.signs) if ca.depends_on(every, s)]
        unused = [recorder.signs[i] for i in range(len(recorder.signs)) if i not in used]
        kept = [recorder.arguments[i] for i in used]
        if unused:
            kept = ca.substitute(kept, unused, [ca.SX(1.0)] * len(unused))
        signs = ca.vertcat(*[recorder.signs[i] for i in used])
        arguments = ca.vertcat(*kept)
        engine_on_kinks = np.array([recorder.engine_on[i] for i in used], dtype=bool)
    inputs = [soc, ratio, regen, on, omega_c3, torque_c3, signs]
    point = ca.Function("point", inputs, [rate, fuel])
    # The start node also gives the rate and fuel, so the model is evaluated once there.
    node = ca.Function("node", inputs, outputs + [arguments])
    # For reading the sign pattern (numbers only): each kink argument and its gradient in
    # (SOC, N, regen), flattened kink-major.
    kinks = ca.Function("kinks", inputs, [arguments, ca.vec(ca.jacobian(
        arguments, ca.vertcat(soc, ratio, regen)).T)])
    # Which mode each kink belongs to: an engine-off step leaves the engine-on kinks free.
    return point, node, engine_on_kinks, kinks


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
    engine_on_kinks: np.ndarray  # per kink: True if it belongs to the engine-on model
    kinks_numeric: ca.Function | None  # kink arguments and gradients, mapped over the steps

    @property
    def n_kinks(self) -> int:
        return int(self.engine_on_kinks.size)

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
                        margin_speed: float = 1.0, fix_branches: bool = False) -> Transcription:
    """Build (and cache by design, length and method) the collocated NLP and its Ipopt solver.

    With ``fix_branches`` every kink of the model has a per-step sign (NLP parameter) and a
    row ``scale * sign * argument >= 0`` (``rows["branch"]``, kink-major within a step).
    """
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: allowed values are {', '.join(METHODS)}")
    if not isinstance(n_steps, int) or n_steps < 1:
        raise ValueError(f"n_steps = {n_steps!r}: must be an integer >= 1")
    if not isinstance(degree, int) or not 2 <= degree <= 6:
        raise ValueError(f"degree = {degree!r}: allowed range is 2..6 (Radau points per step)")
    start = time.perf_counter()
    n = n_steps
    point, node, engine_on_kinks, kinks = _model_functions(params, abs_epsilon, fix_branches)
    n_kinks = int(engine_on_kinks.size)
    point_map, node_map = point.map(n, "thread", 2), node.map(n, "thread", 2)
    slices, n_x = _layout(n, method, degree)

    # --- decision variables ------------------------------------------------------------
    x = ca.MX.sym("x", n_x)
    block = lambda name: x[slices[name]].T  # noqa: E731  (row vectors, one entry per step)
    soc, ratio, dn = block("soc"), block("ratio"), block("dn")
    torque_nm = _TORQUE_SCALE_NM * block("torque")
    regen = block("regen")
    # Parameters: demand, step lengths, schedule, then the kink signs (column k: step k)
    # and one row scale per kink.
    p = ca.MX.sym("p", 4 * n + n_kinks * n + n_kinks)
    omega_c3, torque_c3, dt, on = (p[i * n:(i + 1) * n].T for i in range(4))
    signs = ca.reshape(p[4 * n:4 * n + n_kinks * n], n_kinks, n)
    kink_scale = p[4 * n + n_kinks * n:]
    step_args = (ratio, regen, on, omega_c3, torque_c3, signs)
    soc_start, soc_end = soc[:, :n], soc[:, 1:]
    energy_kj = params.flywheel.energy_max_j * _DEFECT_SCALE

    # --- objective and dynamics (collocated SOC, exact N integrator) ------------------
    (rate_start, fuel_start, n_off, torque_model_nm, f2_omega_e, f2, torque_wot_nm,
     torque_motoring_nm, kink_arguments) = node_map(soc_start, *step_args)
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
    if n_kinks:
        # sign * argument >= 0 keeps each kink on the side its sign selects.
        add("branch", signs * kink_arguments * ca.repmat(kink_scale, 1, n))
    g_all = ca.vertcat(*g)

    # --- solver (built once per Ipopt option set; bounds and parameters at solve time) --
    # The graph stays MX around the mapped SX step functions: derivatives are mapped too,
    # so creating the solver costs little even for a full cycle.
    nlp = {"x": x, "p": p, "f": fuel_g, "g": g_all}
    return Transcription(params, n, method, degree, nlp, slices, n_x, int(g_all.numel()),
                         rows, time.perf_counter() - start, {}, engine_on_kinks,
                         kinks.map(n) if n_kinks else None)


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
    if "branch" in rows:  # imposed per kink at solve time, from the sign pattern
        lbg[rows["branch"]], ubg[rows["branch"]] = -inf, inf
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


@dataclass
class _Kinks:
    """The sign pattern of every kink at one point: signs, scaled arguments and which rows hold."""

    signs: np.ndarray  # (n_kinks, n) in {-1, +1}
    scale: np.ndarray  # (n_kinks,) one row scale per kink [1/unit of its argument]
    active: np.ndarray  # (n_kinks, n) bool: the row s * x >= 0 is imposed


def _kink_arguments(tr: Transcription, x: np.ndarray, p_base: np.ndarray,
                    signs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Kink arguments (n_kinks, n) at x and their gradients (n_kinks, 3, n) in (SOC, N, regen),
    with the given signs for the nested kinks."""
    s, n = tr.slices, tr.n_steps
    row = lambda values: np.asarray(values, dtype=float).reshape(1, n)  # noqa: E731
    w, torque, _, on = (p_base[i * n:(i + 1) * n] for i in range(4))
    arguments, gradients = tr.kinks_numeric(
        row(x[s["soc"]][:n]), row(x[s["ratio"]]), row(x[s["regen"]]), row(on), row(w),
        row(torque), signs)
    return (np.asarray(arguments, dtype=float).reshape(tr.n_kinks, n),
            np.asarray(gradients, dtype=float).reshape(tr.n_kinks, 3, n))


def _kink_pattern(tr: Transcription, x: np.ndarray, p_base: np.ndarray, on: np.ndarray,
                  lbx: np.ndarray, ubx: np.ndarray, keep: _Kinks | None = None,
                  flip: np.ndarray | None = None) -> _Kinks:
    """The exact model's sign of every kink at x, kink by kink (later kinks nest earlier ones).

    Where an argument is zero at x, its sign is a choice of side: ``keep``'s sign (inverted
    where ``flip`` says the NLP pushed against that row), or on a first reading the side
    towards the middle of the variable bounds (regen = 0 -> the regenerating side).
    """
    n, s = tr.n_steps, tr.slices
    signs = np.ones((tr.n_kinks, n)) if keep is None else keep.signs.copy()
    middle = lambda name: 0.5 * (lbx[s[name]] + ubx[s[name]]) - x[s[name]]  # noqa: E731
    inward = np.vstack([np.full(n, 0.5) - x[s["soc"]][:n], middle("ratio"), middle("regen")])
    relevant = np.where(tr.engine_on_kinks[:, None], on[None, :], ~on[None, :])
    scale = np.ones(tr.n_kinks) if keep is None else keep.scale
    for i in range(tr.n_kinks):
        arguments, gradients = _kink_arguments(tr, x, p_base, signs)
        if keep is None and relevant[i].any():
            typical = float(np.median(np.abs(arguments[i][relevant[i]])))
            scale[i] = 1.0 / max(typical, _KINK_SCALE_FLOOR)
        at_kink = np.abs(arguments[i]) * scale[i] <= _KINK_ZERO
        if keep is None:
            toward = np.einsum("jk,jk->k", gradients[i], inward)
            held = np.where(toward < 0.0, -1.0, 1.0)
        else:
            held = signs[i] if flip is None else np.where(flip[i], -signs[i], signs[i])
        signs[i] = np.where(at_kink, held, np.where(arguments[i] >= 0.0, 1.0, -1.0))
    return _Kinks(signs, scale, relevant & _kink_rows_needed(tr, x, p_base, signs, scale,
                                                            lbx, ubx))


def _kink_rows_needed(tr: Transcription, x, p_base, signs, scale, lbx, ubx) -> np.ndarray:
    """(n_kinks, n) bool: where the row sign * argument >= 0 says something new.

    Rows are left out (the sign still selects the formula) where they would duplicate a
    constraint the NLP has anyway, because a duplicate that is active breaks Ipopt's
    constraint qualification (LICQ):

    * arguments without gradient: identically zero there (braking at the fuel cut,
      T_e = T_motoring whatever N is);
    * arguments of a single variable whose row holds at both of that variable's bounds
      (e.g. |regen * tau_demand|: regen in [0, 1]).
    """
    n, s = tr.n_steps, tr.slices
    arguments, gradients = _kink_arguments(tr, x, p_base, signs)
    magnitude = np.abs(gradients) * scale[:, None, None]
    flat = np.linalg.norm(magnitude, axis=1) <= _KINK_ZERO
    needed = ~flat
    single = (magnitude > _KINK_ZERO).sum(axis=1) == 1
    for j, name in enumerate(("soc", "ratio", "regen")):
        depends = single & (magnitude[:, j, :] > _KINK_ZERO)
        if not depends.any():
            continue
        holds = np.ones_like(depends)
        for bound in (lbx, ubx):
            corner = x.copy()
            corner[s[name]] = bound[s[name]]
            at_bound, _ = _kink_arguments(tr, corner, p_base, signs)
            holds &= signs * at_bound * scale[:, None] >= -_KINK_ZERO
        needed &= ~(depends & holds)
    return needed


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
          margin_shift_per_s: float = 1e-3, abs_epsilon: float | None = None,
          fix_branches: bool = True, branch_passes: int = 3, ipopt_options: dict | None = None,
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
    # A smoothed |x| has no kinks left to fix.
    tr = build_transcription(params, n, method, degree, abs_epsilon, margin_omega_e_rad_s,
                             bool(fix_branches) and not abs_epsilon)
    lbx, ubx, lbg, ubg = _bounds(tr, demand, on, soc_initial, soc_final, margins)
    x0 = _initial_guess(tr, frame, regen, on, soc_initial, soc_final, demand.dt_s, warm_start)
    x0 = np.clip(x0, lbx, ubx)
    p_base = np.concatenate([demand.omega_c3_rad_s, demand.torque_c3_nm, demand.dt_s,
                             on.astype(float)])
    # Kinks of |x| in the loss model can keep the dual error from reaching tol at the
    # optimum; ten consecutive iterates at 1e-5 are then accepted (Solved_To_Acceptable_Level).
    opts = {"max_iter": max_iter, "tol": tol, "acceptable_tol": 1e-5, "acceptable_iter": 10,
            **(ipopt_options or {})}
    bar.set_postfix_str(f"Ipopt, {tr.n_x} variables")
    solve_start = time.perf_counter()
    kinks = _kink_pattern(tr, x0, p_base, on, lbx, ubx) if tr.n_kinks else None
    passes, iterations, flips_total = [], 0, 0
    lam = None
    for index in range(max(branch_passes, 1) if kinks is not None else 1):
        p = p_base if kinks is None else np.concatenate(
            [p_base, kinks.signs.ravel(order="F"), kinks.scale])
        if kinks is not None:
            lbg[tr.rows["branch"]] = np.where(kinks.active.ravel(order="F"), 0.0, -np.inf)
        run = _ipopt(tr, opts if index == 0 else {**opts, **_REPEAT_OPTIONS}, verbose,
                     x0, p, lbx, ubx, lbg, ubg, lam)
        iterations += run["iterations"]
        passes.append(run)
        if kinks is None or run["status"] not in _IPOPT_STATUS_OK:
            break
        # Active kink rows the solution pushes against: crossing them lowers the fuel.
        lam_branch = run["lam_g"][tr.rows["branch"]].reshape(tr.n_kinks, n, order="F")
        g_branch = run["g"][tr.rows["branch"]].reshape(tr.n_kinks, n, order="F")
        flip = kinks.active & (np.abs(g_branch) <= _KINK_ACTIVE) & (lam_branch < -_KINK_PUSH)
        updated = _kink_pattern(tr, run["x"], p_base, on, lbx, ubx, keep=kinks, flip=flip)
        changed = int(np.count_nonzero((updated.signs != kinks.signs) & updated.active))
        run["kinks_changed"] = changed
        if changed == 0 or index + 1 == branch_passes:
            break
        flips_total += changed
        kinks, x0, lam = updated, run["x"], (run["lam_x"], run["lam_g"])
    final = passes[-1]
    ipopt_status, message, x_opt, objective = (final["status"], final["message"], final["x"],
                                               final["f"])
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
        "nlp_fix_branches": kinks is not None,
        "nlp_branch_passes": len(passes),
        "nlp_pass_iterations": ",".join(str(r["iterations"]) for r in passes),
        "nlp_kinks_flipped": flips_total,
        "nlp_kink_rows_active": int(np.count_nonzero(kinks.active)) if kinks is not None else 0,
    }
    result = simulate(params, cycle, soc_initial, on, ratio_opt, regen_opt, strategy="nlp",
                      wall_s=0.0, extra=extra, soc_final_target=soc_final,
                      soc_trajectory=soc_nlp if method == "euler" else None)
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
            message = f"Ipopt: {ipopt_status} after {final['iterations']} iterations"
            if len(passes) > 1:
                message += f" (branch pass {len(passes)})"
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


def _ipopt(tr: Transcription, opts: dict, verbose: bool, x0, p, lbx, ubx, lbg, ubg,
           lam=None) -> dict:
    """One Ipopt solve; never raises (a CasADi error becomes the status ``Exception``)."""
    run = {"status": "Exception", "iterations": 0, "message": "", "x": x0, "f": np.nan,
           "g": np.zeros(tr.n_g), "lam_g": np.zeros(tr.n_g), "lam_x": np.zeros(tr.n_x)}
    try:
        solver = tr.solver(opts, verbose)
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
