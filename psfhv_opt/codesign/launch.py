"""The 0-100 km/h launch as a phase of the co-design NLP.

The one minimum-time launch OCP of the project, used by ``studies/launch_ocp.py``
(docs/performance.md) at a fixed design and by the co-design with the design as
variables: the Eq. 12 dynamics with the shared losses of
:func:`psfhv_opt.performance.launch_rates`, the phases of the rule-based run (flywheel
drive -> assist -> engine only; the engine starts at idle at N = N_en, paper Assumption
5), direct multiple shooting (RK4, piecewise-constant controls tau_e and dN, free phase
durations), 0 <= tau_e <= WOT, |dN| <= dN_max, N_en <= N <= N_max, idle <= w_e <= red
line, w_c2 >= 0, 0 <= tau <= the tyre limit, from rest at ``soc_initial`` to
``speed_final_kmh``. In the co-design the total time is not minimised but bounded:
T <= ``time_max_s`` (a launch that fast exists). :func:`launch_time` solves the
minimum-time problem at a fixed design; the reference is its value at the paper's design.
|x| in the loss rule is smoothed by ``smooth_eps`` [rad/s, N m], as in the study.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from psfhv_opt import performance
from psfhv_opt import powertrain as pt
from psfhv_opt.backend import casadi_namespace
from psfhv_opt.components import engine as engine_model
from psfhv_opt.params import PSFHV
from psfhv_opt.strategies.nlp.modes import design_parameters

__all__ = [
    "rk4",
    "LaunchConstraint",
    "LaunchBlock",
    "LaunchLinear",
    "launch_time",
    "STATE_SCALE",
    "CONTROL_SCALE",
]

#: State scales (w_c2, w_e, w_c3 [rad/s], N [-]) and control scales (tau_e [N m], dN [1/s]).
STATE_SCALE = np.array([500.0, 500.0, 200.0, 1.0])
CONTROL_SCALE = np.array([200.0, 2.0])
_PERIOD_BOUNDS_S = (0.02, 30.0)


@dataclass(frozen=True)
class LaunchConstraint:
    """0 -> ``speed_final_kmh`` from ``soc_initial`` [-] within ``time_max_s`` [s] (None:
    the block has no time row, for :func:`launch_time`). Grid: ``intervals_per_s`` control
    intervals per second of each phase (at least ``min_intervals``), ``substeps`` RK4 steps
    per interval."""

    soc_initial: float = 0.5
    speed_final_kmh: float = 100.0
    time_max_s: float | None = None
    intervals_per_s: float = 8.0
    min_intervals: int = 6
    substeps: int = 1
    smooth_eps: float = 0.5

    def __post_init__(self) -> None:
        for name, value, lo, hi in (
            ("soc_initial", self.soc_initial, 0.0, 1.0),
            ("speed_final_kmh", self.speed_final_kmh, 10.0, 250.0),
            ("intervals_per_s", self.intervals_per_s, 1.0, 100.0),
            ("smooth_eps", self.smooth_eps, 1e-3, 10.0),
        ):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"launch.{name} = {value!r}: allowed range is [{lo}, {hi}]")
        if self.time_max_s is not None and not (
            math.isfinite(self.time_max_s) and self.time_max_s > 0
        ):
            raise ValueError(f"launch.time_max_s = {self.time_max_s!r}: must be > 0 [s]")

    def block(self, space, theta, x_offset: int, params_start: PSFHV) -> "LaunchBlock":
        """The launch variables and rows, in the design ``theta`` (MX) of ``space``."""
        return LaunchBlock(self, space.base, space.fields, theta, x_offset, params_start)


def rk4(rates, state, h, substeps: int):
    """``substeps`` classical Runge-Kutta steps of dx/dt = rates(x) over the interval ``h``
    [s] (symbolic or numeric); the launch OCPs' integrator."""
    step = h / substeps
    for _ in range(substeps):
        k1 = rates(state)
        k2 = rates(state + step / 2 * k1)
        k3 = rates(state + step / 2 * k2)
        k4 = rates(state + step * k3)
        state = state + step / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return state


