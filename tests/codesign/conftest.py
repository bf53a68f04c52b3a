"""Fixtures of the co-design tests: short cycles and a small config."""

import pytest

from psfhv_opt.codesign import config_from_dict
from psfhv_opt.codesign.problem import CycleTerm

#: The box of studies/codesign.toml.
BOUNDS = {
    "k1": [0.31, 0.43],
    "k2": [0.56, 0.70],
    "k3": [0.31, 0.39],
    "k_fd": [1.9, 2.55],
    "k_fw": [5.0, 6.9],
    "flywheel.inertia_kg_m2": [0.0486, 0.0594],
}


@pytest.fixture(scope="session")
def bounds():
    return {k: list(v) for k, v in BOUNDS.items()}


@pytest.fixture(scope="session")
def short_terms(udds, hwfet):
    """The first 150 s of UDDS and HWFET with the EPA weights."""
    return [CycleTerm("UDDS", udds.head(150), 0.55), CycleTerm("HWFET", hwfet.head(150), 0.45)]


@pytest.fixture(scope="session")
def small_config():
    """A co-design on 150 s of UDDS and HWFET, coarse DP, two rounds, coarse launch."""
    return config_from_dict(
        {
            "codesign": {
                "name": "small",
                "cycles": [
                    {"name": "UDDS", "weight": 0.55, "head_s": 150},
                    {"name": "HWFET", "weight": 0.45, "head_s": 150},
                ],
            },
            "bounds": {k: list(v) for k, v in BOUNDS.items()},
            "constraints": {"launch_intervals_per_s": 3.0},
            "outer": {"max_rounds": 2},
            "dp": {"soc_grid": 151},
            "verify": {"soc_grid": 201},
            "starts": [{"name": "paper"}],
        }
    )
