"""One Result for every strategy: a per-step DataFrame and a summary with units in keys.

A Result is produced from the forward re-simulation through the shared model
(:func:`psfhv_opt.simulation.replay`), so ECMS, DP and the NLP report fuel the same way.
Its summary is built once, by :func:`summarize`, and is read-only afterwards: how the
run ended is a :class:`Status`, and what only one strategy reports (its equivalence
factor, its grids, Ipopt's iterations) sits in the summary's ``diagnostics`` field.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path

import numpy as np
import pandas as pd

from psfhv_opt.params import PSFHV

__all__ = [
    "ENERGY_SINKS",
    "Result",
    "Status",
    "Summary",
    "summarize",
    "energy_breakdown_mj",
    "json_safe",
    "JSON_KEYS",
    "SUMMARY_KEYS",
]

# Where the fuel's energy goes over a run, in the order the energy plot draws them; the fuel
# minus their sum is the closure residual [MJ].
ENERGY_SINKS = (
    "engine_loss",
    "pgs_loss",
    "cvt_loss",
    "final_drive_loss",
    "spin_loss",
    "brake_heat",
    "flywheel_brake",
    "aux",
    "rolling",
    "aero",
    "grade",
    "kinetic",
    "flywheel_delta",
)


class Status(StrEnum):
    """How a run ended. The values are the strings stored in JSON files and sweep tables
    (a Status compares equal to its value: ``Status.OK == "ok"``)."""

    #: ran through; every step admissible and the strategy's own targets met
    OK = "ok"
    #: a step with no admissible decision (the message says where and why), no feasible
    #: decision sequence on DP's grids, or Ipopt proved the NLP infeasible
    INFEASIBLE = "infeasible"
    #: ran through, but the final SOC lies outside the strategy's terminal window (DP)
    SOC_WINDOW_MISSED = "soc_window_missed"
    #: ran through, but no equivalence factor sustains the charge (tuned ECMS)
    FAILED = "failed"
    #: Ipopt stopped without converging (the NLP)
    NOT_CONVERGED = "not_converged"
    #: an acceleration run did not reach its end speed in time
    TIMEOUT = "timeout"
    #: the run raised, or what it builds on (the NLP's schedule) did not run
    ERROR = "error"
    #: a sweep design that fails the full-hybrid rule; nothing was run
    INFEASIBLE_DESIGN = "infeasible_design"


class Summary(dict):
    """A Result's summary: a dict that is read-only once built (:func:`summarize` builds
    it). JSON, pickling and ``dict(summary)`` work as for a dict."""

    def _frozen(self, *_args, **_kwargs):
        raise TypeError(
            "a Result's summary is read-only: it is built once by "
            "psfhv_opt.result.summarize (pass diagnostics=... there)"
        )

    __setitem__ = __delitem__ = update = pop = popitem = clear = setdefault = _frozen
    __ior__ = _frozen

    def __reduce__(self):
        return (type(self), (dict(self),))

    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        import copy

        return type(self)(copy.deepcopy(dict(self), memo))


#: Summary keys every strategy's JSON output carries.
JSON_KEYS = (
    "cycle",
    "strategy",
    "distance_km",
    "fuel_g",
    "fuel_l",
    "fuel_economy_km_per_l",
    "fuel_l_per_100km",
    "soc_initial",
    "soc_final",
    "status",
    "message",
    "wall_s",
)
#: Every key :func:`summarize` may write at the top level of a summary; the rest of a
#: strategy's numbers are in ``diagnostics``.
SUMMARY_KEYS = JSON_KEYS + (
    "duration_s",
    "energy_mj",
    "engine_on_fraction",
    "steps_completed",
    "soc_final_error",
    "share_fuel_to_engine_work",
    "share_engine_work_to_flywheel",
    "share_braking_to_flywheel",
    "fuel_equal_soc_g",
    "soc_correction_g",
    "soc_correction_method",
    "diagnostics",
)


def _integral_j(frame: pd.DataFrame, column: str, where=None) -> float:
    values = frame[column].to_numpy(float) * frame["dt_s"].to_numpy(float)
    if where is not None:
        values = values[np.asarray(where, dtype=bool)]
    return float(values.sum())


def energy_breakdown_mj(frame: pd.DataFrame, energy_fw_max_j: float) -> dict[str, float]:
    """Energy terms over a run [MJ] and the closure residual (paper Figs. 22-24).

    Closure: fuel = engine loss + PGS + CVT + final drive + spin + brake heat + flywheel
    brake + aux + road work (rolling, aero, grade) + net kinetic energy + change in
    flywheel energy. ``flywheel_brake`` is what the flywheel brake dissipated to hold the
    flywheel (0 for a frame without the column ``pwr_fw_brake_w``).
    """
    mj = 1e-6
    pos = lambda col: frame[col].clip(lower=0.0)  # noqa: E731
    dt = frame["dt_s"].to_numpy(float)
    terms = {
        name: _integral_j(frame, col) * mj
        for name, col in (
            ("fuel", "pwr_fuel_w"),
            ("engine_loss", "pwr_loss_engine_w"),
            ("pgs_loss", "pwr_loss_pgs_w"),
            ("cvt_loss", "pwr_loss_cvt_w"),
            ("final_drive_loss", "pwr_loss_fd_w"),
            ("spin_loss", "pwr_spin_w"),
            ("brake_heat", "pwr_brake_w"),
            ("aux", "pwr_aux_w"),
            ("rolling", "pwr_rolling_w"),
            ("aero", "pwr_aero_w"),
            ("grade", "pwr_grade_w"),
            ("kinetic", "pwr_inertia_w"),
        )
    }
    terms["flywheel_brake"] = (
        _integral_j(frame, "pwr_fw_brake_w") * mj if "pwr_fw_brake_w" in frame else 0.0
    )
    terms["flywheel_delta"] = (
        float(frame["soc_end"].iloc[-1] - frame["soc"].iloc[0]) * energy_fw_max_j * mj
        if len(frame)
        else 0.0
    )
    terms["closure_residual"] = terms["fuel"] - sum(terms[s] for s in ENERGY_SINKS)
    # Figs. 22-24: where the engine's work and the braking energy go.
    on = frame["engine_on"].to_numpy(bool)
    engine_work = float(np.sum(pos("pwr_engine_w").to_numpy() * dt)) * mj
    to_flywheel = float(np.sum((-frame["pwr_fw_w"]).clip(lower=0.0).to_numpy() * dt * on)) * mj
    braking = float(np.sum((-frame["pwr_wheel_w"]).clip(lower=0.0).to_numpy() * dt)) * mj
    regen = frame["mode"].to_numpy() == 2
    regen_to_fw = float(np.sum((-frame["pwr_fw_w"]).clip(lower=0.0).to_numpy() * dt * regen)) * mj
    terms["engine_work"] = engine_work
    terms["engine_to_flywheel"] = to_flywheel
    terms["braking_at_wheels"] = braking
    terms["braking_to_flywheel"] = regen_to_fw
    return terms


#: Largest SOC excursion outside [0, 1] that still counts as reached [-].
_SOC_REACHED_TOL = 1e-9


def _admissible_steps(frame: pd.DataFrame) -> int:
    """How many leading steps of ``frame`` are physically possible: a step is not if the
    model marks it infeasible or it would move the SOC outside [0, 1]."""
    bad = np.zeros(len(frame), dtype=bool)
    if "feasible" in frame:
        bad |= ~frame["feasible"].to_numpy(bool)
    soc_end = frame["soc_end"].to_numpy(float)
    bad |= (
        (soc_end < -_SOC_REACHED_TOL) | (soc_end > 1.0 + _SOC_REACHED_TOL) | ~np.isfinite(soc_end)
    )
    return int(np.argmax(bad)) if bad.any() else len(frame)


def summarize(
    params: PSFHV,
    frame: pd.DataFrame,
    *,
    cycle: str,
    strategy: str,
    status: Status = Status.OK,
    message: str = "",
    wall_s: float = math.nan,
    started_s: float | None = None,
    soc_final_target: float | None = None,
    diagnostics: dict | None = None,
    correct_soc: Callable[[float, float], dict] | None = None,
) -> Summary:
    """The summary of a run: fuel [g, L], economy [km/L, L/100 km], SOC, energy [MJ].

    A run that stopped at an impossible step (infeasible, or SOC outside [0, 1]) is
    summarised over the steps before it: fuel and distance up to there, ``soc_final`` the
    last SOC reached, and no fuel economy (the cycle was not completed);
    ``steps_completed`` says how far it got. ``soc_final_target`` [-], if given, adds
    ``soc_final_error`` [-] for a run that went through. ``correct_soc(fuel_g,
    soc_final)`` (a :class:`psfhv_opt.soc_correction.EqualSocCorrection`'s ``correct``),
    if given, adds the fuel at equal final SOC [g] to a run with status ``ok``.
    ``diagnostics`` (what only this strategy reports) is kept in its own field.
    ``started_s`` (a ``time.perf_counter()`` reading), if given, makes ``wall_s`` [s] the
    time from it to the end of the summary, the correction included.
    """
    status = Status(status)
    n_total = len(frame)
    soc_initial = float(frame["soc"].iloc[0])
    completed = _admissible_steps(frame)
    frame = frame.iloc[:completed]
    distance_km = float(np.sum(frame["speed_mps"].to_numpy() * frame["dt_s"].to_numpy()) / 1e3)
    fuel_g = _integral_j(frame, "fuel_rate_g_s")
    fuel_l = fuel_g / 1e3 / params.fuel.density_kg_per_l
    energy = energy_breakdown_mj(frame, params.flywheel.energy_max_j)
    soc_final = float(frame["soc_end"].iloc[-1]) if completed else soc_initial
    summary = {
        "cycle": cycle,
        "strategy": strategy,
        "distance_km": distance_km,
        "duration_s": float(frame["dt_s"].sum()),
        "fuel_g": fuel_g,
        "fuel_l": fuel_l,
        "fuel_economy_km_per_l": distance_km / fuel_l if fuel_l > 0 else math.inf,
        "fuel_l_per_100km": 100.0 * fuel_l / distance_km if distance_km > 0 else math.nan,
        "soc_initial": soc_initial,
        "soc_final": soc_final,
        "status": status,
        "message": message,
        "wall_s": float(wall_s),
        "energy_mj": energy,
        "engine_on_fraction": float(frame["engine_on"].mean()) if completed else math.nan,
    }
    if completed < n_total:
        summary.update(
            fuel_economy_km_per_l=math.nan, fuel_l_per_100km=math.nan, steps_completed=completed
        )
    elif soc_final_target is not None:
        summary["soc_final_error"] = soc_final - float(soc_final_target)
    if energy["fuel"] > 0:
        summary["share_fuel_to_engine_work"] = energy["engine_work"] / energy["fuel"]
    if energy["engine_work"] > 0:
        summary["share_engine_work_to_flywheel"] = (
            energy["engine_to_flywheel"] / energy["engine_work"]
        )
    if energy["braking_at_wheels"] > 0:
        summary["share_braking_to_flywheel"] = (
            energy["braking_to_flywheel"] / energy["braking_at_wheels"]
        )
    if correct_soc is not None and status is Status.OK:
        summary.update(correct_soc(fuel_g, soc_final))
    summary["diagnostics"] = Summary(diagnostics or {})
    if started_s is not None:
        summary["wall_s"] = time.perf_counter() - started_s
    return Summary(summary)


def json_safe(value):
    """``value`` (dicts, lists, numpy scalars) as plain JSON types; non-finite numbers
    become None (JSON has no NaN)."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, StrEnum):
        return value.value
    return value


def _split_diagnostics(summary: dict) -> dict:
    """A summary read from a file written before the ``diagnostics`` field: every key that
    :func:`summarize` does not write moves into ``diagnostics``."""
    if "diagnostics" in summary or "status" not in summary:
        return summary
    common = {k: v for k, v in summary.items() if k in SUMMARY_KEYS}
    common["diagnostics"] = {k: v for k, v in summary.items() if k not in SUMMARY_KEYS}
    return common


@dataclass
class Result:
    """A strategy's run: ``timeseries`` (one row per step) and ``summary`` (a read-only
    dict built by :func:`summarize`; the strategy's own numbers in ``diagnostics``)."""

    timeseries: pd.DataFrame
    summary: Summary = field(default_factory=Summary)
    #: DP's cost-to-go of every step (SOC [-] in, g out), kept only by
    #: ``dp.solve(keep_values=True)`` on the numpy path so that a diagnostic steered by
    #: it (``ecms-oracle``) need not run the backward pass again; never saved.
    value_functions: list | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.summary, Summary):
            summary = dict(self.summary)
            if isinstance(summary.get("diagnostics"), dict):
                summary["diagnostics"] = Summary(summary["diagnostics"])
            self.summary = Summary(summary)

    @property
    def status(self) -> Status:
        """How the run ended (:class:`Status`)."""
        return Status(self.summary["status"])

    @property
    def diagnostics(self) -> dict:
        """What only this strategy reports (empty for a plain replay)."""
        return self.summary.get("diagnostics", {})

    @property
    def ok(self) -> bool:
        return self.summary.get("status") == Status.OK

    def to_json_dict(self) -> dict:
        """The summary as plain JSON types (non-finite numbers become null)."""
        return json_safe(self.summary)

    def save(self, path: str | Path) -> Path:
        """Write the time series (``.parquet`` or ``.csv``) and the summary beside it
        (``.json``)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix == ".parquet":
            self.timeseries.to_parquet(path, index=False)
        elif path.suffix == ".csv":
            self.timeseries.to_csv(path, index=False)
        else:
            raise ValueError(f"result path {str(path)!r}: the suffix must be .parquet or .csv")
        path.with_suffix(".json").write_text(json.dumps(self.to_json_dict(), indent=2))
        return path

    @classmethod
    def load(cls, path: str | Path) -> "Result":
        """Read a Result written by :meth:`save`."""
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"result file {str(path)!r} does not exist")
        frame = pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path)
        meta = path.with_suffix(".json")
        summary = json.loads(meta.read_text()) if meta.is_file() else {}
        if summary.get("status") in tuple(Status):
            summary["status"] = Status(summary["status"])
        return cls(frame, _split_diagnostics(summary))
