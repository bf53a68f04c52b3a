"""The built-in causal strategies as harness controllers (factories ``factory(params)``).

Each is the strategy's own law on the harness's candidates, so the harness scores the
built-in strategies with the same loop as anyone's controller (a test ties the harness
run of each to the strategy's own ``solve``):

* :func:`launch_reserve`: launch-reserve ECMS (:mod:`psfhv_opt.strategies.launch_reserve_ecms`);
* :func:`adaptive`: adaptive ECMS toward the initial SOC
  (:mod:`psfhv_opt.strategies.adaptive_ecms`);
* :func:`constant_factor`: ECMS at one fixed equivalence factor (causal only because s
  is not tuned on the cycle; :data:`CONSTANT_S`).

:data:`BUILTIN` names them for ``psfhv-opt benchmark --controller builtin:NAME``.
"""

from __future__ import annotations

import math

import numpy as np

from psfhv_opt.strategies.controlled import Candidates, StepState
from psfhv_opt.params import PSFHV
from psfhv_opt.strategies import adaptive_ecms
from psfhv_opt.strategies import launch_reserve_ecms as lr

__all__ = [
    "EcmsController",
    "launch_reserve",
    "adaptive",
    "constant_factor",
    "BUILTIN",
    "CONSTANT_S",
]

#: s [-] of :func:`constant_factor`: launch-reserve ECMS's s0 at the paper's design.
CONSTANT_S = lr.DEFAULT_LAW.s0


class EcmsController:
    """ECMS on the harness's candidates: the least P_fuel + s P_storage [W] among those
    ``allow(state, candidates)`` keeps (all where it keeps none, as the ECMS pass
    releases its filter), with s = ``factor(state)`` [-]; ties go to the first."""

    def __init__(self, factor, allow=None, name: str = "ecms") -> None:
        self.factor, self.allow, self.name = factor, allow, name

    def choose(self, state: StepState, candidates: Candidates) -> int:
        mask = np.ones(candidates.size, dtype=bool)
        if self.allow is not None:
            kept = np.asarray(self.allow(state, candidates), dtype=bool)
            if kept.any():
                mask = kept
        s = float(self.factor(state))
        cost = np.where(mask, candidates.pwr_fuel_w + s * candidates.pwr_storage_w, np.inf)
        return int(np.argmin(cost))


def launch_reserve(params: PSFHV, law: lr.ReserveLaw | None = None) -> lr.ReserveController:
    """Launch-reserve ECMS with ``law`` (default: the design's, :func:`lr.law_for`)."""
    return lr.ReserveController(params, lr.law_for(params) if law is None else law)


class _Adaptive(EcmsController):
    """Adaptive ECMS: its target is the initial SOC, known at :meth:`reset`."""

    def __init__(self, s0: float, gain: float) -> None:
        super().__init__(self._s, name="adaptive-ecms")
        self.s0, self.gain, self._law = s0, gain, None

    def reset(self, soc_initial: float) -> None:
        self._law = adaptive_ecms.feedback_factor(self.s0, self.gain, soc_initial)

    def _s(self, state: StepState) -> float:
        if self._law is None:
            raise RuntimeError("adaptive ECMS: reset(soc_initial) was not called")
        return self._law(state.step, state.soc, state.speed_mps, state.accel_mps2)


def adaptive(
    params: PSFHV, s0: float = adaptive_ecms.DEFAULT_S0, gain: float = adaptive_ecms.DEFAULT_GAIN
) -> EcmsController:
    """Adaptive ECMS (SOC feedback toward the initial SOC), its defaults."""
    return _Adaptive(s0, gain)


def constant_factor(params: PSFHV, s: float = CONSTANT_S) -> EcmsController:
    """ECMS at the constant factor ``s`` [-] (no tuning: causal)."""
    if not (isinstance(s, (int, float)) and math.isfinite(s) and s >= 0.0):
        raise ValueError(f"s = {s!r}: must be a finite factor >= 0")
    return EcmsController(lambda _state: s, name=f"ecms-s{s:g}")


#: ``builtin:NAME`` -> factory, in the order the benchmark lists them.
BUILTIN = {
    "launch-reserve-ecms": launch_reserve,
    "adaptive-ecms": adaptive,
    "constant-s-ecms": constant_factor,
}
