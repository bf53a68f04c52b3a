"""Built-in drive cycles and the CSV loader with its input checks."""

import json
import warnings

import numpy as np
import pytest

from psfhv_opt.cycles import (
    MAX_CYCLE_STEPS,
    CycleUnitWarning,
    DriveCycle,
    builtin_cycles,
    canonical_cycle_name,
    check_cycle_size,
    load_cycle,
    real_world_logs,
)


# Published schedules (EPA; UN GTR 15; UN ECE R101; psfhv_opt/data/README.md), 1 Hz.
@pytest.mark.parametrize(
    "name, duration_s, distance_km, top_kmh",
    [
        ("UDDS", 1369, 11.99, 91.25),
        ("HWFET", 765, 16.51, 96.4),
        ("WLTC3b", 1800, 23.27, 131.3),
        ("US06", 600, 12.89, 129.2),
        ("NEDC", 1180, 11.02, 120.0),
    ],
)
def test_builtin_cycles_have_the_published_duration_and_distance(
    name, duration_s, distance_km, top_kmh
):
    cycle = load_cycle(name)
    assert cycle.name == name
    assert cycle.duration_s == duration_s and cycle.n_steps == duration_s
    assert np.all(cycle.dt_s == 1.0)
    assert cycle.distance_km == pytest.approx(distance_km, abs=0.005)
    assert cycle.speed_mps.max() * 3.6 == pytest.approx(top_kmh, abs=0.05)
    assert cycle.speed_mps[0] == 0 and cycle.speed_mps[-1] == 0
    assert load_cycle(name.lower()).distance_km == cycle.distance_km
    assert name in builtin_cycles()


@pytest.mark.parametrize(
    "alias, name",
    [
        ("wltc", "WLTC3b"),
        ("WLTC3b", "WLTC3b"),
        ("wltc_class3b", "WLTC3b"),
        ("WLTC class 3b", "WLTC3b"),
        ("Wltc-3b", "WLTC3b"),
        ("us06", "US06"),
        ("nedc", "NEDC"),
        ("udds", "UDDS"),
        ("hwy", "HWFET"),
        ("ftp-72", "UDDS"),
    ],
)
def test_cycle_names_are_case_insensitive_with_aliases(alias, name):
    assert canonical_cycle_name(alias) == name
    assert load_cycle(alias).name == name


def test_unknown_names_are_not_aliases():
    assert canonical_cycle_name("WLTC2") is None and canonical_cycle_name("") is None


