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
in CasADi + Ipopt, warm-started from the rule-based run: the launch OCP of
:mod:`psfhv_opt.codesign.launch`, the one the co-design bounds its 0-100 km/h time with.
The kinks of |x| in the loss rule are smoothed (a CasADi namespace with
``abs_epsilon``). Each optimum is then replayed open-loop through ``acceleration_run``
(forward Euler, exact |x|, its energy bookkeeping), which gives the reported time, the
energy closure and the largest traction excess.

Writes ``results/launch_ocp/launch_ocp.csv`` (one row per SOC) and ``launch_ocp.png``.
``--quick`` solves SOC 0 and 0.1 on a coarse grid (the tests run it).

    python studies/launch_ocp.py [--quick] [--socs 0,0.02,0.05,0.1,0.15,0.2] [--out DIR]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pandas as pd

from psfhv_opt import performance
from psfhv_opt.codesign.launch import LaunchConstraint, launch_time
from psfhv_opt.params import PSFHV, default_params
from psfhv_opt.strategies.nlp.ipopt import IPOPT_STATUS_OK


def solve_launch(
    params: PSFHV,
    soc_initial: float,
    *,
    speed_final_kmh: float = 100.0,
    intervals_per_s: float = 24.0,
    min_intervals: int = 6,
    substeps: int = 2,
    smooth_eps: float = 0.5,
    max_iter: int = 800,
) -> dict:
    """Minimum-time launch from rest to ``speed_final_kmh`` from ``soc_initial`` [-]: the
    project's launch OCP (:func:`psfhv_opt.codesign.launch.launch_time`) at this design.

    The phase sequence and the warm start come from the rule-based run. Returns the phase
    names, durations [s], node times, states and controls, the total time [s] (NLP), the
    rule-based time [s] and Ipopt's status.
    """
    spec = LaunchConstraint(
        soc_initial=soc_initial,
        speed_final_kmh=speed_final_kmh,
        intervals_per_s=intervals_per_s,
        min_intervals=min_intervals,
        substeps=substeps,
        smooth_eps=smooth_eps,
    )
    out = launch_time(params, spec, fields=(), max_iter=max_iter)
    ok = out["ipopt_status"] in IPOPT_STATUS_OK
    return {
        "soc_initial": soc_initial,
        "phases": out["trajectory"],
        "t_ocp_s": out["t_s"],
        "t_rule_s": out["t_rule_s"],
        "status": "ok" if ok else "failed",
        "ipopt_status": out["ipopt_status"],
        "iterations": out["iterations"],
        "solve_s": out["solve_s"],
    }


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
        k = int(
            np.clip(
                np.searchsorted(t_nodes, time_in_phase_s, side="right") - 1,
                0,
                ph["controls"].shape[1] - 1,
            )
        )
        return float(ph["controls"][0, k]), float(ph["controls"][1, k])

    return performance.acceleration_run(
        params,
        solution["soc_initial"],
        speed_final_kmh=speed_final_kmh,
        dt_s=dt_s,
        controls=controls,
    )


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
        rows.append(
            {
                "soc_initial": soc,
                "t_0_100_rule_s": solution["t_rule_s"],
                "t_0_100_ocp_s": solution["t_ocp_s"],
                "t_0_100_ocp_replay_s": summary["t_0_100_s"],
                "t_flywheel_drive_s": phases.get("flywheel_drive", 0.0),
                "t_assist_s": phases.get("assist", 0.0),
                "speed_engine_start_kmh": summary["speed_flywheel_drive_end_kmh"],
                "traction_excess_max": float((frame["tau_nm"] / tau_trac).max() - 1.0),
                # speed the replay gains from exceeding the tyre limit between OCP nodes
                "traction_excess_speed_kmh": float(
                    np.sum(np.clip(frame["force_wheel_n"] - force_max_n, 0.0, None) * frame["dt_s"])
                    / params.vehicle.mass_kg
                    * 3.6
                ),
                "energy_residual_rel": summary["energy_residual_rel"],
                "replay_status": summary["status"],
                "ocp_status": solution["status"],
                "ipopt_status": solution["ipopt_status"],
                "iterations": solution["iterations"],
                "solve_s": solution["solve_s"],
            }
        )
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
