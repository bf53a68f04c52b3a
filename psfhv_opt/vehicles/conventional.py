"""Conventional car: the PS-FHV's engine with the 5-speed manual of Appendix B.

Candidates per step are the five gears. In gear the engine turns with the input shaft;
below idle speed the clutch slips in the launch gears (engine at idle, slip loss
T (w_idle - w_in)) and is open otherwise. While braking the engine goes to fuel cut
(its motoring torque) and the friction brake takes the rest. The 700 W auxiliary load
is on the engine (alternator), also at standstill, where the engine idles.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from psfhv_opt.components import engine as engine_model
from psfhv_opt.params import PSFHV, RPM_TO_RAD_S, default_params
from psfhv_opt.vehicles.common import (
    ENGINE_MASS_KG,
    GLIDER_MASS_KG,
    SharedGlider,
    Gearbox,
    WheelDemand,
    gearbox_input,
    wheel_side_power_w,
)

__all__ = ["ConventionalCar", "engine_on_gear"]


@dataclass(frozen=True)
class ConventionalCar(SharedGlider):
    """Glider, engine and fuel of the PS-FHV; gearbox of Appendix B."""

    base: PSFHV = field(default_factory=default_params)
    gearbox: Gearbox = field(default_factory=Gearbox)
    launch_gears: int = 1  # gears in which the clutch may slip below idle speed
    launch_speed_rpm: float = 2500.0  # engine speed held by the slipping clutch at full throttle
    #: fixed shift schedule: gear i+1 from these speeds up [km/h]
    shift_speeds_kmh: tuple[float, ...] = (0.0, 20.0, 35.0, 55.0, 75.0)
    name: str = "conventional"
    label: str = "Conventional (5-speed MT)"
    battery: None = None

    def __post_init__(self) -> None:
        if not 1 <= self.launch_gears <= len(self.gearbox.ratios):
            raise ValueError(
                f"launch_gears = {self.launch_gears!r}: allowed range is "
                f"[1, {len(self.gearbox.ratios)}]"
            )
        if len(self.shift_speeds_kmh) != len(self.gearbox.ratios) or any(
            np.diff(self.shift_speeds_kmh) <= 0
        ):
            raise ValueError(
                f"shift_speeds_kmh = {self.shift_speeds_kmh!r}: needs one increasing "
                f"speed per gear ({len(self.gearbox.ratios)})"
            )

    @property
    def mass_breakdown_kg(self) -> dict:
        return {
            "glider": GLIDER_MASS_KG,
            "engine": ENGINE_MASS_KG,
            "transmission": self.gearbox.mass_kg,
        }

    def candidates(self, demand: WheelDemand) -> dict:
        """The five gears as candidates: arrays (n, 5), powers [W], speeds [rad/s]."""
        return engine_on_gear(
            self,
            demand.omega_wheel_rad_s,
            demand.torque_wheel_nm,
            demand.speed_mps,
            demand.pwr_wheel_w,
        )

    def scheduled_gear_index(self, speed_mps) -> np.ndarray:
        """Gear index [0..G-1] of the fixed shift schedule at speed [m/s]."""
        speeds = np.asarray(self.shift_speeds_kmh) / 3.6
        return np.clip(
            np.searchsorted(speeds, np.asarray(speed_mps), side="right") - 1, 0, speeds.size - 1
        )

    def max_wheel_force_n(self, speed_mps: float) -> float:
        """Full-throttle force at the tyres [N] in the best gear at speed [m/s]."""
        eng = self.engine
        omega_in = speed_mps / self.vehicle.wheel_radius_m * self.gearbox.overall_ratios
        slip = (np.arange(omega_in.size) < self.launch_gears) & (
            omega_in < self.launch_speed_rpm * RPM_TO_RAD_S
        )
        omega_e = np.where(
            slip, self.launch_speed_rpm * RPM_TO_RAD_S, np.maximum(omega_in, eng.omega_idle_rad_s)
        )
        ok = (omega_e <= eng.omega_max_rad_s) & (slip | (omega_in >= eng.omega_idle_rad_s))
        torque = engine_model.wot_torque_nm(eng, omega_e) - self.vehicle.aux_power_w / omega_e
        force = (
            torque
            * self.gearbox.overall_ratios
            * self.gearbox.efficiency
            / self.vehicle.wheel_radius_m
        )
        return float(np.max(np.where(ok, force, 0.0)))


def engine_on_gear(car, omega_wheel_rad_s, torque_wheel_nm, speed_mps, pwr_wheel_w) -> dict:
    """Engine driving through the gearbox in every gear (no electric machine)."""
    eng, aux_w = car.engine, car.vehicle.aux_power_w
    omega_in, torque_in = gearbox_input(car.gearbox, omega_wheel_rad_s, torque_wheel_nm)
    speed = np.asarray(speed_mps, dtype=float)[:, None]
    gears = np.arange(omega_in.shape[1])[None, :]
    locked = omega_in >= eng.omega_idle_rad_s
    launch = ~locked & (gears < car.launch_gears) & (torque_in > 0) & (speed > 0)
    declutched = ~locked & ~launch & (torque_in <= 0)
    omega_e = np.where(locked, omega_in, eng.omega_idle_rad_s)
    torque_clutch = np.where(locked | launch, torque_in, 0.0)
    torque_e = np.maximum(
        torque_clutch + aux_w / omega_e,
        np.where(locked, engine_model.motoring_torque_nm(eng, omega_e), -np.inf),
    )
    torque_clutch = torque_e - aux_w / omega_e
    pwr_in = torque_clutch * omega_in
    pwr_wheel_side = wheel_side_power_w(pwr_in, car.gearbox.efficiency)
    pwr_fuel = engine_model.fuel_power_w(eng, omega_e, torque_e)
    pwr_engine = torque_e * omega_e
    feasible = (
        (locked | launch | declutched)
        & (omega_e <= eng.omega_max_rad_s)
        & (torque_e <= engine_model.wot_torque_nm(eng, omega_e) + 1e-9)
    )
    zero = np.zeros_like(omega_in)
    return {
        "pwr_fuel_w": pwr_fuel,
        "pwr_batt_chem_w": zero,
        "soc_rate_per_s": zero,
        "feasible": feasible,
        "pwr_loss_engine_w": pwr_fuel - pwr_engine,
        "pwr_loss_clutch_w": torque_clutch * (omega_e - omega_in),
        "pwr_loss_transmission_w": pwr_in - pwr_wheel_side,
        "pwr_loss_motor_w": zero,
        "pwr_loss_generator_w": zero,
        "pwr_loss_battery_w": zero,
        "pwr_brake_w": pwr_wheel_side - np.asarray(pwr_wheel_w, dtype=float)[:, None],
        "pwr_aux_w": zero + aux_w,
        "pwr_engine_w": pwr_engine,
        "omega_e_rad_s": omega_e,
        "torque_e_nm": torque_e,
        "gear": np.broadcast_to(gears + 1, omega_in.shape),
        "engine_on": np.ones_like(omega_in, dtype=bool),
    }
