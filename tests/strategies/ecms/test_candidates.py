"""ECMS candidates: the ratio grid, the lean evaluations against powertrain.evaluate,
decoding and admissibility."""

import math

import numpy as np
import pytest

from psfhv_opt import powertrain as pt
from psfhv_opt.strategies.ecms import candidates


def test_ratio_grid_reaches_close_to_engine_neutral(params):
    grid = candidates.ratio_grid(params, 81)
    n_en = params.design.k3 / params.design.k2
    above = grid[grid > n_en]
    assert above.min() - n_en < 0.05 * (params.design.n_max - params.design.n_min) / 80
    assert grid.min() >= params.design.n_min and grid.max() <= params.design.n_max
    assert np.all(np.diff(grid) > 0)
    with pytest.raises(ValueError, match="ratio_points"):
        candidates.ratio_grid(params, 1)


def test_candidates_are_the_model_evaluations(params, udds):
    """Every feasible candidate's SOC rate and fuel power are powertrain.evaluate's for
    the decision it decodes to (the lean evaluations are the model, not a copy)."""
    demand = pt.cycle_demand(params, udds)
    grid = candidates.ratio_grid(params, 21)
    steps = np.array([30, 60, 200, 450])  # accelerating, cruising, braking, at rest
    soc = np.array([0.7, 0.5, 0.3, 0.6])
    table = candidates.evaluate_candidates(params, demand, steps, soc, grid)
    columns = np.arange(grid.size + candidates.REGEN_FRACTIONS.size)
    engine_on, n_ratio, regen = candidates.decode(grid, columns)
    checked = 0
    for i, k in enumerate(steps):
        for j in np.flatnonzero(table["feasible"][i][: columns.size]):
            out = pt.evaluate(
                params,
                demand.at(k),
                soc[i],
                engine_on[j],
                np.nan_to_num(n_ratio[j], nan=1.0),
                regen[j],
            )
            assert bool(out["feasible"])
            assert table["soc_rate_per_s"][i, j] == pytest.approx(
                float(out["soc_rate_per_s"]), rel=1e-12, abs=1e-15
            )
            fuel_w = float(out["fuel_rate_g_s"]) * params.fuel.lower_heating_value_j_per_kg / 1e3
            assert table["pwr_fuel_w"][i, j] == pytest.approx(fuel_w, rel=1e-12, abs=1e-9)
            checked += 1
    assert table["feasible"].any(axis=1).all() and checked > 10
    # the net flywheel power is the SOC rate times E_max, drawn positive
    np.testing.assert_allclose(
        table["pwr_net_fw_w"], -table["soc_rate_per_s"] * params.flywheel.energy_max_j
    )


def test_held_and_from_rest_candidates_are_the_model_evaluations(params, udds):
    """The held columns (engine speeds placed by held_ratios) and, at SOC 0, the engine-on
    columns started from rest are powertrain.evaluate's for the decision they decode to;
    the held columns end the step at SOC 0."""
    demand = pt.cycle_demand(params, udds)
    grid = candidates.ratio_grid(params, 21)
    steps = np.array([30, 60, 200, 450, 5, 30, 60])  # step 5: at rest
    soc = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.02, 0.04])
    table = candidates.evaluate_candidates(params, demand, steps, soc, grid)
    n_cols = table["feasible"].shape[1]
    assert n_cols == grid.size + candidates.REGEN_FRACTIONS.size + candidates.HELD_SPEED_POINTS
    held_n = candidates.held_ratios(params, demand, steps)
    columns = np.arange(n_cols)
    checked = {"held": 0, "from rest": 0}
    for i, k in enumerate(steps):
        engine_on, n_ratio, regen = candidates.decode(grid, columns, held_n[i])
        held = candidates.is_held(grid, columns)
        for j in np.flatnonzero(table["feasible"][i] & (held | (soc[i] == 0) & engine_on)):
            out = pt.evaluate(params, demand.at(k), soc[i], True, n_ratio[j], regen[j], held[j])
            assert bool(out["feasible"])
            assert table["soc_rate_per_s"][i, j] == pytest.approx(
                out["soc_rate_per_s"].item(), rel=1e-12, abs=1e-15
            )
            fuel_w = out["fuel_rate_g_s"].item() * params.fuel.lower_heating_value_j_per_kg / 1e3
            assert table["pwr_fuel_w"][i, j] == pytest.approx(fuel_w, rel=1e-12, abs=1e-9)
            if held[j]:
                assert soc[i] + table["soc_rate_per_s"][i, j] * demand.dt_s[k] == pytest.approx(
                    0.0, abs=1e-15
                )
            checked["held" if held[j] else "from rest"] += 1
    assert checked["held"] > 20 and checked["from rest"] > 5
    # at standstill with an empty flywheel only the engine idling decoupled (N = N_en,
    # carrier 2 at rest: held, or free at rest) carries the auxiliaries
    rest = table["feasible"][4] & (table["soc_rate_per_s"][4] >= 0)
    idle = candidates.is_held(grid, columns) | (columns == 0)
    assert grid[0] == params.design.k3 / params.design.k2
    assert rest.any() and np.all(idle[rest])


def test_decode_maps_columns_to_decisions(params):
    grid = candidates.ratio_grid(params, 11)
    engine_on, n_ratio, regen = candidates.decode(
        grid, [0, grid.size - 1, grid.size, grid.size + 1]
    )
    assert list(engine_on) == [True, True, False, False]
    assert n_ratio[0] == grid[0] and n_ratio[1] == grid[-1] and np.isnan(n_ratio[2:]).all()
    assert list(regen) == [1.0, 1.0, 1.0, 0.0]
    held_column = grid.size + candidates.REGEN_FRACTIONS.size + 3
    held_n = np.arange(candidates.HELD_SPEED_POINTS) + 0.5
    engine_on, n_ratio, regen = candidates.decode(grid, [held_column, 0], held_n)
    assert list(engine_on) == [True, True] and n_ratio[0] == 3.5 and list(regen) == [1.0, 1.0]
    assert list(candidates.is_held(grid, [held_column, grid.size + 1, 0])) == [True, False, False]
    with pytest.raises(ValueError, match="held_n"):
        candidates.decode(grid, [held_column])


def test_admissible_applies_the_shift_limit_and_the_soc_range():
    feasible = np.array([True, True, True, False])
    n_ratio = np.array([1.0, 1.2, 1.05, 1.0])
    soc_next = np.array([0.5, 0.5, 1.1, 0.5])
    assert list(candidates.admissible(feasible, n_ratio, soc_next, 1.0, 0.1)) == [
        True,
        False,
        False,
        False,
    ]
    # no previous ratio (first step): only feasibility and the SOC range
    assert list(candidates.admissible(feasible, n_ratio, soc_next, math.nan, 0.1)) == [
        True,
        True,
        False,
        False,
    ]
