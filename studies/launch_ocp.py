"""Study: the minimum-time 0-100 km/h launch as an optimal-control problem (issue 3).

The rule-based acceleration run (``performance.acceleration_run``) is slower from 2-12 %
initial SOC than from 0 %. This study asks whether that is a limit of its greedy policy or
of the physics under the paper's Assumption 5 (the engine starts instantly, and, without a
speed jump, only where f2 = 0, i.e. at N = N_en). It solves, for each initial SOC,

    min  T_fd + T_as + T_eo
    s.t. the Eq. 12 dynamics with the shared losses of ``performance.launch_rates`` in
         the phases flywheel drive (engine off) -> assist (engine started at idle at
         N = N_en) -> engine only (flywheel held once at rest); at SOC 0 engine only;
         0 <= tau_e <= WOT(w_e), |dN| <= dN_max, N_en <= N <= N_max,
         idle <= w_e <= red line, w_c2 >= 0, 0 <= tau <= tyre limit,
         v(0) = 0, v(T) = 100 km/h,

as a direct multiple-shooting NLP (RK4, piecewise-constant controls, free phase durations)
in CasADi + Ipopt, warm-started from the rule-based run. The kinks of |x| in the loss rule
are smoothed (a CasADi namespace with ``abs_epsilon``). Each optimum is then replayed open-loop through
``acceleration_run`` (forward Euler, exact |x|, its energy bookkeeping), which gives the
reported time, the energy closure and the largest traction excess.

Writes ``results/launch_ocp/launch_ocp.csv`` (one row per SOC) and ``launch_ocp.png``.
``--quick`` solves SOC 0 and 0.1 on a coarse grid (the tests run it).

    python studies/launch_ocp.py [--quick] [--socs 0,0.02,0.05,0.1,0.15,0.2] [--out DIR]
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
import pandas as pd

from psfhv_opt import kinematics, performance
from psfhv_opt.backend import casadi_namespace
from psfhv_opt.components import engine as engine_model
from psfhv_opt.params import PSFHV, default_params

#: State order and scales (w_c2, w_e, w_c3 [rad/s], N [-]); control scales (tau_e [N m], dN [1/s]).
STATE_SCALE = np.array([500.0, 500.0, 200.0, 1.0])
CONTROL_SCALE = np.array([200.0, 2.0])


def _phase_functions(params: PSFHV, phase: str, substeps: int, smooth_eps: float):
    """CasADi functions of one phase: RK4 step (x, u, h) -> x+ and tau(x, u) [N m]."""
    import casadi as ca

    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 2)
    h = ca.SX.sym("h")
    smooth = casadi_namespace(abs_epsilon=smooth_eps)

    def rates(state):
        dw2, dwe, dw3, tau = performance.launch_rates(
            params, phase, state[0], state[1], state[2], state[3], u[0], u[1], xp=smooth)
        return ca.vertcat(dw2, dwe, dw3, u[1]), tau

    from psfhv_opt.codesign.launch import rk4

    state = rk4(lambda z: rates(z)[0], x, h, substeps)
    tau = rates(x)[1]
    return (ca.Function(f"step_{phase}", [x, u, h], [state]),
            ca.Function(f"tau_{phase}", [x, u], [tau]))


def _guess(params: PSFHV, run_frame: pd.DataFrame, phase: str, n_intervals: int):
    """Initial guess of one phase from a rule-based run: duration [s], states, controls."""
    rows = run_frame[run_frame["phase"] == phase].copy()
    rows["omega_c3_rad_s"] = rows["speed_mps"] * params.design.k_fd / params.vehicle.wheel_radius_m
    t0 = float(rows["time_s"].iloc[0])
    duration = float(rows["time_s"].iloc[-1] + rows["dt_s"].iloc[-1] - t0)
    t_nodes = t0 + np.linspace(0.0, duration, n_intervals + 1)
    t = rows["time_s"].to_numpy()
    states = np.stack([np.interp(t_nodes, t, rows[c].to_numpy()) for c in
                       ("omega_c2_rad_s", "omega_e_rad_s", "omega_c3_rad_s", "n_ratio")])
    controls = np.stack([np.interp(t_nodes[:-1], t, rows[c].to_numpy())
                         for c in ("torque_e_nm", "dn_per_s")])
    return duration, states, controls


def solve_launch(params: PSFHV, soc_initial: float, *, speed_final_kmh: float = 100.0,
                 intervals_per_s: float = 24.0, min_intervals: int = 6, substeps: int = 2,
                 smooth_eps: float = 0.5, max_iter: int = 800) -> dict:
    """Minimum-time launch from rest to ``speed_final_kmh`` from ``soc_initial`` [-].

    The phase sequence and the warm start come from the rule-based run. Returns the phase
    names, durations [s], node times, states and controls, the total time [s] (NLP), the
    rule-based time [s] and Ipopt's status.
    """
    import casadi as ca

    d, eng = params.design, params.engine
    n_en, _ = kinematics.mode_points(d.k1, d.k2, d.k3)
    tau_trac = performance.traction_torque_c3_nm(params)
    omega_c3_final = speed_final_kmh / 3.6 * d.k_fd / params.vehicle.wheel_radius_m
    rule = performance.acceleration_run(params, soc_initial, speed_final_kmh=speed_final_kmh + 1.0)
    frame = rule.timeseries
    phases = [ph for ph in performance.LAUNCH_PHASES if (frame["phase"] == ph).any()]

    opti = ca.Opti()
    plan, total_time = [], 0
    for i, phase in enumerate(phases):
        duration0 = float((frame["phase"] == phase).sum() * frame["dt_s"].iloc[0])
        n_int = max(min_intervals, int(round(duration0 * intervals_per_s)))
        duration0, x_guess, u_guess = _guess(params, frame, phase, n_int)
        step, tau_of = _phase_functions(params, phase, substeps, smooth_eps)
        xs = opti.variable(4, n_int + 1)
        us = opti.variable(2, n_int)
        period = opti.variable()
        X = ca.diag(STATE_SCALE) @ xs
        U = ca.diag(CONTROL_SCALE) @ us
        h = period / n_int
        opti.subject_to(opti.bounded(0.02, period, 30.0))
        for k in range(n_int):
            opti.subject_to(step(X[:, k], U[:, k], h) == X[:, k + 1])
            tau = tau_of(X[:, k], U[:, k])
            opti.subject_to(opti.bounded(0.0, tau / tau_trac, 1.0))
        tau_end = tau_of(X[:, n_int], U[:, n_int - 1])
        opti.subject_to(opti.bounded(0.0, tau_end / tau_trac, 1.0))
        opti.subject_to(opti.bounded(-d.dn_max_per_s, U[1, :], d.dn_max_per_s))
        opti.subject_to(opti.bounded(n_en, X[3, :], d.n_max))
        opti.subject_to(X[2, :] >= 0)
        if phase == "flywheel_drive":
            opti.subject_to(U[0, :] == 0)
            opti.subject_to(X[1, :] == 0)
            opti.subject_to(X[0, :] >= 0)
        else:
            opti.subject_to(U[0, :] >= 0)
            opti.subject_to(U[0, :] <= engine_model.wot_torque_nm(eng, X[1, :-1],
                                                                  xp=casadi_namespace()))
            opti.subject_to(opti.bounded(eng.omega_idle_rad_s / STATE_SCALE[1], xs[1, :],
                                         eng.omega_max_rad_s / STATE_SCALE[1]))
            if phase == "assist":
                opti.subject_to(X[0, :] >= 0)
            else:
                opti.subject_to(X[0, :] == 0)
        # linkage to the previous phase, or the start at rest
        if i == 0:
            w2_0 = float(x_guess[0, 0])
            opti.subject_to(X[:, 0] == ca.DM([w2_0, x_guess[1, 0], 0.0, x_guess[3, 0]]))
        else:
            prev = plan[-1]["X"]
            opti.subject_to(X[0, 0] == prev[0, -1])
            opti.subject_to(X[2, 0] == prev[2, -1])
            opti.subject_to(X[3, 0] == prev[3, -1])
            if phase == "assist":
                # Assumption 5 at f2 = 0: the engine starts instantly at idle, at N = N_en
                opti.subject_to(prev[3, -1] == n_en)
                opti.subject_to(X[1, 0] == eng.omega_idle_rad_s)
            else:
                opti.subject_to(X[1, 0] == prev[1, -1])
                opti.subject_to(prev[0, -1] == 0)  # the flywheel is held only once at rest
        opti.set_initial(xs, x_guess / STATE_SCALE[:, None])
        opti.set_initial(us, u_guess / CONTROL_SCALE[:, None])
        opti.set_initial(period, duration0)
        plan.append({"phase": phase, "X": X, "U": U, "T": period, "n": n_int})
        total_time = total_time + period
    opti.subject_to(plan[-1]["X"][2, -1] == omega_c3_final)
    opti.minimize(total_time)
    opti.solver("ipopt", {"print_time": False, "expand": True},
                {"print_level": 0, "max_iter": max_iter, "tol": 1e-8,
                 "acceptable_tol": 1e-6, "sb": "yes"})
    start = time.perf_counter()
    try:
        sol = opti.solve()
        status = "ok"
        value = sol.value
    except RuntimeError:
        status = "failed"
        value = opti.debug.value
    solve_s = time.perf_counter() - start
    stats = opti.stats()
    out_phases = []
    for item in plan:
        duration = float(value(item["T"]))
        out_phases.append({
            "phase": item["phase"], "duration_s": duration,
            "t_nodes_s": np.linspace(0.0, duration, item["n"] + 1),
            "states": np.asarray(value(item["X"])).reshape(4, -1),
            "controls": np.asarray(value(item["U"])).reshape(2, -1)})
    return {"soc_initial": soc_initial, "phases": out_phases,
            "t_ocp_s": sum(ph["duration_s"] for ph in out_phases),
            "t_rule_s": rule.summary["t_0_100_s"] if speed_final_kmh == 100.0
            else performance.crossing_time_s(frame["time_s"], frame["speed_kmh"], speed_final_kmh),
            "status": status, "ipopt_status": stats.get("return_status", ""),
            "iterations": int(stats.get("iter_count", -1)), "solve_s": solve_s}


def replay(params: PSFHV, solution: dict, *, speed_final_kmh: float = 100.0, dt_s: float = 0.01):
    """Replay the OCP controls open-loop in :func:`performance.acceleration_run`.

    Each phase's piecewise-constant controls are indexed by the time since the phase
    started in the replay (its switches follow the replayed state, not the OCP's clock);
    past the end of a phase its last control holds.
    """
    by_phase = {ph["phase"]: ph for ph in solution["phases"]}

    def controls(phase, time_in_phase_s, _state):
        ph = by_phase.get(phase)
        if ph is None:  # a phase the OCP did not plan (should not happen): full throttle, hold N
            return math.inf, 0.0
        t_nodes = ph["t_nodes_s"]
        k = int(np.clip(np.searchsorted(t_nodes, time_in_phase_s, side="right") - 1, 0,
                        ph["controls"].shape[1] - 1))
        return float(ph["controls"][0, k]), float(ph["controls"][1, k])

    return performance.acceleration_run(params, solution["soc_initial"],
                                        speed_final_kmh=speed_final_kmh, dt_s=dt_s,
                                        controls=controls)


def study(params: PSFHV, socs, **options) -> tuple[pd.DataFrame, dict]:
    """Solve and replay the OCP for each SOC; returns (table, solutions)."""
    tau_trac = performance.traction_torque_c3_nm(params)
    force_max_n = performance.Traction().force_max_n(params)
    rows, solutions = [], {}
    for soc in socs:
        solution = solve_launch(params, soc, **options)
        run = replay(params, solution)
        frame, summary = run.timeseries, run.summary
        phases = {ph["phase"]: ph["duration_s"] for ph in solution["phases"]}
        rows.append({
            "soc_initial": soc, "t_0_100_rule_s": solution["t_rule_s"],
            "t_0_100_ocp_s": solution["t_ocp_s"], "t_0_100_ocp_replay_s": summary["t_0_100_s"],
            "t_flywheel_drive_s": phases.get("flywheel_drive", 0.0),
            "t_assist_s": phases.get("assist", 0.0),
            "speed_engine_start_kmh": summary["speed_flywheel_drive_end_kmh"],
            "traction_excess_max": float((frame["tau_nm"] / tau_trac).max() - 1.0),
            # speed the replay gains from exceeding the tyre limit between OCP nodes
            "traction_excess_speed_kmh": float(np.sum(np.clip(
                frame["force_wheel_n"] - force_max_n, 0.0, None) * frame["dt_s"])
                / params.vehicle.mass_kg * 3.6),
            "energy_residual_rel": summary["energy_residual_rel"],
            "replay_status": summary["status"], "ocp_status": solution["status"],
            "ipopt_status": solution["ipopt_status"], "iterations": solution["iterations"],
            "solve_s": solution["solve_s"]})
        solutions[soc] = (solution, run)
    return pd.DataFrame(rows), solutions


def plot(solutions: dict, path) -> Path:
    """Speed, engine speed and CVT ratio of the optimal launches (replayed)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for i, (soc, (_, run)) in enumerate(solutions.items()):
        frame = run.timeseries
        for ax, column in zip(axes, ("speed_kmh", "speed_e_rpm", "n_ratio")):
            ax.plot(frame["time_s"], frame[column], color=f"C{i}", label=f"SOC {soc:.0%}")
    for ax, label in zip(axes, ("vehicle speed [km/h]", "engine speed [rpm]", "CVT ratio N [-]")):
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[0].set_title("Minimum-time launch (OCP, replayed)")
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="SOC 0 and 0.1, coarse grid (tests)")
    parser.add_argument("--socs", default="0,0.02,0.05,0.1,0.15,0.2", help="comma-separated SOCs")
    parser.add_argument("--out", default="results/launch_ocp", help="output directory")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    params = default_params()
    if args.quick:
        socs, options = (0.0, 0.1), {"intervals_per_s": 8.0, "min_intervals": 8, "substeps": 1}
    else:
        socs, options = tuple(float(s) for s in args.socs.split(",")), {}
    table, solutions = study(params, socs, **options)
    table.to_csv(out / "launch_ocp.csv", index=False)
    plot(solutions, out / "launch_ocp.png")
    with pd.option_context("display.width", 200, "display.max_columns", 30):
        print(table.to_string(index=False, float_format=lambda x: f"{x:.4g}"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
