"""Parameter sets: Table 2 defaults, validation, immutability (design files:
tests/test_design_file.py)."""

import dataclasses

import pytest

from psfhv_opt.design_file import load_design, write_design
from psfhv_opt.params import Engine, Flywheel, GearDesign, Transmission, Vehicle, default_params


def test_defaults_are_the_papers_table_2(params):
    d = params.design
    assert (d.k1, d.k2, d.k3, d.k_fd, d.k_fw, d.n_min, d.n_max) == (
        0.37,
        0.66,
        0.33,
        2.22,
        5.95,
        0.5,
        2.5,
    )
    assert params.engine.inertia_kg_m2 == 0.18
    assert params.flywheel.inertia_kg_m2 == 0.054
    assert params.vehicle.aux_power_w == 700.0
    assert params.transmission.pgs_efficiency == 0.98
    assert params.vehicle.mass_kg == 1221 + 157 + 331 + 25
    # E_max = 0.5 * 0.054 * (60000 rpm)^2 = 1.066 MJ (MODEL.md section 4)
    assert params.flywheel.energy_max_j == pytest.approx(1.066e6, rel=1e-3)


def test_parameters_are_immutable(params):
    with pytest.raises(dataclasses.FrozenInstanceError):
        params.design.k1 = 0.4
    changed = params.with_design(k1=0.4)
    assert changed.design.k1 == 0.4 and params.design.k1 == 0.37


def test_reflected_inertias(params):
    assert params.inertia_fw_carrier_kg_m2 == pytest.approx(0.054 * 5.95**2)
    assert params.inertia_vehicle_carrier_kg_m2 == pytest.approx(1734 * 0.31**2 / 2.22**2)


@pytest.mark.parametrize(
    "factory, field, value",
    [
        (GearDesign, "k1", 0.66),  # equals k2
        (GearDesign, "k1", -0.1),
        (GearDesign, "k_fd", 0.0),
        (GearDesign, "n_min", 3.0),  # above n_max
        (Vehicle, "mass_kg", -5.0),
        (Engine, "inertia_kg_m2", 0.0),
        (Flywheel, "inertia_kg_m2", -0.054),
        (Transmission, "pgs_efficiency", 1.5),
        (Transmission, "loss_model", "magic"),
    ],
)
def test_bad_values_raise_with_the_parameter_name(factory, field, value):
    with pytest.raises(ValueError) as info:
        factory(**{field: value})
    assert field in str(info.value)
    assert repr(value) in str(info.value) or str(value) in str(info.value)


@pytest.mark.parametrize("field", ["brake_power_max_w", "brake_energy_max_j"])
@pytest.mark.parametrize("value", [0.0, -60e3, float("nan"), float("inf"), "60e3", True])
def test_flywheel_brake_limits_are_numbers_above_zero(field, value):
    with pytest.raises(ValueError, match=rf"^flywheel\.{field} = .*: must be a finite number > 0$"):
        Flywheel(**{field: value})


def test_flywheel_brake_limits_and_standstill_charging_defaults(tmp_path):
    fw = default_params().flywheel
    assert fw.brake_energy_max_j == fw.brake_power_max_w == 60e3  # A15
    assert default_params().vehicle.standstill_charging is False  # A16: as in the paper
    with pytest.raises(
        ValueError, match=r"^vehicle\.standstill_charging = 1: must be true or false$"
    ):
        Vehicle(standstill_charging=1)
    params = dataclasses.replace(
        default_params(),
        flywheel=Flywheel(brake_power_max_w=1e9, brake_energy_max_j=2e5),
        vehicle=Vehicle(standstill_charging=True),
    )
    assert load_design(write_design(params, tmp_path / "design.toml")) == params


def test_the_design_parameter_registry_is_the_one_list():
    """One registry (path, unit, bounds, may be symbolic); every other list derives from it."""
    from psfhv_opt.codesign.space import DESIGN_FIELDS as CODESIGN_FIELDS, UNITS
    from psfhv_opt.compiled.model import DESIGN_FIELDS as COMPILED_FIELDS
    from psfhv_opt.params import DESIGN_PARAMETERS, SYMBOLIC_DESIGN_PARAMETERS, PSFHV, design_values
    from psfhv_opt.strategies.nlp.modes import DESIGN_FIELDS as NLP_FIELDS
    from psfhv_opt.sweep.design_sets import short_name

    assert CODESIGN_FIELDS == COMPILED_FIELDS == NLP_FIELDS == SYMBOLIC_DESIGN_PARAMETERS
    assert SYMBOLIC_DESIGN_PARAMETERS == (
        "k1",
        "k2",
        "k3",
        "k_fd",
        "k_fw",
        "flywheel.inertia_kg_m2",
    )
    for name, parameter in DESIGN_PARAMETERS.items():
        assert short_name(name) == name  # the sweep's names are the registry's
        assert UNITS.get(name, parameter.unit) == parameter.unit
        lo, hi = parameter.bounds
        value = parameter.value(PSFHV())
        assert lo < value <= hi, name
        # the upper bound is the validation's: just above it is an error naming the path
        with pytest.raises(ValueError, match=rf"{parameter.section}\.{parameter.field} = "):
            PSFHV.from_dict({parameter.section: {parameter.field: hi * 1.001}})
    assert design_values(PSFHV(), ("k_fd", "flywheel.inertia_kg_m2")) == (2.22, 0.054)


def test_with_design_values_checks_numbers_and_takes_only_symbolic_parameters_as_symbols():
    import casadi as ca

    from psfhv_opt.params import PSFHV, with_design_values

    base = PSFHV()
    changed = with_design_values(base, {"k_fd": 2.5, "flywheel.inertia_kg_m2": 0.06})
    assert changed.design.k_fd == 2.5 and changed.flywheel.inertia_kg_m2 == 0.06
    with pytest.raises(ValueError, match="design.k1 = "):
        with_design_values(base, {"k1": 1.5})
    with pytest.raises(ValueError, match="allowed are"):
        with_design_values(base, {"flywheel_inertia_kg_m2": 0.06})
    symbol = ca.SX.sym("inertia")
    symbolic = with_design_values(base, {"flywheel.inertia_kg_m2": symbol}, symbolic=True)
    assert symbolic.flywheel.inertia_kg_m2 is symbol
    assert PSFHV.symbolic(base, flywheel_inertia_kg_m2=symbol) == symbolic
    with pytest.raises(ValueError, match="cannot be symbolic"):
        with_design_values(base, {"n_max": symbol}, symbolic=True)
