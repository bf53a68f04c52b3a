"""The one-line error promise: each bad input is one line on stderr and exit code 2, before
any long work runs (issue 16, section 4: one test per item)."""

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from psfhv_opt.cli import main
from psfhv_opt.design_file import load_design
from psfhv_opt.params import default_params

ROOT = Path(__file__).resolve().parents[1]


def one_line_error(capsys, *needles):
    err = capsys.readouterr().err.strip()
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def run_cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "psfhv_opt.cli", *args], capture_output=True, text=True, timeout=300
    )


@pytest.fixture
def read_only_dir(tmp_path):
    """An existing directory this process cannot write to (as root too, where chmod does
    not stop writes; sysfs refuses new files whatever the permissions)."""
    folder = tmp_path / "read-only"
    folder.mkdir()
    folder.chmod(0o500)
    candidates = [folder, Path("/sys")]
    for candidate in candidates:
        try:
            with tempfile.NamedTemporaryFile(dir=candidate):
                pass
        except OSError:
            yield candidate
            break
    else:
        pytest.skip("no unwritable directory on this machine")
    folder.chmod(0o700)


@pytest.fixture
def no_runs(monkeypatch):
    """Fail the test if any strategy runs on a real cycle (the error must come first; the
    two-step probes of psfhv_opt.checks may run)."""
    import psfhv_opt.compare as compare
    import psfhv_opt.strategies as strategies

    original = strategies.run_strategy

    def refuse(name, params, cycle, *args, **kwargs):
        if cycle.n_steps <= 2:
            return original(name, params, cycle, *args, **kwargs)
        raise AssertionError("a strategy ran before the input was checked")

    monkeypatch.setattr(strategies, "run_strategy", refuse)
    monkeypatch.setattr(compare, "run_strategy", refuse)


# --- existing files and unwritable paths ----------------------------------------------------


def test_run_plot_to_an_existing_file(tmp_path, capsys, no_runs):
    existing = tmp_path / "figures"
    existing.write_text("not a directory")
    assert main(["run", "--plot", str(existing)]) == 2
    one_line_error(capsys, "--plot", "exists and is not a directory")


def test_sweep_out_to_an_existing_file(tmp_path, capsys):
    existing = tmp_path / "store"
    existing.write_text("not a directory")
    config = ROOT / "studies" / "sweep_quick.toml"
    assert main(["sweep", "--config", str(config), "--out", str(existing)]) == 2
    one_line_error(capsys, "--out", "exists and is not a directory")


@pytest.mark.parametrize(
    "command",
    [
        ["run", "--plot", "{dir}"],
        ["run", "--save", "{dir}/out.parquet"],
        ["info", "--write-design", "{dir}/design.toml"],
        ["sweep", "--config", str(ROOT / "studies" / "sweep_quick.toml"), "--out", "{dir}"],
    ],
)
def test_read_only_outputs_are_one_line(read_only_dir, capsys, no_runs, command):
    args = [a.replace("{dir}", str(read_only_dir)) for a in command]
    assert main(args) == 2
    one_line_error(capsys, "cannot")


# --- design files ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "content, needle",
    [
        ("[engine]\nfmep_bar = 5\n", "engine.fmep_bar = 5: must be a list of 3 numbers"),
        ("design = 5\n", "design = 5: must be a table"),
        ("[engine]\nfuel_map_csv = 5\n", "engine.fuel_map_csv = 5: must be a string"),
    ],
)
def test_wrong_types_in_a_design_file_are_one_line(tmp_path, content, needle):
    path = tmp_path / "bad.toml"
    path.write_text(content)
    proc = run_cli("info", "--design", str(path))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in proc.stderr


def test_booleans_are_not_numbers(tmp_path, capsys):
    path = tmp_path / "bool.toml"
    path.write_text("[design]\nk1 = true\n")
    assert main(["info", "--design", str(path)]) == 2
    one_line_error(capsys, "design.k1 = True", "not a boolean")
    with pytest.raises(ValueError, match="k1 = True"):
        default_params().with_design(k1=True)


def test_numpy_scalars_are_numbers():
    params = default_params().with_design(
        k1=np.float32(0.35), k_fd=np.float64(2.4), dn_max_per_s=np.int64(3)
    )
    assert params.design.k1 == float(np.float32(0.35)) and type(params.design.k1) is float
    assert type(params.design.k_fd) is float and type(params.design.dn_max_per_s) is int


def test_absurd_designs_are_refused_with_the_range(tmp_path, capsys):
    path = tmp_path / "absurd.toml"
    path.write_text("[vehicle]\nmass_kg = 1e12\n")
    assert main(["run", "--design", str(path)]) == 2
    one_line_error(capsys, "vehicle.mass_kg = 1000000000000.0", "allowed range is (0, 100000]")
    path.write_text("[design]\nk_fw = 1e9\n")
    assert main(["info", "--design", str(path)]) == 2
    one_line_error(capsys, "design.k_fw = 1000000000.0", "(0, 100]")


