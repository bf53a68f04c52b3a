"""The tyre adhesion limit and the input checks of the performance analyses."""

import pytest

from psfhv_opt import performance
from psfhv_opt.performance.common import check_soc, check_speed


def test_traction_rejects_bad_values():
    with pytest.raises(ValueError, match="adhesion_coefficient"):
        performance.Traction(adhesion_coefficient=0.0)


def test_checks_name_the_input_and_the_range():
    assert check_soc("soc", [0.0, 1.0]).tolist() == [0.0, 1.0]
    for bad in (-0.1, 1.5, float("nan"), []):
        with pytest.raises(ValueError, match=r"^soc = .*\[0, 1\]"):
            check_soc("soc", bad)
    for bad in (-1.0, 151.0, float("inf")):
        with pytest.raises(ValueError, match=r"^speed_mps = .*150\] m/s"):
            check_speed("speed_mps", bad)
