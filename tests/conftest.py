"""Shared fixtures: the paper's default parameters and the built-in cycles."""

import matplotlib
import pytest

matplotlib.use("Agg")

from psfhv_opt.cycles import load_cycle  # noqa: E402
from psfhv_opt.params import default_params  # noqa: E402


@pytest.fixture(scope="session")
def params():
    return default_params()


@pytest.fixture(scope="session")
def udds():
    return load_cycle("UDDS")


@pytest.fixture(scope="session")
def hwfet():
    return load_cycle("HWFET")