def test_an_infeasible_runs_summary_shows_no_impossible_values(params):
    # US06 from SOC 0.6: the launch empties the flywheel (ECMS stops at t = 57 s)
    from psfhv_opt.cycles import load_cycle
    from psfhv_opt.strategies import run_strategy

    cycle = load_cycle("US06")
    for name in ("ecms", "adaptive-ecms"):
        result = run_strategy(name, params, cycle, 0.6)
        s = result.summary
        assert s["status"] == "infeasible"
        frame = result.timeseries
        assert frame["soc_end"].iloc[-1] < 0  # the failing step, kept for diagnosis
        assert 0.0 <= s["soc_final"] <= 1.0
        assert s["soc_final"] == frame["soc_end"].iloc[s["steps_completed"] - 1]
        assert s["steps_completed"] == len(frame) - 1
        assert s["fuel_economy_km_per_l"] != s["fuel_economy_km_per_l"]  # NaN: not completed
        assert 0 < s["distance_km"] < cycle.distance_km
        assert result.to_json_dict()["fuel_l_per_100km"] is None


def test_a_design_directory_is_named_as_such(tmp_path, capsys):
    assert main(["info", "--design", str(tmp_path)]) == 2
    one_line_error(capsys, "is a directory")


def test_a_binary_design_file_is_named(tmp_path, capsys):
    path = tmp_path / "design.toml"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe\xfa")
    assert main(["info", "--design", str(path)]) == 2
    one_line_error(capsys, str(path), "not UTF-8")


# --- compare and run arguments --------------------------------------------------------------


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--soc-init", "1.5"], "--soc-init = 1.5: allowed range is [0, 1]"),
        (["--soc-grid", "1"], "soc_grid = 1"),
        (["--ratio-grid", "0"], "ratio_grid = 0"),
    ],
)
def test_compare_refuses_bad_options_before_running(capsys, no_runs, args, needle):
    assert main(["compare", "--cycle", "UDDS", *args]) == 2
    one_line_error(capsys, needle)


def test_compare_soc_nan_is_an_error_and_json_never_holds_nan(capsys, no_runs):
    assert main(["compare", "--soc-init", "nan", "--json"]) == 2
    one_line_error(capsys, "--soc-init = nan")
    from psfhv_opt.commands.common import print_json

    print_json({"a": float("nan"), "b": [np.float64("inf"), 1.0], "c": np.int64(3)})
    assert json.loads(capsys.readouterr().out) == {"a": None, "b": [None, 1.0], "c": 3}


def test_save_suffix_is_checked_before_the_run(tmp_path, capsys, no_runs):
    assert main(["run", "--save", str(tmp_path / "out.xlsx")]) == 2
    one_line_error(capsys, "--save", "suffix must be .parquet or .csv")


# --- engine maps ----------------------------------------------------------------------------


def map_rows(params, rpm, nm):
    from psfhv_opt.components import engine
    from psfhv_opt.params import RPM_TO_RAD_S

    return [
        (s, t, float(engine.fuel_rate_g_s(params.engine, params.fuel, s * RPM_TO_RAD_S, t)))
        for s in rpm
        for t in nm
    ]


def write_map(path, rows):
    path.write_text(
        "speed_rpm,torque_nm,fuel_g_s\n" + "".join(f"{s},{t},{f}\n" for s, t, f in rows)
    )
    return path


def test_engine_map_rows_in_any_order_land_on_their_own_grid_point(tmp_path, params):
    from psfhv_opt.components import engine
    from psfhv_opt.params import RPM_TO_RAD_S

    rows = map_rows(params, [1000, 2000, 3500, 5000, 6500], [-20, 40, 100, 160, 200])
    shuffled = [rows[i] for i in np.random.default_rng(3).permutation(len(rows))]
    table = engine.load_fuel_map_csv(str(write_map(tmp_path / "map.csv", shuffled)))
    for s, t, fuel_g_s in rows:
        got = float(table.fuel_power_w(s * RPM_TO_RAD_S, t))
        assert got == pytest.approx(fuel_g_s * 1e-3 * 42.6e6, rel=1e-12)


