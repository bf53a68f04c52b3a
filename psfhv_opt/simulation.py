"""Forward re-simulation of a decision sequence through the shared powertrain model.

Every strategy (ECMS, DP, NLP) ends here: its decisions (engine on/off, CVT ratio,
regeneration share, flywheel held, per step) are replayed from the initial SOC with
:func:`psfhv_opt.powertrain.evaluate`, and the Result reports the fuel actually used.

* :func:`replay_steps` is the one step loop (the reference every faster replay falls
  back to);
* :func:`replay` replays the decisions into the per-step frame (a :class:`Replay`),
  vectorised at a given SOC trajectory when the caller has one, else by the step loop;
  a strategy then builds its Result once (:meth:`Replay.result`);
* :func:`simulate` is the two in one, for decisions from anywhere;
* :func:`replay_soc` gives only the SOC of fixed decisions, by vectorised Newton
  iterations over the whole tail (ECMS's regeneration trim replays many trial cuts).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import pandas as pd

from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import PSFHV, RPM_TO_RAD_S
from psfhv_opt import kinematics
from psfhv_opt import powertrain as pt
from psfhv_opt.components import engine as engine_model
from psfhv_opt.kernels.ecms import SHIFT_TOL, SOC_TOL  # the admissibility rule's tolerances
from psfhv_opt.result import Result, Status, summarize

__all__ = [
    "simulate",
    "replay",
    "Replay",
    "replay_steps",
    "StepReplay",
    "replay_soc",
    "infeasibility_reason",
    "timeseries_frame",
    "SOC_TOL",
    "SHIFT_TOL",
    "TRAJECTORY_TOL",
]

_ABSURD_RPM = 1e6  # an engine "speed" beyond this is a division by N - N_en ~ 0, not a speed
TRAJECTORY_TOL = 1e-9  # simulate(soc_trajectory=...): largest accepted SOC mismatch [-]
_REPLAY_NEWTON_MAX = 12  # Newton iterations of replay_soc before the step loop decides
_REPLAY_NEWTON_TOL = 1e-12  # SOC agreement [-] at which replay_soc's trajectory is accepted
_REPLAY_FD_SOC = 1e-6  # finite-difference step in SOC [-] for replay_soc's slope


def infeasibility_reason(params: PSFHV, out: dict, index=(), soc=0.0, dt_s=1.0) -> str:
    """Why one evaluated candidate (``out`` from powertrain.evaluate*) is infeasible; a held
    candidate needs the SOC [-] it was entered from and the step [s] (scalars or arrays
    indexed like ``out``)."""
    get = lambda key: float(np.asarray(out[key])[index])  # noqa: E731
    design, eng = params.design, params.engine
    n_ratio = get("n_ratio")
    if not bool(np.asarray(out["engine_on"])[index]):
        if not np.isfinite(n_ratio) or get("omega_c2_rad_s") <= 0:
            return "engine off with the flywheel at rest while the car moves"
        return (
            f"engine off needs N = {n_ratio:.3f}, outside [{design.n_min}, {design.n_max}] "
            "(flywheel too slow for this car speed)"
        )
    if not design.n_min - 1e-12 <= n_ratio <= design.n_max + 1e-12:
        return f"N = {n_ratio:.3f} outside [{design.n_min}, {design.n_max}]"
    omega_e = get("omega_e_rad_s")
    rpm = omega_e / RPM_TO_RAD_S
    n_en, _ = kinematics.mode_points(design.k1, design.k2, design.k3)
    if not np.isfinite(omega_e) or abs(rpm) > _ABSURD_RPM:
        # near N_en the engine speed goes as 1/(N - N_en): no engine speed at all there
        where = (
            f"N = {n_ratio:.3f}, the engine-neutral point N_en = k3/k2 = {n_en:.3f}"
            if abs(n_ratio - n_en) < 1e-6
            else f"N = {n_ratio:.3f}"
        )
        return f"no finite engine speed at {where} (the engine cannot run at this ratio)"
    if omega_e < eng.omega_idle_rad_s:
        return (
            f"engine speed {rpm:.0f} rpm below idle {eng.speed_idle_rpm:.0f} rpm "
            f"at N = {n_ratio:.3f}"
        )
    if omega_e > eng.omega_max_rad_s:
        return f"engine speed {rpm:.0f} rpm above {eng.speed_max_rpm:.0f} rpm at N = {n_ratio:.3f}"
    torque = get("torque_e_nm")
    wot = float(engine_model.wot_torque_nm(eng, omega_e))
    if torque > wot:
        return (
            f"engine torque {torque:.1f} N m exceeds WOT {wot:.1f} N m at {rpm:.0f} rpm "
            f"(N = {n_ratio:.3f})"
        )
    motoring = float(engine_model.motoring_torque_nm(eng, omega_e))
    if torque < motoring:
        return f"engine torque {torque:.1f} N m below motoring {motoring:.1f} N m at {rpm:.0f} rpm"
    shape = np.shape(out["feasible"])
    at = lambda x: float(np.broadcast_to(np.asarray(x, dtype=float), shape)[index])  # noqa: E731
    if bool(np.broadcast_to(out.get("flywheel_held", False), shape)[index]) and not bool(
        pt.flywheel_brake_ok(params, at(soc), at(dt_s))
    ):
        fw = params.flywheel
        return (
            "the flywheel brake cannot stop the flywheel from "
            + f"{at(soc) * fw.energy_max_j / 1e3:.1f} kJ within {at(dt_s):g} s "
            + f"(limits {fw.brake_energy_max_j / 1e3:g} kJ, {fw.brake_power_max_w / 1e3:g} kW)"
        )
    return "feasible"


def timeseries_frame(
    params: PSFHV, cycle: DriveCycle, demand: pt.StepDemand, records: dict, soc: np.ndarray
) -> pd.DataFrame:
    """Assemble the per-step DataFrame (units in column names)."""
    n = demand.n_steps
    frame = pd.DataFrame(
        {
            "time_s": cycle.time_s[:n],
            "dt_s": demand.dt_s,
            "speed_mps": demand.speed_mps,
            "speed_kmh": demand.speed_mps * 3.6,
            "accel_mps2": demand.accel_mps2,
            "soc": soc[:n],
            "soc_end": soc[1 : n + 1],
        }
    )
    for key, values in records.items():
        frame[key] = values
    frame["soc_pct"] = 100.0 * frame["soc"]
    frame["omega_fw_rad_s"] = frame["omega_c2_rad_s"] * params.design.k_fw
    frame["speed_fw_rpm"] = frame["omega_fw_rad_s"] / RPM_TO_RAD_S
    frame["speed_e_rpm"] = frame["omega_e_rad_s"] / RPM_TO_RAD_S
    for name in ("pwr_inertia_w", "pwr_rolling_w", "pwr_aero_w", "pwr_grade_w"):
        frame[name] = getattr(demand, name)
    frame["mode"] = pt.classify_mode(
        frame["speed_mps"],
        frame["engine_on"],
        frame["pwr_c3_w"],
        frame["pwr_fw_w"],
        omega_c2_rad_s=frame["omega_c2_rad_s"],
    )
    frame["mode_name"] = [pt.Mode(m).name.lower() for m in frame["mode"]]
    return frame


def _replay_along(
    params: PSFHV,
    cycle: DriveCycle,
    demand: pt.StepDemand,
    soc_initial: float,
    on,
    ratio,
    regen,
    held,
    soc_trajectory: np.ndarray,
):
    """Vectorised replay at a given SOC trajectory: (frame, final SOC), or None if the
    trajectory is not reproduced or a step is not admissible (the caller then loops)."""
    n = demand.n_steps
    if soc_trajectory.shape != (n + 1,) or not np.all(np.isfinite(soc_trajectory)):
        return None
    out = pt.evaluate(params, demand, soc_trajectory[:-1], on, ratio, regen, held)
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


@dataclass
class StepReplay:
    """Fixed decisions replayed step by step, up to the first inadmissible step."""

    soc: np.ndarray  # SOC [-] at each replayed step's start, and after the last one
    records: dict  # key of powertrain.evaluate -> list of per-step values (if recorded)
    stopped_at: int = -1  # the first inadmissible step, or -1
    problem: str = ""  # why it is inadmissible
    kind: str = ""  # "infeasible" (the model), "shift" (the shift limit) or "soc" (SOC range)


def replay_steps(
    params: PSFHV,
    demand: pt.StepDemand,
    soc_start: float,
    engine_on,
    n_ratio,
    regen,
    *,
    start: int = 0,
    check_shift: bool = True,
    record: bool = True,
    held=None,
) -> StepReplay:
    """The step loop: decisions (arrays over all steps of ``demand``; ``held``, the
    flywheel held, default none) replayed through :func:`powertrain.evaluate` from step
    ``start`` at SOC ``soc_start`` [-].

    Stops after the first step whose decision is infeasible, exceeds the shift limit
    (``check_shift``) or ends outside SOC [0, 1]; that step's SOC end stays in ``soc``.
    ``record`` keeps every evaluated quantity per step.
    """
    n = demand.n_steps
    soc = np.empty(n - start + 1)
    soc[0] = soc_start
    records: dict[str, list] = {}
    previous_n = np.nan
    dn_max = params.design.dn_max_per_s
    held = (
        np.zeros(n, dtype=bool) if held is None else np.broadcast_to(np.asarray(held, bool), (n,))
    )
    for i, k in enumerate(range(start, n)):
        out = pt.evaluate(params, demand.at(k), soc[i], engine_on[k], n_ratio[k], regen[k], held[k])
        if record:
            for key, value in out.items():
                records.setdefault(key, []).append(value.item())
        soc[i + 1] = soc[i] + float(out["soc_rate_per_s"]) * demand.dt_s[k]
        problem, kind = "", ""
        if not bool(out["feasible"]):
            problem = infeasibility_reason(params, out, soc=soc[i], dt_s=demand.dt_s[k])
            kind = "infeasible"
        elif (
            check_shift
            and np.isfinite(previous_n)
            and abs(float(out["n_ratio"]) - previous_n) > dn_max * demand.dt_s[k] + SHIFT_TOL
        ):
            problem, kind = (
                (
                    f"shift from N = {previous_n:.3f} to {float(out['n_ratio']):.3f} "
                    f"exceeds {dn_max} 1/s x {demand.dt_s[k]:g} s"
                ),
                "shift",
            )
        elif soc[i + 1] < -SOC_TOL or soc[i + 1] > 1.0 + SOC_TOL:
            problem, kind = f"flywheel SOC would reach {soc[i + 1]:.4f}, outside [0, 1]", "soc"
        if problem:
            return StepReplay(soc[: i + 2], records, stopped_at=k, problem=problem, kind=kind)
        previous_n = float(out["n_ratio"])
    return StepReplay(soc, records)


def _decision_rates(params: PSFHV, demand: pt.StepDemand, soc, engine_on, n_ratio, regen, held):
    """SOC rate [1/s] and feasibility of fixed decisions at SOC [-] (arrays over steps):
    :func:`powertrain.decision_rates` (the values of :func:`powertrain.evaluate`)."""
    return pt.decision_rates(
        params,
        demand.omega_c3_rad_s,
        demand.torque_c3_nm,
        demand.dt_s,
        soc,
        engine_on,
        n_ratio,
        regen,
        held,
    )


def _linearised_trajectory(
    x: np.ndarray, at: np.ndarray, value: np.ndarray, slope: np.ndarray, dt_s: np.ndarray
) -> np.ndarray:
    """x[k+1] = x[k] + (value + slope (x[k] - at)) dt along the steps, from x[0].

    Once the SOC leaves [0, 1] (or the rates are not finite: an infeasible decision) the
    steps beyond lie past the first inadmissible one, whose SOC is all the replay needs;
    they hold the last value, so that the linearisation, whose slope grows as
    1/sqrt(SOC) near an empty flywheel, never overflows.
    """
    moved = x.copy()
    for k in range(dt_s.size):
        step = value[k] + slope[k] * (moved[k] - at[k])
        nxt = moved[k] + step * dt_s[k] if np.isfinite(step) else math.nan
        if not -SOC_TOL <= nxt <= 1.0 + SOC_TOL:
            moved[k + 1 :] = nxt if math.isfinite(nxt) else moved[k]
            break
        moved[k + 1] = nxt
    return moved


def replay_soc(
    params: PSFHV,
    demand: pt.StepDemand,
    start: int,
    soc_start: float,
    engine_on,
    n_ratio,
    regen,
    guess=None,
    held=None,
) -> tuple[np.ndarray, bool]:
    """SOC [-] at steps start..n for fixed decisions (arrays over all steps), replayed
    from ``soc_start`` [-]; and whether every step was admissible (feasible, SOC in
    [0, 1]; the shift limit is not checked). If not, the SOC up to the first inadmissible
    step: its start if the model says infeasible, its end if that leaves [0, 1].

    Solves x[k+1] = x[k] + rate_k(x[k]) dt_k for the whole tail at once by Newton
    iterations from ``guess`` (default: constant): each evaluates the tail's decisions
    along the current trajectory (and 1e-6 above it, for the slope) in one vectorised
    call, then integrates the linearised rates. The recursion is causal, so the
    trajectory converges up to the first step that is inadmissible on it; it is accepted
    when the exact rates at it reproduce it to 1e-12. Otherwise :func:`replay_steps`
    decides.
    """
    steps = np.arange(start, demand.n_steps)
    if not -SOC_TOL <= soc_start <= 1.0 + SOC_TOL:
        return np.array([soc_start]), False
    if steps.size == 0:
        return np.array([soc_start]), True
    tail = demand.at(steps)
    twice = tail.at(np.concatenate([np.arange(steps.size)] * 2))
    dt_s = np.asarray(tail.dt_s, dtype=float)
    held = (
        np.zeros(demand.n_steps, dtype=bool)
        if held is None
        else np.broadcast_to(np.asarray(held, dtype=bool), (demand.n_steps,))
    )
    decisions = (
        np.asarray(engine_on, dtype=bool)[steps],
        np.asarray(n_ratio)[steps],
        np.asarray(regen)[steps],
        held[steps],
    )
    doubled = tuple(np.tile(d, 2) for d in decisions)
    x = (
        np.full(steps.size + 1, soc_start)
        if guess is None
        else np.array(guess, dtype=float, copy=True)
    )
    x[0] = soc_start
    for _ in range(_REPLAY_NEWTON_MAX):
        at = np.clip(x[:-1], 0.0, 1.0)
        step = np.where(at + _REPLAY_FD_SOC <= 1.0, _REPLAY_FD_SOC, -_REPLAY_FD_SOC)
        rate, _ = _decision_rates(params, twice, np.concatenate([at, at + step]), *doubled)
        value, slope = rate[: steps.size], (rate[steps.size :] - rate[: steps.size]) / step
        moved = _linearised_trajectory(x, at, value, slope, dt_s)
        change = float(np.max(np.abs(moved - x)))
        x = moved
        if change <= _REPLAY_NEWTON_TOL:
            rate, feasible = _decision_rates(params, tail, np.clip(x[:-1], 0.0, 1.0), *decisions)
            ok = feasible & (x[:-1] >= -SOC_TOL) & (x[:-1] <= 1.0 + SOC_TOL)
            bad = np.flatnonzero(~ok)
            last = int(bad[0]) if bad.size else steps.size
            residual = x[1 : last + 1] - x[:last] - rate[:last] * dt_s[:last]
            if residual.size == 0 or float(np.max(np.abs(residual))) <= _REPLAY_NEWTON_TOL:
                if bad.size:
                    return x[: last + 1], False
                return x, bool(-SOC_TOL <= x[-1] <= 1.0 + SOC_TOL)
            break
    loop = replay_steps(
        params,
        demand,
        soc_start,
        engine_on,
        n_ratio,
        regen,
        start=start,
        check_shift=False,
        record=False,
        held=held,
    )
    if loop.stopped_at < 0:
        return loop.soc, True
    # The loop keeps the SOC end of the step it stopped at; a step the model rejects
    # reports only its start.
    return (loop.soc if loop.kind == "soc" else loop.soc[:-1]), False


@dataclass(frozen=True)
class Replay:
    """Decisions replayed through the model: the per-step ``frame`` (up to the first
    inadmissible step) and how the replay ended (``status`` ``ok`` or ``infeasible``, and
    where and why in ``message``)."""

    params: PSFHV
    cycle: DriveCycle
    frame: pd.DataFrame
    status: Status
    message: str
    start_s: float  # time.perf_counter() when the replay started [s]

    @property
    def ok(self) -> bool:
        return self.status is Status.OK

    @property
    def soc_final(self) -> float:
        """The last SOC reached [-]."""
        return float(self.frame["soc_end"].iloc[-1]) if len(self.frame) else math.nan

    def result(
        self,
        *,
        strategy: str,
        status: Status | None = None,
        message: str | None = None,
        wall_s: float | None = None,
        started_s: float | None = None,
        **summary,
    ) -> Result:
        """The Result, its summary built once (:func:`psfhv_opt.result.summarize`, which
        takes the other keywords): the replay's status and message unless the strategy
        gives its own verdict. ``wall_s`` [s] is the time from ``started_s`` (default:
        the replay's start) to the end of the summary, unless given.
        ``soc_final_target`` [-] adds the final SOC error to a replay that went through."""
        if not self.ok:
            summary.pop("soc_final_target", None)
        if wall_s is None:
            started_s = self.start_s if started_s is None else started_s
        return Result(
            self.frame,
            summarize(
                self.params,
                self.frame,
                cycle=self.cycle.name,
                strategy=strategy,
                status=self.status if status is None else status,
                message=self.message if message is None else message,
                wall_s=math.nan if wall_s is None else wall_s,
                started_s=started_s,
                **summary,
            ),
        )


def replay(
    params: PSFHV,
    cycle: DriveCycle,
    soc_initial: float,
    engine_on,
    n_ratio,
    regen_fraction=1.0,
    *,
    soc_trajectory=None,
    flywheel_held=False,
) -> Replay:
    """Replay per-step decisions from ``soc_initial`` [-] (see :func:`simulate`)."""
    start = time.perf_counter()
    if not 0.0 <= soc_initial <= 1.0:
        raise ValueError(f"soc_initial = {soc_initial!r}: allowed range is [0, 1]")
    demand = pt.cycle_demand(params, cycle)
    n = demand.n_steps
    on = np.broadcast_to(np.asarray(engine_on, dtype=bool), (n,))
    ratio = np.broadcast_to(np.asarray(n_ratio, dtype=float), (n,))
    regen = np.broadcast_to(np.asarray(regen_fraction, dtype=float), (n,))
    held = np.broadcast_to(np.asarray(flywheel_held, dtype=bool), (n,))
    on = on | held  # the held mode drives with the engine
    if soc_trajectory is not None:
        fast = _replay_along(
            params,
            cycle,
            demand,
            soc_initial,
            on,
            ratio,
            regen,
            held,
            np.asarray(soc_trajectory, dtype=float),
        )
        if fast is not None:
            return Replay(params, cycle, fast[0], Status.OK, "", start)
    steps = replay_steps(params, demand, soc_initial, on, ratio, regen, held=held)
    status, message = Status.OK, ""
    n = len(steps.soc) - 1
    if steps.stopped_at >= 0:
        k = steps.stopped_at
        where = f"step {k} (t = {cycle.time_s[k]:g} s, v = {demand.speed_mps[k] * 3.6:.1f} km/h)"
        status, message = Status.INFEASIBLE, f"{where}: {steps.problem}"
    soc, records = steps.soc, steps.records
    cut = pt.StepDemand(
        **{name: np.asarray(getattr(demand, name))[:n] for name in demand.__dataclass_fields__}
    )
    frame = timeseries_frame(
        params, cycle, cut, {k: np.asarray(v) for k, v in records.items()}, soc
    )
    return Replay(params, cycle, frame, status, message, start)


def simulate(
    params: PSFHV,
    cycle: DriveCycle,
    soc_initial: float,
    engine_on,
    n_ratio,
    regen_fraction=1.0,
    *,
    strategy: str = "replay",
    wall_s: float | None = None,
    diagnostics: dict | None = None,
    soc_final_target: float | None = None,
    soc_trajectory=None,
    flywheel_held=False,
) -> Result:
    """Replay per-step decisions from ``soc_initial`` [-] and return a Result.

    ``engine_on``, ``n_ratio`` [-] (ignored where the engine is off) and ``regen_fraction``
    [-] are arrays with one entry per step (or scalars); so is ``flywheel_held`` (bool: the
    engine drives with the flywheel held, entered by the flywheel brake from any SOC it
    can stop within the step). The run stops at the first step
    where a decision is infeasible (limits, shift rate, SOC range); the Result then has
    status ``infeasible`` and the message says where and why.

    ``soc_trajectory`` (optional, n_steps + 1 values [-]) is the SOC the caller expects
    at each step start. All steps are then evaluated in one vectorised call at those SOCs;
    the replay is accepted if integrating the rates found reproduces the trajectory within
    ``TRAJECTORY_TOL`` and every step is admissible, and otherwise falls back to the
    step-by-step replay. Either way the Result is the same to that tolerance.
    """
    run = replay(
        params,
        cycle,
        soc_initial,
        engine_on,
        n_ratio,
        regen_fraction,
        soc_trajectory=soc_trajectory,
        flywheel_held=flywheel_held,
    )
    return run.result(
        strategy=strategy, wall_s=wall_s, diagnostics=diagnostics, soc_final_target=soc_final_target
    )