def test_cli_cycles_lists_every_builtin_with_its_numbers(capsys):
    from psfhv_opt.cli import main

    assert main(["cycles", "--json"]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    assert list(rows) == builtin_cycles() + real_world_logs()
    assert {rows[n]["kind"] for n in real_world_logs()} == {"real_world"}
    for name, row in rows.items():
        cycle = load_cycle(name)
        assert row["duration_s"] == cycle.duration_s
        assert row["distance_km"] == pytest.approx(cycle.distance_km)
        assert row["speed_max_kmh"] == pytest.approx(cycle.speed_mps.max() * 3.6)
        assert row["accel_max_mps2"] == pytest.approx(np.max(np.diff(cycle.speed_mps)))
    # US06 is the aggressive one: the hardest launch of the standard five
    assert max(builtin_cycles(), key=lambda n: rows[n]["accel_max_mps2"]) == "US06"
    assert main(["cycles"]) == 0
    text = capsys.readouterr().out
    assert all(name in text for name in rows) and "km/h" in text


def test_csv_loader_accepts_mps_and_kmh(tmp_path):
    mps = tmp_path / "a.csv"
    mps.write_text("time_s,speed_mps,grade_percent\n0,0,0\n1,2,1\n2,4,1\n")
    kmh = tmp_path / "b.csv"
    kmh.write_text("time_s,speed_kmh\n0,0\n1,7.2\n2,14.4\n")
    a, b = load_cycle(mps), load_cycle(kmh)
    np.testing.assert_allclose(a.speed_mps, b.speed_mps)
    assert a.grade_percent[1] == 1 and b.grade_percent[1] == 0
    assert a.distance_km == pytest.approx((1 + 3) / 1e3)
    np.testing.assert_allclose(a.step_accel_mps2, [2, 2])


@pytest.mark.parametrize(
    "text, match",
    [
        ("time_s,speed_mps\n0,0\n1,nan\n", "NaN"),
        ("time_s,speed_mps\n0,0\n1,-1\n", "speed must be >= 0"),
        ("time_s,speed_mps\n0,0\n0,1\n", "increase"),
        ("time_s,speed_mps\n0,0\n", "at least two"),
        ("time_s,speed_mps\n0,0\n10,30\n20,60\n30,91\n40,50\n50,0\n", "km/h"),
        ("time_s,speed_mps\n0,0\n1,14\n2,28\n", "km/h"),
        ("time_s,velocity\n0,0\n1,1\n", "speed_mps"),
        ("t,speed_mps\n0,0\n1,1\n", "time_s"),
    ],
)
def test_bad_cycles_give_clear_errors(tmp_path, text, match):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        load_cycle(path)


def test_unknown_cycle_name():
    with pytest.raises(ValueError, match="not a built-in cycle"):
        load_cycle("FTP75")


def test_repeat_and_head(udds):
    twice = udds.repeated(2)
    assert twice.duration_s == 2 * udds.duration_s
    assert twice.distance_km == pytest.approx(2 * udds.distance_km)
    head = udds.head(200)
    assert head.duration_s == 200 and head.n_steps == 200
    with pytest.raises(ValueError):
        udds.repeated(0)


def test_direct_construction_validates():
    with pytest.raises(ValueError, match="samples"):
        DriveCycle("x", np.array([0.0, 1.0]), np.array([0.0]), np.zeros(2))


# --- real-world logs ------------------------------------------------------------------------


# The shipped logs (psfhv_opt/data/README.md): duration [s], distance [km], top speed [km/h],
# and whether the log creeps (0 < v < 3 km/h at some sample) and has a grade.
@pytest.mark.parametrize(
    "name, duration_s, distance_km, top_kmh, graded",
    [
        ("RW_TSDC_42648", 300, 3.41, 70.3, True),
        ("RW_CMAP_URBAN", 439, 4.23, 70.5, False),
        ("RW_CMAP_SUBURBAN", 1956, 34.50, 123.2, False),
        ("RW_CMAP_MOTORWAY", 4624, 142.61, 118.6, False),
    ],
)
def test_shipped_real_world_logs(name, duration_s, distance_km, top_kmh, graded):
    log = load_cycle(name)
    assert name in real_world_logs() and name not in builtin_cycles()
    assert log.duration_s == duration_s and np.all(log.dt_s == 1.0)
    assert log.distance_km == pytest.approx(distance_km, abs=0.01)
    assert log.speed_mps.max() * 3.6 == pytest.approx(top_kmh, abs=0.05)
    assert log.speed_mps[0] == 0.0 and log.speed_mps[-1] == 0.0
    assert np.any((log.speed_mps > 0) & (log.speed_mps < 3 / 3.6))
    assert np.any(log.grade_percent != 0) == graded
    assert load_cycle(name.lower()).name == name


def write_log(path, times, speeds, header="time_s,speed_mps", encoding="utf-8"):
    lines = [header] + [f"{t},{v}" for t, v in zip(times, speeds)]
    path.write_text("\n".join(lines) + "\n", encoding=encoding)
    return path


def test_a_log_stamped_off_the_second_keeps_exact_one_second_steps(tmp_path, udds):
    # 150.1, 151.1, ... parse to binary floats whose differences miss 1.0 by up to 1e-13
    stamps = [f"{150.1 + k:.1f}" for k in range(udds.time_s.size)]
    assert np.min(np.diff(np.array(stamps, dtype=float))) < 1.0
    log = load_cycle(write_log(tmp_path / "trip.csv", stamps, udds.speed_mps))
    assert np.all(log.dt_s == 1.0) and log.time_decimals == 1
    assert log.time_s[0] == 150.1 and log.duration_s == udds.duration_s
    assert log.distance_km == udds.distance_km


def test_dp_accepts_the_off_second_log_and_matches_the_cycle(tmp_path, params, udds):
    from psfhv_opt.strategies import run_strategy

    head = udds.head(120)
    stamps = [f"{150.1 + k:.1f}" for k in range(head.time_s.size)]
    log = load_cycle(write_log(tmp_path / "trip.csv", stamps, head.speed_mps))
    options = {"soc_grid": 101, "ratio_grid": 21, "soc_final_tol": 0.02}
    on_log = run_strategy("dp", params, log, 0.6, **options)
    on_cycle = run_strategy("dp", params, head, 0.6, **options)
    assert on_log.summary["fuel_g"] == on_cycle.summary["fuel_g"]
    assert on_log.summary["status"] == on_cycle.summary["status"]


def test_steps_snap_to_the_decimal_grid_but_irregular_steps_stay():
    ten_hz = DriveCycle("10hz", np.arange(0, 60.0, 0.1), np.full(600, 5.0), 0.0)
    assert np.all(ten_hz.dt_s == 0.1) and ten_hz.time_decimals == 1
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.5, 1.5, 50))
    irregular = DriveCycle("irregular", t, np.full(50, 3.0), 0.0)
    assert irregular.time_decimals is None
    np.testing.assert_array_equal(irregular.dt_s, np.diff(t))


