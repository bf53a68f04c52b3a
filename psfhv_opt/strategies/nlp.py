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
  and :func:`~psfhv_opt.powertrain.evaluate_engine_off` on CasADi symbols, stepped by
  explicit Euler (default: the exact discretisation of ``simulate``) or collocated by the
  trapezoidal rule, Hermite-Simpson or Radau IIA;
* the engine torque is not free in the quasi-static backward model: the lever fixes it from
  (N, SOC, demand). It is a control tied to the shared model by an equality path
  constraint, which turns the WOT and motoring limits into plain constraints on a variable.
* kinks: the loss model's |x| (e.g. |f1 w_c2|, which changes sign at N = N_fn) and the
  braking branch are not differentiable; each gets a per-step sign, fixed from the warm
  start, with a row that keeps the NLP on that side (an outer loop flips the signs the
  solution pushes against). The engine-on and engine-off steps are mapped separately, so a
  step carries only its own mode's equations and rows.

The on/off schedule (and which steps brake) comes from DP (default) or ECMS, or any
Result passed as ``schedule``; its trajectory is the warm start. The solution is
re-simulated with :func:`~psfhv_opt.simulation.simulate` on the true model, and that is the
fuel the Result reports. See ``docs/nlp.md``.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
from tqdm import tqdm

from psfhv_opt import kinematics
from psfhv_opt import powertrain as pt
from psfhv_opt.backend import CasadiNamespace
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
# A cold start's first solve smooths |x| ~ sqrt(x^2 + eps^2) [unit of x: rad/s, N m] and
# stops early: it only has to find the kink pattern. On full UDDS/HWFET eps = 5 took
# 50/39 iterations there (eps = 1: 84/171; eps = 20 led UDDS into an infeasible pattern).
_COLD_ABS_EPSILON = 5.0
_COLD_OPTIONS = {"tol": 1e-3, "acceptable_tol": 1e-2, "acceptable_iter": 3}
_KINK_ACTIVE = 1e-6  # scaled kink row value at or below which the row counts as active
# Approximate minimum degree ordering for MUMPS: the KKT matrix of a cycle is banded (each
# step couples to its neighbours only); on full UDDS it cut the wall time by ~20 % against
# MUMPS's automatic choice, at the same iterates.
_IPOPT_DEFAULTS = {"mumps_pivot_order": 0}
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


class _BranchRecorder(CasadiNamespace):
    """A CasADi namespace that fixes the side of every branch of the model.

    The physics marks its branches (``abs``, ``fmax``, ``fmin``; the exact clamps of map
    inputs are ``clip`` and stay exact, see :mod:`psfhv_opt.backend`). Here ``|x|`` becomes
    ``s * x`` for a fresh sign symbol s in {-1, +1}, and ``fmax(a, b)`` / ``fmin(a, b)``
    become ``(a + b +- s (a - b)) / 2``, wherever the argument depends on a decision
    variable. Each recorded argument x (or a - b) is kept, in the order the model
    evaluates them, so that the NLP can add the row ``s * x >= 0`` that keeps it in the
    smooth region the sign selects. One recorder serves one model evaluation.
    """

    def __init__(self, decision):
        super().__init__()
        self.decision = decision
        self.arguments: list = []
        self.signs: list = []

    def _depends(self, value) -> bool:
        return isinstance(value, ca.SX) and ca.depends_on(value, self.decision)

    def _signed(self, value):
        sign = ca.SX.sym(f"sign_{len(self.signs)}")
        self.arguments.append(value)
        self.signs.append(sign)
        return sign * value

    def abs(self, x):
        return self._signed(x) if self._depends(x) else super().abs(x)

    def fmax(self, a, b):
        if self._depends(ca.SX(a) - ca.SX(b)):
            return 0.5 * (a + b + self._signed(a - b))
        return super().fmax(a, b)

    def fmin(self, a, b):
        if self._depends(ca.SX(a) - ca.SX(b)):
            return 0.5 * (a + b - self._signed(a - b))
        return super().fmin(a, b)


