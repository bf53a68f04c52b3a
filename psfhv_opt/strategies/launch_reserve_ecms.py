"""Launch-reserve ECMS (``launch-reserve-ecms``): a causal ECMS for the flywheel powertrain.

The equivalence factor follows a SOC target that depends on the speed, and a candidate
filter keeps a launch reserve:

    target(v) = max(R0 - c v^2, soc_low)                       v <= v_high_kmh
              ramps linearly to soc_low by v_low_kmh and stays there above it
    s_k = clip(s0 + K (target(v_k) - SOC_k), s_min, s_max)     [-]
    allow: SOC_next >= min(target(v_k) - margin, SOC_k - slack) while the car moves

* **Launch reserve R0 at rest.** Below about 50 km/h any acceleration of 0.4 m/s^2 or
  more has no feasible engine-on candidate with the flywheel free (the lever ties the
  engine torque to the output torque, MODEL.md section 4b), and a standing car cannot
  recharge the flywheel. R0 is the SOC to keep for the next launch.
* **Kinetic-energy credit c v^2.** Braking from v returns part of the car's kinetic
  energy to the flywheel, so less must be held at speed: c = eta_regen M / (2 E_max).
* **Low SOC at highway speed (soc_low above v_low_kmh).** Spin loss and the CVT's
  recirculating power grow with the flywheel speed; DP runs the flywheel at SOC
  0.08-0.12 on HWFET.
* **The filter** keeps the flywheel from being discharged below the target (minus a
  margin) while an alternative exists; spin loss and the auxiliaries may still take
  ``slack`` per step. It is released where it keeps nothing (a launch), so it never
  makes a pass infeasible.

With the "engine drive, flywheel held" candidates (docs/ecms.md, E8) an empty flywheel is
no longer a dead end: ECMS brakes the last few kJ away and the engine drives alone, and on
this model that is cheap (no spin loss, no CVT recirculation). The reserve is then an
economic choice, and the measured optimum on UDDS and HWFET is a small one
(:data:`DEFAULT_LAW`, R0 = 0.1; docs/ecms.md gives the search). The law is the same; the
default method is ``exact``, because the fast method's linearised rows stop the pass at
SOC ~ 0 where the exact evaluation finds a held candidate (UDDS, 919 s).

The law uses the present step's speed and the SOC reached only: it is causal (a test
changes the cycle after a step and checks that no decision before it moves). Its
parameters were chosen on UDDS and HWFET only against DP; WLTC, NEDC and the random
stop-and-go cycles (:mod:`psfhv_opt.random_cycles`) are held out. It is a thin law on
:func:`psfhv_opt.strategies.ecms.run_pass`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from psfhv_opt import powertrain as pt
from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import PSFHV
from psfhv_opt.result import Result
from psfhv_opt.strategies import ecms

__all__ = ["ReserveLaw", "DEFAULT_LAW", "solve", "soc_target", "reserve_factor",
           "reserve_filter", "NO_HELD_LAW", "DEFAULT_METHOD"]


@dataclass(frozen=True)
class ReserveLaw:
    """Parameters of the launch-reserve law (see the module docstring)."""

    s0: float = 2.8  # [-] factor at the target; DP's costate median at speed on HWFET
    gain_per_soc: float = 20.0  # K [-/unit SOC]
    reserve_soc: float = 0.1  # R0 [-], the SOC held at rest
    regen_efficiency: float = 0.3  # eta_regen [-] of the kinetic-energy credit
    v_high_kmh: float = 60.0  # [km/h] up to which the target is R0 - c v^2
    v_low_kmh: float = 85.0  # [km/h] from which the target is soc_low
    soc_low: float = 0.08  # [-] target at highway speed
    s_min: float = 0.5  # [-]
    s_max: float = 10.0  # [-]
    margin_soc: float = 0.1  # [-] the filter's floor lies this far below the target
    slack_soc: float = 0.003  # [-] per step the filter lets spin loss and aux take

    def __post_init__(self) -> None:
        checks = (("s0", 0.0, 100.0), ("gain_per_soc", 0.0, 1e4), ("reserve_soc", 0.0, 1.0),
                  ("regen_efficiency", 0.0, 1.0), ("v_high_kmh", 0.0, 400.0),
                  ("v_low_kmh", 0.0, 400.0), ("soc_low", 0.0, 1.0), ("s_min", 0.0, 100.0),
                  ("s_max", 0.0, 100.0), ("margin_soc", 0.0, 1.0), ("slack_soc", 0.0, 1.0))
        for name, lo, hi in checks:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"{name} = {value!r}: allowed range is [{lo:g}, {hi:g}]")
        if self.v_low_kmh < self.v_high_kmh:
            raise ValueError(f"v_low_kmh = {self.v_low_kmh!r} must be >= v_high_kmh = "
                             f"{self.v_high_kmh!r}")
        if self.s_max < self.s_min:
            raise ValueError(f"s_max = {self.s_max!r} must be >= s_min = {self.s_min!r}")


#: The law fitted on UDDS and HWFET with the held mode (docs/ecms.md gives the search and
#: its numbers).
DEFAULT_LAW = ReserveLaw()
#: The pass method: the fast method stops on UDDS at SOC ~ 0 (module docstring).
DEFAULT_METHOD = "exact"
#: The law fitted on the model without the held mode (R0 = 0.6: the least reserve at
#: rest with which UDDS ran through); kept for the comparison in docs/ecms.md.
NO_HELD_LAW = ReserveLaw(reserve_soc=0.6)


def soc_target(params: PSFHV, law: ReserveLaw, speed_mps: float) -> float:
    """The SOC target [-] at speed ``speed_mps`` [m/s]."""
    c = law.regen_efficiency * 0.5 * params.vehicle.mass_kg / params.flywheel.energy_max_j
    kmh = 3.6 * speed_mps
    at = lambda v: max(law.reserve_soc - c * (v / 3.6) ** 2, law.soc_low)  # noqa: E731
    if kmh <= law.v_high_kmh:
        return at(kmh)
    if kmh >= law.v_low_kmh:
        return law.soc_low
    share = (kmh - law.v_high_kmh) / (law.v_low_kmh - law.v_high_kmh)
    return at(law.v_high_kmh) + share * (law.soc_low - at(law.v_high_kmh))


def reserve_factor(params: PSFHV, law: ReserveLaw = DEFAULT_LAW):
    """The factor law s(step, soc, speed_mps, accel_mps2) [-] for :func:`ecms.run_pass`."""
    def factor(_step: int, soc: float, speed_mps: float, _accel_mps2: float) -> float:
        s = law.s0 + law.gain_per_soc * (soc_target(params, law, speed_mps) - soc)
        return min(max(s, law.s_min), law.s_max)

    return factor


def reserve_filter(params: PSFHV, demand: pt.StepDemand, law: ReserveLaw = DEFAULT_LAW):
    """The candidate filter allow(step, soc, soc_next): while the car moves, no candidate
    takes the SOC [-] below min(target - margin, soc - slack); at rest, all."""
    floor = [soc_target(params, law, v) - law.margin_soc if v > 0.0 else -math.inf
             for v in demand.speed_mps.tolist()]

    def allow(step: int, soc: float, soc_next: np.ndarray) -> np.ndarray:
        return soc_next >= min(floor[step], soc - law.slack_soc)

    return allow


def solve(params: PSFHV, cycle: DriveCycle, soc_initial: float, *,
          law: ReserveLaw | dict | None = None, ratio_points: int = ecms.DEFAULT_RATIO_POINTS,
          method: str | None = None, soc_correction: dict | None = None,
          progress: bool = False) -> Result:
    """Launch-reserve ECMS on ``cycle`` from ``soc_initial`` [-], one causal pass.

    ``law`` is a :class:`ReserveLaw` or a dict of its fields (default
    :data:`DEFAULT_LAW`). The final SOC is wherever the law leaves the flywheel; with
    ``soc_correction`` (a dict of DP grid options, e.g. ``{"soc_grid": 301}``) the
    summary adds the fuel at equal final SOC (:mod:`psfhv_opt.soc_correction`) and names
    the method. ``method`` is ``"exact"`` (:data:`DEFAULT_METHOD`) or ``"fast"``.
    """
    start = time.perf_counter()
    method = DEFAULT_METHOD if method is None else method
    if not (isinstance(soc_initial, (int, float)) and 0.0 <= soc_initial <= 1.0):
        raise ValueError(f"soc_initial = {soc_initial!r}: allowed range is [0, 1]")
    if law is None:
        law = DEFAULT_LAW
    elif isinstance(law, dict):
        unknown = sorted(set(law) - {f.name for f in dataclasses.fields(ReserveLaw)})
        if unknown:
            raise ValueError(f"law {unknown}: allowed keys are "
                             + ", ".join(f.name for f in dataclasses.fields(ReserveLaw)))
        law = ReserveLaw(**law)
    elif not isinstance(law, ReserveLaw):
        raise ValueError(f"law = {law!r}: must be a ReserveLaw, a dict of its fields or None")
    demand = pt.cycle_demand(params, cycle)
    grid = ecms.ratio_grid(params, ratio_points)
    chosen = ecms.run_pass(params, demand, soc_initial, reserve_factor(params, law), grid,
                           method=method, progress=progress, desc="launch-reserve ECMS",
                           candidate_filter=reserve_filter(params, demand, law))
    used = chosen.factor[np.isfinite(chosen.factor)]
    extra = {f"law_{k}": v for k, v in dataclasses.asdict(law).items()}
    extra.update({
        "ratio_points": int(ratio_points), "ecms_method": method,
        "filter_released_steps": int(chosen.filter_released),
        "soc_min_reached": float(np.nanmin(chosen.soc)),
        "held_steps": int(chosen.held().sum()),
        "equivalence_factor_min": float(used.min()) if used.size else math.nan,
        "equivalence_factor_max": float(used.max()) if used.size else math.nan,
        "equivalence_factor_mean": float(np.mean(used)) if used.size else math.nan,
    })
    run = ecms.pass_replay(params, cycle, chosen, soc_initial,
                           soc_trajectory=chosen.soc if chosen.ok else None)
    correct = None
    if soc_correction is not None:
        from psfhv_opt.soc_correction import EqualSocCorrection

        correct = EqualSocCorrection(params, cycle, soc_initial,
                                     dp_options=soc_correction).correct
    return run.result(strategy="launch-reserve-ecms", diagnostics=extra, correct_soc=correct,
                      started_s=start)
