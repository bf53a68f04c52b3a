"""Adaptive ECMS: a SOC-feedback law on the ECMS pass."""

import numpy as np
import pytest

from psfhv_opt import powertrain as pt
from psfhv_opt.strategies import adaptive_ecms, ecms


def test_adaptive_ecms_stays_near_target(params, hwfet):
    result = adaptive_ecms.solve(params, hwfet, 0.63)
    summary = result.summary
    assert summary["status"] == "ok", summary["message"]
    # Documented tolerance of the causal feedback (docs/ecms.md): 0.15 of SOC.
    assert abs(summary["soc_final_error"]) <= 0.15
    assert (
        summary["diagnostics"]["equivalence_factor_min"]
        <= adaptive_ecms.DEFAULT_S0
        <= summary["diagnostics"]["equivalence_factor_max"]
    )
    energy = summary["energy_mj"]
    assert abs(energy["closure_residual"]) < 5e-3 * energy["fuel"]


def test_the_law_is_the_clipped_soc_feedback():
    law = adaptive_ecms.feedback_factor(3.0, 20.0, 0.6)
    assert law(0, 0.6, 10.0, 0.0) == 3.0
    assert law(5, 0.55, 0.0, 1.0) == pytest.approx(4.0)  # 0.05 low: s up by 1
    assert law(9, 0.0, 0.0, 0.0) == adaptive_ecms.S_RANGE[1]
    assert law(9, 1.0, 0.0, 0.0) == adaptive_ecms.S_RANGE[0]


def test_adaptive_ecms_is_the_law_on_the_ecms_pass(params, udds):
    """The Result replays run_pass with the feedback law, and the reported s range is the
    law at the SOC of every step."""
    cycle = udds.head(300)
    result = adaptive_ecms.solve(params, cycle, 0.6, ratio_points=41)
    chosen = ecms.run_pass(
        params,
        pt.cycle_demand(params, cycle),
        0.6,
        adaptive_ecms.feedback_factor(3.0, 20.0, 0.6),
        ecms.ratio_grid(params, 41),
        method="exact",
    )
    assert result.summary["status"] == "ok" and chosen.ok
    frame = result.timeseries
    engine_on, _, _ = chosen.decisions()
    np.testing.assert_array_equal(frame["engine_on"].to_numpy(bool), engine_on)
    np.testing.assert_allclose(frame["soc"].to_numpy(), chosen.soc[:-1], rtol=0, atol=1e-9)
    s = np.clip(3.0 + 20.0 * (0.6 - frame["soc"].to_numpy()), *adaptive_ecms.S_RANGE)
    assert result.diagnostics["equivalence_factor_min"] == pytest.approx(s.min(), abs=1e-7)
    assert result.diagnostics["equivalence_factor_max"] == pytest.approx(s.max(), abs=1e-7)
    assert result.diagnostics["equivalence_factor_mean"] == pytest.approx(s.mean(), abs=1e-7)


@pytest.mark.parametrize(
    "kwargs, needle",
    [({"gain": -1.0}, "gain"), ({"s0": 20.0}, "s0"), ({"soc_target": 1.5}, "soc_target")],
)
def test_adaptive_ecms_rejects_bad_input(params, flat_cycle, kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        adaptive_ecms.solve(params, flat_cycle("still", 0.0, 5), 0.6, **kwargs)