def _phase_functions(base: PSFHV, fields, phase: str, substeps: int, smooth_eps: float):
    """RK4 step (x, u, h, design) -> x+ and tau(x, u, design) [N m] of one phase (SX)."""
    x, u, h = ca.SX.sym("x", 4), ca.SX.sym("u", 2), ca.SX.sym("h")
    design = ca.SX.sym("design", len(fields))
    params = design_parameters(base, fields, [design[i] for i in range(design.numel())])
    smooth = casadi_namespace(abs_epsilon=smooth_eps)

    def rates(state):
        dw2, dwe, dw3, tau = performance.launch_rates(
            params, phase, state[0], state[1], state[2], state[3], u[0], u[1], xp=smooth
        )
        return ca.vertcat(dw2, dwe, dw3, u[1]), tau

    state = rk4(lambda z: rates(z)[0], x, h, substeps)
    return (
        ca.Function(f"launch_step_{phase}", [x, u, h, design], [state]),
        ca.Function(f"launch_tau_{phase}", [x, u, design], [rates(x)[1]]),
    )


def _traction_torque_c3_nm(params: PSFHV):
    """The tyre limit as a ring-3 torque [N m] (assumption P1), an expression in a symbolic
    design: the wheel torque of :class:`psfhv_opt.performance.Traction` through the shared
    final-drive and ring-torque rules (what ``performance.traction_torque_c3_nm`` computes
    for numbers)."""
    torque_wheel_nm = performance.Traction().force_max_n(params) * params.vehicle.wheel_radius_m
    xp = casadi_namespace()
    _, torque_c3_nm = pt.final_drive_demand(params, 0.0, torque_wheel_nm, xp=xp)
    return pt.ring_torque_demand_nm(params, torque_c3_nm, xp=xp)


def _guess(params: PSFHV, frame, phase: str, n_intervals: int):
    """Duration [s], states (4 x n+1) and controls (2 x n) of a phase from a rule-based run."""
    rows = frame[frame["phase"] == phase]
    w3 = rows["speed_mps"].to_numpy() * params.design.k_fd / params.vehicle.wheel_radius_m
    t = rows["time_s"].to_numpy()
    duration = float(t[-1] + rows["dt_s"].iloc[-1] - t[0])
    nodes = t[0] + np.linspace(0.0, duration, n_intervals + 1)
    columns = [
        rows["omega_c2_rad_s"].to_numpy(),
        rows["omega_e_rad_s"].to_numpy(),
        w3,
        rows["n_ratio"].to_numpy(),
    ]
    states = np.stack([np.interp(nodes, t, c) for c in columns])
    controls = np.stack(
        [np.interp(nodes[:-1], t, rows[c].to_numpy()) for c in ("torque_e_nm", "dn_per_s")]
    )
    return duration, states, controls


