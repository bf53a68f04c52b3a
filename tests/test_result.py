"""Result: the summary of a replayed run, its energy closure, JSON and file round trips."""

import json
import math

import numpy as np
import pytest

from psfhv_opt import powertrain as pt
from psfhv_opt.result import JSON_KEYS, Result, energy_breakdown_mj
from psfhv_opt.simulation import simulate
from psfhv_opt.strategies import ecms


@pytest.fixture(scope="module")
def replayed(params, udds):
    """An ECMS pass's decisions on the first 300 s of UDDS, replayed."""
    cycle = udds.head(300)
    chosen = ecms.run_pass(
        params, pt.cycle_demand(params, cycle), 0.6, 3.0, ecms.ratio_grid(params, 41)
    )
    engine_on, n_ratio, regen = chosen.decisions()
    return simulate(
        params,
        cycle,
        0.6,
        engine_on,
        np.nan_to_num(n_ratio, nan=1.0),
        regen,
        strategy="replay-test",
    )


def test_summary_is_the_integral_of_the_time_series(replayed, params):
    frame, summary = replayed.timeseries, replayed.summary
    assert replayed.ok and set(JSON_KEYS) <= set(summary)
    dt = frame["dt_s"].to_numpy()
    assert summary["fuel_g"] == pytest.approx(float(np.sum(frame["fuel_rate_g_s"] * dt)))
    assert summary["distance_km"] == pytest.approx(float(np.sum(frame["speed_mps"] * dt)) / 1e3)
    assert summary["fuel_l"] == pytest.approx(
        summary["fuel_g"] / 1e3 / params.fuel.density_kg_per_l
    )
    assert summary["fuel_economy_km_per_l"] * summary["fuel_l_per_100km"] == pytest.approx(100.0)
    assert summary["soc_initial"] == 0.6
    assert summary["soc_final"] == frame["soc_end"].iloc[-1]
    assert summary["engine_on_fraction"] == pytest.approx(frame["engine_on"].mean())


def test_energy_closes_and_the_flywheel_term_is_its_soc_change(replayed, params):
    energy = energy_breakdown_mj(replayed.timeseries, params.flywheel.energy_max_j)
    assert energy == replayed.summary["energy_mj"]
    assert abs(energy["closure_residual"]) < 5e-3 * energy["fuel"]
    soc = replayed.timeseries["soc_end"].iloc[-1] - 0.6
    assert energy["flywheel_delta"] == pytest.approx(soc * params.flywheel.energy_max_j / 1e6)
    assert 0.0 <= energy["braking_to_flywheel"] <= energy["braking_at_wheels"]
    assert 0.0 <= energy["engine_to_flywheel"] <= energy["engine_work"] < energy["fuel"]


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_save_and_load_round_trip(replayed, tmp_path, suffix):
    path = replayed.save(tmp_path / "sub" / f"run{suffix}")
    assert path.with_suffix(".json").is_file()
    back = Result.load(path)
    assert back.summary["fuel_g"] == pytest.approx(replayed.summary["fuel_g"])
    assert back.summary["strategy"] == "replay-test"
    np.testing.assert_allclose(
        back.timeseries["fuel_rate_g_s"], replayed.timeseries["fuel_rate_g_s"]
    )
    assert list(back.timeseries["mode_name"]) == list(replayed.timeseries["mode_name"])


def test_json_has_no_non_finite_numbers(replayed):
    result = Result(
        replayed.timeseries,
        {
            **replayed.summary,
            "odd": [math.inf, np.float64("nan")],
            "flag": np.bool_(True),
            "count": np.int64(3),
        },
    )
    payload = result.to_json_dict()
    assert payload["odd"] == [None, None]
    assert payload["flag"] is True and payload["count"] == 3
    json.dumps(payload, allow_nan=False)


def test_bad_paths_raise(replayed, tmp_path):
    with pytest.raises(ValueError, match="suffix"):
        replayed.save(tmp_path / "run.txt")
    with pytest.raises(ValueError, match="does not exist"):
        Result.load(tmp_path / "missing.parquet")
