"""Lever analogy: speed identity, coefficient identity, power balance, Eq. 12, mode points."""

import numpy as np
import pytest

from psfhv_opt import kinematics
from psfhv_opt.kinematics import LeverOrder
from psfhv_opt.params import GearDesign

RNG = np.random.default_rng(20181744)


def random_designs(n):
    k1 = RNG.uniform(0.2, 0.6, n)
    k2 = k1 + RNG.uniform(0.05, 0.5, n) * RNG.choice([-1, 1], n)
    k3 = RNG.uniform(0.2, 0.6, n)
    return k1, k2, k3


def test_speed_identity_matches_willis_equations_solved_directly():
    for k1, k2, k3 in zip(*random_designs(50)):
        N = RNG.uniform(0.3, 3.0)
        omega_e, omega_c2 = RNG.uniform(-500, 800, 2)
        # Unknowns: omega_s, omega_r, omega_c3. Willis: (k+1) w_c = w_r + k w_s for each set,
        # with ring 3 at N * w_r.
        a = np.array([[k1, 1.0, 0.0], [k2, 1.0, 0.0], [k3, N, -(k3 + 1.0)]])
        b = np.array([(k1 + 1.0) * omega_e, (k2 + 1.0) * omega_c2, 0.0])
        omega_s, omega_r, omega_c3 = np.linalg.solve(a, b)
        f1, f2, f3 = kinematics.lever_coefficients(k1, k2, k3, N)
        assert f3 * omega_c3 == pytest.approx(f1 * omega_c2 + f2 * omega_e, rel=1e-10, abs=1e-8)
        s, r = kinematics.sun_ring_speeds(k1, k2, omega_e, omega_c2)
        assert (s, r) == pytest.approx((omega_s, omega_r), rel=1e-10, abs=1e-8)
        back = kinematics.engine_speed(k1, k2, k3, N, omega_c3, omega_c2)
        assert back == pytest.approx(omega_e, rel=1e-8, abs=1e-6)


def test_coefficients_sum_to_k3_plus_n_and_vectorise():
    k1, k2, k3 = 0.37, 0.66, 0.33
    N = np.linspace(0.5, 2.5, 41)
    f1, f2, f3 = kinematics.lever_coefficients(k1, k2, k3, N)
    assert f1.shape == f2.shape == f3.shape == N.shape
    np.testing.assert_allclose(f1 + f2, k3 + N, rtol=1e-12)
    np.testing.assert_allclose(f3, k3 + 1.0)
    # N = 1: the set turns as one block, every node at one speed.
    f1, f2, f3 = kinematics.lever_coefficients(k1, k2, k3, 1.0)
    assert f1 + f2 == pytest.approx(f3)


def test_lossless_power_balance_of_the_lever():
    k1, k2, k3 = 0.37, 0.66, 0.33
    N = RNG.uniform(0.5, 2.5, 200)
    omega_c2 = RNG.uniform(0, 1000, 200)
    omega_e = RNG.uniform(100, 600, 200)
    tau = RNG.uniform(-300, 300, 200)
    f1, f2, f3 = kinematics.lever_coefficients(k1, k2, k3, N)
    omega_c3 = (f1 * omega_c2 + f2 * omega_e) / f3
    np.testing.assert_allclose(
        f3 * tau * omega_c3, f1 * tau * omega_c2 + f2 * tau * omega_e, rtol=1e-12, atol=1e-6
    )


def test_mode_points_zero_the_coefficients():
    k1, k2, k3 = 0.37, 0.66, 0.33
    n_en, n_fn = kinematics.mode_points(k1, k2, k3)
    assert n_en == pytest.approx(0.5)
    assert n_fn == pytest.approx(0.33 / 0.37)
    assert kinematics.lever_coefficients(k1, k2, k3, n_en)[1] == pytest.approx(0.0, abs=1e-14)
    assert kinematics.lever_coefficients(k1, k2, k3, n_fn)[0] == pytest.approx(0.0, abs=1e-14)


def test_lever_order_at_and_on_either_side_of_each_mode_point():
    k1, k2, k3 = 0.37, 0.66, 0.33
    n_en, n_fn = kinematics.mode_points(k1, k2, k3)
    eps = 1e-3
    cases = {
        n_en - eps: LeverOrder.NOT_USEFUL,
        n_en: LeverOrder.ENGINE_NEUTRAL,
        n_en + eps: LeverOrder.SPLIT,
        n_fn - eps: LeverOrder.SPLIT,
        n_fn: LeverOrder.FLYWHEEL_NEUTRAL,
        n_fn + eps: LeverOrder.RECHARGE,
    }
    for N, expected in cases.items():
        assert kinematics.lever_order(k1, k2, k3, N) == expected, N
    orders = kinematics.lever_order(k1, k2, k3, np.array(list(cases)))
    assert list(orders) == list(cases.values())
    # Sign pattern that defines the orders: split has f1, f2 > 0; recharge has f1 < 0 < f2.
    f1, f2, _ = kinematics.lever_coefficients(k1, k2, k3, np.array([n_en + eps, n_fn + eps]))
    assert f1[0] > 0 and f2[0] > 0 and f1[1] < 0 < f2[1]


