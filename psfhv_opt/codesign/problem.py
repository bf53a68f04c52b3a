"""One round of the co-design NLP: the design vector and the controls of every cycle in one
CasADi/Ipopt problem, on the on/off schedules of the round, with the design constraints.

Decision vector: z (the scaled design, theta = reference * z), then per cycle the block of
:func:`psfhv_opt.strategies.nlp.transcription.cycle_graph` (SOC, N, shift rate, engine
torque, regenerated share per step), then one CVT ratio per steady point (top speed,
gradeability) and the launch phase's variables (:mod:`~.launch`).

Objective: sum over cycles of weight x fuel [L/100 km]. Rows: the lever screen, every
cycle's rows (dynamics, path limits, kink rows), N above N_en(theta) on engine-on steps,
the steady points, the launch. The demand at carrier 3 depends on k_fd and the lever
coefficients on the k's: both are expressions in theta, through the shared model
(:meth:`psfhv_opt.params.PSFHV.symbolic`). The kink signs of every cycle are NLP
parameters, read from the exact model at the start and flipped where the solution pushes
against them, as in the fixed-design NLP.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from psfhv_opt import powertrain as pt
from psfhv_opt.backend import CasadiNamespace
from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import PSFHV
from psfhv_opt.result import Result
from psfhv_opt.simulation import simulate
from psfhv_opt.strategies.nlp.branches import KinkLayout
from psfhv_opt.strategies.nlp.collocation import layout
from psfhv_opt.strategies.nlp.ipopt import (
    IPOPT_DEFAULTS,
    IPOPT_STATUS_OK,
    WARM_START_OPTIONS,
    kink_blocks,
    solve_branch_fixed,
)
from psfhv_opt.strategies.nlp.modes import (
    MODE_SPECS,
    MODES,
    RATIO_ABOVE_N_EN,
    design_parameters,
    model_functions,
)
from psfhv_opt.strategies.nlp.schedule import regen_from_result, schedule_steps
from psfhv_opt.strategies.nlp.transcription import (
    DEFECT_SCALE,
    NLP_MARGINS,
    bounds,
    cycle_graph,
    initial_guess,
    stack_rows,
)
from psfhv_opt.codesign.constraints import lever_rows, steady_point_function, steady_point_guess
from psfhv_opt.codesign.launch import LaunchLinear
from psfhv_opt.codesign.space import DesignSpace

__all__ = ["CycleTerm", "RoundSettings", "RoundResult", "CodesignProblem", "fuel_l_per_100km"]

#: The objective Ipopt sees is the combined fuel in units of 0.01 L/100 km (about 500 near
#: the optimum), like the fixed-design NLP's grams: its tolerance then means the same.
OBJECTIVE_SCALE = 100.0
# Ipopt's constraint tolerance, absolute: the SOC defects are in kJ, so 1e-8 keeps the
# trajectory within ~1e-11 of SOC per step of the Euler replay; the default 1e-4 (0.1 J,
# 1e-7 of SOC) let the open-loop replay drift off near n_min at low SOC on HWFET.
CODESIGN_IPOPT = {"constr_viol_tol": 1e-8}
#: Weight of the launch time [s] in the scaled objective (0.01 -> 1e-4 L/100 km per second).
#: Without it the launch controls are not unique while the time row is slack, and MUMPS
#: stalled on the singular KKT matrix (round 2 of the quick study: 55 iterations in 97 s
#: against 61 in 11.6 s with it); it moved the combined fuel by 6e-7 relative there.
LAUNCH_TIME_WEIGHT = 0.01


def fuel_l_per_100km(params: PSFHV, fuel_g: float, distance_km: float) -> float:
    """Fuel [g] over a distance [km] in L/100 km."""
    return 100.0 * fuel_g / (params.fuel.density_kg_per_l * 1e3) / distance_km


@dataclass(frozen=True)
class CycleTerm:
    """A cycle of the objective, its weight [-] and its schedule's start and end SOC [-]."""

    name: str
    cycle: DriveCycle
    weight: float

    @property
    def distance_km(self) -> float:
        return float(np.sum(self.cycle.step_speed_mps * self.cycle.dt_s) / 1e3)