class LaunchBlock:
    """Variables (per phase: scaled states, scaled controls, duration), rows with bounds,
    variable bounds and the warm start from the rule-based run at ``params_start``."""

    def __init__(
        self, spec: LaunchConstraint, base: PSFHV, fields, theta, x_offset: int, params_start: PSFHV
    ):
        self.spec, self.x_offset = spec, x_offset
        params = design_parameters(base, fields, [theta[i] for i in range(theta.numel())])
        d, eng = params.design, base.engine
        n_en, n_fn = d.k3 / d.k2, d.k3 / d.k1
        tau_trac = _traction_torque_c3_nm(params)
        omega_c3_final = spec.speed_final_kmh / 3.6 * d.k_fd / base.vehicle.wheel_radius_m
        rule = performance.acceleration_run(
            params_start, spec.soc_initial, speed_final_kmh=spec.speed_final_kmh + 1.0, dt_s=0.01
        )
        frame = rule.timeseries
        self.rule_time_s = (
            rule.summary["t_0_100_s"]
            if spec.speed_final_kmh == 100.0
            else performance.crossing_time_s(
                frame["time_s"], frame["speed_kmh"], spec.speed_final_kmh
            )
        )
        self.phases = [ph for ph in performance.LAUNCH_PHASES if (frame["phase"] == ph).any()]
        parts, lbx, ubx, x0, rows = [], [], [], [], []
        self.layout, offset, total = [], 0, 0
        dn_max = base.design.dn_max_per_s
        prev = None
        for i, phase in enumerate(self.phases):
            duration0 = float((frame["phase"] == phase).sum() * frame["dt_s"].iloc[0])
            n = max(spec.min_intervals, int(round(duration0 * spec.intervals_per_s)))
            duration0, x_guess, u_guess = _guess(params_start, frame, phase, n)
            step, tau_of = _phase_functions(base, fields, phase, spec.substeps, spec.smooth_eps)
            xs, us, period = (
                ca.MX.sym(f"x_{phase}", 4, n + 1),
                ca.MX.sym(f"u_{phase}", 2, n),
                ca.MX.sym(f"T_{phase}"),
            )
            parts.extend([ca.vec(xs), ca.vec(us), period])
            X, U = ca.DM(STATE_SCALE) * xs, ca.DM(CONTROL_SCALE) * us
            h = period / n
            # Dynamics (scaled like the states), tyre limit at every node and at the end.
            steps = step.map(n)(X[:, :-1], U, h, theta)
            rows.append(
                (f"launch_{phase}_dynamics", (steps - X[:, 1:]) / ca.DM(STATE_SCALE), 0.0, 0.0)
            )
            taus = ca.horzcat(tau_of.map(n)(X[:, :-1], U, theta), tau_of(X[:, -1], U[:, -1], theta))
            rows.append((f"launch_{phase}_traction", taus / tau_trac, 0.0, 1.0))
            # A launch that starts with the engine starts at N = N_en (a row below): the
            # start node is left out here, or the two rows would be active together and
            # Ipopt's constraint qualification (LICQ) fails (SOC 0: 800 iterations).
            first = 1 if prev is None and phase != "flywheel_drive" else 0
            rows.append((f"launch_{phase}_n_en", X[3, first:] - n_en, 0.0, np.inf))
            # Variable bounds (scaled): N <= N_max, w_c3 >= 0, |dN| <= dN_max, per phase. N's
            # lower limit is the row N >= N_en alone: N_en >= n_min on every design the
            # screen admits, and a second active limit at N_en = n_min (the paper's design)
            # would make the multipliers, and so the design derivatives, not unique.
            x_lo = np.tile([[-np.inf], [-np.inf], [0.0], [0.0]], (1, n + 1))
            x_hi = np.tile([[np.inf], [np.inf], [np.inf], [base.design.n_max]], (1, n + 1))
            u_lo = np.tile([[-np.inf], [-dn_max]], (1, n))
            u_hi = np.tile([[np.inf], [dn_max]], (1, n))
            if phase == "flywheel_drive":
                x_lo[0], x_lo[1], x_hi[1] = 0.0, 0.0, 0.0
                u_lo[0], u_hi[0] = 0.0, 0.0
            else:
                x_lo[1], x_hi[1] = eng.omega_idle_rad_s, eng.omega_max_rad_s
                u_lo[0] = 0.0
                wot = engine_model.wot_torque_nm(eng, X[1, :-1], xp=casadi_namespace())
                rows.append(
                    (f"launch_{phase}_wot", (wot - U[0, :]) / CONTROL_SCALE[0], 0.0, np.inf)
                )
                if phase == "assist":
                    x_lo[0] = 0.0
                else:
                    x_lo[0] = x_hi[0] = 0.0
            # Start at rest, or linked to the previous phase.
            if prev is None:
                if phase == "flywheel_drive":
                    omega_c2 = pt.omega_c2_rad_s_from_soc(
                        params, spec.soc_initial, xp=casadi_namespace()
                    )
                    rows.append(
                        (
                            "launch_start",
                            ca.vertcat(X[0, 0] - omega_c2, X[3, 0] - n_fn)
                            / ca.DM([STATE_SCALE[0], 1.0]),
                            0.0,
                            0.0,
                        )
                    )
                    x_lo[1, 0] = x_hi[1, 0] = 0.0
                else:
                    rows.append(("launch_start", X[3, 0] - n_en, 0.0, 0.0))
                    x_lo[0, 0] = x_hi[0, 0] = 0.0
                    x_lo[1, 0] = x_hi[1, 0] = eng.omega_idle_rad_s
                x_lo[2, 0] = x_hi[2, 0] = 0.0
            else:
                link = [X[0, 0] - prev[0, -1], X[2, 0] - prev[2, -1], X[3, 0] - prev[3, -1]]
                if phase == "assist":
                    # Assumption 5 at f2 = 0: the engine starts at idle, at N = N_en.
                    link.append(prev[3, -1] - n_en)
                    x_lo[1, 0] = x_hi[1, 0] = eng.omega_idle_rad_s
                else:
                    link.append(X[1, 0] - prev[1, -1])
                    link.append(prev[0, -1] / STATE_SCALE[0])  # the flywheel is held only at rest
                rows.append((f"launch_link_{phase}", ca.vertcat(*link), 0.0, 0.0))
            lbx.extend(
                [
                    (x_lo / STATE_SCALE[:, None]).ravel(order="F"),
                    (u_lo / CONTROL_SCALE[:, None]).ravel(order="F"),
                    [_PERIOD_BOUNDS_S[0]],
                ]
            )
            ubx.extend(
                [
                    (x_hi / STATE_SCALE[:, None]).ravel(order="F"),
                    (u_hi / CONTROL_SCALE[:, None]).ravel(order="F"),
                    [_PERIOD_BOUNDS_S[1]],
                ]
            )
            x0.extend(
                [
                    (x_guess / STATE_SCALE[:, None]).ravel(order="F"),
                    (u_guess / CONTROL_SCALE[:, None]).ravel(order="F"),
                    [duration0],
                ]
            )
            size = 4 * (n + 1) + 2 * n + 1
            self.layout.append((phase, n, offset, size))
            offset += size
            total = total + period
            prev = X
        rows.append(
            ("launch_final_speed", (prev[2, -1] - omega_c3_final) / STATE_SCALE[2], 0.0, 0.0)
        )
        if spec.time_max_s is not None:
            rows.append(("launch_time", total, -np.inf, spec.time_max_s))
        self.total_time = total
        self.x = ca.vertcat(*parts)
        self.n_x = int(self.x.numel())
        self.rows = rows
        self.lbx, self.ubx = np.concatenate(lbx), np.concatenate(ubx)
        self.x0 = np.clip(np.concatenate(x0), self.lbx, self.ubx)

    def durations(self, x) -> dict:
        """Phase name -> duration [s] in a solution vector of the whole NLP."""
        out = {}
        for phase, _, offset, size in self.layout:
            out[phase] = float(x[self.x_offset + offset + size - 1])
        return out

    def trajectory(self, x) -> list:
        """Per phase (in order): name, duration [s], node times [s from the phase start],
        states (4 x n + 1: w_c2, w_e, w_c3 [rad/s], N [-]) and controls (2 x n: tau_e
        [N m], dN [1/s]) in a solution vector of the whole NLP."""
        out = []
        for phase, n, offset, size in self.layout:
            first = self.x_offset + offset
            states = x[first : first + 4 * (n + 1)].reshape(4, n + 1, order="F")
            controls = x[first + 4 * (n + 1) : first + 4 * (n + 1) + 2 * n].reshape(2, n, order="F")
            duration = float(x[first + size - 1])
            out.append(
                {
                    "phase": phase,
                    "duration_s": duration,
                    "t_nodes_s": np.linspace(0.0, duration, n + 1),
                    "states": STATE_SCALE[:, None] * states,
                    "controls": CONTROL_SCALE[:, None] * controls,
                }
            )
        return out

    def outcome(self, run: dict) -> dict:
        durations = self.durations(run["x"])
        return {
            "t_0_100_s": sum(durations.values()),
            "phases_s": durations,
            "t_rule_start_s": self.rule_time_s,
        }


