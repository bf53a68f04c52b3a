"""How the SOC dynamics are discretised within a step: the decision-vector layout and the
defects and fuel quadrature of each method.

``euler`` (default) is the explicit Euler step of :func:`psfhv_opt.simulation.simulate`
(the exact discrete model that DP and the replay use); ``trapezoidal``,
``hermite-simpson`` and ``radau`` (Radau IIA of a given degree) collocate the
continuous-time ODE, with extra SOC variables at the midpoint or the interior points.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["METHODS", "collocation_weights", "layout", "discretise"]

#: Collocation methods for the SOC dynamics within a step.
METHODS = ("trapezoidal", "hermite-simpson", "radau", "euler")


def collocation_weights(degree: int):
    """Radau IIA points tau_1..d (tau_d = 1), derivative matrix C and quadrature weights B.

    ``C[r, j]`` is the derivative at tau_j of the Lagrange basis r over (0, tau_1..tau_d);
    ``B[j]`` integrates the basis over tau_1..tau_d on [0, 1].
    """
    tau = np.array([0.0] + list(ca.collocation_points(degree, "radau")))
    C = np.zeros((degree + 1, degree + 1))
    for r in range(degree + 1):
        basis = np.poly1d([1.0])
        for s in range(degree + 1):
            if s != r:
                basis *= np.poly1d([1.0, -tau[s]]) / (tau[r] - tau[s])
        derivative = np.polyder(basis)
        for j in range(degree + 1):
            C[r, j] = derivative(tau[j])
    B = np.zeros(degree + 1)
    for j in range(1, degree + 1):
        basis = np.poly1d([1.0])
        for s in range(1, degree + 1):
            if s != j:
                basis *= np.poly1d([1.0, -tau[s]]) / (tau[j] - tau[s])
        integral = np.polyint(basis)
        B[j] = integral(1.0) - integral(0.0)
    return tau, C, B


def layout(n: int, method: str, degree: int) -> tuple[dict, int]:
    """Slices of the per-cycle decision vector and its length, for ``n`` steps.

    The flywheel's state is its speed fraction w = omega_fw / omega_fw_max = sqrt(SOC)
    [-] ("speed"), at the n + 1 step boundaries; then N (n), its shift rate (n - 1), the
    engine torque [100 N m] (n), the regenerated share (n), and the method's extra state
    points (``speed_mid``, ``speed_col``). The dynamics stay those of the SOC (SOC = w^2);
    w removes the 1/sqrt(SOC) slope of the flywheel speed at an empty flywheel, where DP's
    schedules run (docs/nlp.md).
    """
    sizes = [("speed", n + 1), ("ratio", n), ("dn", max(n - 1, 0)), ("torque", n), ("regen", n)]
    if method == "hermite-simpson":
        sizes.append(("speed_mid", n))
    elif method == "radau":
        sizes.append(("speed_col", n * (degree - 1)))
    slices, start = {}, 0
    for name, size in sizes:
        slices[name] = slice(start, start + size)
        start += size
    return slices, start


def discretise(
    method: str, degree: int, dt, speed_start, speed_end, block, at, rate_start, fuel_start
):
    """Fuel [g] and the SOC defects (a list of 1 x n rows) of one cycle.

    ``dt`` [s], ``speed_start`` and ``speed_end`` (the state, w = sqrt(SOC) [-]) are
    1 x n rows; ``block(name)`` returns the row of the state at an extra point
    (``speed_mid``, ``speed_col``); ``at(speed_row)`` evaluates (dSOC/dt [1/s], fuel rate
    [g/s]) at one state per step; ``rate_start``/``fuel_start`` are those at the step
    start. The defects are written in SOC = w^2.
    """
    soc_start, soc_end = speed_start**2, speed_end**2
    defects = []
    if method == "euler":
        fuel_g = ca.sum2(dt * fuel_start)
        defects.append(soc_end - soc_start - dt * rate_start)
    elif method == "trapezoidal":
        rate_end, fuel_end = at(speed_end)
        fuel_g = ca.sum2(0.5 * dt * (fuel_start + fuel_end))
        defects.append(soc_end - soc_start - 0.5 * dt * (rate_start + rate_end))
    elif method == "hermite-simpson":
        speed_mid = block("speed_mid")
        rate_end, fuel_end = at(speed_end)
        rate_mid, fuel_mid = at(speed_mid)
        fuel_g = ca.sum2(dt / 6.0 * (fuel_start + 4.0 * fuel_mid + fuel_end))
        defects.append(
            speed_mid**2 - 0.5 * (soc_start + soc_end) - dt / 8.0 * (rate_start - rate_end)
        )
        defects.append(soc_end - soc_start - dt / 6.0 * (rate_start + 4.0 * rate_mid + rate_end))
    else:
        n = int(speed_start.numel())
        _, C, B = collocation_weights(degree)
        interior = ca.reshape(block("speed_col"), degree - 1, n)  # column k: step k's points
        points = [speed_start] + [interior[j, :] for j in range(degree - 1)] + [speed_end]
        fuel_g = 0
        for j in range(1, degree + 1):
            rate_j, fuel_j = at(points[j])
            slope = sum(C[r, j] * points[r] ** 2 for r in range(degree + 1))
            defects.append(slope - dt * rate_j)
            fuel_g = fuel_g + B[j] * ca.sum2(dt * fuel_j)
    return fuel_g, defects