def test_resample_gives_a_uniform_grid_and_keeps_the_distance(udds):
    fine = udds.resampled(0.1)
    assert np.all(fine.dt_s == 0.1) and fine.n_steps == 10 * udds.n_steps
    # linear interpolation of a piecewise-linear trace keeps the trapezoidal distance
    assert fine.distance_km == pytest.approx(udds.distance_km, rel=1e-12)
    coarse = fine.resampled(2.0)
    assert np.all(coarse.dt_s == 2.0) and coarse.duration_s == 1368
    assert coarse.distance_km == pytest.approx(udds.distance_km, rel=2e-3)
    for bad in (0.0, -1.0, float("nan"), True, 1e4):
        with pytest.raises(ValueError, match="resample step"):
            udds.resampled(bad)


def test_cli_resample_lets_dp_run_a_ten_hertz_log(tmp_path, capsys, udds):
    head = udds.head(60).resampled(0.1)
    path = write_log(tmp_path / "10hz.csv", head.time_s, head.speed_mps)
    args = [
        "run",
        "--strategy",
        "dp",
        "--cycle",
        str(path),
        "--soc-grid",
        "51",
        "--ratio-grid",
        "11",
        "--json",
    ]
    from psfhv_opt.cli import main

    assert main(args) == 2  # DP needs dn_max * dt >= n_max - n_min: 0.1 s is too short
    assert "0.1 s step" in capsys.readouterr().err
    assert main(args + ["--resample", "1"]) in (0, 1)
    summary = json.loads(capsys.readouterr().out)
    assert summary["distance_km"] == pytest.approx(head.distance_km, rel=1e-9)


def test_ecms_tunes_on_a_two_second_log(params, udds):
    # The failing 2 s case: on UDDS at 2 s tuning converges. ECMS fails to tune on
    # WLTC and NEDC at 1 s and 2 s alike (the final-SOC jump of constant-s ECMS, docs/ecms.md)
    from psfhv_opt.strategies import run_strategy

    result = run_strategy("ecms", params, udds.resampled(2.0), 0.6)
    assert result.summary["status"] == "ok"
    assert abs(result.summary["soc_final"] - 0.6) <= 1e-3


def test_a_csv_with_a_utf8_byte_order_mark_loads(tmp_path):
    path = write_log(tmp_path / "excel.csv", [0, 1, 2], [0, 1, 0], encoding="utf-8-sig")
    assert path.read_bytes().startswith(b"\xef\xbb\xbf")
    cycle = load_cycle(path)
    np.testing.assert_array_equal(cycle.speed_mps, [0, 1, 0])


