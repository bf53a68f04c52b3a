"""What the wheels ask of the powertrain: the road demand through the final drive, per
step of a drive cycle, and the speeds that go with it."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from psfhv_opt.backend import NUMPY
from psfhv_opt.components import flywheel as flywheel_model
from psfhv_opt.components.road_load import RoadDemand, grade_angle_rad, road_demand
from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import PSFHV

__all__ = [
    "StepDemand",
    "wheel_demand",
    "final_drive_demand",
    "cycle_demand",
    "ring_torque_demand_nm",
    "omega_c2_rad_s_from_soc",
    "wheel_torque_nm",
    "vehicle_speed_mps",
]


@dataclass(frozen=True)
class StepDemand:
    """What the wheels ask of the powertrain over each step (arrays of equal length).

    From :func:`cycle_demand` with a symbolic k_fd (:meth:`PSFHV.symbolic`, a CasADi
    ``xp``), ``omega_c3_rad_s`` and ``torque_c3_nm`` are CasADi columns and the rest stays
    numpy (:meth:`at` is for numeric demands).
    """

    dt_s: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    grade_rad: np.ndarray
    omega_c3_rad_s: np.ndarray  # output (carrier 3) speed
    torque_c3_nm: np.ndarray  # transmission output torque with final-drive loss, no brake
    pwr_wheel_w: np.ndarray  # power the tyres need, T_wheel * omega_wheel
    pwr_inertia_w: np.ndarray
    pwr_rolling_w: np.ndarray
    pwr_aero_w: np.ndarray
    pwr_grade_w: np.ndarray

    @property
    def n_steps(self) -> int:
        return int(np.size(self.dt_s))

    def at(self, k) -> "StepDemand":
        """The demand at step index k (an int or an index array)."""
        return StepDemand(
            **{name: np.asarray(getattr(self, name))[k] for name in self.__dataclass_fields__}
        )


def wheel_demand(
    params: PSFHV, speed_mps, accel_mps2, grade_rad=0.0, dt_s=1.0, *, xp=NUMPY
) -> StepDemand:
    """Wheel and carrier-3 speed and torque demands for given motion [SI units].

    The motion is numeric; with a CasADi ``xp`` and a symbolic k_fd, ``omega_c3_rad_s``
    and ``torque_c3_nm`` are CasADi column vectors and every other field stays numpy.
    """
    shape = np.broadcast(
        np.asarray(speed_mps), np.asarray(accel_mps2), np.asarray(grade_rad), np.asarray(dt_s)
    ).shape

    def full(x):
        if isinstance(x, np.ndarray) or np.isscalar(x):
            return np.broadcast_to(np.asarray(x, dtype=float), shape).copy()
        return x  # an expression in a symbolic vehicle mass

    mass_kg = params.vehicle.mass_kg
    if isinstance(mass_kg, (int, float)):
        road = road_demand(params.vehicle, speed_mps, accel_mps2, grade_rad)
    else:
        # The rotor rule (G13) makes the mass a design expression. The road load is affine
        # in the mass: the demand at 1 kg plus (M - 1 kg) times the demand per kg.
        one, two = (
            road_demand(
                dataclasses.replace(params.vehicle, mass_kg=m), speed_mps, accel_mps2, grade_rad
            )
            for m in (1.0, 2.0)
        )
        road = RoadDemand(
            **{
                name: (mass_kg - 1.0) * full(getattr(two, name) - getattr(one, name))
                + full(getattr(one, name))
                if name not in ("speed_mps", "omega_wheel_rad_s")
                else getattr(one, name)
                for name in RoadDemand.__dataclass_fields__
            }
        )
    omega_c3, torque_c3 = final_drive_demand(
        params, full(road.omega_wheel_rad_s), full(road.torque_wheel_nm), xp=xp
    )
    return StepDemand(
        dt_s=full(dt_s),
        speed_mps=full(road.speed_mps),
        accel_mps2=full(accel_mps2),
        grade_rad=full(grade_rad),
        omega_c3_rad_s=omega_c3,
        torque_c3_nm=torque_c3,
        pwr_wheel_w=full(road.pwr_wheel_w),
        pwr_inertia_w=full(road.pwr_inertia_w),
        pwr_rolling_w=full(road.pwr_rolling_w),
        pwr_aero_w=full(road.pwr_aero_w),
        pwr_grade_w=full(road.pwr_grade_w),
    )


def final_drive_demand(params: PSFHV, omega_wheel_rad_s, torque_wheel_nm, *, xp=NUMPY):
    """Carrier-3 speed [rad/s] and torque [N m] for a wheel speed [rad/s] and torque [N m].

    omega_c3 = k_fd omega_wheel; the torque carries the final-drive loss, divided by
    eta_fd when the wheels are driven and multiplied by it when they drive (braking).
    """
    k_fd, eta_fd = params.design.k_fd, params.vehicle.final_drive_efficiency
    torque = torque_wheel_nm
    return (
        k_fd * omega_wheel_rad_s,
        xp.where(torque >= 0, torque / (k_fd * eta_fd), torque * eta_fd / k_fd),
    )


def cycle_demand(params: PSFHV, cycle: DriveCycle, *, xp=NUMPY) -> StepDemand:
    """Per-step demands of a drive cycle (mean speed, mean acceleration per step)."""
    return wheel_demand(
        params,
        cycle.step_speed_mps,
        cycle.step_accel_mps2,
        grade_angle_rad(cycle.step_grade_percent),
        cycle.dt_s,
        xp=xp,
    )


def ring_torque_demand_nm(params: PSFHV, torque_c3_nm, f3=None, *, xp=NUMPY):
    """The ring-3 torque tau [N m] the wheels ask for, T_c3 / f3 (f3 = k3 + 1 for every N).

    ``f3`` [-] may pass in the lever's f3 in the candidates' precision (float32 in DP), so
    that tau has that precision too.
    """
    return torque_c3_nm / (params.design.k3 + 1.0 if f3 is None else f3)


def omega_c2_rad_s_from_soc(params: PSFHV, soc, *, xp=NUMPY):
    """Carrier-2 speed [rad/s] at flywheel SOC [-]."""
    return flywheel_model.omega_fw_rad_s_from_soc(params.flywheel, soc, xp=xp) / params.design.k_fw


def wheel_torque_nm(params: PSFHV, torque_c3_nm, *, xp=NUMPY):
    """Wheel torque [N m] from a carrier-3 torque [N m]: x k_fd, and x eta_fd when the
    transmission drives the wheels, / eta_fd when they drive it (the inverse of
    :func:`final_drive_demand`)."""
    k_fd, eta_fd = params.design.k_fd, params.vehicle.final_drive_efficiency
    return xp.where(torque_c3_nm >= 0, torque_c3_nm * k_fd * eta_fd, torque_c3_nm * k_fd / eta_fd)


def vehicle_speed_mps(params: PSFHV, omega_c3_rad_s, *, xp=NUMPY):
    """Vehicle speed [m/s] at output (carrier-3) speed [rad/s]: w_c3 r / k_fd."""
    return omega_c3_rad_s * params.vehicle.wheel_radius_m / params.design.k_fd
