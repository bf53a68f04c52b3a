"""The ECMS pass body, for any candidate source: at each step, the admissible candidate
with the least equivalent power

    P_fuel + s * P_storage   [W],

where P_storage is the net power drawn from the energy store (the PS-FHV's flywheel,
a comparison vehicle's battery) and s [-] is the equivalence factor of that step.

An optional candidate filter ``allow(k, soc, soc_next) -> mask`` narrows the admissible
candidates of each step further (an oracle's "this state can still finish the cycle", a
causal law's energy reserve). A filter that would leave no candidate is released for that
step: the step takes the best admissible candidate, and the release is counted.

The candidates of a step come from a callable, so the same loop serves the PS-FHV,
whose candidates depend on the SOC reached (evaluated through the powertrain model at
every step, :mod:`psfhv_opt.strategies.ecms.exact`), and the comparison vehicles, whose
candidate tables are computed once per cycle (:mod:`psfhv_opt.vehicles.control`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from psfhv_opt.kernels import ecms as kernel

__all__ = ["StepCandidates", "ChosenSteps", "choose_steps", "CandidateFilter"]

#: allow(k, soc [-], soc_next [-] per candidate) -> bool mask of the candidates it keeps.
CandidateFilter = Callable[[int, float, np.ndarray], np.ndarray]


@dataclass
class StepCandidates:
    """The candidates of one step (arrays of equal length, one entry per candidate)."""

    pwr_fuel_w: np.ndarray  # fuel power [W]
    pwr_storage_w: np.ndarray  # net power drawn from the energy store [W]
    soc_next: np.ndarray  # SOC after the step [-]
    admissible: np.ndarray  # bool: feasible, within the limits and the SOC window
    carry: np.ndarray | None = None  # value handed to the next step (PS-FHV: CVT ratio [-])


@dataclass
class ChosenSteps:
    """The decisions over a range of steps, up to the first step without an admissible
    candidate (``stopped_at``, or -1 if none)."""

    choice: np.ndarray  # candidate index per step, -1 from a stop on
    soc: np.ndarray  # SOC [-] at each step start and after the last step; nan after a stop
    factor: np.ndarray  # equivalence factor s [-] used at each step; nan from a stop on
    carry: float  # carry of the last candidate chosen (the initial carry if none)
    stopped_at: int = -1
    released: int = 0  # steps at which the candidate filter kept nothing and was released


def choose_steps(
    steps: range,
    soc_start: float,
    candidates: Callable[[int, float, float], StepCandidates],
    factor: Callable[[int, float], float],
    carry: float = math.nan,
    allow: CandidateFilter | None = None,
) -> ChosenSteps:
    """Decide ``steps`` in order from ``soc_start`` [-].

    ``candidates(k, soc, carry)`` gives step k's candidates at the SOC reached, with the
    carry of the previous choice; ``factor(k, soc)`` gives s [-], called once per step
    that has an admissible candidate, in step order. ``allow`` (optional) filters the
    admissible candidates (see the module docstring). Ties go to the lowest index.
    """
    n = len(steps)
    choice = np.full(n, -1, dtype=int)
    soc = np.full(n + 1, np.nan)
    used = np.full(n, np.nan)
    soc[0] = soc_start
    released = 0
    for i, k in enumerate(steps):
        step = candidates(k, soc[i], carry)
        if not step.admissible.any():
            return ChosenSteps(choice, soc, used, carry, stopped_at=k, released=released)
        mask = step.admissible
        if allow is not None:
            kept = mask & allow(k, float(soc[i]), step.soc_next)
            if kept.any():
                mask = kept
            else:
                released += 1
        s = factor(k, soc[i])
        cost = kernel.equivalent_power_w(step.pwr_fuel_w, step.pwr_storage_w, s)
        j = int(kernel.select([cost], [mask])[0])
        choice[i] = j
        soc[i + 1] = step.soc_next[j]
        used[i] = s
        if step.carry is not None:
            carry = float(step.carry[j])
    return ChosenSteps(choice, soc, used, carry, released=released)