def test_a_kmh_column_that_is_still_too_fast_gets_the_right_hint(tmp_path):
    path = write_log(
        tmp_path / "fast.csv", [0, 10, 20, 30], [0, 450, 900, 0], header="time_s,speed_kmh"
    )
    with pytest.raises(ValueError, match="900 km/h") as info:
        load_cycle(path)
    assert "name the column speed_kmh" not in str(info.value)
    assert "check the unit" in str(info.value)


def test_kmh_looking_peaks_in_a_speed_mps_column_warn(tmp_path):
    # an urban trip in km/h (peak 50) written as m/s: plausible accelerations, 180 "km/h"
    t = np.arange(0, 101.0)
    v = 50.0 * np.sin(np.pi * t / 100.0)
    path = write_log(tmp_path / "kmh.csv", t, v)
    with pytest.warns(CycleUnitWarning, match=r"peaks at 50.0 m/s \(180 km/h\).*speed_kmh"):
        load_cycle(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_cycle("US06")  # 129 km/h, the fastest built-in: no warning


def test_a_million_row_cycle_is_refused_up_front_naming_the_limit(tmp_path, params):
    from psfhv_opt.strategies import run_strategy

    n = 1_000_000
    long = DriveCycle("long", np.arange(n, dtype=float), np.zeros(n), 0.0)
    with pytest.raises(ValueError, match=f"at most {MAX_CYCLE_STEPS}"):
        check_cycle_size(long)
    with pytest.raises(ValueError, match=f"at most {MAX_CYCLE_STEPS}.*--resample"):
        run_strategy("ecms", params, long, 0.6)
    check_cycle_size(long.resampled(10.0))  # 10^5 steps: allowed


def test_cli_refuses_a_million_row_log_before_running(tmp_path, capsys):
    from psfhv_opt.cli import main

    path = tmp_path / "long.csv"
    path.write_text("time_s,speed_mps\n" + "".join(f"{k},0\n" for k in range(1_000_001)))
    assert main(["run", "--cycle", str(path), "--json"]) == 2
    err = capsys.readouterr().err
    assert f"at most {MAX_CYCLE_STEPS}" in err and len(err.strip().splitlines()) == 1


def test_directory_and_binary_cycle_files_are_named(tmp_path):
    with pytest.raises(ValueError, match="is a directory"):
        load_cycle(tmp_path)
    binary = tmp_path / "cycle.csv"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe")
    with pytest.raises(ValueError, match=r"cycle\.csv.*not UTF-8"):
        load_cycle(binary)


def test_compare_runs_us06_and_reports_where_each_strategy_stops(capsys):
    """A new built-in cycle in compare: from SOC 0.6 the US06 launch empties the flywheel,
    and every strategy's row says where, with only reachable values."""
    from psfhv_opt.cli import main

    # exit 1: US06 cannot be followed, so the rows are not ok (the exit-code contract)
    assert (
        main(
            [
                "compare",
                "--cycle",
                "us06",
                "--soc-grid",
                "101",
                "--ratio-grid",
                "21",
                "--json",
                "--quiet",
            ]
        )
        == 1
    )
    payload = json.loads(capsys.readouterr().out)
    assert payload["cycle"] == "US06"
    rows = {r["strategy"]: r for r in payload["rows"]}
    assert set(rows) == {"ecms", "adaptive-ecms", "launch-reserve-ecms", "ecms-oracle", "dp", "nlp"}
    for row in rows.values():
        assert row["status"] == "infeasible" and "t = " in row["message"]
        assert 0.0 <= row["soc_final"] <= 1.0 and row["fuel_economy_km_per_l"] is None


@pytest.mark.slow
@pytest.mark.parametrize("cycle", ["wltc", "nedc"])
def test_compare_runs_the_new_cycles_in_full(cycle, capsys):
    from psfhv_opt.cli import main

    assert main(["compare", "--cycle", cycle, "--json", "--quiet"]) == 0
    rows = {r["strategy"]: r for r in json.loads(capsys.readouterr().out)["rows"]}
    assert rows["dp"]["status"] == "ok" and abs(rows["dp"]["soc_final"] - 0.6) <= 1e-3
    # DP is the optimum on the shared model; the NLP refines its schedule
    assert rows["nlp"]["fuel_g"] <= rows["dp"]["fuel_g"] * 1.001
