"""The modes of a schedule: the step functions from the shared model, their Hessians,
the design input, and the mode names."""

import casadi as ca
import numpy as np
import pytest

from psfhv_opt import powertrain as pt
from psfhv_opt.strategies.nlp.modes import (
    DESIGN_FIELDS,
    MODES,
    MODE_SPECS,
    model_functions,
    schedule_modes,
)


def test_step_functions_are_the_shared_model(params):
    models = model_functions(params)
    rng = np.random.default_rng(3)
    for _ in range(20):
        soc, ratio, regen = rng.uniform(0.2, 0.9), rng.uniform(0.9, 2.0), rng.uniform(0, 1)
        omega_c3, torque_c3 = rng.uniform(5.0, 80.0), rng.uniform(-200.0, 200.0)
        omega_c2 = float(pt.omega_c2_rad_s_from_soc(params, soc))
        on = pt.evaluate_engine_on(params, omega_c3, torque_c3, 0.0, omega_c2, ratio)
        off = pt.evaluate_engine_off(params, omega_c3, torque_c3, 0.0, omega_c2, regen)
        for mode, want in (("on", on), ("off", off)):
            # the step functions' state is the flywheel's speed fraction w = sqrt(SOC)
            rate, fuel = models[mode].point(
                soc**0.5, ratio, regen, omega_c3, torque_c3, ca.DM(0, 1), ca.DM(0, 1)
            )
            # abs: round-off residue where the quantity is zero (fuel cut-off), far below
            # the 1e-4 g/s of an idling engine.
            assert float(rate) == pytest.approx(float(want["soc_rate_per_s"]), rel=1e-12, abs=1e-15)
            assert float(fuel) == pytest.approx(float(want["fuel_rate_g_s"]), rel=1e-12, abs=1e-12)


def test_held_step_functions_are_the_shared_held_model(params):
    """The held mode's step functions are powertrain.evaluate_held with the SOC held at 0
    (carrier 2 at rest whatever the SOC variable; no brake dissipation)."""
    models = model_functions(params, fix_branches=True)
    rng = np.random.default_rng(5)
    for _ in range(20):
        omega_c3, torque_c3 = rng.uniform(5.0, 60.0), rng.uniform(0.0, 250.0)
        omega_e = rng.uniform(params.engine.omega_idle_rad_s, params.engine.omega_max_rad_s)
        ratio = float(pt.held_ratio(params, omega_c3, omega_e))
        want = pt.evaluate_held(params, omega_c3, torque_c3, 0.0, ratio, 0.0, 1.0)
        signs = np.ones(models["held"].n_kinks)
        for soc in (0.0, 0.3):
            rate, fuel = models["held"].point(
                soc, ratio, 1.0, omega_c3, torque_c3, ca.DM(0, 1), signs
            )
            assert float(rate) == 0.0
            assert float(fuel) == pytest.approx(float(want["fuel_rate_g_s"]), rel=1e-12)


def test_release_step_functions_are_the_replays_start_from_rest(params):
    """The release mode reads the SOC at the end of its step: evaluated at half that
    flywheel speed, the Euler step from SOC 0 lands on the end SOC the replay computes
    with powertrain.omega_c2_from_rest_rad_s (the same fixed point). (The exact model:
    its kinks unfixed.)"""
    models = model_functions(params)
    # cruising at 76 km/h (recharge from rest) and braking at 30 km/h (engine braking
    # below N_fn), two UDDS steps where a start from rest is feasible
    checked = 0
    for omega_c3, torque_c3 in ((150.8, 65.6), (58.9, -272.9)):
        checked += _release_matches(models, omega_c3, torque_c3, params)
    assert checked > 6


def _release_matches(models, omega_c3, torque_c3, params) -> int:
    dt = 1.0
    ratio = np.linspace(0.5, 2.5, 41)
    mean = pt.omega_c2_from_rest_rad_s(params, omega_c3, torque_c3, ratio, dt)
    replay = pt.evaluate_engine_on(params, omega_c3, torque_c3, 0.0, mean, ratio)
    soc_end = replay["soc_rate_per_s"] * dt
    checked = 0
    for j in np.flatnonzero(replay["feasible"] & (mean > 0)):
        rate, fuel = models["release"].point(
            soc_end[j] ** 0.5, ratio[j], 1.0, omega_c3, torque_c3, ca.DM(0, 1), ca.DM(0, 1)
        )
        assert float(rate) * dt == pytest.approx(soc_end[j], rel=1e-9)
        assert float(fuel) == pytest.approx(replay["fuel_rate_g_s"][j], rel=1e-9)
        checked += 1
    return checked


def test_design_input_matches_the_numeric_model(params):
    # The design fields as an input of the step functions: at the paper's numbers the
    # values equal those of the functions built on the numeric design.
    numeric = model_functions(params, fix_branches=True)
    symbolic = model_functions(params, fix_branches=True, design_fields=DESIGN_FIELDS)
    d = params.design
    theta = [d.k1, d.k2, d.k3, d.k_fd, d.k_fw, params.flywheel.inertia_kg_m2]
    point = (0.55, 1.3, 0.7, 35.0, 120.0)
    for mode in MODES:
        assert symbolic[mode].n_kinks == numeric[mode].n_kinks
        signs = np.ones(numeric[mode].n_kinks)
        want = numeric[mode].node(*point, ca.DM(0, 1), signs)
        got = symbolic[mode].node(*point, theta, signs)
        for a, b in zip(want, got):
            np.testing.assert_allclose(np.array(b), np.array(a), rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="design fields"):
        model_functions(params, design_fields=("k4",))


def test_model_hessians_are_finite_below_the_torque_peak(params):
    # The WOT power law past the torque peak must not poison second derivatives below it.
    for fix_branches in (False, True):
        models = model_functions(params, fix_branches=fix_branches)
        x = ca.SX.sym("x", 5)
        for mode, model in models.items():
            signs = ca.DM.ones(model.n_kinks, 1)
            for function in (model.point, model.node):
                total = ca.sum1(
                    ca.vertcat(*function(*[x[i] for i in range(5)], ca.DM(0, 1), signs))
                )
                hessian = ca.Function("h", [x], [ca.hessian(total, x)[0]])
                for soc, ratio, speed_rad_s, torque_nm in (
                    (0.6, 0.9, 50.0, 100.0),
                    (0.3, 1.5, 20.0, -80.0),
                    (0.6, 0.9, 30.0, 60.0),
                ):
                    value = np.array(hessian([soc, ratio, 1.0, speed_rad_s, torque_nm]))
                    assert np.all(np.isfinite(value)), (mode, fix_branches)


def test_schedule_modes_and_specs():
    np.testing.assert_array_equal(schedule_modes([True, False, 1]), ["on", "off", "on"])
    np.testing.assert_array_equal(schedule_modes(np.array(["off", "on"])), ["off", "on"])
    np.testing.assert_array_equal(
        schedule_modes([True, False, True], [True, False, False]), ["held", "off", "on"]
    )
    assert MODE_SPECS["held"].engine_on and MODE_SPECS["held"].soc_held == 0.0
    with pytest.raises(ValueError, match="allowed values"):
        schedule_modes(["on", "idle"])
    assert set(MODE_SPECS) == set(MODES)
    assert MODE_SPECS["on"].engine_on and not MODE_SPECS["off"].engine_on
    with pytest.raises(TypeError):
        MODE_SPECS["coast"] = MODE_SPECS["off"]  # read-only
