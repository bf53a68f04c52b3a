"""The regeneration trim (docs/assumptions.md E5): a terminal correction for a tuned pass
whose final SOC ends high because no s lands within the tolerance.

ECMS's final SOC jumps with s (one flipped decision cascades). From the pass whose SOC
ends high, the last ``floor(t)`` engine-off braking steps send their braking torque to
the friction brake and the one before them sends a share 1 - frac(t); all other
decisions are kept. The final SOC falls with the cut t [braking steps]; t is found by
doubling, then bisection, each cut replayed by :func:`simulation.replay_soc`. A cut
whose replay is infeasible (the flywheel runs too low for a later decision) counts as
too deep.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from psfhv_opt import powertrain as pt
from psfhv_opt.params import PSFHV
from psfhv_opt.simulation import replay_soc
from psfhv_opt.strategies.ecms.passes import EcmsPass

__all__ = ["RegenTrim", "trim_regen", "TRIM_MAX_SOC"]

#: Largest final-SOC excess [-] the trim may remove.
TRIM_MAX_SOC = 0.25
_TRIM_BISECTIONS = 40  # bisections of the trim depth t [braking steps]
_TRIM_DEPTH_TOL = 1e-3  # [braking steps]: a depth bracket this narrow ends the search


@dataclass
class RegenTrim:
    """A cut that lands the final SOC."""

    regen: np.ndarray  # regeneration share [-] per step, the cut applied
    depth_steps: float  # the cut t [braking steps]
    steps: np.ndarray  # the steps whose regeneration was cut
    soc: np.ndarray  # SOC [-] at each step start and at the end, with the cut


def trim_regen(
    params: PSFHV, demand: pt.StepDemand, result: EcmsPass, soc_target: float, soc_tol: float
) -> RegenTrim | None:
    """Cut the regeneration of the last braking steps of ``result`` (a pass that finished
    the cycle) so that its final SOC lands within ``soc_tol`` of ``soc_target`` [-];
    None if no cut does."""
    engine_on, n_ratio, regen = result.decisions()
    held = result.held()
    n_ratio = np.nan_to_num(n_ratio, nan=1.0)
    braking = np.flatnonzero(~engine_on & (np.asarray(demand.torque_c3_nm) < 0) & (regen > 0))
    if braking.size == 0:
        return None
    soc_pass = np.asarray(result.soc, dtype=float)

    def cut(t: float):
        whole = min(int(math.floor(t)), braking.size)
        share = t - whole if whole < braking.size else 0.0
        trial = regen.copy()
        steps = braking[braking.size - whole :]
        trial[steps] = 0.0
        if share > 0.0:
            partial = braking[braking.size - whole - 1]
            trial[partial] = 1.0 - share
            steps = np.concatenate([[partial], steps])
        return trial, steps

    tried = {}

    def error(t: float) -> float:
        trial, steps = cut(t)
        start = int(steps[0])
        tail, ok = replay_soc(
            params,
            demand,
            start,
            float(soc_pass[start]),
            engine_on,
            n_ratio,
            trial,
            guess=soc_pass[start:],
            held=held,
        )
        tried[t] = (trial, steps, np.concatenate([soc_pass[:start], tail]) if ok else None)
        return float(tail[-1]) - soc_target if ok else math.nan

    def done(t: float) -> RegenTrim:
        trial, steps, trajectory = tried[t]
        return RegenTrim(trial, t, steps, trajectory)

    lo, t = 0.0, 1.0
    while True:
        f = error(t)
        if not math.isnan(f) and abs(f) <= soc_tol:
            return done(t)
        if math.isnan(f) or f < 0.0:
            hi = t
            break
        if t >= braking.size:
            return None  # even cutting every braking step leaves the SOC high
        lo, t = t, min(2.0 * t, float(braking.size))
    for _ in range(_TRIM_BISECTIONS):
        if hi - lo <= _TRIM_DEPTH_TOL:
            break  # the error jumps across the window here (or the cut turns infeasible)
        t = 0.5 * (lo + hi)
        f = error(t)
        if not math.isnan(f) and abs(f) <= soc_tol:
            return done(t)
        if math.isnan(f) or f < 0.0:
            hi = t
        else:
            lo = t
    return None
