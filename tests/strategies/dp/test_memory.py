"""The DP's memory estimate (issue 25, defect 1): a grid too large for the machine is one
line naming the option and the estimate, before any array is allocated, in ``run``,
``compare``, ``sensitivity`` and the sweep's option probe."""

import json
import subprocess
import sys

import numpy as np
import pytest

from psfhv_opt.checks import check_strategy_options
from psfhv_opt.cli import main
from psfhv_opt.cycles import DriveCycle
from psfhv_opt.strategies import dp
from psfhv_opt.strategies.dp import memory

_PEAK = """
import json, sys, tracemalloc
from psfhv_opt import default_params, load_cycle
from psfhv_opt.strategies import dp
cycle = load_cycle("UDDS").head(float(sys.argv[1]))
tracemalloc.start()  # numpy reports its buffers to tracemalloc: the peak of the arrays
dp.solve(default_params(), cycle, 0.6, soc_grid=int(sys.argv[2]), ratio_grid=int(sys.argv[3]),
         workers=1)
print(json.dumps({"steps": cycle.n_steps, "peak_bytes": tracemalloc.get_traced_memory()[1]}))
"""


def one_line(text: str) -> str:
    lines = text.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in text, text
    return lines[0]


@pytest.fixture
def small_machine(monkeypatch):
    """A machine of 2 GB (the DP may plan 1 GB), whatever this one has."""
    monkeypatch.setattr(memory, "machine_memory_bytes", lambda: 2e9)


def test_the_estimate_bounds_the_measured_peak():
    """The peak of the arrays allocated during one DP run (tracemalloc, in a fresh process)
    lies below the estimate, and the estimate is not far above it (it would refuse grids
    that fit)."""
    soc_grid, ratio_grid = 6001, 61
    proc = subprocess.run(
        [sys.executable, "-c", _PEAK, "80", str(soc_grid), str(ratio_grid)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    measured = json.loads(proc.stdout)
    estimate = memory.estimate_bytes(measured["steps"], soc_grid, ratio_grid)
    assert measured["peak_bytes"] <= estimate <= 4 * measured["peak_bytes"], (measured, estimate)


def test_the_estimate_grows_with_each_size():
    base = memory.estimate_bytes(1000, 2401, 101)
    assert memory.estimate_bytes(2000, 2401, 101) > base
    assert memory.estimate_bytes(1000, 4801, 101) > base
    assert memory.estimate_bytes(1000, 2401, 201) > base


def test_a_grid_over_the_share_is_refused_before_allocation(params, small_machine, monkeypatch):
    cycle = DriveCycle("short", np.arange(0.0, 11.0), np.linspace(0, 10, 11), np.zeros(11))

    def no_allocation(*args, **kwargs):
        raise AssertionError("the grid was allocated before the memory check")

    monkeypatch.setattr(np, "linspace", no_allocation)
    with pytest.raises(ValueError, match=r"soc_grid = 10000000, ratio_grid = 31 .* GB") as info:
        dp.solve(params, cycle, 0.6, soc_grid=10_000_000, ratio_grid=31)
    assert "50%" in str(info.value) and "2 GB" in str(info.value)


def test_a_fine_end_grid_counts_too(params, small_machine):
    cycle = DriveCycle("short", np.arange(0.0, 11.0), np.linspace(0, 10, 11), np.zeros(11))
    with pytest.raises(ValueError, match="fine grid of soc_final_tol"):
        dp.solve(params, cycle, 0.6, soc_grid=101, soc_final_tol=1e-12)


def test_the_two_step_probe_checks_the_whole_cycle(params, udds, small_machine):
    """20001 x 101 fits on two steps but not over UDDS: the probe refuses it."""
    with pytest.raises(ValueError, match=r"strategy 'dp': DP grid too large.* 1369 steps"):
        check_strategy_options("dp", params, udds, 0.6, {"soc_grid": 20001})
    check_strategy_options("dp", params, udds.head(20), 0.6, {"soc_grid": 20001})


def test_run_refuses_the_reported_grid_in_one_line(tmp_path):
    """The issue's repro, under a 4 GB address-space limit (ulimit -v): one line, exit 2."""
    import shlex
    import shutil

    if shutil.which("sh") is None:
        pytest.skip("no POSIX shell for ulimit")
    short = tmp_path / "SHORT.csv"
    short.write_text("time_s,speed_kmh\n" + "".join(f"{t},{min(t, 10) * 3}\n" for t in range(30)))
    command = [
        sys.executable,
        "-m",
        "psfhv_opt.cli",
        "run",
        "--cycle",
        str(short),
        "--strategy",
        "dp",
        "--soc-grid",
        "10000000",
        "--ratio-grid",
        "31",
    ]
    # the limit through the shell, not preexec_fn (no fork of this multithreaded process)
    proc = subprocess.run(
        ["sh", "-c", "ulimit -v 4194304 && exec " + shlex.join(command)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 2, proc.stderr
    line = one_line(proc.stderr)
    assert "soc_grid = 10000000" in line and "--soc-grid" in line and "GB" in line


@pytest.mark.parametrize(
    "command",
    [
        ["compare", "--cycle", "UDDS", "--soc-grid", "20001"],
        ["sensitivity", "--cycle", "UDDS", "--soc-grid", "20001"],
    ],
)
def test_compare_and_sensitivity_refuse_before_any_run(command, capsys, small_machine, monkeypatch):
    import psfhv_opt.compare as compare

    def refuse(*args, **kwargs):
        raise AssertionError("a strategy ran before the grid was checked")

    monkeypatch.setattr(compare, "compare_rows", refuse)
    monkeypatch.setattr("psfhv_opt.codesign.sensitivity.sensitivities", refuse)
    assert main(command + ["--quiet"]) == 2
    assert "DP grid too large" in one_line(capsys.readouterr().err)
