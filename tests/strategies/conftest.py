"""Fixtures of the strategy tests: constant-speed cycles and the tuned ECMS runs."""

import numpy as np
import pytest

from psfhv_opt.cycles import DriveCycle
from psfhv_opt.strategies import ecms


@pytest.fixture(scope="session")
def flat_cycle():
    """flat_cycle(name, speed_mps, duration_s): a level cycle at constant speed, 1 s steps."""

    def make(name, speed_mps, duration_s):
        time = np.arange(0.0, duration_s + 1.0)
        return DriveCycle(name, time, np.full(time.size, float(speed_mps)), np.zeros(time.size))

    return make


@pytest.fixture(scope="session")
def absurd_launch():
    """0 -> 32 m/s in 4 s asks ~9 m/s^2 at up to 30 m/s: far beyond the engine's 119 kW,
    so only a full flywheel could follow it."""
    time = np.arange(0.0, 8.0)
    speed = np.array([0.0, 0.0, 8.0, 16.0, 24.0, 32.0, 32.0, 32.0])
    return DriveCycle("absurd", time, speed, np.zeros(time.size))


@pytest.fixture(scope="session")
def tuned(params, udds, hwfet):
    """Tuned ECMS on the two built-in cycles from the SOCs of Table 3."""
    return {"UDDS": ecms.solve(params, udds, 0.605), "HWFET": ecms.solve(params, hwfet, 0.63)}
