"""Engine drive with the flywheel held (Eq. 17): the same engine-on body with carrier 2
at rest, the flywheel brake that gets into it, the start from rest that gets out of it,
the engine idling at standstill, and standstill charging (an option)."""

import dataclasses

import casadi as ca
import numpy as np
import pytest

from psfhv_opt import powertrain as pt
from psfhv_opt.backend import casadi_namespace
from psfhv_opt.params import RPM_TO_RAD_S

SINKS = (
    "pwr_loss_engine_w",
    "pwr_loss_pgs_w",
    "pwr_loss_cvt_w",
    "pwr_loss_fd_w",
    "pwr_brake_w",
    "pwr_aux_w",
    "pwr_wheel_w",
)


@pytest.fixture(scope="module")
def launch(params):
    """Demands of a hard launch: 5-90 km/h at 1.5-3.5 m/s^2, and a braking step."""
    speed = np.array([5.0, 15.0, 30.0, 50.0, 70.0, 90.0, 60.0]) / 3.6
    accel = np.array([3.5, 3.0, 2.5, 2.0, 1.8, 1.5, -2.0])
    return pt.wheel_demand(params, speed, accel)


def held_grid(params, demand):
    speeds = np.linspace(params.engine.omega_idle_rad_s, params.engine.omega_max_rad_s, 23)
    return speeds, pt.held_ratio(params, demand.omega_c3_rad_s[:, None], speeds[None, :])


def test_held_at_soc_0_is_the_free_evaluation_at_rest(params, launch):
    """At SOC 0 a free flywheel has w_c2 = 0 too: the held evaluation is the engine-on
    evaluation at w_c2 = 0, key by key (the flywheel brake dissipates nothing)."""
    _, n_held = held_grid(params, launch)
    args = (
        launch.omega_c3_rad_s[:, None],
        launch.torque_c3_nm[:, None],
        launch.pwr_wheel_w[:, None],
    )
    held = pt.evaluate_held(params, *args, n_held, 0.0, 1.0)
    free = pt.evaluate_engine_on(params, *args, 0.0, n_held)
    for key, value in free.items():
        np.testing.assert_array_equal(held[key], value, err_msg=key)
    assert held["feasible"].any(axis=1).all()
    assert np.all(held["pwr_fw_w"] == 0.0) and np.all(held["pwr_fw_brake_w"] == 0.0)


def test_held_candidates_turn_the_engine_at_their_speed(params, launch):
    speeds, n_held = held_grid(params, launch)
    out = pt.evaluate_held(
        params,
        launch.omega_c3_rad_s[:, None],
        launch.torque_c3_nm[:, None],
        launch.pwr_wheel_w[:, None],
        n_held,
        0.0,
        1.0,
    )
    np.testing.assert_allclose(
        out["omega_e_rad_s"], np.broadcast_to(speeds, n_held.shape), rtol=1e-12
    )
    n_en = params.design.k3 / params.design.k2
    assert np.all(n_held > n_en)
    # In traction the feasible window lies near N_en (within 0.2 of it on these steps),
    # where a uniform grid has one or two points (DP's 101 ratios): placed by engine speed,
    # most of the 23 held candidates fall into it.
    traction = launch.accel_mps2 > 0
    ok = out["feasible"][traction]
    assert np.all(np.where(ok, n_held[traction] - n_en, 0.0) < 0.2)
    uniform = pt.evaluate_engine_on(
        params,
        launch.omega_c3_rad_s[traction, None],
        launch.torque_c3_nm[traction, None],
        launch.pwr_wheel_w[traction, None],
        0.0,
        np.linspace(0.5, 2.5, 101)[None, :],
    )["feasible"]
    assert np.all(uniform.sum(axis=1) <= 2) and np.all(ok.sum(axis=1) >= 5)