MODES = ("on", "off")


@dataclass(frozen=True)
class _StepModel:
    """The SX functions of one mode (engine on or off) at one point of a step.

    Inputs of each: (soc [-], N [-], regen [-], w_c3 [rad/s], T_c3 [N m], signs); the
    engine-on functions ignore regen, the engine-off ones N (it follows from kinematics).
    """

    point: ca.Function  # -> (dSOC/dt [1/s], fuel rate [g/s])
    node: ca.Function  # -> (dSOC/dt, fuel rate, path outputs ..., kink arguments)
    kinks: ca.Function  # -> (kink arguments, their gradients in (SOC, N, regen), kink-major)
    n_kinks: int


def _model_functions(params: PSFHV, abs_epsilon: float | None = None,
                     fix_branches: bool = False) -> dict:
    """The engine-on and engine-off :class:`_StepModel` from the shared model, by mode.

    Engine-on node outputs: dSOC/dt, fuel rate, engine torque [N m], f2 w_e [rad/s], f2 [-],
    WOT torque [N m], motoring torque [N m], kink arguments. Engine-off node outputs:
    dSOC/dt, fuel rate (0), kinematic N [-], kink arguments. With ``fix_branches`` the kinks
    are sign-fixed (:class:`_BranchRecorder`), otherwise there are none.
    """
    if abs_epsilon and fix_branches:
        raise ValueError("abs_epsilon and fix_branches exclude each other: smooth |x| or "
                         "sign-fixed |x|, not both")
    soc, ratio, regen, omega_c3, torque_c3 = (ca.SX.sym(name) for name in (
        "soc", "n_ratio", "regen", "omega_c3", "torque_c3"))
    decision = ca.vertcat(soc, ratio, regen)
    exact = CasadiNamespace()
    omega_c2 = pt.omega_c2_rad_s_from_soc(params, soc, xp=exact)
    pwr_wheel = 0.0 * soc  # only the brake bookkeeping uses it; SOC and fuel do not
    design, eng = params.design, params.engine
    models = {}
    for mode in MODES:
        recorder = _BranchRecorder(decision) if fix_branches else None
        xp = recorder if recorder is not None else CasadiNamespace(abs_epsilon or None)
        if mode == "on":
            out = pt.evaluate_engine_on(params, omega_c3, torque_c3, pwr_wheel, omega_c2,
                                        ratio, xp=xp)
        else:
            out = pt.evaluate_engine_off(params, omega_c3, torque_c3, pwr_wheel, omega_c2,
                                         regen, xp=xp)
        rate, fuel = out["soc_rate_per_s"], out["fuel_rate_g_s"]
        if mode == "on":
            omega_e = out["omega_e_rad_s"]
            # The speed limits in the lever's product form f2 w_e = f3 w_c3 - f1 w_c2
            # (Eq. 5): well conditioned where f2 -> 0 (N -> N_en) and w_e blows up.
            f1, f2, f3 = kinematics.lever_coefficients(design.k1, design.k2, design.k3, ratio,
                                                       xp=exact)
            path_outputs = [out["torque_e_nm"], f3 * omega_c3 - f1 * omega_c2, f2,
                            engine_model.wot_torque_nm(eng, omega_e, xp=exact),
                            engine_model.motoring_torque_nm(eng, omega_e, xp=exact)]
        else:
            path_outputs = [out["n_ratio"]]
        outputs = [rate, fuel] + path_outputs
        signs, arguments = ca.SX.sym("signs", 0, 1), ca.SX(0, 1)
        if recorder is not None and recorder.signs:
            # Kinks that reach no output (e.g. inside the ``feasible`` flag) are dropped.
            every = ca.vertcat(*outputs)
            used = [i for i, s in enumerate(recorder.signs) if ca.depends_on(every, s)]
            unused = [s for i, s in enumerate(recorder.signs) if i not in used]
            kept = [recorder.arguments[i] for i in used]
            if unused:
                kept = ca.substitute(kept, unused, [ca.SX(1.0)] * len(unused))
            signs = ca.vertcat(*[recorder.signs[i] for i in used])
            arguments = ca.vertcat(*kept)
        inputs = [soc, ratio, regen, omega_c3, torque_c3, signs]
        models[mode] = _StepModel(
            point=ca.Function(f"point_{mode}", inputs, [rate, fuel]),
            node=ca.Function(f"node_{mode}", inputs, outputs + [arguments]),
            kinks=ca.Function(f"kinks_{mode}", inputs, [arguments, ca.vec(
                ca.jacobian(arguments, decision).T)]),
            n_kinks=int(arguments.numel()))
    return models


