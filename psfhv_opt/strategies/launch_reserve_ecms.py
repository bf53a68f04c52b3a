"""Launch-reserve ECMS (``launch-reserve-ecms``): a causal ECMS for the flywheel powertrain.

The equivalence factor follows a SOC target that depends on the speed, and two filters
narrow the candidates:

    target(v) = max(R0 - c v^2, beta SOC_en(v), schedule(v))        [-]
    s_k = clip(s0 + K (target(v_k) - SOC_k) + bend(SOC_k), s_min, s_max)  [-]
    bend(SOC) = K_b ln(SOC_b / SOC) below SOC_b, else 0                [-]
    keep: next state live (the dead-end map), then
          SOC_next >= min(target(v_k) - margin, SOC_k - slack) while the car moves

* **The design law** (:func:`law_for`, the default since issue 24): the target at speed is
  beta SOC_en(v) (:func:`soc_neutral`), the SOC at which the flywheel alone drives the car
  at the engine-neutral ratio N_en, where the engine-on candidates near N_en reach every
  engine speed. It follows the design's gear ratios and flywheel speed, so the law holds
  more SOC at speed on a design geared higher; DP does the same (0.9-1.2 SOC_en above
  60 km/h at five designs). beta, s0 and R0 come from a fixed training set of synthetic
  cycles (:data:`DESIGN_LAW`), never from a cycle the law is evaluated on.
* **Launch reserve R0 at rest, kinetic-energy credit c v^2** (c = eta_regen M / (2 E_max):
  braking from v returns part of the car's kinetic energy): the law fitted before the held
  mode held R0 = 0.6 for the next launch; with the held mode an empty flywheel is no dead
  end and the design law's R0 is 0.
* **The speed schedule** of the earlier laws (:data:`DEFAULT_LAW`, fitted at the paper's
  design on UDDS and HWFET): R0 - c v^2 up to ``v_high_kmh``, a highway level ``soc_low``
  from ``v_low_kmh`` on; the design law turns it off.
* **The bend near SOC 0** (``bend_gain`` K_b, 0 in :data:`DESIGN_LAW`): DP's costate
  rises steeply as the flywheel empties (its cost-to-go bends near SOC 0: the last
  kilojoules decide whether a launch's last step can still be driven on the flywheel or
  the rest is braked away into the held mode); the bend adds K_b ln(SOC_b / SOC) below
  SOC_b, the design's held-mode threshold (:func:`held_soc`, the SOC from which the
  flywheel brake stops the rotor within a step).
* **The dead-end filter** (``live_filter``, :mod:`psfhv_opt.strategies.dead_ends`): of the
  candidates, those whose next state leaves the next step servable at the present
  acceleration and at a cruise come first; a law cannot know the cycle ahead, only the
  step it is in.
* **The reserve filter** keeps the flywheel from being discharged below the target
  (minus a margin) while an alternative exists; spin loss and the auxiliaries may still
  take ``slack`` per step. Either filter is released where it keeps nothing, so neither
  makes a pass infeasible.

The law uses the present step's demand and the SOC reached only: it is causal (a test
changes the cycle after a step and checks that no decision before it moves). It runs on
the controlled pass (:mod:`psfhv_opt.strategies.controlled`, :class:`ReserveController`),
the loop ``psfhv-opt benchmark`` scores every controller with; a law without the dead-end
filter also runs on the ECMS pass (``method="fast"``, whose linearised rows stop on UDDS
at SOC ~ 0 where the exact evaluation finds a held candidate).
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
from psfhv_opt.strategies.controlled import run_controller

__all__ = [
    "ReserveLaw",
    "DEFAULT_LAW",
    "DESIGN_LAW",
    "NO_HELD_LAW",
    "DEFAULT_METHOD",
    "solve",
    "law_for",
    "soc_target",
    "soc_neutral",
    "held_soc",
    "reserve_factor",
    "reserve_floor",
    "reserve_filter",
    "ReserveController",
]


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
    neutral_factor: float = 0.0  # beta [-]: the target is at least beta * SOC_en(v)
    live_filter: bool = False  # keep the next state out of the dead ends (dead_ends.py)
    bend_gain: float = 0.0  # K_b [-]: the factor rises by K_b ln(SOC_b / SOC) below SOC_b
    bend_soc: float = 0.0  # SOC_b [-] (law_for: the design's held-mode threshold)

    def __post_init__(self) -> None:
        checks = (
            ("s0", 0.0, 100.0),
            ("gain_per_soc", 0.0, 1e4),
            ("reserve_soc", 0.0, 1.0),
            ("regen_efficiency", 0.0, 1.0),
            ("v_high_kmh", 0.0, 400.0),
            ("v_low_kmh", 0.0, 400.0),
            ("soc_low", 0.0, 1.0),
            ("s_min", 0.0, 100.0),
            ("s_max", 0.0, 100.0),
            ("margin_soc", 0.0, 1.0),
            ("slack_soc", 0.0, 1.0),
            ("neutral_factor", 0.0, 100.0),
            ("bend_gain", 0.0, 100.0),
            ("bend_soc", 0.0, 1.0),
        )
        for name, lo, hi in checks:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"{name} = {value!r}: allowed range is [{lo:g}, {hi:g}]")
        if not isinstance(self.live_filter, bool):
            raise ValueError(f"live_filter = {self.live_filter!r}: must be true or false")
        if self.v_low_kmh < self.v_high_kmh:
            raise ValueError(
                f"v_low_kmh = {self.v_low_kmh!r} must be >= v_high_kmh = {self.v_high_kmh!r}"
            )
        if self.s_max < self.s_min:
            raise ValueError(f"s_max = {self.s_max!r} must be >= s_min = {self.s_min!r}")


#: [-] the SOC below which the bend (``bend_gain``) stops rising (finite at SOC 0)
BEND_SOC_FLOOR = 1e-4
#: The law fitted on UDDS and HWFET with the held mode (docs/ecms.md gives the search and
#: its numbers).
DEFAULT_LAW = ReserveLaw()
#: The pass method: the fast method stops on UDDS at SOC ~ 0 (module docstring).
DEFAULT_METHOD = "exact"
#: The law fitted on the model without the held mode (R0 = 0.6: the least reserve at
#: rest with which UDDS ran through); kept for the comparison in docs/ecms.md.
NO_HELD_LAW = ReserveLaw(reserve_soc=0.6)
#: The design law (:func:`law_for`, the default of :func:`solve`): the target is
#: max(R0 - c v^2, beta SOC_en(v)) at every speed (no speed thresholds), the dead-end
#: filter on. Its constants come from a fixed training set of synthetic cycles, never
#: from a cycle it is evaluated or reported on (``studies/launch_reserve_training.py``,
#: docs/ecms.md): beta = 1.02 and s0 = 2.85 are DP's median SOC / SOC_en(v) and costate
#: at 60 km/h and above on it (1.017 and 2.846 at the paper's design, 1.029 and 2.817 at
#: the co-design optimum); R0 = 0 is the least training cost of a fast routine without DP
#: (R0 from 0 to 0.1 within 0.04 %; 0.2 costs +0.9 %): with the held mode a launch on an
#: empty flywheel is the engine's, and a reserve at rest is no longer worth its spin loss.
#: A fit at equal final SOC against DP on the same training set keeps s0, beta, K and s_min
#: of 30 members (``studies/launch_reserve_fit.py``, results/launch_reserve_fit/constants.json).
#: Fits on a training set with transient cycles, with and without the bend near SOC 0
#: (``bend_gain``), were measured on the seeded sample and not adopted (docs/ecms.md).
DESIGN_LAW = ReserveLaw(
    s0=2.85,
    reserve_soc=0.0,
    soc_low=0.0,
    v_high_kmh=400.0,
    v_low_kmh=400.0,
    neutral_factor=1.02,
    live_filter=True,
)


def soc_neutral(params: PSFHV, speed_mps: float) -> float:
    """SOC_en(v) [-]: the SOC at which the flywheel alone drives the car at ``speed_mps``
    [m/s] with the CVT at the engine-neutral ratio N_en = k3/k2, where f2 = 0:
    f1(N_en) w_c2 = f3 w_c3, so (w_c2 / w_c2,max)^2 = (f3 k_fd v / (r f1(N_en)
    w_c2,max))^2 with f1(N_en) = (k2 + 1) k3 / k2 and w_c2,max = w_fw,max / k_fw.

    There the engine-on candidates near N_en reach every engine speed (f2 w_e = f3 w_c3
    - f1 w_c2 -> 0 / 0), so the engine can run where it is efficient while the flywheel
    neither drives nor charges much; at speed DP keeps the flywheel near it (0.9-1.2
    SOC_en above 60 km/h on HWFET and UDDS at five designs, docs/ecms.md)."""
    d = params.design
    f1_en = (d.k2 + 1.0) * d.k3 / d.k2
    omega_c2_max = params.flywheel.omega_max_rad_s / d.k_fw
    omega_c3 = d.k_fd * speed_mps / params.vehicle.wheel_radius_m
    return ((d.k3 + 1.0) * omega_c3 / (f1_en * omega_c2_max)) ** 2


def held_soc(params: PSFHV, dt_s: float = 1.0) -> float:
    """SOC_b [-]: the highest SOC from which the flywheel brake stops the rotor within
    ``dt_s`` [s] (its energy and power limits, A15: the held mode's threshold)."""
    fw = params.flywheel
    return min(fw.brake_energy_max_j, fw.brake_power_max_w * dt_s, fw.energy_max_j) / (
        fw.energy_max_j
    )


def law_for(params: PSFHV) -> ReserveLaw:
    """The law for the design ``params``, derived from its quantities (:data:`DESIGN_LAW`):
    the target at speed is beta SOC_en(v) (:func:`soc_neutral`: the design's gear ratios,
    flywheel speed and wheel radius), the reserve at rest an energy (R0 E_max of the
    paper's design, 0 by the training), the kinetic-energy credit c = eta_regen M /
    (2 E_max); s0, K, beta and the filters are the same at every design, and the dead-end
    filter's map is the design's own (:mod:`psfhv_opt.strategies.dead_ends`)."""
    from psfhv_opt.params import default_params

    reference_j = DESIGN_LAW.reserve_soc * default_params().flywheel.energy_max_j
    reserve = min(reference_j / params.flywheel.energy_max_j, 1.0)
    return dataclasses.replace(DESIGN_LAW, reserve_soc=reserve, bend_soc=held_soc(params))


def soc_target(params: PSFHV, law: ReserveLaw, speed_mps: float) -> float:
    """The SOC target [-] at speed ``speed_mps`` [m/s]."""
    c = law.regen_efficiency * 0.5 * params.vehicle.mass_kg / params.flywheel.energy_max_j
    kmh = 3.6 * speed_mps
    at = lambda v: max(law.reserve_soc - c * (v / 3.6) ** 2, law.soc_low)  # noqa: E731
    if kmh <= law.v_high_kmh:
        target = at(kmh)
    elif kmh >= law.v_low_kmh:
        target = law.soc_low
    else:
        share = (kmh - law.v_high_kmh) / (law.v_low_kmh - law.v_high_kmh)
        target = at(law.v_high_kmh) + share * (law.soc_low - at(law.v_high_kmh))
    if law.neutral_factor > 0.0:
        target = max(target, law.neutral_factor * soc_neutral(params, speed_mps))
    return min(target, 1.0)


def reserve_factor(params: PSFHV, law: ReserveLaw = DEFAULT_LAW):
    """The factor law s(step, soc, speed_mps, accel_mps2) [-] for :func:`ecms.run_pass`."""

    def factor(_step: int, soc: float, speed_mps: float, _accel_mps2: float) -> float:
        s = law.s0 + law.gain_per_soc * (soc_target(params, law, speed_mps) - soc)
        if law.bend_gain > 0.0 and soc < law.bend_soc:
            s += law.bend_gain * math.log(law.bend_soc / max(soc, BEND_SOC_FLOOR))
        return min(max(s, law.s_min), law.s_max)

    return factor


def reserve_floor(params: PSFHV, law: ReserveLaw = DEFAULT_LAW):
    """The filter at one step, allow(speed_mps, soc, soc_next) -> mask: while the car
    moves (mean speed [m/s] > 0), no candidate takes the SOC [-] below
    min(target - margin, soc - slack); at rest, all."""

    def allow(speed_mps: float, soc: float, soc_next: np.ndarray) -> np.ndarray:
        if not speed_mps > 0.0:
            return np.ones(np.shape(soc_next), dtype=bool)
        floor = soc_target(params, law, speed_mps) - law.margin_soc
        return soc_next >= min(floor, soc - law.slack_soc)

    return allow


def reserve_filter(params: PSFHV, demand: pt.StepDemand, law: ReserveLaw = DEFAULT_LAW):
    """The candidate filter allow(step, soc, soc_next) of :func:`ecms.run_pass`:
    :func:`reserve_floor` at each step's mean speed."""
    speed = demand.speed_mps.tolist()
    floor = reserve_floor(params, law)

    def allow(step: int, soc: float, soc_next: np.ndarray) -> np.ndarray:
        return floor(speed[step], soc, soc_next)

    return allow


class ReserveController:
    """The law as a controller of the controlled pass (:mod:`psfhv_opt.strategies.controlled`;
    ``psfhv-opt benchmark`` runs it as ``builtin:launch-reserve-ecms``).

    Of a step's admissible candidates it keeps, in this order of priority, those whose
    next state is live (:mod:`psfhv_opt.strategies.dead_ends`, if ``law.live_filter``),
    and among them those above the reserve floor (:func:`reserve_floor`); a rule that
    would keep none is released (counted), and the least P_fuel + s P_storage wins, s
    from :func:`reserve_factor`."""

    def __init__(self, params: PSFHV, law: ReserveLaw, ratio_points: int | None = None) -> None:
        self.params, self.law = params, law
        self._factor = reserve_factor(params, law)
        self._floor = reserve_floor(params, law)
        self._map = None
        if law.live_filter:
            from psfhv_opt.strategies.dead_ends import dead_end_map

            self._map = dead_end_map(params, ratio_points)
        self.reset(0.0)

    def reset(self, soc_initial: float) -> None:
        self.factors: list[float] = []
        self.reserve_released = 0  # steps at which the reserve floor kept nothing
        self.live_released = 0  # steps at which no candidate's next state was live

    def choose(self, state, candidates) -> int:
        keep = np.ones(candidates.size, dtype=bool)
        if self._map is not None:
            speed_end = max(state.speed_mps + 0.5 * state.accel_mps2 * state.dt_s, 0.0)
            live = self._map.live(
                speed_end, state.accel_mps2, state.grade_percent, candidates.soc_next
            )
            if live.any():
                keep = live
            else:
                self.live_released += 1
        reserve = keep & self._floor(state.speed_mps, state.soc, candidates.soc_next)
        if reserve.any():
            keep = reserve
        else:
            self.reserve_released += 1
        s = self._factor(state.step, state.soc, state.speed_mps, state.accel_mps2)
        self.factors.append(s)
        cost = np.where(keep, candidates.pwr_fuel_w + s * candidates.pwr_storage_w, np.inf)
        return int(np.argmin(cost))


def _law(law) -> ReserveLaw | None:
    if law is None or isinstance(law, ReserveLaw):
        return law
    if isinstance(law, dict):
        unknown = sorted(set(law) - {f.name for f in dataclasses.fields(ReserveLaw)})
        if unknown:
            raise ValueError(
                f"law {unknown}: allowed keys are "
                + ", ".join(f.name for f in dataclasses.fields(ReserveLaw))
            )
        return ReserveLaw(**law)
    raise ValueError(f"law = {law!r}: must be a ReserveLaw, a dict of its fields or None")


def solve(
    params: PSFHV,
    cycle: DriveCycle,
    soc_initial: float,
    *,
    law: ReserveLaw | dict | None = None,
    ratio_points: int = ecms.DEFAULT_RATIO_POINTS,
    method: str | None = None,
    soc_correction: dict | None = None,
    progress: bool = False,
) -> Result:
    """Launch-reserve ECMS on ``cycle`` from ``soc_initial`` [-], one causal pass.

    ``law`` is a :class:`ReserveLaw` or a dict of its fields (default :func:`law_for` the
    design). The final SOC is wherever the law leaves the flywheel; with
    ``soc_correction`` (a dict of DP grid options, e.g. ``{"soc_grid": 301}``) the
    summary adds the fuel at equal final SOC (:mod:`psfhv_opt.soc_correction`) and names
    the method. ``method`` is ``"exact"`` (:data:`DEFAULT_METHOD`, the controlled pass,
    :class:`ReserveController`) or ``"fast"`` (the linearised ECMS pass, for a law
    without the dead-end filter; it stops on UDDS, module docstring).
    """
    start = time.perf_counter()
    method = DEFAULT_METHOD if method is None else method
    if method not in ecms.METHODS:
        raise ValueError(f"method = {method!r}: allowed values are 'fast' and 'exact'")
    if not (isinstance(soc_initial, (int, float)) and 0.0 <= soc_initial <= 1.0):
        raise ValueError(f"soc_initial = {soc_initial!r}: allowed range is [0, 1]")
    law = _law(law)
    law = law_for(params) if law is None else law
    if method == "fast" and law.live_filter:
        raise ValueError(
            "method = 'fast' cannot run the dead-end filter: pass a law with "
            "live_filter = false, or method = 'exact'"
        )
    extra = {f"law_{k}": v for k, v in dataclasses.asdict(law).items()}
    extra.update({"ratio_points": int(ratio_points), "ecms_method": method})
    correct = None
    if soc_correction is not None:
        from psfhv_opt.soc_correction import EqualSocCorrection

        correct = EqualSocCorrection(params, cycle, soc_initial, dp_options=soc_correction).correct
    if method == "exact":
        controller = ReserveController(params, law, ratio_points)

        def diagnostics() -> dict:
            factors = np.array(controller.factors)
            return {
                **extra,
                **ecms.factor_range(factors),
                "filter_released_steps": controller.reserve_released,
                "live_released_steps": controller.live_released,
            }

        return run_controller(
            controller,
            params,
            cycle,
            soc_initial,
            name="launch-reserve-ecms",
            ratio_points=ratio_points,
            diagnostics=diagnostics,
            correct_soc=correct,
            started_s=start,
            progress=progress,
        )
    demand = pt.cycle_demand(params, cycle)
    return ecms.law_pass_result(
        params,
        cycle,
        soc_initial,
        reserve_factor(params, law),
        strategy="launch-reserve-ecms",
        desc="launch-reserve ECMS",
        ratio_points=ratio_points,
        method=method,
        demand=demand,
        candidate_filter=reserve_filter(params, demand, law),
        diagnostics=lambda chosen: {
            **extra,
            "soc_min": float(np.nanmin(chosen.soc)),
            "held_steps": int(chosen.held().sum()),
        },
        correct_soc=correct,
        started_s=start,
        progress=progress,
    )