def test_entering_the_held_mode_brakes_the_flywheel_energy(params, launch):
    """From SOC s the brake dissipates s E_max in the step, the SOC ends at 0, the power
    balance and the flywheel's energy balance close, and the brake's limits apply."""
    _, n_held = held_grid(params, launch)
    e_max = params.flywheel.energy_max_j
    args = (
        launch.omega_c3_rad_s[:, None],
        launch.torque_c3_nm[:, None],
        launch.pwr_wheel_w[:, None],
        n_held,
    )
    limit = params.flywheel.brake_energy_max_j / e_max
    for soc, dt in ((0.02, 1.0), (0.9 * limit, 1.0), (0.02, 0.5)):
        out = pt.evaluate_held(params, *args, soc, dt)
        ok = out["feasible"]
        assert ok.any()
        np.testing.assert_allclose(out["pwr_fw_brake_w"][ok], soc * e_max / dt, rtol=1e-12)
        np.testing.assert_allclose(soc + out["soc_rate_per_s"][ok] * dt, 0.0, atol=1e-15)
        residual = out["pwr_fuel_w"] + out["pwr_fw_w"] - sum(out[k] for k in SINKS)
        assert np.max(np.abs(residual[ok])) < 1e-9 * np.max(out["pwr_fuel_w"][ok])
        drawn = -out["soc_rate_per_s"] * e_max
        np.testing.assert_allclose(
            drawn, out["pwr_fw_w"] + out["pwr_spin_w"] + out["pwr_fw_brake_w"], rtol=1e-12
        )
    # beyond the energy limit (or the power limit over a short step) nothing is held
    assert not pt.evaluate_held(params, *args, 1.01 * limit, 1.0)["feasible"].any()
    short = params.flywheel.brake_power_max_w * 0.1 / e_max
    assert not pt.evaluate_held(params, *args, 1.01 * short, 0.1)["feasible"].any()
    assert pt.evaluate_held(params, *args, 0.99 * short, 0.1)["feasible"].any()


def test_lean_held_rates_are_the_full_evaluation(params, launch):
    _, n_held = held_grid(params, launch)
    soc = np.array([0.0, 0.01, 0.03, 0.05, 0.06, 0.0, 0.02])[:, None]
    dt = np.ones_like(soc)
    w3, t3 = launch.omega_c3_rad_s[:, None], launch.torque_c3_nm[:, None]
    full = pt.evaluate_held(params, w3, t3, launch.pwr_wheel_w[:, None], n_held, soc, dt)
    index, fuel, rate = pt.held_rates_feasible(params, w3, t3, n_held, soc, dt)
    np.testing.assert_array_equal(index, np.flatnonzero(full["feasible"]))
    np.testing.assert_allclose(fuel, full["fuel_rate_g_s"].flat[index], rtol=1e-12)
    np.testing.assert_allclose(rate, full["soc_rate_per_s"].flat[index], rtol=1e-12, atol=1e-18)


def test_held_numpy_and_casadi_agree(params, launch):
    w3, t3, pw, n, soc = (ca.SX.sym(x) for x in ("w3", "t3", "pw", "n", "soc"))
    out = pt.evaluate_held(params, w3, t3, pw, n, soc, 1.0, xp=casadi_namespace())
    keys = (
        "fuel_rate_g_s",
        "soc_rate_per_s",
        "pwr_fw_brake_w",
        "omega_e_rad_s",
        "pwr_wheel_w",
        "pwr_loss_cvt_w",
        "feasible",
    )
    f = ca.Function("held", [w3, t3, pw, n, soc], [out[k] for k in keys])
    _, n_held = held_grid(params, launch)
    numeric = pt.evaluate_held(
        params,
        launch.omega_c3_rad_s[:, None],
        launch.torque_c3_nm[:, None],
        launch.pwr_wheel_w[:, None],
        n_held,
        0.03,
        1.0,
    )
    checked = 0
    for i in range(n_held.shape[0]):
        for j in range(0, n_held.shape[1], 4):
            values = f(
                launch.omega_c3_rad_s[i],
                launch.torque_c3_nm[i],
                launch.pwr_wheel_w[i],
                n_held[i, j],
                0.03,
            )
            for key, value in zip(keys, values):
                assert float(value) == pytest.approx(
                    float(numeric[key][i, j]), rel=1e-9, abs=1e-9
                ), key
                checked += 1
    assert checked > 100


