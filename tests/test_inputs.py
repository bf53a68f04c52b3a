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
    return subprocess.run([sys.executable, "-m", "psfhv_opt.cli", *args], capture_output=True,
                          text=True, timeout=300)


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


@pytest.mark.parametrize("command", [
    ["run", "--plot", "{dir}"],
    ["run", "--save", "{dir}/out.parquet"],
    ["info", "--write-design", "{dir}/design.toml"],
    ["sweep", "--config", str(ROOT / "studies" / "sweep_quick.toml"), "--out", "{dir}"],
])
def test_read_only_outputs_are_one_line(read_only_dir, capsys, no_runs, command):
    args = [a.replace("{dir}", str(read_only_dir)) for a in command]
    assert main(args) == 2
    one_line_error(capsys, "cannot")


# --- design files ---------------------------------------------------------------------------

@pytest.mark.parametrize("content, needle", [
    ("[engine]\nfmep_bar = 5\n", "engine.fmep_bar = 5: must be a list of 3 numbers"),
    ("design = 5\n", "design = 5: must be a table"),
    ("[engine]\nfuel_map_csv = 5\n", "engine.fuel_map_csv = 5: must be a string"),
])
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
    params = default_params().with_design(k1=np.float32(0.35), k_fd=np.float64(2.4),
                                          dn_max_per_s=np.int64(3))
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

@pytest.mark.parametrize("args, needle", [
    (["--soc-init", "1.5"], "--soc-init = 1.5: allowed range is [0, 1]"),
    (["--soc-grid", "1"], "soc_grid = 1"),
    (["--ratio-grid", "0"], "ratio_grid = 0"),
])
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

    return [(s, t, float(engine.fuel_rate_g_s(params.engine, params.fuel, s * RPM_TO_RAD_S, t)))
            for s in rpm for t in nm]


def write_map(path, rows):
    path.write_text("speed_rpm,torque_nm,fuel_g_s\n"
                    + "".join(f"{s},{t},{f}\n" for s, t, f in rows))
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