@dataclass(frozen=True)
class RoundSettings:
    """Options of one round: SOC [-], design trust region (fraction of the reference per
    component), steady points, launch block, Ipopt options."""

    soc_initial: float = 0.6
    trust_region: float | None = 0.1
    steady_points: tuple = ()
    launch: object = None  # LaunchLinear (a row), LaunchConstraint (a phase) or None
    max_iter: int = 500
    tol: float = 1e-6
    branch_passes: int = 3
    fix_design: bool = False  # the design held at its start (sensitivities)
    launch_weight: float = LAUNCH_TIME_WEIGHT
    ipopt_options: dict = field(default_factory=dict)


@dataclass
class _CycleBlock:
    """One cycle in the NLP; duck-types a Transcription for the kink and bound helpers."""

    term: CycleTerm
    schedule: Result
    params: PSFHV  # numeric, at the design the kinks and bounds are read at
    n_steps: int
    slices: dict
    n_x: int
    index: dict
    n_kinks: dict
    kinks_numeric: dict
    kink_layout: KinkLayout
    engine_on: np.ndarray
    held: np.ndarray  # the flywheel held (the held mode's steps)
    modes: np.ndarray
    design_values: np.ndarray
    x_offset: int
    method: str = "euler"
    degree: int = 3
    rows: dict = field(default_factory=dict)  # local row slices
    n_g: int = 0
    g_offset: int = 0
    p_offset: int = 0
    n_p: int = 0


@dataclass
class RoundResult:
    """The outcome of one NLP solve of a round."""

    theta: np.ndarray
    objective_l_per_100km: float
    status: str
    ipopt_status: str
    iterations: int
    pass_iterations: list
    results: dict  # cycle name -> re-simulated Result at theta
    fuel_l_per_100km: dict  # cycle name -> re-simulated fuel [L/100 km]
    combined_l_per_100km: float  # re-simulated, weighted
    gradient_l_per_100km: np.ndarray  # d objective / d theta at the solution (envelope)
    solve_s: float
    build_s: float
    kinks_unsettled: int
    steady_margins: dict  # point name -> smallest row value at the solution (>= 0 holds)
    launch: dict  # launch block outcome (time [s] and status) or {}
    x: np.ndarray = None
    message: str = ""


