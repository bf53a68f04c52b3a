"""What the comparison vehicles share: masses, wheel demand, gearbox, candidate tables, Result.

Every vehicle model turns the wheel demand of a cycle into a *candidate table*: for each
step k and each candidate control u, arrays of shape (n_steps, U) with the fuel power,
the battery's chemical power and SOC rate, a feasibility mask and every loss. Strategies
(:mod:`psfhv_opt.vehicles.control`) only choose one candidate per step; the replay here
picks the chosen columns, integrates the SOC and builds the same
:class:`psfhv_opt.result.Result` as the PS-FHV strategies.

Energy balance of every candidate (powers [W]):

    P_fuel + P_batt_chem = sum(LOSS_KEYS) + P_wheel,   P_wheel = inertia + rolling + aero + grade
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np
import pandas as pd

from psfhv_opt.components.road_load import grade_angle_rad, road_demand
from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import Fuel, Vehicle
from psfhv_opt.result import Result, Status, Summary

__all__ = [
    "SharedGlider",
    "GLIDER_MASS_KG",
    "ENGINE_MASS_KG",
    "LOSS_KEYS",
    "LOSS_GROUPS",
    "Gearbox",
    "WheelDemand",
    "wheel_demand",
    "gearbox_input",
    "wheel_side_power_w",
    "replay",
    "loss_groups_mj",
]

#: Table 2: the PS-FHV's "vehicle" mass, read as the glider shared by all four cars (A1).
GLIDER_MASS_KG = 1221.0
#: Table 2: the engine shared by all four cars.
ENGINE_MASS_KG = 331.0

#: Loss and sink columns [W] of a candidate table; with P_wheel they sum to fuel + battery.
LOSS_KEYS = (
    "pwr_loss_engine_w",
    "pwr_loss_clutch_w",
    "pwr_loss_transmission_w",
    "pwr_loss_motor_w",
    "pwr_loss_generator_w",
    "pwr_loss_battery_w",
    "pwr_brake_w",
    "pwr_aux_w",
)

#: Fig. 26 categories -> energy terms of :func:`loss_groups_mj`.
LOSS_GROUPS = {
    "engine": ("engine_loss",),
    "transmission": ("clutch_loss", "transmission_loss"),
    "electric_machines": ("motor_loss", "generator_loss"),
    "storage": ("battery_loss",),
    "brake": ("brake_heat",),
    "aux": ("aux",),
    "road": ("rolling", "aero", "grade"),
}


class SharedGlider:
    """The PS-FHV's glider, engine and fuel with a vehicle's own mass (Appendix B).

    A subclass (a frozen dataclass with a ``base: PSFHV`` field) defines
    ``mass_breakdown_kg`` [kg]; the test mass and the road-load vehicle follow from it.
    """

    @property
    def mass_kg(self) -> float:
        return float(sum(self.mass_breakdown_kg.values()))

    @property
    def vehicle(self):
        return dataclasses.replace(self.base.vehicle, mass_kg=self.mass_kg)

    @property
    def engine(self):
        return self.base.engine

    @property
    def fuel(self):
        return self.base.fuel


@dataclass(frozen=True)
class Gearbox:
    """Manual gearbox with final drive (Appendix B): ratios [-], overall efficiency [-]."""

    ratios: tuple[float, ...] = (3.57, 2.0, 1.33, 1.0, 0.75)
    final_drive: float = 3.77
    efficiency: float = 0.92  # Appendix B, gearbox and final drive together
    mass_kg: float = 114.0

    def __post_init__(self) -> None:
        ratios = tuple(float(r) for r in self.ratios)
        object.__setattr__(self, "ratios", ratios)
        if not ratios or any(not (math.isfinite(r) and r > 0) for r in ratios):
            raise ValueError(f"gearbox.ratios = {self.ratios!r}: need positive finite ratios")
        if not (math.isfinite(self.final_drive) and self.final_drive > 0):
            raise ValueError(f"gearbox.final_drive = {self.final_drive!r}: must be > 0")
        if not 0.5 <= self.efficiency <= 1.0:
            raise ValueError(f"gearbox.efficiency = {self.efficiency!r}: allowed range is [0.5, 1]")

    @property
    def overall_ratios(self) -> np.ndarray:
        return np.asarray(self.ratios) * self.final_drive


@dataclass(frozen=True)
class WheelDemand:
    """Per-step motion and wheel demand of a cycle for one vehicle mass (SI units)."""

    dt_s: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    omega_wheel_rad_s: np.ndarray
    torque_wheel_nm: np.ndarray
    pwr_wheel_w: np.ndarray
    pwr_inertia_w: np.ndarray
    pwr_rolling_w: np.ndarray
    pwr_aero_w: np.ndarray
    pwr_grade_w: np.ndarray
    time_s: np.ndarray

    @property
    def n_steps(self) -> int:
        return int(self.dt_s.size)


def wheel_demand(vehicle: Vehicle, cycle: DriveCycle) -> WheelDemand:
    """Wheel speed [rad/s], torque [N m] and power terms [W] of a cycle, from the road
    demand every vehicle shares (:func:`psfhv_opt.components.road_load.road_demand`)."""
    accel = cycle.step_accel_mps2
    road = road_demand(
        vehicle, cycle.step_speed_mps, accel, grade_angle_rad(cycle.step_grade_percent)
    )
    return WheelDemand(
        dt_s=cycle.dt_s,
        speed_mps=road.speed_mps,
        accel_mps2=accel,
        omega_wheel_rad_s=road.omega_wheel_rad_s,
        torque_wheel_nm=road.torque_wheel_nm,
        pwr_wheel_w=road.pwr_wheel_w,
        pwr_inertia_w=road.pwr_inertia_w,
        pwr_rolling_w=road.pwr_rolling_w,
        pwr_aero_w=road.pwr_aero_w,
        pwr_grade_w=road.pwr_grade_w,
        time_s=cycle.time_s[:-1],
    )


def gearbox_input(gearbox: Gearbox, omega_wheel_rad_s, torque_wheel_nm):
    """Input-shaft speed [rad/s] and torque [N m] per gear, shape (n, G).

    The efficiency divides the torque when the wheels are driven and multiplies it when
    they drive the input (braking).
    """
    ratio = gearbox.overall_ratios[None, :]
    omega = np.asarray(omega_wheel_rad_s, dtype=float)[:, None] * ratio
    torque_w = np.asarray(torque_wheel_nm, dtype=float)[:, None]
    eta = gearbox.efficiency
    torque = np.where(torque_w >= 0, torque_w / (ratio * eta), torque_w * eta / ratio)
    return omega, torque


def wheel_side_power_w(pwr_in_w, efficiency: float):
    """Power [W] reaching the wheels from a transmission input power [W] (x eta, / eta back)."""
    pwr = np.asarray(pwr_in_w, dtype=float)
    return np.where(pwr >= 0, pwr * efficiency, pwr / efficiency)


def _pick(table: dict, key: str, choice: np.ndarray) -> np.ndarray:
    values = np.asarray(table[key])
    n = choice.size
    if values.ndim == 0:
        return np.full(n, float(values))
    values = np.broadcast_to(values, (n, values.shape[-1]) if values.ndim else (n, 1))
    return np.take_along_axis(values, choice[:, None], axis=1)[:, 0]


def _energy_mj(frame: pd.DataFrame, battery_energy_j: float) -> dict:
    dt = frame["dt_s"].to_numpy(float)
    integral = lambda col: float(np.sum(frame[col].to_numpy(float) * dt)) * 1e-6  # noqa: E731
    terms = {"fuel": integral("pwr_fuel_w"), "battery_chemical": integral("pwr_batt_chem_w")}
    for key in LOSS_KEYS:
        name = key[len("pwr_") : -len("_w")].replace("loss_", "") + "_loss"
        terms[{"brake_loss": "brake_heat", "aux_loss": "aux"}.get(name, name)] = integral(key)
    for name in ("inertia", "rolling", "aero", "grade"):
        terms["kinetic" if name == "inertia" else name] = integral(f"pwr_{name}_w")
    terms["battery_delta"] = (
        float(frame["soc_end"].iloc[-1] - frame["soc"].iloc[0]) * battery_energy_j * 1e-6
    )
    sinks = [k for k in terms if k not in ("fuel", "battery_chemical", "battery_delta")]
    terms["closure_residual"] = (
        terms["fuel"] + terms["battery_chemical"] - sum(terms[k] for k in sinks)
    )
    return terms


def loss_groups_mj(energy_mj: dict) -> dict:
    """Fig. 26 categories [MJ] from an ``energy_mj`` summary dict."""
    return {
        group: float(sum(energy_mj.get(t, 0.0) for t in terms))
        for group, terms in LOSS_GROUPS.items()
    }


def replay(
    vehicle,
    demand: WheelDemand,
    table: dict,
    choice,
    soc_initial: float,
    *,
    cycle_name: str,
    strategy: str,
    start_time: float,
    diagnostics: dict | None = None,
    decode: dict | None = None,
    soc_correction_factor: float | None = None,
    soc_final_tol: float | None = None,
) -> Result:
    """Result of the chosen candidate per step: picked columns, SOC, summary.

    ``vehicle`` provides ``name``, ``fuel`` (Fuel), ``battery`` (or None). The run is
    ``infeasible`` if a chosen candidate is infeasible or the SOC leaves the window.
    With a battery and ``soc_correction_factor`` s [-], the summary adds
    ``fuel_g_soc_corrected``: the fuel plus s E_chem / LHV for the battery's net chemical
    energy E_chem; a run that ends more than ``soc_final_tol`` [-] from its initial SOC
    is ``soc_window_missed``.
    """
    choice = np.asarray(choice, dtype=np.int64)
    n = demand.n_steps
    if choice.shape != (n,):
        raise ValueError(f"choice has shape {choice.shape}; the cycle has {n} steps")
    keys = (
        ("pwr_fuel_w", "pwr_batt_chem_w", "soc_rate_per_s")
        + LOSS_KEYS
        + tuple(
            k
            for k in table
            if k.startswith(
                (
                    "omega_",
                    "torque_",
                    "speed_",
                    "gear",
                    "engine_on",
                    "pwr_engine_w",
                    "pwr_batt_term_w",
                )
            )
        )
    )
    frame = pd.DataFrame(
        {
            "time_s": demand.time_s,
            "dt_s": demand.dt_s,
            "speed_mps": demand.speed_mps,
            "speed_kmh": demand.speed_mps * 3.6,
            "accel_mps2": demand.accel_mps2,
        }
    )
    for key in dict.fromkeys(keys):
        frame[key] = _pick(table, key, choice)
    for key, values in (decode or {}).items():
        frame[key] = values
    for name in ("wheel", "inertia", "rolling", "aero", "grade"):
        frame[f"pwr_{name}_w"] = getattr(demand, f"pwr_{name}_w")
    frame["candidate"] = choice
    fuel: Fuel = vehicle.fuel
    frame["fuel_rate_g_s"] = frame["pwr_fuel_w"] / fuel.lower_heating_value_j_per_kg * 1e3
    soc = soc_initial + np.concatenate([[0.0], np.cumsum(frame["soc_rate_per_s"] * demand.dt_s)])
    frame["soc"], frame["soc_end"] = soc[:-1], soc[1:]
    feasible = _pick(table, "feasible", choice).astype(bool)
    status, message = Status.OK, ""
    battery = vehicle.battery
    if not feasible.all():
        k = int(np.flatnonzero(~feasible)[0])
        status, message = (
            Status.INFEASIBLE,
            (
                f"step {k} (t = {demand.time_s[k]:g} s, v = "
                f"{demand.speed_mps[k] * 3.6:.1f} km/h): the chosen "
                "candidate is infeasible"
            ),
        )
    elif battery is not None:
        out = (soc < battery.soc_min - 1e-9) | (soc > battery.soc_max + 1e-9)
        if out.any():
            k = int(np.flatnonzero(out)[0])
            status, message = (
                Status.INFEASIBLE,
                (
                    f"battery SOC {soc[k]:.4f} leaves the window "
                    f"[{battery.soc_min}, {battery.soc_max}] at step {k}"
                ),
            )
    distance_km = float(np.sum(demand.speed_mps * demand.dt_s) / 1e3)
    fuel_g = float(np.sum(frame["fuel_rate_g_s"] * demand.dt_s))
    fuel_l = fuel_g / 1e3 / fuel.density_kg_per_l
    energy = _energy_mj(frame, battery.energy_j if battery is not None else 0.0)
    summary = {
        "vehicle": vehicle.name,
        "cycle": cycle_name,
        "strategy": strategy,
        "distance_km": distance_km,
        "duration_s": float(np.sum(demand.dt_s)),
        "fuel_g": fuel_g,
        "fuel_l": fuel_l,
        "fuel_economy_km_per_l": distance_km / fuel_l if fuel_l > 0 else math.inf,
        "fuel_l_per_100km": 100.0 * fuel_l / distance_km if distance_km > 0 else math.nan,
        "soc_initial": float(soc[0]),
        "soc_final": float(soc[-1]),
        "status": status,
        "message": message,
        "mass_kg": vehicle.mass_kg,
        "energy_mj": energy,
        "losses_mj": loss_groups_mj(energy),
        "closure_residual_rel": abs(energy["closure_residual"]) / max(energy["fuel"], 1e-12),
    }
    if battery is not None and soc_correction_factor is not None:
        summary["soc_final_error"] = float(soc[-1] - soc[0])
        fuel_corr = (
            fuel_g
            + soc_correction_factor
            * energy["battery_chemical"]
            * 1e6
            / fuel.lower_heating_value_j_per_kg
            * 1e3
        )
        litres = fuel_corr / 1e3 / fuel.density_kg_per_l
        summary.update(
            soc_correction_factor=float(soc_correction_factor),
            fuel_g_soc_corrected=fuel_corr,
            fuel_economy_soc_corrected_km_per_l=(distance_km / litres if litres > 0 else math.inf),
        )
        if (
            status is Status.OK
            and soc_final_tol is not None
            and abs(summary["soc_final_error"]) > soc_final_tol + 1e-9
        ):
            status = Status.SOC_WINDOW_MISSED
            message = (
                f"final SOC {soc[-1]:.5f} is not within {soc_final_tol} of the initial {soc[0]}"
            )
    summary.update(
        status=status,
        message=message,
        diagnostics=Summary(diagnostics or {}),
        wall_s=time.perf_counter() - start_time,
    )
    return Result(frame, Summary(summary))
