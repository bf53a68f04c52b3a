"""Parallel HEV (P2): engine - clutch - 49 kW motor - the conventional car's gearbox.

The motor sits on the gearbox input shaft. Candidates per step, in each of the five
gears: engine off (electric drive, or regeneration down to the motor's torque limit with
the friction brake taking the rest), and engine on (clutch closed, engine at the input
speed) at ``engine_torque_points`` torques from motoring to WOT, the motor making up the
difference (load-point shifting). The 700 W auxiliary load is on the battery.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from psfhv_opt.components import engine as engine_model
from psfhv_opt.params import PSFHV, RPM_TO_RAD_S, default_params
import psfhv_opt.vehicles.electric_machine as em
from psfhv_opt.vehicles.battery import Battery, evaluate_battery
from psfhv_opt.vehicles.common import (
    ENGINE_MASS_KG,
    GLIDER_MASS_KG,
    SharedGlider,
    Gearbox,
    WheelDemand,
    gearbox_input,
    wheel_side_power_w,
)

__all__ = ["ParallelHEV"]


def _default_motor() -> em.ElectricMachine:
    # Appendix B: 49 kW, 60 kg; on the input shaft, so it shares the engine's speed range.
    return em.ElectricMachine(
        power_max_w=49e3, torque_max_nm=200.0, speed_max_rpm=6500.0, mass_kg=60.0
    )


def _default_battery() -> Battery:
    return Battery(power_max_w=50e3, mass_kg=210.0)  # Appendix B: 50 kW, 210 kg


@dataclass(frozen=True)
class ParallelHEV(SharedGlider):
    """Glider, engine and fuel of the PS-FHV; Appendix B gearbox, motor and battery."""

    base: PSFHV = field(default_factory=default_params)
    gearbox: Gearbox = field(default_factory=Gearbox)
    motor: em.ElectricMachine = field(default_factory=_default_motor)
    battery: Battery = field(default_factory=_default_battery)
    engine_torque_points: int = 21
    launch_speed_rpm: float = 2500.0  # full throttle: engine held here by the slipping clutch
    name: str = "parallel_hev"
    label: str = "Parallel HEV (P2)"

    def __post_init__(self) -> None:
        if not isinstance(self.engine_torque_points, int) or self.engine_torque_points < 2:
            raise ValueError(
                f"engine_torque_points = {self.engine_torque_points!r}: must be an integer >= 2"
            )

    @property
    def mass_breakdown_kg(self) -> dict:
        return {
            "glider": GLIDER_MASS_KG,
            "engine": ENGINE_MASS_KG,
            "transmission": self.gearbox.mass_kg,
            "motor": self.motor.mass_kg,
            "battery": self.battery.mass_kg,
        }

    @property
    def n_candidates_per_gear(self) -> int:
        return 2 + self.engine_torque_points

    def candidates(self, demand: WheelDemand) -> dict:
        """Arrays (n, G * (2 + J)): per gear, engine off (regenerating, then friction brake
        only) and J engine torques."""
        eng, aux_w = self.engine, self.vehicle.aux_power_w
        n_gears, n_torque = len(self.gearbox.ratios), self.engine_torque_points
        omega_in, torque_in = gearbox_input(
            self.gearbox, demand.omega_wheel_rad_s, demand.torque_wheel_nm
        )
        # (n, G, 2 + J): candidates 0 and 1 of each gear are engine off
        w = omega_in[:, :, None]
        index = np.arange(2 + n_torque)[None, None, :]
        on = index > 1
        # candidate 1: the motor does not regenerate (a full battery), the brake takes all
        t_in = np.where(index == 1, np.maximum(torque_in[:, :, None], 0.0), torque_in[:, :, None])
        omega_e_map = np.clip(w, eng.omega_idle_rad_s, eng.omega_max_rad_s)
        t_mot = engine_model.motoring_torque_nm(eng, omega_e_map)
        t_wot = engine_model.wot_torque_nm(eng, omega_e_map)
        share = np.concatenate([[0.0, 0.0], np.linspace(0.0, 1.0, n_torque)])[None, None, :]
        torque_e = np.where(on, t_mot + share * (t_wot - t_mot), 0.0)
        omega_e = np.where(on, w, 0.0)
        t_limit = em.torque_max_nm(self.motor, w)
        torque_m = np.maximum(t_in - torque_e, -t_limit)
        pwr_in = (torque_e + torque_m) * w
        pwr_wheel_side = wheel_side_power_w(pwr_in, self.gearbox.efficiency)
        pwr_m_elec = em.electrical_power_w(self.motor, w, torque_m)
        pwr_term = pwr_m_elec + aux_w
        batt = evaluate_battery(self.battery, pwr_term)
        pwr_fuel = np.where(on, engine_model.fuel_power_w(eng, omega_e_map, torque_e), 0.0)
        pwr_engine = torque_e * omega_e
        feasible = (
            (torque_m <= t_limit + 1e-9)
            & (w <= self.motor.omega_max_rad_s)
            & batt["feasible"]
            & (~on | ((w >= eng.omega_idle_rad_s) & (w <= eng.omega_max_rad_s)))
        )
        full = w.shape[:2] + (2 + n_torque,)
        shape = (demand.n_steps, n_gears * (2 + n_torque))
        flat = lambda x: np.broadcast_to(x, full).reshape(shape)  # noqa: E731
        gear = np.arange(1, n_gears + 1)[None, :, None]
        return {
            "pwr_fuel_w": flat(pwr_fuel),
            "pwr_batt_chem_w": flat(batt["pwr_batt_chem_w"]),
            "soc_rate_per_s": flat(batt["soc_rate_per_s"]),
            "feasible": flat(feasible),
            "pwr_loss_engine_w": flat(pwr_fuel - pwr_engine),
            "pwr_loss_clutch_w": np.zeros(shape),
            "pwr_loss_transmission_w": flat(pwr_in - pwr_wheel_side),
            "pwr_loss_motor_w": flat(pwr_m_elec - torque_m * w),
            "pwr_loss_generator_w": np.zeros(shape),
            "pwr_loss_battery_w": flat(batt["pwr_loss_battery_w"]),
            "pwr_brake_w": flat(pwr_wheel_side - demand.pwr_wheel_w[:, None, None]),
            "pwr_aux_w": np.full(shape, aux_w),
            "pwr_engine_w": flat(pwr_engine),
            "omega_e_rad_s": flat(omega_e),
            "torque_e_nm": flat(torque_e),
            "torque_m_nm": flat(torque_m),
            "omega_m_rad_s": flat(w),
            "pwr_batt_term_w": flat(pwr_term),
            "gear": flat(gear),
            "engine_on": flat(on),
        }

    def max_wheel_force_n(self, speed_mps: float) -> float:
        """Full-throttle force at the tyres [N]: engine WOT plus motor within battery power."""
        eng, aux_w = self.engine, self.vehicle.aux_power_w
        ratios = self.gearbox.overall_ratios
        omega_in = speed_mps / self.vehicle.wheel_radius_m * ratios
        launch_w = self.launch_speed_rpm * RPM_TO_RAD_S
        slip = (np.arange(ratios.size) == 0) & (omega_in < launch_w)
        omega_e = np.where(slip, launch_w, omega_in)
        engine_ok = (omega_e <= eng.omega_max_rad_s) & (slip | (omega_in >= eng.omega_idle_rad_s))
        torque_e = np.where(
            engine_ok,
            engine_model.wot_torque_nm(
                eng, np.clip(omega_e, eng.omega_idle_rad_s, eng.omega_max_rad_s)
            ),
            0.0,
        )
        share = np.linspace(0.0, 1.0, 201)[None, :]
        w = omega_in[:, None]
        torque_m = share * em.torque_max_nm(self.motor, w)
        within = em.electrical_power_w(self.motor, w, torque_m) + aux_w <= self.battery.power_max_w
        torque_m = np.max(np.where(within, torque_m, 0.0), axis=1)
        torque_m = np.where(omega_in <= self.motor.omega_max_rad_s, torque_m, 0.0)
        force = (
            (torque_e + torque_m) * ratios * self.gearbox.efficiency / self.vehicle.wheel_radius_m
        )
        return float(np.max(force))
