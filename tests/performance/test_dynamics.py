"""The Eq. 12 dynamics of the acceleration run with the shared loss rules."""

import numpy as np
import pytest

from psfhv_opt import kinematics, performance
from psfhv_opt import powertrain as pt
from psfhv_opt.performance.dynamics import node_loads


def test_solve_eq12_external_flywheel_torque_satisfies_the_rows():
    k1, k2, k3 = 0.37, 0.66, 0.33
    f1, f2, f3 = kinematics.lever_coefficients(k1, k2, k3, 0.7)
    lam = kinematics.lambda_coefficient(k1, k2, 800.0, 300.0)
    dw2, dwe, dw3, tau = kinematics.solve_eq12(
        f1, f2, f3, 1.91, 0.18, 33.8, 150.0, 80.0, lam, 0.5, torque_fw_nm=-3.0
    )
    matrix = kinematics.eq12_matrix(f1, f2, f3, 1.91, 0.18, 33.8)
    np.testing.assert_allclose(
        matrix @ np.array([dw2, dwe, dw3, tau]),
        [-3.0, 150.0, -80.0, lam * 0.5],
        rtol=1e-9,
        atol=1e-9,
    )


def test_launch_rates_agree_on_numpy_and_casadi(params):
    import casadi as ca

    from psfhv_opt.backend import casadi_namespace

    state = {
        "flywheel_drive": (300.0, 0.0, 50.0, 0.7, 0.0, -0.3),
        "assist": (120.0, 400.0, 80.0, 0.55, 180.0, 0.1),
        "engine_only": (0.0, 600.0, 150.0, 0.6, 190.0, 0.02),
    }
    for phase, values in state.items():
        numeric = performance.launch_rates(params, phase, *values)
        x = ca.SX.sym("x", 6)
        symbolic = ca.Function(
            "f",
            [x],
            [
                ca.vertcat(
                    *performance.launch_rates(
                        params, phase, *(x[i] for i in range(6)), xp=casadi_namespace()
                    )
                )
            ],
        )
        assert np.allclose(np.asarray(symbolic(values)).ravel(), numeric, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("engine_on", [True, False])
def test_node_loads_are_the_powertrain_booking(params, engine_on):
    """The node torques of the forward run, times the node speeds, are the power the
    cycle model books on each node beyond its lever power (losses, auxiliaries, spin)."""
    w2, we, w3, n_ratio, tau = 300.0, (350.0 if engine_on else 0.0), 80.0, 0.62, 40.0
    loads = node_loads(params, w2, we, w3, n_ratio, engine_on)
    state = pt.lever_state(params, w3, w2, n_ratio, omega_e_rad_s=we)
    powers = pt.lever_powers(params, state, tau, w3, w2, engine_on=engine_on)
    # the flywheel node: -(u_fw - c_fw tau) w_c2 is what it supplies beyond tau f1 w_c2
    supplied_fw = -(loads["u_fw"] - loads["c_fw"] * tau) * w2
    lever_fw = tau * state["f1"] * w2 if engine_on else powers["pwr_c3_w"]
    assert supplied_fw == pytest.approx(
        powers["pwr_fw_w"] - lever_fw + powers["pwr_spin_w"], rel=1e-12
    )
    if engine_on:
        supplied_e = (loads["aux_e"] + loads["c_e"] * tau) * we
        assert supplied_e == pytest.approx(
            powers["pwr_engine_w"] - tau * state["f2_omega_e"], rel=1e-12
        )
        assert loads["c_fw"] == 0.0
    else:
        assert loads["aux_e"] == loads["c_e"] == 0.0
    # the road load behind the final drive: eta_fd k_fd T_load r = F_road
    force = (
        performance.load_torque_wheel_nm(params, pt.vehicle_speed_mps(params, w3))
        / params.vehicle.wheel_radius_m
    )
    wheel = pt.wheel_torque_nm(params, loads["torque_load"]) / params.vehicle.wheel_radius_m
    assert wheel == pytest.approx(force, rel=1e-12)