class CodesignProblem:
    """The co-design NLP of one round: built from the round's schedules, solved once.

    ``models`` caches the step functions of the design space (they do not depend on the
    round); pass the same dict to every round.
    """

    def __init__(
        self,
        space: DesignSpace,
        terms,
        schedules: dict,
        theta_start,
        settings: RoundSettings,
        models: dict | None = None,
    ):
        start = time.perf_counter()
        self.space, self.terms, self.settings = space, tuple(terms), settings
        self.theta_start = np.asarray(theta_start, dtype=float)
        self.params_start = space.params(self.theta_start)
        fields = space.fields
        key = ("step", fields)
        self.models = models if models is not None else {}
        if key not in self.models:
            self.models[key] = model_functions(space.base, fix_branches=True, design_fields=fields)
        step_models = self.models[key]
        ref = space.reference
        n_z = space.size
        z = ca.MX.sym("z", n_z)
        theta = ca.DM(ref) * z
        params_mx = design_parameters(space.base, fields, [theta[i] for i in range(n_z)])
        exact = CasadiNamespace()

        variables, blocks, p_parts = [z], [], []
        x_offset, p_offset = n_z, 0
        # Rows before the cycles (the lever screen) and after them (steady points, launch).
        head_rows = (
            []
            if settings.fix_design
            else [
                (name, expr, lower, np.inf) for name, expr, lower in lever_rows(params_mx, fields)
            ]
        )
        tail_rows = []
        fuel_total = 0
        for term in self.terms:
            frame = schedules[term.name].timeseries
            modes, held = schedule_steps(frame)
            n = modes.size
            index = {m: np.flatnonzero(modes == m) for m in MODES}
            slices, n_x = layout(n, "euler", 3)
            x_c = ca.MX.sym(f"x_{term.name}", n_x)
            block = lambda name, x_c=x_c, slices=slices: x_c[slices[name]].T  # noqa: E731
            demand = pt.cycle_demand(params_mx, term.cycle, xp=exact)
            omega_c3 = _row(demand.omega_c3_rad_s)
            torque_c3 = _row(demand.torque_c3_nm)
            dt = ca.DM(np.asarray(term.cycle.dt_s, dtype=float)).T
            kinks = KinkLayout(
                {m: step_models[m].n_kinks for m in MODES}, {m: int(index[m].size) for m in MODES}
            )
            n_p = kinks.size
            p_c = ca.MX.sym(f"p_{term.name}", n_p)
            signs, kink_scale = kinks.symbols(p_c)
            energy_kj = params_mx.flywheel.energy_max_j * DEFECT_SCALE
            fuel_g, cycle_rows = cycle_graph(
                step_models,
                modes,
                "euler",
                3,
                block,
                omega_c3,
                torque_c3,
                dt,
                signs,
                kink_scale,
                theta,
                energy_kj,
                params_mx,
                NLP_MARGINS["omega_e_rad_s"],
            )
            # N against N_en(theta): rows, since N_en moves with the design. Engine-on
            # steps run above it; a held step at standstill sits on it (decoupled engine).
            above, at_n_en = _n_en_steps(term.cycle, index)
            d = params_mx.design
            if above.size:
                cycle_rows.append(
                    ("ratio_above_n_en", block("ratio")[:, above.tolist()] - d.k3 / d.k2)
                )
            if at_n_en.size:
                cycle_rows.append(
                    ("ratio_at_n_en", block("ratio")[:, at_n_en.tolist()] - d.k3 / d.k2)
                )
            fuel_total = (
                fuel_total
                + term.weight * fuel_l_per_100km(space.base, 1.0, term.distance_km) * fuel_g
            )
            kinks_numeric = {
                m: step_models[m].kinks.map(index[m].size)
                for m in MODES
                if index[m].size and step_models[m].n_kinks
            }
            cb = _CycleBlock(
                term,
                schedules[term.name],
                self.params_start,
                n,
                slices,
                n_x,
                index,
                {m: step_models[m].n_kinks for m in MODES},
                kinks_numeric,
                kinks,
                np.array([MODE_SPECS[m].engine_on for m in modes]),
                held,
                modes,
                self.theta_start,
                x_offset,
                p_offset=p_offset,
                n_p=n_p,
            )
            blocks.append((cb, cycle_rows))
            variables.append(x_c)
            p_parts.append(p_c)
            x_offset += n_x
            p_offset += n_p
        self.cycles = [cb for cb, _ in blocks]

        # Steady points (top speed, gradeability): one CVT ratio each.
        self.steady = []
        for point in settings.steady_points:
            ratio = ca.MX.sym(f"n_{point.name}")
            function = steady_point_function(space.base, fields, point)
            tail_rows.append((f"steady_{point.name}", function(ratio, theta), 0.0, np.inf))
            self.steady.append((point, x_offset))
            variables.append(ratio)
            x_offset += 1

        # Launch (0-100 km/h no slower than a reference): linearised, or a phase of the NLP.
        self.launch, self.launch_linear, self.launch_slack = None, None, None
        if isinstance(settings.launch, LaunchLinear):
            self.launch_linear = settings.launch
            slack = None
            if settings.launch.elastic_weight > 0:
                slack = ca.MX.sym("launch_slack_s")
                self.launch_slack = (slack, x_offset)
                variables.append(slack)
                x_offset += 1
            tail_rows.extend(settings.launch.rows(theta, slack))
        elif settings.launch is not None:
            self.launch = settings.launch.block(space, theta, x_offset, self.params_start)
            variables.append(self.launch.x)
            tail_rows.extend(self.launch.rows)
            x_offset += self.launch.n_x

        # --- stack ------------------------------------------------------------------------
        g_offset = 0
        self.row_slices = {}
        g_list, self.lbg, self.ubg = [], [], []

        def push(name, expr, lower, upper):
            nonlocal g_offset
            vec = ca.vec(expr)
            size = int(vec.numel())
            self.row_slices[name] = slice(g_offset, g_offset + size)
            g_list.append(vec)
            self.lbg.append(np.broadcast_to(np.asarray(lower, dtype=float), (size,)).copy())
            self.ubg.append(np.broadcast_to(np.asarray(upper, dtype=float), (size,)).copy())
            g_offset += size

        for name, expr, lower, upper in head_rows:
            push(name, expr, lower, upper)
        for cb, cycle_rows in blocks:
            cb.g_offset = g_offset
            local_g, cb.rows = stack_rows(cycle_rows)
            cb.n_g = sum(int(e.numel()) for e in local_g)
            self.row_slices[f"cycle_{cb.term.name}"] = slice(g_offset, g_offset + cb.n_g)
            g_list.extend(local_g)
            # Zeros until solve time, which writes the cycle's own row bounds (they depend on
            # the round's schedule, not on the problem's structure).
            self.lbg.append(np.zeros(cb.n_g))
            self.ubg.append(np.zeros(cb.n_g))
            g_offset += cb.n_g
        for name, expr, lower, upper in tail_rows:
            push(name, expr, lower, upper)
        self.lbg, self.ubg = np.concatenate(self.lbg), np.concatenate(self.ubg)
        self.x = ca.vertcat(*variables)
        self.p = ca.vertcat(*p_parts) if p_parts else ca.MX(0, 1)
        self.n_x, self.n_g, self.n_p = int(self.x.numel()), g_offset, p_offset
        self.objective_scaled = OBJECTIVE_SCALE * fuel_total
        if self.launch_slack is not None:
            weight = settings.launch.elastic_weight
            self.objective_scaled = self.objective_scaled + weight * self.launch_slack[0]
        if self.launch is not None and settings.launch_weight:
            self.objective_scaled = (
                self.objective_scaled + settings.launch_weight * self.launch.total_time
            )
        self.nlp = {"x": self.x, "p": self.p, "f": self.objective_scaled, "g": ca.vertcat(*g_list)}
        self.solvers: dict = {}
        self.branch_solve = None  # the last solve's BranchSolve (its kink sides, its runs)
        self.build_s = time.perf_counter() - start

    # --- solver (an NLP for nlp.ipopt.run_ipopt) ---------------------------------------------
    def solver(self, ipopt_options: dict, verbose: bool = False, expand: bool = False):
        key = tuple(sorted(ipopt_options.items()))
        if key not in self.solvers:
            start = time.perf_counter()
            self.solvers[key] = ca.nlpsol(
                "psfhv_codesign",
                "ipopt",
                self.nlp,
                {
                    "print_time": False,
                    "error_on_fail": False,
                    "expand": bool(expand),
                    "ipopt": {"sb": "yes", "print_level": 5 if verbose else 0, **ipopt_options},
                },
            )
            self.build_s += time.perf_counter() - start
        return self.solvers[key]

    # --- bounds and start ---------------------------------------------------------------------
    def bounds_and_start(self, theta=None):
        """x0, lbx, ubx, lbg, ubg of a solve from ``theta`` (default the problem's start
        design [units of each field]); the cycles' bounds are read at that design."""
        settings, space = self.settings, self.space
        theta = self.theta_start if theta is None else np.asarray(theta, dtype=float)
        params_start = self.params_start if theta is self.theta_start else space.params(theta)
        for cb in self.cycles:
            cb.params, cb.design_values = params_start, theta
        ref = space.reference
        lbx, ubx = np.full(self.n_x, -np.inf), np.full(self.n_x, np.inf)
        x0 = np.zeros(self.n_x)
        z0 = theta / ref
        n_z = space.size
        lo, hi = space.lower / ref, space.upper / ref
        if settings.fix_design:
            lo = hi = z0
        elif settings.trust_region is not None:
            lo = np.maximum(lo, z0 - settings.trust_region)
            hi = np.minimum(hi, z0 + settings.trust_region)
        lbx[:n_z], ubx[:n_z], x0[:n_z] = lo, hi, np.clip(z0, lo, hi)
        lbg, ubg = self.lbg.copy(), self.ubg.copy()
        soc = settings.soc_initial
        for cb in self.cycles:
            demand = pt.cycle_demand(params_start, cb.term.cycle)
            frame = cb.schedule.timeseries
            soc_schedule = np.append(
                frame["soc"].to_numpy(float), frame["soc_end"].to_numpy(float)[-1:]
            )
            lo_c, hi_c, lbg_c, ubg_c = bounds(
                cb, demand, soc, soc, NLP_MARGINS, soc_schedule=soc_schedule
            )
            # N_en moves with the design: its bounds become the rows ratio_above_n_en and
            # ratio_at_n_en (the screen keeps N_en >= n_min).
            above, at_n_en = _n_en_steps(cb.term.cycle, cb.index)
            d = params_start.design
            lo_c[cb.slices["ratio"]][np.concatenate([above, at_n_en])] = d.n_min
            hi_c[cb.slices["ratio"]][at_n_en] = d.n_max
            if "ratio_above_n_en" in cb.rows:
                lbg_c[cb.rows["ratio_above_n_en"]] = RATIO_ABOVE_N_EN
                ubg_c[cb.rows["ratio_above_n_en"]] = np.inf
            if "ratio_at_n_en" in cb.rows:
                lbg_c[cb.rows["ratio_at_n_en"]] = ubg_c[cb.rows["ratio_at_n_en"]] = 0.0
            regen = regen_from_result(params_start, frame, demand)
            x_c = initial_guess(cb, frame, regen, soc, soc, demand.dt_s, True)
            sl = slice(cb.x_offset, cb.x_offset + cb.n_x)
            lbx[sl], ubx[sl], x0[sl] = lo_c, hi_c, np.clip(x_c, lo_c, hi_c)
            gl = slice(cb.g_offset, cb.g_offset + cb.n_g)
            lbg[gl], ubg[gl] = lbg_c, ubg_c
        d = params_start.design
        for point, offset in self.steady:
            guess, _ = steady_point_guess(params_start, point)
            lbx[offset], ubx[offset], x0[offset] = d.n_min, d.n_max, guess
        if self.launch is not None:
            sl = slice(self.launch.x_offset, self.launch.x_offset + self.launch.n_x)
            lbx[sl], ubx[sl], x0[sl] = self.launch.lbx, self.launch.ubx, self.launch.x0
        if self.launch_slack is not None:
            offset, linear = self.launch_slack[1], self.launch_linear
            lbx[offset], ubx[offset] = 0.0, np.inf
            x0[offset] = max(0.0, linear.value(self.theta_start) - linear.time_max_s)
        return x0, lbx, ubx, lbg, ubg

    def _demand_at(self, x) -> dict:
        """Each cycle's demand rows (w_c3, T_c3, dt) at the design in x; the cycle blocks
        read their kinks at that design."""
        theta = self.space.reference * x[: self.space.size]
        params = self.space.params(theta)
        out = {}
        for cb in self.cycles:
            cb.params, cb.design_values = params, theta
            demand = pt.cycle_demand(params, cb.term.cycle)
            out[cb.term.name] = np.concatenate(
                [demand.omega_c3_rad_s, demand.torque_c3_nm, demand.dt_s]
            )
        return out

    # --- solve ----------------------------------------------------------------------------------
    def solve(self, verbose: bool = False) -> RoundResult:
        settings = self.settings
        start = time.perf_counter()
        x0, lbx, ubx, lbg, ubg = self.bounds_and_start()
        opts = {
            "max_iter": settings.max_iter,
            "tol": settings.tol,
            "acceptable_tol": 1e-5,
            "acceptable_iter": 10,
            **IPOPT_DEFAULTS,
            **WARM_START_OPTIONS,
            **CODESIGN_IPOPT,
            **settings.ipopt_options,
        }
        blocks = [
            b
            for cb in self.cycles
            for b in kink_blocks(cb, cb.term.name, cb.x_offset, cb.g_offset, cb.p_offset)
        ]
        self.branch_solve = fixed = solve_branch_fixed(
            self,
            blocks,
            self._demand_at,
            x0,
            np.zeros(self.n_p),
            lbx,
            ubx,
            lbg,
            ubg,
            opts,
            settings.branch_passes,
            verbose=verbose,
        )
        return self._post_process(
            fixed.final, fixed.runs, fixed.unsettled, time.perf_counter() - start
        )

    def _post_process(self, run, passes, unsettled, solve_s) -> RoundResult:
        space = self.space
        x = run["x"]
        n_z = space.size
        theta = space.reference * x[:n_z]
        if self.settings.fix_design:
            theta = self.theta_start.copy()
        params = space.params(theta) if _valid(space, theta) else None
        results, fuels, combined = {}, {}, 0.0
        ok = run["status"] in IPOPT_STATUS_OK and params is not None
        message = run["message"] or ("" if ok else f"Ipopt: {run['status']}")
        for cb in self.cycles:
            sl = slice(cb.x_offset, cb.x_offset + cb.n_x)
            xc = x[sl]
            if params is None:
                continue
            d = params.design
            ratio = np.clip(xc[cb.slices["ratio"]], d.n_min, d.n_max)
            regen = np.clip(xc[cb.slices["regen"]], 0.0, 1.0)
            soc = xc[cb.slices["speed"]] ** 2
            result = simulate(
                params,
                cb.term.cycle,
                self.settings.soc_initial,
                cb.engine_on,
                ratio,
                regen,
                strategy="codesign",
                soc_final_target=self.settings.soc_initial,
                soc_trajectory=soc,
                flywheel_held=cb.held,
            )
            results[cb.term.name] = result
            fuel = fuel_l_per_100km(params, result.summary["fuel_g"], cb.term.distance_km)
            fuels[cb.term.name] = fuel
            combined += cb.term.weight * fuel
            if not result.ok:
                ok = False
                message = (
                    message + "; " if message else ""
                ) + f"re-simulation on {cb.term.name}: {result.summary['message']}"
        # Envelope theorem: d f*/d z = -lam_x[z] (bounds on z hold it; with a fixed design
        # every component is bound). Per cycle: the cycle's share of the objective.
        grad_z = -run["lam_x"][:n_z] / OBJECTIVE_SCALE
        gradient = grad_z / space.reference
        steady_margins = {}
        for point, offset in self.steady:
            rows = self.row_slices[f"steady_{point.name}"]
            steady_margins[point.name] = float(np.min(run["g"][rows]))
        launch = {} if self.launch is None else self.launch.outcome(run)
        if self.launch_linear is not None:
            launch = {"t_0_100_linear_s": self.launch_linear.value(theta)}
        return RoundResult(
            theta=theta,
            objective_l_per_100km=run["f"] / OBJECTIVE_SCALE,
            status="ok"
            if ok
            else ("infeasible" if run["status"] == "Infeasible_Problem_Detected" else "failed"),
            ipopt_status=run["status"],
            iterations=sum(r["iterations"] for r in passes),
            pass_iterations=[r["iterations"] for r in passes],
            results=results,
            fuel_l_per_100km=fuels,
            combined_l_per_100km=combined if results else np.nan,
            gradient_l_per_100km=gradient,
            solve_s=solve_s,
            build_s=self.build_s,
            kinks_unsettled=unsettled,
            steady_margins=steady_margins,
            launch=launch,
            x=x,
            message=message,
        )


def _n_en_steps(cycle: DriveCycle, index: dict) -> tuple[np.ndarray, np.ndarray]:
    """Steps whose N runs above N_en (engine on, moving) and those held on it (held at
    standstill: the engine idles decoupled)."""
    standstill = np.asarray(cycle.step_speed_mps, dtype=float) <= 0.0
    held = index["held"]
    at = held[standstill[held]]
    above = np.sort(np.concatenate([index["on"], index["release"], held[~standstill[held]]]))
    return above.astype(int), at.astype(int)


def _valid(space: DesignSpace, theta) -> bool:
    try:
        space.params(theta)
    except ValueError:
        return False
    return True


def _row(values):
    """A demand column (numpy or CasADi) as a 1 x n CasADi row."""
    if isinstance(values, (ca.MX, ca.SX)):
        return values.T
    return ca.DM(np.asarray(values, dtype=float)).T
