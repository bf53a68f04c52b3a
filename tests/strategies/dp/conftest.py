"""Fixtures of the DP tests: a four-step cycle and the candidates through the full model."""

import numpy as np
import pytest

from psfhv_opt import powertrain as pt
from psfhv_opt.cycles import DriveCycle


@pytest.fixture(scope="session")
def tiny_cycle():
    """Four steps: launch, acceleration, braking, stop (speeds in m/s)."""
    return DriveCycle("tiny", np.arange(5.0), np.array([0.0, 3.0, 6.0, 4.0, 0.0]), 0.0)


def _candidates_full_model(params, demand, k, soc, ratio_nodes):
    soc = np.asarray(soc, dtype=float)[..., None]
    w2 = pt.omega_c2_rad_s_from_soc(params, soc)
    wheel = (demand.omega_c3_rad_s[k], demand.torque_c3_nm[k], demand.pwr_wheel_w[k])
    dt = demand.dt_s[k]
    # a free flywheel at rest starts from rest (each ratio its own mean speed)
    start = pt.omega_c2_from_rest_rad_s(params, wheel[0], wheel[1], ratio_nodes, dt)
    w2_on = np.where(soc <= pt.SOC_REST, start, w2)
    parts = [pt.evaluate_engine_on(params, *wheel, w2_on, ratio_nodes)]
    parts += [pt.evaluate_engine_off(params, *wheel, w2, regen) for regen in (1.0, 0.0)]
    held_n = pt.held_ratio(params, wheel[0], pt.held_engine_speeds_rad_s(params))
    parts.append(pt.evaluate_held(params, *wheel, held_n, soc, dt))
    shape = soc.shape[:-1]
    grab = lambda key: np.concatenate(  # noqa: E731
        [np.broadcast_to(o[key], shape + (np.shape(o[key])[-1],)) for o in parts], axis=-1
    )
    soc_next = soc + grab("soc_rate_per_s") * dt
    held = np.broadcast_to(
        np.arange(soc_next.shape[-1]) >= soc_next.shape[-1] - held_n.size, soc_next.shape
    )
    soc_next = np.where(held, 0.0, soc_next)  # the held step ends at rest exactly
    return grab("fuel_rate_g_s") * dt, soc_next, grab("feasible")


@pytest.fixture(scope="session")
def full_model_candidates():
    """f(params, demand, k, soc, ratio_nodes) -> fuel [g], next SOC [-], feasible, each of
    shape soc.shape + (R + 2 + H,), through the full evaluate_* functions: engine on at each
    ratio (started from rest at SOC 0), then off with regen 1 and regen 0, then held at the
    step's held ratios (the next SOC exactly 0)."""
    return _candidates_full_model


@pytest.fixture(scope="session")
def hard_launch():
    """Rest, 0 -> 24 m/s at 3 m/s^2, cruise, brake, rest: the engine alone cannot launch
    this hard, so only a flywheel charged well above 0.6 can follow it."""
    accel_mps2, launch_s = 3.0, 8
    speed = np.concatenate(
        [
            [0.0, 0.0],
            accel_mps2 * np.arange(1, launch_s + 1),
            [accel_mps2 * launch_s] * 5,
            np.linspace(accel_mps2 * launch_s, 0.0, 6)[1:],
            [0.0, 0.0],
        ]
    )
    return DriveCycle(
        "hard-launch", np.arange(speed.size, dtype=float), speed, np.zeros(speed.size)
    )
