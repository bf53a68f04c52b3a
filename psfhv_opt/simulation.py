"""Forward re-simulation of a decision sequence through the shared powertrain model.

Every strategy (ECMS, DP, NLP) ends here: its decisions (engine on/off, CVT ratio,
regeneration share per step) are replayed from the initial SOC with
:func:`psfhv_opt.powertrain.evaluate`, and the Result reports the fuel actually used.
"""

from __future__ import annotations

import time

import numpy as np
import pandas as pd

from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import PSFHV, RPM_TO_RAD_S
from psfhv_opt import powertrain as pt
from psfhv_opt.components import engine as engine_model
from psfhv_opt.result import Result, summarize

__all__ = ["simulate", "infeasibility_reason", "timeseries_frame", "SOC_TOL", "SHIFT_TOL",
           "TRAJECTORY_TOL"]

SOC_TOL = 1e-9
SHIFT_TOL = 1e-9
TRAJECTORY_TOL = 1e-9  # simulate(soc_trajectory=...): largest accepted SOC mismatch [-]


def infeasibility_reason(params: PSFHV, out: dict, index=()) -> str:
    """Why one evaluated candidate (``out`` from powertrain.evaluate*) is infeasible."""
    get = lambda key: float(np.asarray(out[key])[index])  # noqa: E731
    design, eng = params.design, params.engine
    n_ratio = get("n_ratio")
    if not bool(np.asarray(out["engine_on"])[index]):
        if not np.isfinite(n_ratio) or get("omega_c2_rad_s") <= 0:
            return "engine off with the flywheel at rest while the car moves"
        return (f"engine off needs N = {n_ratio:.3f}, outside [{design.n_min}, {design.n_max}] "
                "(flywheel too slow for this car speed)")
    if not design.n_min - 1e-12 <= n_ratio <= design.n_max + 1e-12:
        return f"N = {n_ratio:.3f} outside [{design.n_min}, {design.n_max}]"
    omega_e = get("omega_e_rad_s")
    rpm = omega_e / RPM_TO_RAD_S
    if not np.isfinite(omega_e) or omega_e < eng.omega_idle_rad_s:
        return f"engine speed {rpm:.0f} rpm below idle {eng.speed_idle_rpm:.0f} rpm at N = {n_ratio:.3f}"
    if omega_e > eng.omega_max_rad_s:
        return f"engine speed {rpm:.0f} rpm above {eng.speed_max_rpm:.0f} rpm at N = {n_ratio:.3f}"
    torque = get("torque_e_nm")
    wot = float(engine_model.wot_torque_nm(eng, omega_e))
    if torque > wot:
        return (f"engine torque {torque:.1f} N m exceeds WOT {wot:.1f} N m at {rpm:.0f} rpm "
                f"(N = {n_ratio:.3f})")
    motoring = float(engine_model.motoring_torque_nm(eng, omega_e))
    if torque < motoring:
        return f"engine torque {torque:.1f} N m below motoring {motoring:.1f} N m at {rpm:.0f} rpm"
    return "feasible"


def timeseries_frame(params: PSFHV, cycle: DriveCycle, demand: pt.StepDemand,
                     records: dict, soc: np.ndarray) -> pd.DataFrame:
    """Assemble the per-step DataFrame (units in column names)."""
    n = demand.n_steps
    frame = pd.DataFrame({
        "time_s": cycle.time_s[:n],
        "dt_s": demand.dt_s,
        "speed_mps": demand.speed_mps,
        "speed_kmh": demand.speed_mps * 3.6,
        "accel_mps2": demand.accel_mps2,
        "soc": soc[:n],
        "soc_end": soc[1:n + 1],
    })
    for key, values in records.items():
        frame[key] = values
    frame["soc_pct"] = 100.0 * frame["soc"]
    frame["omega_fw_rad_s"] = frame["omega_c2_rad_s"] * params.design.k_fw
    frame["speed_fw_rpm"] = frame["omega_fw_rad_s"] / RPM_TO_RAD_S
    frame["speed_e_rpm"] = frame["omega_e_rad_s"] / RPM_TO_RAD_S
    for name in ("pwr_inertia_w", "pwr_rolling_w", "pwr_aero_w", "pwr_grade_w"):
        frame[name] = getattr(demand, name)
    frame["mode"] = pt.classify_mode(frame["speed_mps"], frame["engine_on"], frame["pwr_c3_w"],
                                     frame["pwr_fw_w"])
    frame["mode_name"] = [pt.Mode(m).name.lower() for m in frame["mode"]]
    return frame