@dataclass
class Transcription:
    """A built NLP for one design, on/off schedule and method; solved many times.

    The cycle demand, the step lengths and the kink signs are NLP parameters; the bounds
    (SOC at both ends, which kink rows hold) are passed at solve time.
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
    engine_on: np.ndarray  # (n,) bool
    index: dict  # mode -> step indices of that mode
    n_kinks: dict  # mode -> kinks per step
    kinks_numeric: dict  # mode -> kink arguments and gradients, mapped over its steps

    def solver(self, ipopt_options: dict, verbose: bool = False,
               expand: bool = False) -> ca.Function:
        """The Ipopt solver for these options, created on first use and kept.

        ``expand`` turns the MX graph into SX before the derivatives are generated: on full
        UDDS creation then takes ~2.4 s instead of ~0.3 s, and iterations about half as
        long, so it pays off from the second solve of the same instance on.
        """
        key = (tuple(sorted(ipopt_options.items())), bool(verbose), bool(expand))
        if key not in self.solvers:
            start = time.perf_counter()
            self.solvers[key] = ca.nlpsol(
                "psfhv_nlp", "ipopt", self.nlp,
                {"print_time": bool(verbose), "error_on_fail": False, "expand": bool(expand),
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


def build_transcription(params: PSFHV, engine_on, method: str = "euler", degree: int = 3,
                        abs_epsilon: float | None = None, margin_speed: float = 1.0,
                        fix_branches: bool = True) -> Transcription:
    """Build (and cache by design, schedule and method) the collocated NLP.

    ``engine_on`` is the on/off schedule (one bool per step): engine-on and engine-off steps
    get their own mapped model, so each step carries only its mode's equations and rows.
    With ``fix_branches`` every kink of the model has a per-step sign (NLP parameter) and a
    row ``scale * sign * argument >= 0`` (``rows["branch_on"]``/``["branch_off"]``,
    kink-major within a step).
    """
    schedule = tuple(bool(v) for v in np.asarray(engine_on, dtype=bool).ravel())
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: allowed values are {', '.join(METHODS)}")
    if len(schedule) < 1:
        raise ValueError("engine_on: the schedule needs at least one step")
    if not isinstance(degree, int) or not 2 <= degree <= 6:
        raise ValueError(f"degree = {degree!r}: allowed range is 2..6 (Radau points per step)")
    return _build(params, schedule, method, degree, abs_epsilon, margin_speed,
                  bool(fix_branches) and not abs_epsilon)


@functools.lru_cache(maxsize=8)
def _build(params: PSFHV, schedule: tuple, method: str, degree: int,
           abs_epsilon: float | None, margin_speed: float, fix_branches: bool) -> Transcription:
    start = time.perf_counter()
    n = len(schedule)
    engine_on = np.array(schedule, dtype=bool)
    index = {"on": np.flatnonzero(engine_on), "off": np.flatnonzero(~engine_on)}
    models = _model_functions(params, abs_epsilon, fix_branches)
    slices, n_x = _layout(n, method, degree)
    # Steps are evaluated mode by mode; this puts the concatenation (on, off) back in order.
    order = np.argsort(np.concatenate([index["on"], index["off"]]), kind="stable").tolist()

    # --- decision variables ------------------------------------------------------------
    x = ca.MX.sym("x", n_x)
    block = lambda name: x[slices[name]].T
    soc, ratio, dn = block("soc"), block("ratio"), block("dn")
    torque_nm = _TORQUE_SCALE_NM * block("torque")
    regen = block("regen")
    # Parameters: demand and step lengths, then per mode the kink signs (column k: the
    # mode's k-th step) and one row scale per kink.
    n_p = 3 * n + sum(models[m].n_kinks * (index[m].size + 1) for m in MODES)
    p = ca.MX.sym("p", n_p)
    omega_c3, torque_c3, dt = (p[i * n:(i + 1) * n].T for i in range(3))
    signs, kink_scale, offset = {}, {}, 3 * n
    for m in MODES:
        k, count = models[m].n_kinks, index[m].size
        signs[m] = ca.reshape(p[offset:offset + k * count], k, count)
        kink_scale[m] = p[offset + k * count:offset + k * count + k]
        offset += k * (count + 1)
    soc_start, soc_end = soc[:, :n], soc[:, 1:]
    energy_kj = params.flywheel.energy_max_j * _DEFECT_SCALE
    maps = {m: (models[m].point.map(index[m].size, "thread", 2),
                models[m].node.map(index[m].size, "thread", 2)) for m in MODES
            if index[m].size}

    def columns(row, m):
        return row[:, index[m].tolist()]

    def step_args(m):
        return (columns(ratio, m), columns(regen, m), columns(omega_c3, m),
                columns(torque_c3, m), signs[m])

    def at(soc_row):
        """dSOC/dt and fuel rate (1 x n) at one SOC per step."""
        rates, fuels = [], []
        for m in maps:
            rate, fuel = maps[m][0](columns(soc_row, m), *step_args(m))
            rates.append(rate)
            fuels.append(fuel)
        return ca.horzcat(*rates)[:, order], ca.horzcat(*fuels)[:, order]

    # --- objective and dynamics (collocated SOC, exact N integrator) ------------------
    nodes = {m: maps[m][1](columns(soc_start, m), *step_args(m)) for m in maps}
    rate_start = ca.horzcat(*[nodes[m][0] for m in maps])[:, order]
    fuel_start = ca.horzcat(*[nodes[m][1] for m in maps])[:, order]
    defects = []
    if method == "euler":
        fuel_g = ca.sum2(dt * fuel_start)
        defects.append(soc_end - soc_start - dt * rate_start)
    elif method == "trapezoidal":
        rate_end, fuel_end = at(soc_end)
        fuel_g = ca.sum2(0.5 * dt * (fuel_start + fuel_end))
        defects.append(soc_end - soc_start - 0.5 * dt * (rate_start + rate_end))
    elif method == "hermite-simpson":
        soc_mid = block("soc_mid")
        rate_end, fuel_end = at(soc_end)
        rate_mid, fuel_mid = at(soc_mid)
        fuel_g = ca.sum2(dt / 6.0 * (fuel_start + 4.0 * fuel_mid + fuel_end))
        defects.append(soc_mid - 0.5 * (soc_start + soc_end) - dt / 8.0 * (rate_start - rate_end))
        defects.append(soc_end - soc_start - dt / 6.0 * (rate_start + 4.0 * rate_mid + rate_end))
    else:
        _, C, B = _collocation_weights(degree)
        interior = ca.reshape(block("soc_col"), degree - 1, n)  # column k: step k's points
        points = [soc_start] + [interior[j, :] for j in range(degree - 1)] + [soc_end]
        fuel_g = 0
        for j in range(1, degree + 1):
            rate_j, fuel_j = at(points[j])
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
    if "on" in nodes:
        _, _, torque_model_nm, f2_omega_e, f2, torque_wot_nm, torque_motoring_nm, _ = nodes["on"]
        torque_on = columns(torque_nm, "on")
        add("tie_torque", (torque_on - torque_model_nm) / _TORQUE_SCALE_NM)
        add("omega_e_lo", (f2_omega_e - f2 * (eng.omega_idle_rad_s + margin_speed))
            / _SPEED_SCALE_RAD_S)
        add("omega_e_hi", (f2 * (eng.omega_max_rad_s - margin_speed) - f2_omega_e)
            / _SPEED_SCALE_RAD_S)
        add("wot", (torque_on - torque_wot_nm) / _TORQUE_SCALE_NM)
        add("motoring", (torque_on - torque_motoring_nm) / _TORQUE_SCALE_NM)
    if "off" in nodes:
        add("tie_ratio_off", columns(ratio, "off") - nodes["off"][2])
    for m in maps:
        if models[m].n_kinks:
            # sign * argument >= 0 keeps each kink on the side its sign selects.
            add(f"branch_{m}", signs[m] * nodes[m][-1]
                * ca.repmat(kink_scale[m], 1, index[m].size))
    g_all = ca.vertcat(*g)

    # --- solver (built once per Ipopt option set; bounds and parameters at solve time) --
    # The graph stays MX around the mapped SX step functions: derivatives are mapped too,
    # so creating the solver costs little even for a full cycle.
    nlp = {"x": x, "p": p, "f": fuel_g, "g": g_all}
    kinks_numeric = {m: models[m].kinks.map(index[m].size) for m in maps if models[m].n_kinks}
    return Transcription(params, n, method, degree, nlp, slices, n_x, int(g_all.numel()),
                         rows, time.perf_counter() - start, {}, engine_on, index,
                         {m: models[m].n_kinks for m in MODES}, kinks_numeric)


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
    tau_demand = pt.ring_torque_demand_nm(params, demand.torque_c3_nm)
    braking = tau_demand < 0
    share = np.ones(demand.n_steps)
    tau = frame["tau_nm"].to_numpy(float)
    share[braking] = tau[braking] / tau_demand[braking]
    return np.clip(share, 0.0, 1.0)


def _bounds(tr: Transcription, demand: pt.StepDemand, soc_initial: float, soc_final: float,
            margins: dict):
    """lbx, ubx, lbg, ubg (numbers, so the solver is not rebuilt)."""
    params, s, on = tr.params, tr.slices, tr.engine_on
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
    for name in ("omega_e_lo", "omega_e_hi"):
        if name in rows:
            ubg[rows[name]] = inf
    if "wot" in rows:
        lbg[rows["wot"]], ubg[rows["wot"]] = -inf, -margins["torque_nm"] / _TORQUE_SCALE_NM
        # No margin here: braking with the engine on sits at the fuel-cut torque by design.
        lbg[rows["motoring"]], ubg[rows["motoring"]] = -_TORQUE_TOL_ROW, inf
    for m in MODES:  # imposed per kink at solve time, from the sign pattern
        if f"branch_{m}" in rows:
            lbg[rows[f"branch_{m}"]], ubg[rows[f"branch_{m}"]] = -inf, inf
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
    """The sign pattern of one mode's kinks at one point: signs, row scales, imposed rows."""

    signs: np.ndarray  # (n_kinks, steps of the mode) in {-1, +1}
    scale: np.ndarray  # (n_kinks,) one row scale per kink [1/unit of its argument]
    active: np.ndarray  # (n_kinks, steps of the mode) bool: the row s * x >= 0 is imposed