def test_engine_map_with_a_duplicate_and_a_hole_names_the_first(tmp_path, capsys, params):
    rows = map_rows(params, [1000, 2000, 3500, 5000], [-20, 40, 100, 160])
    # one point missing (2000 rpm, 100 N m) and another written twice: the row count matches
    holed = [r for r in rows if r[:2] != (2000, 100)] + [rows[0]]
    path = write_map(tmp_path / "map.csv", holed)
    design = tmp_path / "design.toml"
    design.write_text(f'[engine]\nfuel_map_csv = "{path.name}"\n')
    assert main(["info", "--design", str(design)]) == 2
    one_line_error(capsys, "1000 rpm, -20 N m appears on data rows 1, 16")
    write_map(path, [r for r in rows if r[:2] != (2000, 100)])
    assert main(["info", "--design", str(design)]) == 2
    one_line_error(capsys, "no point at 2000 rpm, 100 N m")
    write_map(path, rows)
    assert load_design(design).engine.fuel_map_csv == str(path.resolve())


# --- issue 25: the third round of bad inputs ------------------------------------------------


def write_design_with(tmp_path, section, key, csv_name, text):
    (tmp_path / csv_name).write_text(text)
    design = tmp_path / "design.toml"
    design.write_text(f'[{section}]\n{key} = "{csv_name}"\n')
    return design


@pytest.mark.parametrize(
    "body, needle",
    [
        ("0,0\n30000,nan\n60000,900\n", "spin_loss_w is not a finite number on data row 2"),
        ("0,0\n30000,inf\n60000,900\n", "spin_loss_w is not a finite number on data row 2"),
        ("0,0\n30000,\n60000,900\n", "data row 2 (a blank cell)"),
        ("0,0\nfast,200\n60000,900\n", "speed_rpm is not a finite number on data row 2 ('fast')"),
        ("0,0\n60000,200\n30000,900\n", "speed_rpm must increase strictly; data row 3"),
        ("0,0\n30000,-5\n60000,900\n", "spin_loss_w must be >= 0; data row 2"),
        ("0,0\n", "needs at least two rows"),
        ("0,0,1\n30000,200\n", "not a readable CSV"),
    ],
)
def test_a_bad_spin_loss_curve_is_one_line_naming_the_file(tmp_path, capsys, body, needle):
    """Defect 5: the spin-loss curve is checked like the engine map, when the design loads."""
    design = write_design_with(
        tmp_path, "flywheel", "spin_loss_csv", "spin.csv", "speed_rpm,spin_loss_w\n" + body
    )
    assert main(["info", "--design", str(design)]) == 2
    one_line_error(capsys, "spin-loss curve", "spin.csv", needle)


@pytest.mark.parametrize(
    "lhv, needle",
    [
        ("abc", "lhv_j_per_kg is not a finite number on data row 1 ('abc')"),
        ("0", "lhv_j_per_kg = 0.0 on data row 1: allowed range is (0, 1.5e+08] J/kg"),
        ("-4e7", "allowed range is (0, 1.5e+08]"),
    ],
)
def test_a_bad_lower_heating_value_in_a_map_names_the_key_and_file(
    tmp_path, capsys, params, lhv, needle
):
    """Defects 9 and 11: a text or zero lhv_j_per_kg in a BSFC map names key and file."""
    rows = "".join(f"{s},{t},250,{lhv}\n" for s in (1000, 3000, 6500) for t in (20, 100, 200))
    design = write_design_with(
        tmp_path,
        "engine",
        "fuel_map_csv",
        "map.csv",
        "speed_rpm,torque_nm,bsfc_g_kwh,lhv_j_per_kg\n" + rows,
    )
    assert main(["info", "--design", str(design)]) == 2
    one_line_error(capsys, "fuel map", "map.csv", needle)


def test_a_map_with_two_fuels_is_refused(tmp_path, capsys):
    rows = "".join(
        f"{s},{t},250,{42e6 if s < 6000 else 43e6}\n"
        for s in (1000, 3000, 6500)
        for t in (20, 100, 200)
    )
    design = write_design_with(
        tmp_path,
        "engine",
        "fuel_map_csv",
        "map.csv",
        "speed_rpm,torque_nm,bsfc_g_kwh,lhv_j_per_kg\n" + rows,
    )
    assert main(["info", "--design", str(design)]) == 2
    one_line_error(capsys, "lhv_j_per_kg differs between data rows 1 and 7")


@pytest.mark.parametrize(
    "text, needle",
    [
        ("time_s,speed_mps\n0,0\n1,1,7\n2,0\n", "line 3 has 3 fields, the header 2"),
        ("time_s,speed_mps\n0,0\n1\n2,0\n", "line 3 has 1 fields, the header 2"),
        ("# log\ntime_s,speed_mps\n0,0\n1,1\n2,0,9\n", "line 5 has 3 fields"),
        ("time_s,speed_mps,speed_kmh\n0,0,0\n1,1,3.6\n", "both 'speed_mps' and 'speed_kmh'"),
        ("time_s,speed_mps\n0,0\n1,-30\n2,0\n", "speed must be >= 0; got -30 m/s at t = 1 s"),
        ("time_s,speed_kmh\n0,0\n1,-3\n2,0\n", "speed must be >= 0; got -3 km/h"),
        ("time_s,speed_mps\n0,0\n1e300,1\n", "time_s[1] = 1e+300 s is beyond"),
        ("time_s,speed_mps\n0,0\n1000,1\n2000,0\n", "a step of 1000 s"),
    ],
)
def test_cycle_csv_mistakes_are_named(tmp_path, capsys, no_runs, text, needle):
    """Defects 9 and 11: ragged rows, two speed columns, a negative sample (not the unit
    hint), time stamps of 1e300 s or in milliseconds."""
    path = tmp_path / "trip.csv"
    path.write_text(text)
    assert main(["run", "--cycle", str(path), "--quiet"]) == 2
    line = one_line_error(capsys, "cycle 'trip'", needle)
    assert "km/h given as m/s" not in line and "divide by 3.6" not in line


