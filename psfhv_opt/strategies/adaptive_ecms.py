"""Adaptive ECMS: the equivalence factor fed back from the flywheel SOC, causal.

    s_k = clip(s0 + K_p (SOC_target - SOC_k), s_min, s_max)   [-]

is recomputed at every step from the SOC reached so far, so the strategy needs no
knowledge of the cycle ahead. It is a factor law on :func:`psfhv_opt.strategies.ecms.run_pass`:
the candidates, the cost P_fuel + s (P_fw + P_spin) and the admissibility rules are
tuned ECMS's; only s changes.

Defaults (docs/assumptions.md, "Strategy defaults"): s0 = 3.0, the middle of the factors
that tuned ECMS finds on UDDS and HWFET (3.13 and 2.93); K_p = 20 per unit SOC, so a SOC
0.05 below target raises s by 1, enough to switch the engine from engine-drive to
recharge at most operating points; s is kept in [0.5, 10].
"""

from __future__ import annotations

import math
import time


from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import PSFHV
from psfhv_opt.result import Result
from psfhv_opt.strategies import ecms

__all__ = ["solve", "feedback_factor", "DEFAULT_S0", "DEFAULT_GAIN", "S_RANGE"]

DEFAULT_S0 = 3.0
DEFAULT_GAIN = 20.0
S_RANGE = (0.5, 10.0)


def _check(name: str, value, lo: float, hi: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"{name} = {value!r}: allowed range is [{lo}, {hi}]")


def feedback_factor(s0: float, gain: float, soc_target: float):
    """The law s(step, soc, speed_mps, accel_mps2) = clip(s0 + gain (soc_target - soc),
    S_RANGE) [-], for :func:`psfhv_opt.strategies.ecms.run_pass`."""
    lo, hi = S_RANGE

    def factor(_step: int, soc: float, _speed_mps: float, _accel_mps2: float) -> float:
        return min(max(s0 + gain * (soc_target - soc), lo), hi)

    return factor


def solve(
    params: PSFHV,
    cycle: DriveCycle,
    soc_initial: float,
    *,
    s0: float = DEFAULT_S0,
    gain: float = DEFAULT_GAIN,
    soc_target: float | None = None,
    ratio_points: int = ecms.DEFAULT_RATIO_POINTS,
    progress: bool = False,
) -> Result:
    """Adaptive ECMS from ``soc_initial`` [-] toward ``soc_target`` [-] (default: the
    initial SOC); ``s0`` [-] and ``gain`` [1/SOC] set the feedback. Returns the replayed
    Result; its summary has the s range used and the final SOC error."""
    start = time.perf_counter()
    _check("soc_initial", soc_initial, 0.0, 1.0)
    _check("s0", s0, *S_RANGE)
    _check("gain", gain, 0.0, 1e4)
    target = float(soc_initial if soc_target is None else soc_target)
    _check("soc_target", target, 0.0, 1.0)
    extra = {
        "s0": s0,
        "feedback_gain": gain,
        "soc_target": target,
        "ratio_points": int(ratio_points),
    }
    return ecms.law_pass_result(
        params,
        cycle,
        soc_initial,
        feedback_factor(s0, gain, target),
        strategy="adaptive-ecms",
        desc="adaptive ECMS",
        ratio_points=ratio_points,
        method="exact",
        diagnostics=extra,
        follow_soc=False,
        soc_final_target=target,
        started_s=start,
        progress=progress,
    )
