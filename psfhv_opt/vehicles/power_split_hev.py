"""Power-split HEV (THS-type, input split): one planetary gear set, generator, motor.

Engine on the carrier, generator (MG1, 15 kW) on the sun, ring to the final drive with
the motor (MG2, 30 kW) on the ring (Appendix B powers; layout of the first-generation
Prius, which had the same 30/15 kW machines). Willis: (1 + rho) w_e = w_r + rho w_g,
rho = z_sun / z_ring. The generator reacts T_g = -rho/(1+rho) T_e and the ring receives
T_e/(1+rho). Candidates per step: engine off (the one-way clutch holds the carrier, the
generator idles at w_g = -w_r/rho) and engine on at a grid of engine speeds x fractions
of WOT torque, the motor making up the ring torque. The 700 W auxiliary load is on the
battery. The planetary set is lossless; the ring-to-wheel path (reduction and final
drive) has one efficiency.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from psfhv_opt.components import engine as engine_model
from psfhv_opt.params import PSFHV, default_params
import psfhv_opt.vehicles.electric_machine as em
from psfhv_opt.vehicles.battery import Battery, evaluate_battery
from psfhv_opt.vehicles.common import (
    ENGINE_MASS_KG,
    GLIDER_MASS_KG,
    SharedGlider,
    WheelDemand,
    wheel_side_power_w,
)

__all__ = ["PowerSplitHEV"]


def _default_motor() -> em.ElectricMachine:
    # Appendix B: 30 kW, 57 kg; torque and speed of the 1997 Prius MG2 (305 N m, 6000 rpm).
    return em.ElectricMachine(
        power_max_w=30e3, torque_max_nm=305.0, speed_max_rpm=6000.0, mass_kg=57.0
    )


def _default_generator() -> em.ElectricMachine:
    # Appendix B: 15 kW, 33 kg; 57 N m reacts the engine's 201 N m at rho = 0.385.
    return em.ElectricMachine(
        power_max_w=15e3, torque_max_nm=57.0, speed_max_rpm=10000.0, mass_kg=33.0
    )


def _default_battery() -> Battery:
    return Battery(power_max_w=51e3, mass_kg=138.0)  # Appendix B: 51 kW, 138 kg


@dataclass(frozen=True)
class PowerSplitHEV(SharedGlider):
    """Glider, engine and fuel of the PS-FHV; Appendix B machines and battery."""

    base: PSFHV = field(default_factory=default_params)
    motor: em.ElectricMachine = field(default_factory=_default_motor)
    generator: em.ElectricMachine = field(default_factory=_default_generator)
    battery: Battery = field(default_factory=_default_battery)
    rho: float = 30.0 / 78.0  # sun/ring teeth of the Prius set
    final_drive: float = 3.93  # ring speed / wheel speed (1997 Prius)
    driveline_efficiency: float = 0.96  # ring to wheels: 0.98 reduction x 0.98 final drive
    engine_speed_points: int = 16
    engine_torque_points: int = 12
    name: str = "power_split_hev"
    label: str = "Power-split HEV"

    def __post_init__(self) -> None:
        for name in ("engine_speed_points", "engine_torque_points"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 2:
                raise ValueError(f"{name} = {value!r}: must be an integer >= 2")
        if not 0.1 <= self.rho <= 1.0:
            raise ValueError(f"rho = {self.rho!r}: allowed range is [0.1, 1]")
        if not 0.5 <= self.driveline_efficiency <= 1.0:
            raise ValueError(
                f"driveline_efficiency = {self.driveline_efficiency!r}: allowed range is [0.5, 1]"
            )

    @property
    def mass_breakdown_kg(self) -> dict:
        return {
            "glider": GLIDER_MASS_KG,
            "engine": ENGINE_MASS_KG,
            "motor": self.motor.mass_kg,
            "generator": self.generator.mass_kg,
            "battery": self.battery.mass_kg,
        }

    def engine_points(self, speed_points: int | None = None, torque_points: int | None = None):
        """Engine-on candidate speeds [rad/s] and WOT fractions [-], flattened (I*J,)."""
        eng = self.engine
        speeds = np.linspace(
            eng.omega_idle_rad_s, eng.omega_max_rad_s, speed_points or self.engine_speed_points
        )
        shares = np.linspace(0.0, 1.0, (torque_points or self.engine_torque_points) + 1)[1:]
        grid_w, grid_s = np.meshgrid(speeds, shares, indexing="ij")
        return grid_w.ravel(), grid_s.ravel()

    def _evaluate(self, omega_r, torque_r_req, pwr_wheel, omega_e, torque_e, on):
        """Everything at ring speed/torque demand and engine point (broadcasting arrays)."""
        rho, aux_w = self.rho, self.vehicle.aux_power_w
        eng = self.engine
        omega_g = ((1.0 + rho) * omega_e - omega_r) / rho
        torque_g = -rho / (1.0 + rho) * torque_e
        t_m_limit = em.torque_max_nm(self.motor, omega_r)
        torque_m = np.maximum(torque_r_req - torque_e / (1.0 + rho), -t_m_limit)
        pwr_ring = (torque_e / (1.0 + rho) + torque_m) * omega_r
        pwr_wheel_side = wheel_side_power_w(pwr_ring, self.driveline_efficiency)
        pwr_g_elec = em.electrical_power_w(self.generator, omega_g, torque_g)
        pwr_m_elec = em.electrical_power_w(self.motor, omega_r, torque_m)
        pwr_term = pwr_g_elec + pwr_m_elec + aux_w
        batt = evaluate_battery(self.battery, pwr_term)
        omega_e_map = np.clip(omega_e, eng.omega_idle_rad_s, eng.omega_max_rad_s)
        pwr_fuel = np.where(on, engine_model.fuel_power_w(eng, omega_e_map, torque_e), 0.0)
        pwr_engine = torque_e * omega_e
        feasible = (
            (torque_m <= t_m_limit + 1e-9)
            & (omega_r <= self.motor.omega_max_rad_s)
            & (np.abs(omega_g) <= self.generator.omega_max_rad_s)
            & (np.abs(torque_g) <= em.torque_max_nm(self.generator, omega_g) + 1e-9)
            & batt["feasible"]
            & (~on | (torque_e <= engine_model.wot_torque_nm(eng, omega_e_map) + 1e-9))
        )
        return {
            "pwr_fuel_w": pwr_fuel,
            "pwr_batt_chem_w": batt["pwr_batt_chem_w"],
            "soc_rate_per_s": batt["soc_rate_per_s"],
            "feasible": feasible,
            "pwr_loss_engine_w": pwr_fuel - pwr_engine,
            "pwr_loss_clutch_w": 0.0 * pwr_fuel,
            "pwr_loss_transmission_w": pwr_ring - pwr_wheel_side,
            "pwr_loss_motor_w": pwr_m_elec - torque_m * omega_r,
            "pwr_loss_generator_w": pwr_g_elec - torque_g * omega_g,
            "pwr_loss_battery_w": batt["pwr_loss_battery_w"],
            "pwr_brake_w": pwr_wheel_side - pwr_wheel,
            "pwr_aux_w": aux_w + 0.0 * pwr_fuel,
            "pwr_engine_w": pwr_engine,
            "omega_e_rad_s": omega_e + 0.0 * pwr_fuel,
            "torque_e_nm": torque_e + 0.0 * pwr_fuel,
            "torque_m_nm": torque_m,
            "omega_g_rad_s": omega_g,
            "torque_g_nm": torque_g + 0.0 * pwr_fuel,
            "pwr_batt_term_w": pwr_term,
            "engine_on": np.broadcast_to(on, pwr_fuel.shape),
        }

    def _ring_demand(self, demand: WheelDemand):
        eta = self.driveline_efficiency
        t_w = demand.torque_wheel_nm
        omega_r = demand.omega_wheel_rad_s * self.final_drive
        torque_r = np.where(t_w >= 0, t_w / (self.final_drive * eta), t_w * eta / self.final_drive)
        return omega_r[:, None], torque_r[:, None], demand.pwr_wheel_w[:, None]

    def candidates(self, demand: WheelDemand) -> dict:
        """Arrays (n, 2 + I*J): engine off (regenerating, then friction brake only), then
        the engine speed x torque grid."""
        omega_r, torque_r, pwr_wheel = self._ring_demand(demand)
        grid_w, grid_s = self.engine_points()
        eng = self.engine
        omega_e = np.concatenate([[0.0, 0.0], grid_w])[None, :]
        torque_e = np.concatenate([[0.0, 0.0], grid_s * engine_model.wot_torque_nm(eng, grid_w)])[
            None, :
        ]
        index = np.arange(omega_e.size)[None, :]
        on = index > 1
        torque_r = np.where(index == 1, np.maximum(torque_r, 0.0), torque_r)
        out = self._evaluate(omega_r, torque_r, pwr_wheel, omega_e, torque_e, on)
        shape = (demand.n_steps, omega_e.size)
        return {k: np.broadcast_to(v, shape) for k, v in out.items()}

    def max_wheel_force_n(self, speed_mps: float) -> float:
        """Full-throttle force at the tyres [N] over engine points and motor torques."""
        eng = self.engine
        omega_r = speed_mps / self.vehicle.wheel_radius_m * self.final_drive
        grid_w, grid_s = self.engine_points(31, 12)
        omega_e = grid_w[:, None]
        torque_e = (grid_s * engine_model.wot_torque_nm(eng, grid_w))[:, None]
        t_m_limit = float(em.torque_max_nm(self.motor, omega_r))
        torque_m = np.linspace(-t_m_limit, t_m_limit, 81)[None, :]
        # the ring demand is what the candidate delivers: T_e/(1+rho) + T_m
        torque_ring = torque_e / (1.0 + self.rho) + torque_m
        out = self._evaluate(omega_r, torque_ring, 0.0, omega_e, torque_e, True)
        force = (
            torque_ring * self.final_drive * self.driveline_efficiency / self.vehicle.wheel_radius_m
        )
        return float(np.max(np.where(out["feasible"], force, 0.0), initial=0.0))