def test_an_empty_cycle_name_is_not_a_directory(capsys, no_runs):
    assert main(["run", "--cycle", "", "--quiet"]) == 2
    line = one_line_error(capsys, "the name is empty")
    assert "directory" not in line


def test_an_engine_speed_at_the_neutral_point_is_not_a_number_of_rpm(params):
    """Defect 9: DP on US06 reported an engine speed of -6.5e12 rpm at N = N_en."""
    from psfhv_opt.simulation import infeasibility_reason

    n_en = params.design.k3 / params.design.k2
    # what the lever gives at N = N_en to within rounding (1 / (N - N_en) ~ 1e16)
    out = {
        "engine_on": np.array([True]),
        "n_ratio": np.array([n_en]),
        "omega_e_rad_s": np.array([-6.8e11]),
        "feasible": np.array([False]),
    }
    reason = infeasibility_reason(params, out, index=0)
    assert "engine-neutral point N_en = k3/k2 = 0.500" in reason and "rpm" not in reason
    out["n_ratio"] = np.array([0.7])
    assert "no finite engine speed at N = 0.700" in infeasibility_reason(params, out, index=0)


def test_the_summary_beside_save_is_checked_before_the_run(tmp_path, capsys, no_runs):
    """Defect 8: Result.save writes FILE.json beside FILE; a directory there failed after
    the run."""
    (tmp_path / "trip.json").mkdir()
    assert main(["run", "--save", str(tmp_path / "trip.parquet"), "--quiet"]) == 2
    one_line_error(capsys, "--save (its summary .json)", "trip.json", "is a directory")


@pytest.mark.parametrize(
    "argv, name",
    [
        (["run", "--strategy", "ecms"], "ecms_UDDS_engine_map.png"),
        (["compare"], "compare_UDDS.png"),
        (["performance"], "torque_map.png"),
        (["compare-vehicles"], "compare_vehicles_losses.png"),
        (["sensitivity"], "sensitivity_tornado.png"),
    ],
)
def test_a_plot_name_that_is_a_directory_is_refused_first(
    tmp_path, capsys, no_runs, monkeypatch, argv, name
):
    """Defect 8: the figure names are checked before any work."""

    def refuse(*args, **kwargs):
        raise AssertionError("work started before the plot names were checked")

    for target in (
        "psfhv_opt.performance.acceleration_sweep",
        "psfhv_opt.vehicles.compare.compare_vehicles",
        "psfhv_opt.codesign.sensitivity.sensitivities",
    ):
        monkeypatch.setattr(target, refuse)
    (tmp_path / name).mkdir()
    assert main(argv + ["--plot", str(tmp_path), "--quiet"]) == 2
    one_line_error(capsys, "--plot", name, "is a directory")


def test_sensitivity_refuses_a_cycle_given_twice(capsys, monkeypatch):
    """Defect 11: as study configs do (case and aliases count)."""
    monkeypatch.setattr(
        "psfhv_opt.codesign.sensitivity.sensitivities", lambda *a, **k: pytest.fail("it ran")
    )
    assert main(["sensitivity", "--cycle", "UDDS", "--cycle", "udds", "--quiet"]) == 2
    one_line_error(capsys, "--cycle 'UDDS' is given twice")
    assert main(["sensitivity", "--cycle", "wltc", "--cycle", "WLTC3b", "--quiet"]) == 2
    one_line_error(capsys, "--cycle 'WLTC3b' is given twice")


def test_a_warning_before_bad_input_does_not_make_it_two_lines(tmp_path, capsys, no_runs):
    """A cycle whose speed looks like km/h warns; the grid refused after it is still one
    line (warnings raised while the input is checked are dropped with it)."""
    path = tmp_path / "fast.csv"
    path.write_text("time_s,speed_mps\n" + "".join(f"{t},{min(t * 5, 45)}\n" for t in range(20)))
    assert main(["compare", "--cycle", str(path), "--soc-grid", "1", "--quiet"]) == 2
    one_line_error(capsys, "soc_grid = 1")
