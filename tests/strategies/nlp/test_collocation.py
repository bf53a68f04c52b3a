"""The discretisation of the SOC dynamics: Radau weights, layout, agreement of the methods."""

import numpy as np
import pytest

from psfhv_opt.strategies import nlp, run_strategy
from psfhv_opt.strategies.nlp.collocation import collocation_weights, layout


@pytest.mark.parametrize("degree", [2, 3, 4])
def test_radau_weights_integrate_and_differentiate_polynomials(degree):
    tau, C, B = collocation_weights(degree)
    assert tau[0] == 0.0 and tau[-1] == pytest.approx(1.0)
    # The quadrature over the Radau points is exact up to degree 2 d - 2.
    for power in range(2 * degree - 1):
        assert np.dot(B[1:], tau[1:] ** power) == pytest.approx(1.0 / (power + 1), rel=1e-12)
    # The derivative matrix is exact for polynomials up to degree d.
    for power in range(1, degree + 1):
        values = tau**power
        np.testing.assert_allclose(values @ C, power * tau ** (power - 1), atol=1e-10)


def test_layout_sizes():
    slices, n_x = layout(10, "radau", 3)
    sizes = {name: s.stop - s.start for name, s in slices.items()}
    assert sizes == {"speed": 11, "ratio": 10, "dn": 9, "torque": 10, "regen": 10, "speed_col": 20}
    assert n_x == sum(sizes.values())
    assert "speed_mid" in layout(10, "hermite-simpson", 3)[0]
    assert set(layout(10, "euler", 3)[0]) == {"speed", "ratio", "dn", "torque", "regen"}


@pytest.mark.parametrize("method", ["trapezoidal", "hermite-simpson", "radau"])
def test_collocation_methods_converge_and_agree(params, udds, method, soc_short):
    cycle = udds.head(60)
    base = run_strategy("dp", params, cycle, soc_short, soc_grid=101, ratio_grid=41)
    euler = nlp.solve(params, cycle, soc_short, schedule=base, soc_final=base.summary["soc_final"])
    other = nlp.solve(
        params, cycle, soc_short, schedule=base, method=method, soc_final=base.summary["soc_final"]
    )
    assert other.diagnostics["ipopt_status"] == "Solve_Succeeded"
    # Continuous-time collocation and the Euler step model the same ODE; over 60 s of
    # gentle driving their fuel agrees closely, and the SOC mismatch is reported.
    assert other.diagnostics["nlp_fuel_g"] == pytest.approx(
        euler.diagnostics["nlp_fuel_g"], rel=0.03
    )
    assert 0.0 < other.diagnostics["soc_mismatch_max"] < 0.02
