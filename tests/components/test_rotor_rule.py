"""The rotor rule (assumption G13): the flywheel inertia scales the rotor's speed limit,
spin loss and mass at a fixed shape and burst-margin tip speed."""

import dataclasses

import casadi as ca
import numpy as np
import pytest

from psfhv_opt import powertrain as pt
from psfhv_opt.backend import casadi_namespace
from psfhv_opt.cycles import load_cycle
from psfhv_opt.params import PSFHV, with_design_values

INERTIA = "flywheel.inertia_kg_m2"


def _ruled(params):
    return dataclasses.replace(
        params, flywheel=dataclasses.replace(params.flywheel, rotor_scaling=True)
    )


def test_a_larger_rotor_is_slower_heavier_and_stores_more(params):
    base = _ruled(params)
    big = with_design_values(base, {INERTIA: 2.0 * base.flywheel.inertia_kg_m2})
    fw0, fw = base.flywheel, big.flywheel
    # radius ~ I^(1/5) at a fixed tip speed: speed ~ I^(-1/5); mass and E_max ~ I^(3/5)
    assert fw.speed_max_rpm == pytest.approx(fw0.speed_max_rpm * 2**-0.2, rel=1e-12)
    assert fw.energy_max_j == pytest.approx(fw0.energy_max_j * 2**0.6, rel=1e-12)
    assert fw.spin_loss_at_max_w == pytest.approx(fw0.spin_loss_at_max_w * 2**0.4, rel=1e-12)
    added_kg = fw0.module_mass_kg * (2**0.6 - 1.0)
    assert big.vehicle.mass_kg == pytest.approx(base.vehicle.mass_kg + added_kg, rel=1e-12)
    # the tip speed (speed x radius, radius ~ I^(1/5)) is the burst margin's, unchanged
    assert fw.speed_max_rpm * 2**0.2 == pytest.approx(fw0.speed_max_rpm, rel=1e-12)
    # path independence: two steps give the one-step rotor
    half = with_design_values(big, {INERTIA: 0.5 * fw.inertia_kg_m2})
    assert half.vehicle.mass_kg == pytest.approx(base.vehicle.mass_kg, rel=1e-12)
    assert half.flywheel.speed_max_rpm == pytest.approx(fw0.speed_max_rpm, rel=1e-12)
    # off by default: the inertia alone moves (assumption G2)
    plain = with_design_values(params, {INERTIA: 2.0 * params.flywheel.inertia_kg_m2})
    assert plain.vehicle.mass_kg == params.vehicle.mass_kg
    assert plain.flywheel.speed_max_rpm == params.flywheel.speed_max_rpm


def test_the_rule_refuses_a_loaded_spin_loss_curve(params):
    with pytest.raises(ValueError, match="rotor_scaling"):
        dataclasses.replace(params.flywheel, rotor_scaling=True, spin_loss_csv="loss.csv")


def test_a_symbolic_inertia_moves_the_cycle_demand_through_the_mass(params):
    base = _ruled(params)
    cycle = load_cycle("UDDS").head(60)
    inertia = ca.SX.sym("inertia")
    symbolic = PSFHV.symbolic(base, flywheel_inertia_kg_m2=inertia)
    demand = pt.cycle_demand(symbolic, cycle, xp=casadi_namespace())
    value = 0.09
    numeric = pt.cycle_demand(with_design_values(base, {INERTIA: value}), cycle)
    torque = ca.Function("t", [inertia], [demand.torque_c3_nm])(value)
    np.testing.assert_allclose(torque.full().ravel(), numeric.torque_c3_nm, rtol=1e-12, atol=1e-9)
    # and the heavier car asks for more torque while it accelerates
    light = pt.cycle_demand(base, cycle)
    accelerating = cycle.step_accel_mps2 > 0.1
    assert np.all(numeric.torque_c3_nm[accelerating] > light.torque_c3_nm[accelerating])
