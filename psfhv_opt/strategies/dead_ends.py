"""Which states are dead ends: a map of (speed, acceleration, SOC) from the candidate set.

A state is a **dead end** for a step if no candidate of ECMS's candidate set (engine on at
every ratio, engine off, held; docs/ecms.md) is feasible there with its next SOC in
[0, 1]. The set is not a floor: on the paper's design, cruising at 70 km/h is a dead end
at SOC 0.057-0.07 and nowhere else (below, the flywheel brake can stop the rotor and the
engine drives with it held; above, the flywheel is fast enough to drive or to take the
engine's surplus), and every brisk acceleration at speed needs SOC above a floor that
rises with the power asked.

:func:`dead_end_map` evaluates the candidate set once per design on a grid of speeds,
accelerations (the road grade enters as g sin(theta), which the road load adds to the
acceleration) and SOCs, and :meth:`DeadEndMap.live` answers, for the SOC a candidate
would reach, whether the next step can still be served if it asks for the same
acceleration as the present one, or for a cruise: a causal law's one-step look-ahead
(the next step's demand is not known; the present one is). Launch-reserve ECMS keeps its
candidates live where it can (:mod:`psfhv_opt.strategies.launch_reserve_ecms`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from psfhv_opt import powertrain as pt
from psfhv_opt.params import PSFHV
from psfhv_opt.simulation import SOC_TOL

__all__ = [
    "DeadEndMap",
    "dead_end_map",
    "SPEED_STEP_KMH",
    "SPEED_MAX_KMH",
    "ACCEL_NODES_MPS2",
    "SOC_STEP",
    "G_MPS2",
]

#: Grid of the map: speeds 0 .. SPEED_MAX_KMH every SPEED_STEP_KMH [km/h], accelerations
#: [m/s^2] (grade included), SOC every SOC_STEP [-] up to SOC_FINE_TO, every
#: SOC_COARSE_STEP above (every dead end found lies below 0.2; docs/ecms.md).
SPEED_STEP_KMH = 4.0
SPEED_MAX_KMH = 160.0
ACCEL_NODES_MPS2 = np.array([-1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0])
SOC_STEP = 0.0025
SOC_FINE_TO = 0.3
SOC_COARSE_STEP = 0.01
G_MPS2 = 9.81
_CHUNK_ROWS = 4096  # states per evaluation (keeps the candidate tables small)


@dataclass(frozen=True)
class DeadEndMap:
    """``live[i, j, s]``: at speed ``speeds_mps[i]`` (the step's start), acceleration
    ``accels_mps2[j]`` (grade included) and SOC ``socs[s]``, some candidate is
    admissible (no shift limit: a 1 s step reaches every ratio)."""

    speeds_mps: np.ndarray
    accels_mps2: np.ndarray
    socs: np.ndarray
    live_table: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "_dv", float(self.speeds_mps[1] - self.speeds_mps[0]))

    def _indices(self, speed_mps: float, accel_mps2: float) -> tuple[int, int]:
        i = min(max(int(round(speed_mps / self._dv)), 0), self.speeds_mps.size - 1)
        a = self.accels_mps2
        j = min(range(a.size), key=lambda m: abs(a[m] - accel_mps2))
        return i, j

    def live_at(self, speed_mps: float, accel_mps2: float, soc) -> np.ndarray:
        """Whether SOCs [-] are live at a step that starts at ``speed_mps`` [m/s] and asks
        ``accel_mps2`` [m/s^2] (grade included): both SOC nodes around each are live
        (nearest speed and acceleration node)."""
        i, j = self._indices(speed_mps, accel_mps2)
        row = self.live_table[i, j]
        if row.all():
            return np.ones(np.shape(soc), dtype=bool)
        x = np.minimum(np.maximum(np.asarray(soc, dtype=float), 0.0), 1.0)
        hi = np.minimum(np.searchsorted(self.socs, x - 1e-12), self.socs.size - 1)
        lo = np.maximum(hi - 1, 0)
        on_node = np.abs(self.socs[hi] - x) < 1e-12
        return np.where(on_node, row[hi], row[lo] & row[hi])

    def live(
        self, speed_end_mps: float, accel_mps2: float, grade_percent: float, soc_next
    ) -> np.ndarray:
        """Whether each next SOC [-] leaves the next step (from ``speed_end_mps`` [m/s])
        servable at the present acceleration and grade, and at a cruise on the flat."""
        a_eq = accel_mps2 + G_MPS2 * math.sin(math.atan(grade_percent / 100.0))
        return self.live_at(speed_end_mps, a_eq, soc_next) & self.live_at(
            speed_end_mps, 0.0, soc_next
        )

    def floor_soc(self, speed_mps: float, accel_mps2: float = 0.0) -> float:
        """The lowest SOC [-] above which every node is live at this speed and acceleration
        (nan if the top node is dead): a floor that ignores the live states below it."""
        i, j = self._indices(speed_mps, accel_mps2)
        dead = np.flatnonzero(~self.live_table[i, j])
        if dead.size == 0:
            return 0.0
        if dead[-1] == self.socs.size - 1:
            return math.nan
        return float(self.socs[dead[-1] + 1])


def _key(params: PSFHV, ratio_points: int) -> str:
    from psfhv_opt.sweep.keys import stable_hash

    return stable_hash({"params": params.to_dict(), "ratio_points": ratio_points})


_MAPS: dict[str, DeadEndMap] = {}  # key -> map, the designs of this process
_MAX_MAPS = 32


def _build(params: PSFHV, ratio_points: int) -> DeadEndMap:
    from psfhv_opt.strategies.ecms.candidates import evaluate_candidates, ratio_grid

    speeds = np.arange(0.0, SPEED_MAX_KMH + 1e-9, SPEED_STEP_KMH) / 3.6
    accels = ACCEL_NODES_MPS2.astype(float)
    socs = np.unique(
        np.round(
            np.concatenate(
                [
                    np.arange(0.0, SOC_FINE_TO, SOC_STEP),
                    np.arange(SOC_FINE_TO, 1.0 + 1e-12, SOC_COARSE_STEP),
                    [1.0],
                ]
            ),
            10,
        )
    )
    grid = ratio_grid(params, ratio_points)
    v0, a = (x.ravel() for x in np.meshgrid(speeds, accels, indexing="ij"))
    # the step over 1 s from v0 at a (a decelerating step stops at rest)
    v_end = np.maximum(v0 + a, 0.0)
    demand = pt.wheel_demand(params, 0.5 * (v0 + v_end), v_end - v0, 0.0, 1.0)
    steps = np.repeat(np.arange(v0.size), socs.size)
    soc = np.tile(socs, v0.size)
    live = np.zeros(steps.size, dtype=bool)
    for start in range(0, steps.size, _CHUNK_ROWS):
        part = slice(start, start + _CHUNK_ROWS)
        rows = evaluate_candidates(params, demand, steps[part], soc[part], grid)
        soc_next = soc[part, None] + rows["soc_rate_per_s"]
        ok = rows["feasible"] & (soc_next >= -SOC_TOL) & (soc_next <= 1.0 + SOC_TOL)
        live[part] = ok.any(axis=1)
    live = live.reshape(speeds.size, accels.size, socs.size)
    return DeadEndMap(speeds, accels, socs, live)


def dead_end_map(params: PSFHV, ratio_points: int | None = None) -> DeadEndMap:
    """The dead-end map of design ``params`` on ECMS's candidate set with ``ratio_points``
    ratio nodes (default ECMS's); computed once per design and process (a few seconds)."""
    from psfhv_opt.strategies.ecms.candidates import DEFAULT_RATIO_POINTS

    points = DEFAULT_RATIO_POINTS if ratio_points is None else int(ratio_points)
    key = _key(params, points)
    if key not in _MAPS:
        if len(_MAPS) >= _MAX_MAPS:
            _MAPS.pop(next(iter(_MAPS)))
        _MAPS[key] = _build(params, points)
    return _MAPS[key]
