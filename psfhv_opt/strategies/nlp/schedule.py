"""The problem side of the NLPs on a fixed schedule: the on/off schedule (a strategy's
Result), the mode of each of its steps, and the flywheel's regenerated share it used.

Used by the fixed-design NLP (:mod:`~.solve`) and the co-design NLP
(:mod:`psfhv_opt.codesign.problem`), so that both read a schedule the same way.
"""

from __future__ import annotations

import numpy as np

from psfhv_opt import powertrain as pt
from psfhv_opt.params import PSFHV
from psfhv_opt.result import Result
from psfhv_opt.strategies.nlp.modes import schedule_modes

__all__ = ["SCHEDULES", "SCHEDULE_USABLE", "schedule_result", "schedule_steps",
           "regen_from_result", "failed_schedule"]

#: Strategies that can supply the on/off schedule by name.
SCHEDULES = ("dp", "ecms", "adaptive-ecms")

# DP reports a missed terminal window as its own status; its decisions are still a valid
# schedule, and the NLP then enforces soc_final itself.
SCHEDULE_USABLE = ("ok", "soc_window_missed")


def schedule_result(params, cycle, soc_initial, schedule, schedule_options, progress) -> Result:
    """The schedule's Result: ``schedule`` itself, or the run of the strategy it names."""
    if isinstance(schedule, Result):
        return schedule
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule = {schedule!r}: allowed values are {', '.join(SCHEDULES)} "
                         "or a Result")
    from psfhv_opt.strategies import run_strategy

    return run_strategy(schedule, params, cycle, soc_initial, progress=progress,
                        **(schedule_options or {}))


def schedule_steps(frame) -> tuple[np.ndarray, np.ndarray]:
    """(mode name per step, flywheel held per step) of a schedule's timeseries.

    Engine-on steps with carrier 2 at rest are the held mode (the flywheel brake's, or a
    free flywheel that stays at rest); engine-on steps that start a free flywheel from
    rest are the ``release`` mode (the replay's start from rest).
    """
    held = frame["mode"].to_numpy() == pt.Mode.ENGINE_DRIVE_HELD
    engine_on = frame["engine_on"].to_numpy(bool)
    from_rest = engine_on & ~held & (frame["soc"].to_numpy(float) <= pt.SOC_REST)
    return schedule_modes(engine_on, held, from_rest), held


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


def failed_schedule(base: Result, source: str, strategy: str = "nlp") -> Result:
    """A non-ok Result of ``strategy`` for a schedule from ``source`` that failed."""
    summary = dict(base.summary)
    summary.update(strategy=strategy, status=summary.get("status", "error"),
                   message=f"on/off schedule from {source} failed: {summary.get('message', '')}",
                   ipopt_status="not_run", iterations=0)
    if summary["status"] == "ok":
        summary["status"] = "error"
    return Result(base.timeseries, summary)