def _kink_arguments(tr: Transcription, mode: str, x: np.ndarray, p_base: np.ndarray,
                    signs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A mode's kink arguments (n_kinks, m) at x and their gradients (n_kinks, 3, m) in
    (SOC, N, regen), with the given signs for the nested kinks."""
    s, n, idx = tr.slices, tr.n_steps, tr.index[mode]
    k, m = tr.n_kinks[mode], idx.size
    row = lambda values: np.asarray(values, dtype=float)[idx].reshape(1, m)
    arguments, gradients = tr.kinks_numeric[mode](
        row(x[s["soc"]][:n]), row(x[s["ratio"]]), row(x[s["regen"]]), row(p_base[:n]),
        row(p_base[n:2 * n]), signs)
    return (np.asarray(arguments, dtype=float).reshape(k, m),
            np.asarray(gradients, dtype=float).reshape(k, 3, m))


def _kink_pattern(tr: Transcription, mode: str, x: np.ndarray, p_base: np.ndarray,
                  lbx: np.ndarray, ubx: np.ndarray, keep: _Kinks | None = None,
                  flip: np.ndarray | None = None) -> _Kinks:
    """The exact model's sign of every kink of a mode at x, kink by kink (later kinks nest
    earlier ones).

    Where an argument is zero at x, its sign is a choice of side: ``keep``'s sign (inverted
    where ``flip`` says the NLP pushed against that row), or on a first reading the side
    towards the middle of the variable bounds (regen = 0 -> the regenerating side).
    """
    s, idx = tr.slices, tr.index[mode]
    k, m = tr.n_kinks[mode], idx.size
    signs = np.ones((k, m)) if keep is None else keep.signs.copy()
    middle = lambda name: (0.5 * (lbx[s[name]] + ubx[s[name]]) - x[s[name]])[idx]
    inward = np.vstack([0.5 - x[s["soc"]][idx], middle("ratio"), middle("regen")])
    scale = np.ones(k) if keep is None else keep.scale
    for i in range(k):
        arguments, gradients = _kink_arguments(tr, mode, x, p_base, signs)
        if keep is None:
            scale[i] = 1.0 / max(float(np.median(np.abs(arguments[i]))), _KINK_SCALE_FLOOR)
        at_kink = np.abs(arguments[i]) * scale[i] <= _KINK_ZERO
        if keep is None:
            toward = np.einsum("jk,jk->k", gradients[i], inward)
            held = np.where(toward < 0.0, -1.0, 1.0)
        else:
            held = signs[i] if flip is None else np.where(flip[i], -signs[i], signs[i])
        signs[i] = np.where(at_kink, held, np.where(arguments[i] >= 0.0, 1.0, -1.0))
    return _Kinks(signs, scale, _kink_rows_needed(tr, mode, x, p_base, signs, scale, lbx, ubx))


def _kink_rows_needed(tr: Transcription, mode: str, x, p_base, signs, scale, lbx,
                      ubx) -> np.ndarray:
    """(n_kinks, m) bool: where the row sign * argument >= 0 says something new.

    Rows are left out (the sign still selects the formula) where they would duplicate a
    constraint the NLP has anyway, because a duplicate that is active breaks Ipopt's
    constraint qualification (LICQ):

    * arguments without gradient: identically zero there (braking at the fuel cut,
      T_e = T_motoring whatever N is) or fixed by the demand (|tau| when driving);
    * arguments of a single variable whose row holds at both of that variable's bounds
      (e.g. |regen * tau_demand| with regen in [0, 1], or |f2(N)| with N > N_en).
    """
    s = tr.slices
    _, gradients = _kink_arguments(tr, mode, x, p_base, signs)
    magnitude = np.abs(gradients) * scale[:, None, None]
    needed = np.linalg.norm(magnitude, axis=1) > _KINK_ZERO
    single = (magnitude > _KINK_ZERO).sum(axis=1) == 1
    for j, name in enumerate(("soc", "ratio", "regen")):
        depends = single & (magnitude[:, j, :] > _KINK_ZERO)
        if not depends.any():
            continue
        holds = np.ones_like(depends)
        for bound in (lbx, ubx):
            corner = x.copy()
            corner[s[name]] = bound[s[name]]
            at_bound, _ = _kink_arguments(tr, mode, corner, p_base, signs)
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
          expand: bool = False, verbose: bool = False, progress: bool = False,
          **_ignored) -> Result:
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
    is their sum. ``expand`` (see :meth:`Transcription.solver`) pays off when the same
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
    tr = build_transcription(params, on, method, degree, abs_epsilon, margin_omega_e_rad_s,
                             fix_branches)
    lbx, ubx, lbg, ubg = _bounds(tr, demand, soc_initial, soc_final, margins)
    x0 = _initial_guess(tr, frame, regen, on, soc_initial, soc_final, demand.dt_s, warm_start)
    x0 = np.clip(x0, lbx, ubx)
    p_base = np.concatenate([demand.omega_c3_rad_s, demand.torque_c3_nm, demand.dt_s])
    # Kinks that are not sign-fixed (fix_branches=False) can keep the dual error from
    # reaching tol at the optimum; ten consecutive iterates at 1e-5 are then accepted.
    opts = {"max_iter": max_iter, "tol": tol, "acceptable_tol": 1e-5, "acceptable_iter": 10,
            **_IPOPT_DEFAULTS, **(ipopt_options or {})}
    bar.set_postfix_str(f"Ipopt, {tr.n_x} variables")
    solve_start = time.perf_counter()
    modes = [m for m in tr.kinks_numeric]
    passes, iterations, flips_total, lam, unsettled = [], 0, 0, None, 0
    if modes and not warm_start:
        # A flat cold guess lies in no sensible kink pattern (N = N_fn + 0.1 everywhere
        # would hold every engine-on step on the recharging side); a first solve with a
        # smoothed |x| finds the region, and its solution is read like a warm start.
        smooth = build_transcription(params, on, method, degree, _COLD_ABS_EPSILON,
                                     margin_omega_e_rad_s, False)
        bounds = _bounds(smooth, demand, soc_initial, soc_final, margins)
        run = _ipopt(smooth, {**opts, **_COLD_OPTIONS}, verbose, x0, p_base, *bounds,
                     expand=expand)
        iterations += run["iterations"]
        passes.append(run)
        x0 = np.clip(run["x"], lbx, ubx)
    kinks = {m: _kink_pattern(tr, m, x0, p_base, lbx, ubx) for m in modes}
    for index in range(branch_passes if modes else 1):
        p = np.concatenate([p_base] + [np.concatenate([kinks[m].signs.ravel(order="F"),
                                                       kinks[m].scale])
                                       if m in kinks else np.zeros(0) for m in MODES])
        for m in modes:
            lbg[tr.rows[f"branch_{m}"]] = np.where(kinks[m].active.ravel(order="F"), 0.0,
                                                   -np.inf)
        run = _ipopt(tr, opts if index == 0 else {**opts, **_REPEAT_OPTIONS}, verbose,
                     x0, p, lbx, ubx, lbg, ubg, lam, expand)
        iterations += run["iterations"]
        passes.append(run)
        if not modes or run["status"] not in _IPOPT_STATUS_OK:
            break
        changed, updated = 0, {}
        for m in modes:
            # Active kink rows the solution pushes against: crossing them lowers the fuel.
            shape = (tr.n_kinks[m], tr.index[m].size)
            lam_branch = run["lam_g"][tr.rows[f"branch_{m}"]].reshape(shape, order="F")
            g_branch = run["g"][tr.rows[f"branch_{m}"]].reshape(shape, order="F")
            flip = (kinks[m].active & (np.abs(g_branch) <= _KINK_ACTIVE)
                    & (lam_branch < -_KINK_PUSH))
            updated[m] = _kink_pattern(tr, m, run["x"], p_base, lbx, ubx, keep=kinks[m],
                                       flip=flip)
            changed += int(np.count_nonzero(updated[m].signs != kinks[m].signs))
        if changed == 0 or index + 1 == branch_passes:
            unsettled = changed  # sign changes the pass limit left unsolved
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
        "nlp_fix_branches": bool(modes),
        "nlp_branch_passes": len(passes),
        "nlp_pass_iterations": ",".join(str(r["iterations"]) for r in passes),
        "nlp_kinks_flipped": flips_total,
        "nlp_kinks_unsettled": unsettled,
        "nlp_kink_rows_active": sum(int(np.count_nonzero(k.active)) for k in kinks.values()),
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
           lam=None, expand: bool = False) -> dict:
    """One Ipopt solve; never raises (a CasADi error becomes the status ``Exception``)."""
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
