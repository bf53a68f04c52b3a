"""Lever analogy of the PS-FHV: f1, f2, f3, lambda, mode points, lever order, Eq. 12.

Nodes: carrier 1 = engine (omega_e), carrier 2 = flywheel side (omega_c2),
carrier 3 = output (omega_c3); speeds in [rad/s]. The CVT ratio N is dimensionless.

The evaluation functions take the array namespace ``xp`` (:mod:`psfhv_opt.backend`,
default numpy) and never branch in Python on a design value, so the ratios k1, k2, k3 may
be CasADi symbols (co-design). Most of them are plain arithmetic and accept ``xp`` only
for a uniform call. A design is validated once, when it is built from numbers
(:class:`~psfhv_opt.params.GearDesign`, :func:`check_design`): k1 = k2 is singular, and
the evaluation functions do not check it again. :func:`lever_order`,
:func:`design_feasibility`, :func:`check_design` and :func:`eq12_matrix` are numeric
analyses (numpy only).
"""

from __future__ import annotations

import enum

import numpy as np

from psfhv_opt.backend import NUMPY
from psfhv_opt.params import GearDesign

__all__ = [
    "lever_coefficients",
    "lever_f1",
    "lambda_coefficient",
    "mode_points",
    "LeverOrder",
    "lever_order",
    "engine_speed",
    "sun_ring_speeds",
    "cvt_ratio_for_engine_off",
    "check_design",
    "design_feasibility",
    "eq12_matrix",
    "solve_eq12",
]


def lever_f1(k1, k2, k3, N, *, xp=NUMPY):
    """Lever coefficient f1 of Eq. 5 [-] alone (the engine-off path needs no other)."""
    return (k2 + 1.0) * (k3 - k1 * N) / (k2 - k1)


def lever_coefficients(k1, k2, k3, N, *, xp=NUMPY):
    """Lever coefficients (f1, f2, f3) of Eq. 5 [-]: f3 w_c3 = f1 w_c2 + f2 w_e.

    f3 = k3 + 1 for every N; it is returned with N's shape (and precision).
    """
    f1 = lever_f1(k1, k2, k3, N, xp=xp)
    f2 = (k1 + 1.0) * (k2 * N - k3) / (k2 - k1)
    f3 = (k3 + 1.0) + 0.0 * N
    return f1, f2, f3


def lambda_coefficient(k1, k2, omega_c2_rad_s, omega_e_rad_s, *, xp=NUMPY):
    """Shift coefficient lambda [rad/s]: f1 dw_c2 + f2 dw_e - f3 dw_c3 = lambda dN."""
    return ((k2 + 1.0) * k1 * omega_c2_rad_s - (k1 + 1.0) * k2 * omega_e_rad_s) / (k2 - k1)


def mode_points(k1, k2, k3, *, xp=NUMPY):
    """Mode points (N_en, N_fn) [-]: f2(N_en) = 0 (engine neutral), f1(N_fn) = 0."""
    return k3 / k2, k3 / k1


class LeverOrder(enum.IntEnum):
    """Node order on the single lever (paper Fig. 5) and the modes it allows."""

    NOT_USEFUL = 0  # N < N_en
    ENGINE_NEUTRAL = 1  # N = N_en: engine decoupled, flywheel drives
    SPLIT = 2  # N_en < N < N_fn: output between engine and flywheel (assist / single source)
    FLYWHEEL_NEUTRAL = 3  # N = N_fn: flywheel decoupled, engine drives
    RECHARGE = 4  # N > N_fn: engine between flywheel and output (power split to the flywheel)


def lever_order(k1: float, k2: float, k3: float, N, rtol: float = 1e-9):
    """Classify N into :class:`LeverOrder` codes (int array, or an int for scalar N)."""
    n_en, n_fn = mode_points(k1, k2, k3)
    N_arr = np.asarray(N, dtype=float)
    order = np.select(
        [
            np.isclose(N_arr, n_en, rtol=rtol, atol=0.0),
            np.isclose(N_arr, n_fn, rtol=rtol, atol=0.0),
            N_arr < n_en,
            N_arr < n_fn,
        ],
        [
            LeverOrder.ENGINE_NEUTRAL,
            LeverOrder.FLYWHEEL_NEUTRAL,
            LeverOrder.NOT_USEFUL,
            LeverOrder.SPLIT,
        ],
        default=LeverOrder.RECHARGE,
    )
    return int(order) if order.ndim == 0 else order


def engine_speed(k1, k2, k3, N, omega_c3_rad_s, omega_c2_rad_s, *, xp=NUMPY):
    """Engine speed [rad/s] from output speed, CVT ratio and flywheel-carrier speed.

    Where f2 = 0 (N = N_en) the engine speed is undetermined; numpy returns inf/nan there.
    """
    f1, f2, f3 = lever_coefficients(k1, k2, k3, N, xp=xp)
    with np.errstate(divide="ignore", invalid="ignore"):
        return (f3 * omega_c3_rad_s - f1 * omega_c2_rad_s) / f2