def _replay_along(params: PSFHV, cycle: DriveCycle, demand: pt.StepDemand, soc_initial: float,
                  on, ratio, regen, soc_trajectory: np.ndarray):
    """Vectorised replay at a given SOC trajectory: (frame, final SOC), or None if the
    trajectory is not reproduced or a step is not admissible (the caller then loops)."""
    n = demand.n_steps
    if soc_trajectory.shape != (n + 1,) or not np.all(np.isfinite(soc_trajectory)):
        return None
    out = pt.evaluate(params, demand, soc_trajectory[:-1], on, ratio, regen)
    out = {key: np.broadcast_to(value, (n,)).copy() for key, value in out.items()}
    soc = np.empty(n + 1)
    soc[0] = soc_initial
    soc[1:] = soc_initial + np.cumsum(out["soc_rate_per_s"] * demand.dt_s)
    if np.max(np.abs(soc - soc_trajectory)) > TRAJECTORY_TOL:
        return None
    if not np.all(out["feasible"]):
        return None
    shift = np.abs(np.diff(out["n_ratio"]))
    if np.any(shift > params.design.dn_max_per_s * demand.dt_s[1:] + SHIFT_TOL):
        return None
    if np.any(soc < -SOC_TOL) or np.any(soc > 1.0 + SOC_TOL):
        return None
    return timeseries_frame(params, cycle, demand, out, soc), float(soc[-1])


def simulate(params: PSFHV, cycle: DriveCycle, soc_initial: float, engine_on, n_ratio,
             regen_fraction=1.0, *, strategy: str = "replay", wall_s: float | None = None,
             extra: dict | None = None, soc_final_target: float | None = None,
             soc_trajectory=None) -> Result:
    """Replay per-step decisions from ``soc_initial`` [-] and return a Result.

    ``engine_on``, ``n_ratio`` [-] (ignored where the engine is off) and ``regen_fraction``
    [-] are arrays with one entry per step (or scalars). The run stops at the first step
    where a decision is infeasible (limits, shift rate, SOC range); the Result then has
    status ``infeasible`` and the message says where and why.

    ``soc_trajectory`` (optional, n_steps + 1 values [-]) is the SOC the caller expects
    at each step start. All steps are then evaluated in one vectorised call at those SOCs;
    the replay is accepted if integrating the rates found reproduces the trajectory within
    ``TRAJECTORY_TOL`` and every step is admissible, and otherwise falls back to the
    step-by-step replay. Either way the Result is the same to that tolerance.
    """
    start = time.perf_counter()
    if not 0.0 <= soc_initial <= 1.0:
        raise ValueError(f"soc_initial = {soc_initial!r}: allowed range is [0, 1]")
    demand = pt.cycle_demand(params, cycle)
    n = demand.n_steps
    on = np.broadcast_to(np.asarray(engine_on, dtype=bool), (n,))
    ratio = np.broadcast_to(np.asarray(n_ratio, dtype=float), (n,))
    regen = np.broadcast_to(np.asarray(regen_fraction, dtype=float), (n,))
    if soc_trajectory is not None:
        fast = _replay_along(params, cycle, demand, soc_initial, on, ratio, regen,
                             np.asarray(soc_trajectory, dtype=float))
        if fast is not None:
            frame, soc_end = fast
            if soc_final_target is not None:
                extra = {**(extra or {}), "soc_final_error": float(soc_end - soc_final_target)}
            elapsed = time.perf_counter() - start if wall_s is None else wall_s
            summary = summarize(params, frame, cycle=cycle.name, strategy=strategy,
                                status="ok", message="", wall_s=elapsed, extra=extra)
            return Result(frame, summary)
    soc = np.empty(n + 1)
    soc[0] = soc_initial
    records: dict[str, list] = {}
    status, message = "ok", ""
    previous_n = np.nan
    dn_max = params.design.dn_max_per_s
    for k in range(n):
        out = pt.evaluate(params, demand.at(k), soc[k], on[k], ratio[k], regen[k])
        for key, value in out.items():
            records.setdefault(key, []).append(value.item())
        soc[k + 1] = soc[k] + float(out["soc_rate_per_s"]) * demand.dt_s[k]
        where = f"step {k} (t = {cycle.time_s[k]:g} s, v = {demand.speed_mps[k] * 3.6:.1f} km/h)"
        problem = ""
        if not bool(out["feasible"]):
            problem = infeasibility_reason(params, out)
        elif np.isfinite(previous_n) and abs(float(out["n_ratio"]) - previous_n) > \
                dn_max * demand.dt_s[k] + SHIFT_TOL:
            problem = (f"shift from N = {previous_n:.3f} to {float(out['n_ratio']):.3f} exceeds "
                       f"{dn_max} 1/s x {demand.dt_s[k]:g} s")
        elif soc[k + 1] < -SOC_TOL or soc[k + 1] > 1.0 + SOC_TOL:
            problem = f"flywheel SOC would reach {soc[k + 1]:.4f}, outside [0, 1]"
        if problem:
            status, message = "infeasible", f"{where}: {problem}"
            n = k + 1
            break
        previous_n = float(out["n_ratio"])
    cut = pt.StepDemand(**{name: np.asarray(getattr(demand, name))[:n]
                           for name in demand.__dataclass_fields__})
    frame = timeseries_frame(params, cycle, cut, {k: np.asarray(v) for k, v in records.items()},
                             soc[:n + 1])
    if status == "ok" and soc_final_target is not None:
        extra = {**(extra or {}), "soc_final_error": float(soc[n] - soc_final_target)}
    elapsed = time.perf_counter() - start if wall_s is None else wall_s
    summary = summarize(params, frame, cycle=cycle.name, strategy=strategy, status=status,
                        message=message, wall_s=elapsed, extra=extra)
    return Result(frame, summary)
