"""studies/launch_reserve_fit.py: the training cost at equal final SOC (no DP: given rows)."""

import importlib.util
import math
from pathlib import Path

import pandas as pd
import pytest


def _study():
    path = Path(__file__).resolve().parents[1] / "studies" / "launch_reserve_fit.py"
    spec = importlib.util.spec_from_file_location("launch_reserve_fit", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_cost_is_the_gap_at_equal_final_soc_between_dp_runs():
    fit = _study()
    assert fit.lattice_nodes([0.013, 0.27]) == [0.0, 0.02, 0.26, 0.28, 0.6]
    dp_rows = [
        ("a", 0.0, "ok", 90.0, 0.0),
        ("a", 0.02, "ok", 100.0, 0.02),
        ("a", 0.6, "ok", 200.0, 0.6),
        ("b", 0.6, "soc_window_missed", 50.0, 0.03),  # DP cannot return: b is left out
    ]
    dps = pd.DataFrame(
        dp_rows, columns=["cycle", "soc_final_target", "status", "fuel_g", "soc_final"]
    )
    law_rows = [
        (2.85, 1.02, 20.0, "a", "ok", 97.0, 0.01),  # D(0.01) = 95 g (linear), over 200 g: +1 %
        (3.1, 1.02, 20.0, "a", "ok", 102.0, 0.02),  # D(0.02) = 100 g: +1 %
        (3.1, 1.02, 20.0, "b", "ok", 10.0, 0.02),  # b has no reference: not counted
        (2.6, 1.02, 20.0, "a", "infeasible", 50.0, 0.3),
    ]
    laws = pd.DataFrame(
        law_rows, columns=["s0", "beta", "gain_per_soc", "cycle", "status", "fuel_g", "soc_final"]
    ).assign(s_min=0.5, bend_gain=0.0)
    table, left_out = fit.costs(laws, dps)
    assert left_out == ["b"]
    cost = table.set_index("s0").cost_pct
    assert cost[2.85] == pytest.approx(1.0) and cost[3.1] == pytest.approx(1.0)
    assert math.isinf(cost[2.6]) and table.iloc[-1].s0 == 2.6


def test_a_cycle_dp_cannot_return_on_counts_with_its_own_scale_only_when_asked():
    fit = _study()
    dps = pd.DataFrame(
        [
            ("a", 0.02, "ok", 100.0, 0.02),
            ("a", 0.6, "ok", 200.0, 0.6),
            ("c", 0.0, "ok", 38.0, 0.0),
            ("c", 0.02, "ok", 40.0, 0.02),
            ("c", 0.6, "soc_window_missed", 41.0, 0.03),  # DP cannot return to 0.6
        ],
        columns=["cycle", "soc_final_target", "status", "fuel_g", "soc_final"],
    )
    laws = pd.DataFrame(
        [(2.85, "a", "ok", 102.0, 0.02), (2.85, "c", "ok", 40.4, 0.02)],
        columns=["s0", "cycle", "status", "fuel_g", "soc_final"],
    ).assign(beta=1.02, gain_per_soc=20.0, s_min=0.5, bend_gain=0.0)
    table, left_out = fit.costs(laws, dps)
    assert left_out == ["c"] and table.iloc[0].cost_pct == pytest.approx(1.0)
    table, left_out = fit.costs(laws, dps, count_unreturned=True)
    # c's gap 0.4 g over its scale, DP's fuel to the highest SOC it reached (40 g): +1 %
    assert left_out == [] and table.iloc[0].cost_pct == pytest.approx(2.0)