def test_lambda_is_the_shift_term_of_the_differentiated_kinematics():
    k1, k2, k3 = 0.37, 0.66, 0.33
    N, dN = 1.3, 0.7
    omega_c2, omega_e = 700.0, 250.0
    domega_c2, domega_e = -20.0, 35.0
    h = 1e-6

    def omega_c3(t):
        f1, f2, f3 = kinematics.lever_coefficients(k1, k2, k3, N + dN * t)
        return (f1 * (omega_c2 + domega_c2 * t) + f2 * (omega_e + domega_e * t)) / f3

    domega_c3 = (omega_c3(h) - omega_c3(-h)) / (2 * h)
    f1, f2, f3 = kinematics.lever_coefficients(k1, k2, k3, N)
    lam = kinematics.lambda_coefficient(k1, k2, omega_c2, omega_e)
    assert f1 * domega_c2 + f2 * domega_e - f3 * domega_c3 == pytest.approx(lam * dN, rel=1e-6)


@pytest.mark.parametrize("reduction", ["full", "engine_off", "flywheel_off"])
def test_eq12_closed_form_satisfies_every_row(reduction):
    k1, k2, k3 = 0.37, 0.66, 0.33
    inertia = dict(inertia_fc_kg_m2=1.91, inertia_e_kg_m2=0.18, inertia_fd_kg_m2=33.8)
    for _ in range(20):
        N = RNG.uniform(0.5, 2.5)
        f1, f2, f3 = kinematics.lever_coefficients(k1, k2, k3, N)
        lam = kinematics.lambda_coefficient(k1, k2, RNG.uniform(0, 1000), RNG.uniform(100, 600))
        torque_e, torque_load, dN = RNG.uniform(0, 200), RNG.uniform(-100, 400), RNG.uniform(-2, 2)
        dw_c2, dw_e, dw_c3, tau = kinematics.solve_eq12(
            f1,
            f2,
            f3,
            **inertia,
            torque_e_nm=torque_e,
            torque_load_nm=torque_load,
            lambda_rad_s=lam,
            dn_per_s=dN,
            engine_off=reduction == "engine_off",
            flywheel_off=reduction == "flywheel_off",
        )
        matrix = kinematics.eq12_matrix(f1, f2, f3, 1.91, 0.18, 33.8)
        rhs = np.array([0.0, torque_e, -torque_load, lam * dN])
        x = np.array([dw_c2, dw_e, dw_c3, tau])
        keep = {"full": [0, 1, 2, 3], "engine_off": [0, 2, 3], "flywheel_off": [1, 2, 3]}[reduction]
        np.testing.assert_allclose((matrix @ x)[keep], rhs[keep], rtol=1e-9, atol=1e-9)
        if reduction == "full":
            np.testing.assert_allclose(x, np.linalg.solve(matrix, rhs), rtol=1e-9, atol=1e-9)
        if reduction == "engine_off":
            assert dw_e == 0.0
        if reduction == "flywheel_off":
            assert dw_c2 == 0.0


def test_eq12_determinant_is_never_zero():
    for N in np.linspace(0.5, 2.5, 21):
        f1, f2, f3 = kinematics.lever_coefficients(0.37, 0.66, 0.33, N)
        det = np.linalg.det(kinematics.eq12_matrix(f1, f2, f3, 1.91, 0.18, 33.8))
        expected = -(f1**2 * 0.18 * 33.8 + f2**2 * 1.91 * 33.8 + f3**2 * 1.91 * 0.18)
        assert det == pytest.approx(expected, rel=1e-9)
        assert det < 0


def test_engine_off_ratio_holds_the_engine_at_rest():
    k1, k2, k3 = 0.37, 0.66, 0.33
    omega_c3 = np.array([0.0, 50.0, 120.0])
    omega_c2 = np.array([800.0, 800.0, 600.0])
    N = kinematics.cvt_ratio_for_engine_off(k1, k2, k3, omega_c3, omega_c2)
    assert N[0] == pytest.approx(kinematics.mode_points(k1, k2, k3)[1])
    np.testing.assert_allclose(
        kinematics.engine_speed(k1, k2, k3, N, omega_c3, omega_c2), 0.0, atol=1e-9
    )


def test_design_feasibility_rule_and_reasons():
    ok, reason = kinematics.design_feasibility(GearDesign())
    assert ok and "N_en" in reason
    ok, reason = kinematics.design_feasibility(GearDesign(k3=0.2))  # N_en = 0.303 < 0.5
    assert not ok and "n_min" in reason
    ok, reason = kinematics.design_feasibility(GearDesign(k1=0.1))  # N_fn = 3.3 > 2.5
    assert not ok and "n_max" in reason
    ok, reason = kinematics.design_feasibility(GearDesign(k1=0.7, k2=0.66))
    assert not ok and "reversed" in reason
    with pytest.raises(ValueError, match="full-hybrid"):
        kinematics.check_design(GearDesign(k3=0.2))


def test_singular_lever_is_rejected_when_the_design_is_built():
    # Validation happens once, on numbers; the evaluation functions do not branch on k1 = k2.
    with pytest.raises(ValueError, match="k1"):
        GearDesign(k1=0.5, k2=0.5)
    unchecked = GearDesign.symbolic(k1=0.5, k2=0.5)  # bypasses the constructor's checks
    ok, reason = kinematics.design_feasibility(unchecked)
    assert not ok and "singular" in reason
    with pytest.raises(ValueError, match="singular"):
        kinematics.check_design(unchecked)