def sun_ring_speeds(k1, k2, omega_e_rad_s, omega_c2_rad_s, *, xp=NUMPY):
    """Speeds of the joined suns and of ring 1/2 [rad/s], from the Willis equations of PGS1
    and PGS2."""
    omega_s = ((k1 + 1.0) * omega_e_rad_s - (k2 + 1.0) * omega_c2_rad_s) / (k1 - k2)
    omega_r = (k1 + 1.0) * omega_e_rad_s - k1 * omega_s
    return omega_s, omega_r


def cvt_ratio_for_engine_off(k1, k2, k3, omega_c3_rad_s, omega_c2_rad_s, *, xp=NUMPY):
    """The N [-] that holds the engine at rest: f1(N) w_c2 = f3 w_c3.

    At standstill (w_c3 <= 0) this is N_fn. A flywheel at rest (w_c2 <= 0) cannot hold the
    engine at rest while the car moves: N is then meaningless (finite, far outside any CVT
    range); callers mark it infeasible.
    """
    spinning = omega_c2_rad_s > 0
    f1_needed = xp.where(
        omega_c3_rad_s <= 0,
        0.0,
        (k3 + 1.0) * omega_c3_rad_s / xp.where(spinning, omega_c2_rad_s, 1.0),
    )
    return (k3 - f1_needed * (k2 - k1) / (k2 + 1.0)) / k1


def design_feasibility(design: GearDesign) -> tuple[bool, str]:
    """The full-hybrid rule N_min <= N_en < N_fn <= N_max on a numeric design; returns
    (ok, reason)."""
    if design.k1 == design.k2:
        return False, (f"k1 = k2 = {design.k1}: the lever is singular (f1, f2 divide by k2 - k1)")
    n_en, n_fn = mode_points(design.k1, design.k2, design.k3)
    if design.k1 > design.k2:
        return False, (
            f"k1 = {design.k1} > k2 = {design.k2} puts N_fn = {n_fn:.4g} below "
            f"N_en = {n_en:.4g}: the lever order is reversed"
        )
    if n_en < design.n_min:
        return False, (
            f"N_en = k3/k2 = {n_en:.4g} lies below n_min = {design.n_min}: "
            "the CVT cannot reach engine neutral (flywheel-only drive)"
        )
    if n_fn > design.n_max:
        return False, (
            f"N_fn = k3/k1 = {n_fn:.4g} lies above n_max = {design.n_max}: "
            "the CVT cannot reach flywheel neutral or recharge"
        )
    return True, (
        f"n_min = {design.n_min} <= N_en = {n_en:.4g} < N_fn = {n_fn:.4g} <= n_max = {design.n_max}"
    )


def check_design(design: GearDesign) -> None:
    """Raise ValueError with the reason when a design fails the full-hybrid rule."""
    ok, reason = design_feasibility(design)
    if not ok:
        raise ValueError(f"design fails the full-hybrid rule: {reason}")


def eq12_matrix(f1, f2, f3, inertia_fc_kg_m2, inertia_e_kg_m2, inertia_fd_kg_m2):
    """The 4x4 matrix of Eq. 12 acting on (dw_c2, dw_e, dw_c3, tau)."""
    return np.array(
        [
            [inertia_fc_kg_m2, 0.0, 0.0, f1],
            [0.0, inertia_e_kg_m2, 0.0, f2],
            [0.0, 0.0, inertia_fd_kg_m2, -f3],
            [f1, f2, -f3, 0.0],
        ],
        dtype=float,
    )


def solve_eq12(
    f1,
    f2,
    f3,
    inertia_fc_kg_m2,
    inertia_e_kg_m2,
    inertia_fd_kg_m2,
    torque_e_nm,
    torque_load_nm,
    lambda_rad_s,
    dn_per_s,
    engine_off: bool = False,
    flywheel_off: bool = False,
    torque_fw_nm=0.0,
    *,
    xp=NUMPY,
):
    """Solve Eq. 12 in closed form (Eq. 21, corrected); vectorised.

    Returns (dw_c2 [rad/s^2], dw_e [rad/s^2], dw_c3 [rad/s^2], tau [N m]), tau being the
    internal torque on ring 3. ``engine_off`` holds w_e fixed (Eq. 16), ``flywheel_off``
    holds w_c2 fixed (Eq. 17). ``torque_fw_nm`` is an external torque on carrier 2 [N m]
    (spin loss, or losses the flywheel supplies); the paper's Eq. 12 has it zero.
    """
    if engine_off and flywheel_off:
        raise ValueError(
            "engine_off and flywheel_off cannot both be set: the output would be locked"
        )
    inv_fc = 0.0 if flywheel_off else 1.0 / inertia_fc_kg_m2
    inv_e = 0.0 if engine_off else 1.0 / inertia_e_kg_m2
    inv_fd = 1.0 / inertia_fd_kg_m2
    denom = f1**2 * inv_fc + f2**2 * inv_e + f3**2 * inv_fd
    tau = (
        f1 * torque_fw_nm * inv_fc
        + f2 * torque_e_nm * inv_e
        + f3 * torque_load_nm * inv_fd
        - lambda_rad_s * dn_per_s
    ) / denom
    dw_c2 = (torque_fw_nm - f1 * tau) * inv_fc
    dw_e = (torque_e_nm - f2 * tau) * inv_e
    dw_c3 = (f3 * tau - torque_load_nm) * inv_fd
    return dw_c2, dw_e, dw_c3, tau
