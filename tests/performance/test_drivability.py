"""Top speed and gradeability (Sec. 4.3)."""

import dataclasses
import math

import numpy as np
import pytest

from psfhv_opt import performance
from psfhv_opt.components import engine as engine_model
from psfhv_opt.params import GRAVITY_M_S2


@pytest.fixture(scope="module")
def lumped_flat(params):
    """Paper-style lumped losses with a ratio-independent CVT efficiency."""
    return dataclasses.replace(
        params,
        transmission=dataclasses.replace(
            params.transmission, loss_model="lumped", cvt_efficiency_log_curvature=0.0
        ),
    )


def test_top_speed_matches_an_independent_power_balance(lumped_flat):
    p = lumped_flat
    top = performance.top_speed(p)["top_speed_kmh"] / 3.6
    omega = np.linspace(p.engine.omega_idle_rad_s, p.engine.omega_max_rad_s, 20001)
    pwr_max_w = float(np.max(engine_model.wot_torque_nm(p.engine, omega) * omega))
    # lumped loss (1 - eta) P_out on top of P_out: P_out = (P_engine - aux) / (2 - eta)
    eta = p.transmission.pgs_efficiency * p.transmission.cvt_efficiency_peak
    pwr_wheel_w = (
        (pwr_max_w - p.vehicle.aux_power_w) / (2.0 - eta) * p.vehicle.final_drive_efficiency
    )
    v = p.vehicle
    a3 = 0.5 * v.air_density_kg_m3 * v.drag_coefficient * v.frontal_area_m2
    a1 = v.rolling_coefficient * v.mass_kg * GRAVITY_M_S2
    roots = np.roots([a3, 0.0, a1, -pwr_wheel_w])
    v_balance = float(max(r.real for r in roots if abs(r.imag) < 1e-9))
    assert top == pytest.approx(v_balance, rel=2e-3)


def test_default_top_speed_is_power_limited_and_plausible(params):
    top = performance.top_speed(params)
    assert 150.0 < top["top_speed_kmh"] < 300.0
    assert top["pwr_wheel_kw"] < params.engine.power_max_w / 1e3
    assert top["speed_e_rpm"] <= params.engine.speed_max_rpm


def test_gradeability_load_equals_available_torque(params):
    grade = performance.gradeability(params, 15.0)
    speed = 15.0 / 3.6
    load = performance.load_torque_wheel_nm(params, speed, grade["steady_pct"])
    assert float(load) == pytest.approx(grade["torque_wheel_steady_nm"], rel=1e-6)
    # adhesion: mu_a f M g cos = M g (sin + mu_r cos) + aero, so tan(theta) < mu_a f - mu_r
    t = performance.Traction()
    upper = 100 * (
        t.adhesion_coefficient * t.driven_axle_load_fraction - params.vehicle.rolling_coefficient
    )
    assert 0.0 < grade["adhesion_pct"] < upper
    assert grade["with_flywheel_pct"] >= grade["steady_pct"]


def test_gradeability_is_unbounded_with_lumped_losses(lumped_flat):
    # the lumped model has no recirculation loss, and f2 -> 0 at N_en multiplies torque freely
    grade = performance.gradeability(lumped_flat, 15.0)
    assert math.isinf(grade["steady_pct"])
    # what a car climbs is then the tyre's limit, and the report says so
    assert grade["gradeability_pct"] == grade["adhesion_pct"] < math.inf
    assert grade["limited_by"] == "tyre adhesion"


def test_gradeability_is_the_lower_of_powertrain_and_tyre(params):
    grade = performance.gradeability(params, 15.0)
    assert grade["gradeability_pct"] == min(grade["steady_pct"], grade["adhesion_pct"])
    assert grade["limited_by"] == (
        "powertrain" if grade["steady_pct"] <= grade["adhesion_pct"] else "tyre adhesion"
    )
    # a slippery road moves the limit to the tyres
    icy = performance.gradeability(
        params, 15.0, traction=performance.Traction(adhesion_coefficient=0.1)
    )
    assert icy["limited_by"] == "tyre adhesion" and icy["gradeability_pct"] < grade["steady_pct"]