@dataclass(frozen=True)
class LaunchLinear:
    """The launch constraint linearised at a design: T(theta_c) + dT/dtheta (theta -
    theta_c) <= ``time_max_s`` [s], from :func:`launch_time` at theta_c (its envelope
    derivative). Valid within the round's trust region; the outer loop checks the launch
    time at the round's new design and rejects the round where it is exceeded."""

    time_s: float
    gradient_s: np.ndarray  # dT/dtheta [s per unit] in the space's field order
    theta: np.ndarray
    time_max_s: float
    #: > 0: the row is elastic, T_lin - s <= T_max with a slack s >= 0 [s] that costs this
    #: much per second in the scaled objective (the feasibility phase of the outer loop)
    elastic_weight: float = 0.0

    def rows(self, theta, slack_s=None):
        value = self.time_s + ca.dot(ca.DM(self.gradient_s), theta - ca.DM(self.theta))
        if slack_s is not None:
            value = value - slack_s
        return [("launch_linear", value, -np.inf, self.time_max_s)]

    def value(self, theta) -> float:
        return float(self.time_s + np.dot(self.gradient_s, np.asarray(theta) - self.theta))


def launch_time(
    params: PSFHV, spec: LaunchConstraint, fields=("k_fd",), max_iter: int = 800, tol: float = 1e-8
) -> dict:
    """The minimum launch time [s] of ``spec`` at a fixed design (the launch OCP) and its
    derivative in the design ``fields`` (envelope theorem: the multipliers of the bounds
    that hold the design; none for ``fields=()``).

    Returns ``t_s``, ``gradient_s`` [s per unit of each field], Ipopt's status and
    iterations, the phase durations [s], the rule-based run's time [s] (its warm start) and
    the trajectory: per phase its node times [s from the phase start], states (w_c2, w_e,
    w_c3 [rad/s], N [-]; 4 x nodes) and piecewise-constant controls (tau_e [N m], dN [1/s];
    2 x intervals). Never raises for a design that runs.
    """
    from psfhv_opt.codesign.space import design_values

    start = time.perf_counter()
    fields = tuple(fields)
    ref = design_values(params, fields)
    n_z = len(fields)
    z = ca.MX.sym("z", n_z)
    theta = ca.DM(ref) * z
    block = LaunchBlock(spec, params, fields, theta, n_z, params)
    g = ca.vertcat(*[ca.vec(expr) for _, expr, _, _ in block.rows])
    lbg = np.concatenate(
        [np.broadcast_to(lo, (int(ca.vec(e).numel()),)) for _, e, lo, _ in block.rows]
    )
    ubg = np.concatenate(
        [np.broadcast_to(hi, (int(ca.vec(e).numel()),)) for _, e, _, hi in block.rows]
    )
    solver = ca.nlpsol(
        "launch",
        "ipopt",
        {"x": ca.vertcat(z, block.x), "f": block.total_time, "g": g},
        {
            "print_time": False,
            "error_on_fail": False,
            "expand": True,
            "ipopt": {
                "print_level": 0,
                "sb": "yes",
                "max_iter": max_iter,
                "tol": tol,
                "acceptable_tol": 1e-6,
            },
        },
    )
    ones = np.ones(n_z)
    sol = solver(
        x0=np.concatenate([ones, block.x0]),
        lbx=np.concatenate([ones, block.lbx]),
        ubx=np.concatenate([ones, block.ubx]),
        lbg=lbg,
        ubg=ubg,
    )
    stats = solver.stats()
    x = np.asarray(sol["x"], dtype=float).ravel()
    lam_z = np.asarray(sol["lam_x"], dtype=float).ravel()[:n_z]
    return {
        "t_s": float(sol["f"]),
        "gradient_s": -lam_z / ref if n_z else np.zeros(0),
        "fields": fields,
        "ipopt_status": str(stats.get("return_status", "")),
        "iterations": int(stats.get("iter_count", -1)),
        "phases_s": block.durations(x),
        "trajectory": block.trajectory(x),
        "t_rule_s": block.rule_time_s,
        "solve_s": time.perf_counter() - start,
    }