def test_a_start_from_rest_books_the_kinetic_energy_of_the_rotor(params, launch):
    """Released at SOC 0, a free rotor pushed by -f1 tau > 0 (recharge, N > N_fn) is
    evaluated at the mean speed of a constant-torque start: the energy the step stores
    (lever power less the spin loss) is I_fc w_end^2 / 2 with w_end = 2 w. Pushed
    backwards (N < N_fn in traction) it stays at rest: the held mode."""
    n_ratio = np.linspace(0.6, 2.5, 40)[None, :]
    w3, t3 = launch.omega_c3_rad_s[:4, None], launch.torque_c3_nm[:4, None]
    omega = pt.omega_c2_from_rest_rad_s(params, w3, t3, n_ratio, 1.0)
    n_fn = params.design.k3 / params.design.k1
    assert np.all(omega[:, n_ratio[0] < n_fn] == 0.0) and np.all(omega[:, n_ratio[0] > n_fn] > 0)
    out = pt.evaluate_engine_on(params, w3, t3, launch.pwr_wheel_w[:4, None], omega, n_ratio)
    inertia = params.inertia_fw_carrier_kg_m2
    stored_j = out["soc_rate_per_s"] * params.flywheel.energy_max_j * 1.0
    np.testing.assert_allclose(stored_j, 0.5 * inertia * (2.0 * omega) ** 2, rtol=1e-9)
    # evaluate() takes that speed for a free engine-on step at rest, and 0 when held
    step = launch.at(np.array([1]))
    free = pt.evaluate(params, step, 0.0, True, 2.0)
    kept = pt.evaluate(params, step, 0.0, True, 2.0, flywheel_held=True)
    assert free["soc_rate_per_s"].item() > 0 and kept["soc_rate_per_s"].item() == 0.0
    assert kept["flywheel_held"].item() and not free["flywheel_held"].item()


def test_the_engine_idles_at_standstill_with_the_flywheel_at_rest(params):
    """Car and flywheel at rest, N = N_en: the engine is decoupled and idles, carrying the
    auxiliaries (no other candidate can: the flywheel is empty)."""
    at_rest = pt.wheel_demand(params, 0.0, 0.0)
    n_held = pt.held_ratio(params, 0.0, np.array([params.engine.omega_idle_rad_s]))
    assert n_held[0] == pytest.approx(params.design.k3 / params.design.k2, rel=1e-15)
    out = pt.evaluate_held(
        params, at_rest.omega_c3_rad_s, at_rest.torque_c3_nm, at_rest.pwr_wheel_w, n_held, 0.0, 1.0
    )
    assert bool(out["feasible"][0])
    assert out["omega_e_rad_s"][0] == params.engine.omega_idle_rad_s
    assert out["pwr_engine_w"][0] == pytest.approx(params.vehicle.aux_power_w)
    assert 0.05 < out["fuel_rate_g_s"][0] < 0.3
    off = pt.evaluate(params, at_rest, 0.0, False, 1.0)
    assert float(off["soc_rate_per_s"]) < 0  # engine off would draw the aux from an empty flywheel


def test_standstill_charging_is_an_option(params):
    """Off (the default, the paper's): an engine-on candidate at standstill only idles.
    On: the wheel brakes hold the car and the engine charges the flywheel at the onset of
    full-load enrichment (85 % of WOT)."""
    at_rest = pt.wheel_demand(params, 0.0, 0.0)
    omega_c2 = pt.omega_c2_rad_s_from_soc(params, 0.3)
    n_ratio = np.linspace(1.0, 2.5, 31)
    args = (at_rest.omega_c3_rad_s, at_rest.torque_c3_nm, at_rest.pwr_wheel_w, omega_c2, n_ratio)
    idle = pt.evaluate_engine_on(params, *args)
    assert np.all(np.abs(idle["pwr_fw_w"]) < 1e-9)
    charging = dataclasses.replace(
        params, vehicle=dataclasses.replace(params.vehicle, standstill_charging=True)
    )
    out = pt.evaluate_engine_on(charging, *args)
    ok = out["feasible"]
    n_fn = params.design.k3 / params.design.k1
    assert ok.any() and np.all(n_ratio[ok] > n_fn)
    assert np.all(out["pwr_fw_w"][ok] < -1e3)  # the flywheel absorbs kilowatts
    wot = np.interp(out["omega_e_rad_s"][ok], *_wot_curve(params))
    np.testing.assert_allclose(out["torque_e_nm"][ok], 0.85 * wot, rtol=1e-6)
    residual = out["pwr_fuel_w"] + out["pwr_fw_w"] - sum(out[k] for k in SINKS)
    assert np.max(np.abs(residual[ok])) < 1e-6
    modes = pt.classify_mode(
        0.0, True, out["pwr_c3_w"][ok], out["pwr_fw_w"][ok], omega_c2_rad_s=omega_c2
    )
    assert set(modes) == {pt.Mode.STANDSTILL_CHARGE}


def _wot_curve(params):
    from psfhv_opt.components import engine as engine_model

    omega = np.linspace(params.engine.omega_idle_rad_s, params.engine.omega_max_rad_s, 5001)
    return omega, engine_model.wot_torque_nm(params.engine, omega)


def test_classify_mode_names_the_held_mode(params):
    modes = pt.classify_mode(
        [10.0, 10.0, 0.0],
        [True, True, True],
        [5e3, 5e3, 0.0],
        [0.0, 0.0, 0.0],
        omega_c2_rad_s=[0.0, 50.0, 0.0],
    )
    assert list(modes) == [
        pt.Mode.ENGINE_DRIVE_HELD,
        pt.Mode.ENGINE_DRIVE,
        pt.Mode.ENGINE_DRIVE_HELD,
    ]
    assert 1500 * RPM_TO_RAD_S > params.engine.omega_idle_rad_s


def test_the_start_from_rest_rule_holds_in_braking_too(params, udds):
    """Engine braking below N_fn pushes a free rotor at rest forward; there the ring torque
    depends on the rotor speed, and the mean speed is a fixed point. Every feasible start
    from rest on UDDS stores I_fc (2 w)^2 / 2."""
    demand = pt.cycle_demand(params, udds)
    ratio = np.linspace(0.5, 2.5, 51)
    inertia, checked = params.inertia_fw_carrier_kg_m2, 0
    for k in np.flatnonzero(demand.torque_c3_nm < 0)[::7]:
        args = (demand.omega_c3_rad_s[k], demand.torque_c3_nm[k])
        omega = pt.omega_c2_from_rest_rad_s(params, *args, ratio, demand.dt_s[k])
        out = pt.evaluate_engine_on(params, *args, demand.pwr_wheel_w[k], omega, ratio)
        ok = out["feasible"] & (omega > 1e-6)
        stored_j = out["soc_rate_per_s"] * params.flywheel.energy_max_j * demand.dt_s[k]
        np.testing.assert_allclose(stored_j[ok], 2.0 * inertia * omega[ok] ** 2, rtol=1e-9)
        checked += int(ok.sum())
    assert checked > 50


def test_held_speeds_satisfy_the_willis_equations_with_carrier_2_at_rest(params, launch):
    """Speed identity in the held mode: the engine speed of every feasible held candidate,
    with w_c2 = 0, solves the three Willis equations (each set (k+1) w_c = w_r + k w_s,
    ring 3 at N w_r) written out directly, not through the lever coefficients."""
    _, n_held = held_grid(params, launch)
    out = pt.evaluate_held(
        params,
        launch.omega_c3_rad_s[:, None],
        launch.torque_c3_nm[:, None],
        launch.pwr_wheel_w[:, None],
        n_held,
        0.0,
        1.0,
    )
    k1, k2, k3 = params.design.k1, params.design.k2, params.design.k3
    checked = 0
    for i, j in zip(*np.nonzero(out["feasible"])):
        n, omega_c3 = n_held[i, j], launch.omega_c3_rad_s[i]
        # unknowns w_s, w_r, w_e: set 2 with its carrier held, set 1 on the engine, set 3
        a = np.array([[k2, 1.0, 0.0], [k1, 1.0, -(k1 + 1.0)], [k3, n, 0.0]])
        b = np.array([0.0, 0.0, (k3 + 1.0) * omega_c3])
        _, _, omega_e = np.linalg.solve(a, b)
        assert out["omega_e_rad_s"][i, j] == pytest.approx(omega_e, rel=1e-9)
        assert out["omega_c2_rad_s"][i, j] == 0.0
        checked += 1
    assert checked > 20
