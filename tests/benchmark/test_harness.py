"""The controlled pass and ``psfhv-opt benchmark``: the protocol, the built-in strategies
scored by the harness, a controller written outside the package, the verdicts."""

import json
import math
import subprocess
import sys
import textwrap

import numpy as np
import pandas as pd
import pytest

from psfhv_opt.benchmark import controllers, load_factory
from psfhv_opt.benchmark.runner import score_run
from psfhv_opt.cli import main
from psfhv_opt.cycles import DriveCycle
from psfhv_opt.strategies import adaptive_ecms, launch_reserve_ecms as lr
from psfhv_opt.strategies.controlled import MODES, run_controller


@pytest.fixture(scope="module")
def head(udds):
    return udds.head(150)


def short_csv(tmp_path) -> str:
    path = tmp_path / "short.csv"
    path.write_text(
        "time_s,speed_kmh\n"
        + "".join(f"{t},{min(2 * t, 30, 2 * (50 - t)) if t < 50 else 0}\n" for t in range(61))
    )
    return str(path)


def test_the_built_in_strategies_give_the_same_run_through_the_harness(params, head):
    """The harness's controllers are the strategies' own laws: the same fuel and SOC."""
    a = run_controller(controllers.launch_reserve(params), params, head, 0.6).summary
    b = lr.solve(params, head, 0.6).summary
    assert a["status"] == b["status"] == "ok"
    assert a["fuel_g"] == pytest.approx(b["fuel_g"], rel=1e-12)
    assert a["soc_final"] == pytest.approx(b["soc_final"], abs=1e-12)
    c = run_controller(controllers.adaptive(params), params, head, 0.6).summary
    d = adaptive_ecms.solve(params, head, 0.6).summary
    assert c["fuel_g"] == pytest.approx(d["fuel_g"], rel=1e-12)


class Recorder:
    """Checks the protocol: only admissible candidates, the state of the present step."""

    def __init__(self, cycle):
        self.cycle, self.seen = cycle, []

    def reset(self, soc_initial):
        self.soc_initial = soc_initial

    def choose(self, state, candidates):
        k = state.step
        assert candidates.size > 0 and set(candidates.mode) <= set(MODES)
        assert np.all((candidates.soc_next >= -1e-9) & (candidates.soc_next <= 1 + 1e-9))
        assert np.all(np.diff(candidates.column) > 0)  # the set's column order
        v = self.cycle.speed_mps
        assert state.speed_mps == pytest.approx(0.5 * (v[k] + v[k + 1]))
        assert state.accel_mps2 == pytest.approx(v[k + 1] - v[k])
        self.seen.append((k, state.soc, candidates.size))
        return int(np.argmin(candidates.fuel_g))  # the least fuel now


def test_the_protocol_gives_each_step_its_admissible_candidates_in_order(params, head):
    recorder = Recorder(head)
    result = run_controller(recorder, params, head, 0.6, name="least-fuel")
    s = result.summary
    assert recorder.soc_initial == 0.6
    assert [k for k, _, _ in recorder.seen] == list(range(head.n_steps))
    np.testing.assert_allclose(
        [soc for _, soc, _ in recorder.seen], result.timeseries["soc"].to_numpy(float), atol=1e-9
    )
    d = s["diagnostics"]
    assert s["status"] == "ok" and s["strategy"] == "least-fuel" and d["controller_s"] > 0
    assert d["soc_min"] <= d["soc_mean"] <= d["soc_max"]


def test_a_controller_that_fails_is_an_error_row_not_a_crash(params, head):
    class Raises:
        def choose(self, state, candidates):
            if state.step == 5:
                raise KeyError("boom")
            return 0

    class Bad:
        def choose(self, state, candidates):
            return candidates.size  # one past the end

    s = run_controller(Raises(), params, head, 0.6).summary
    assert s["status"] == "error" and "step 5" in s["message"] and "KeyError" in s["message"]
    s = run_controller(Bad(), params, head, 0.6).summary
    assert s["status"] == "error" and "expected an int" in s["message"]
    with pytest.raises(ValueError, match="choose"):
        run_controller(object(), params, head, 0.6)


def test_a_run_that_stops_names_the_step_and_the_cause(params):
    # 0 -> 32 m/s in 4 s: far beyond the engine, and an empty flywheel cannot help
    time = np.arange(0.0, 8.0)
    absurd_launch = DriveCycle(
        "absurd", time, np.array([0, 0, 8, 16, 24, 32, 32, 32.0]), np.zeros(time.size)
    )
    s = run_controller(controllers.launch_reserve(params), params, absurd_launch, 0.0).summary
    k = s["diagnostics"]["infeasible_step"]
    assert s["status"] == "infeasible" and k is not None
    assert f"step {k}" in s["message"] and "engine" in s["message"]


class _Reference:
    soc_initial = 0.6

    def __init__(self, back=100.0, to=90.0):
        self.back, self.to = back, to

    def dp_value_to_g(self, soc):
        return self.back if soc == 0.6 else self.to

    def correct(self, fuel, soc):
        return {"fuel_equal_soc_g": fuel + self.back - self.to, "soc_correction_method": "x"}


def test_the_verdicts_and_the_gap():
    ok = {"status": "ok", "fuel_g": 93.0, "soc_final": 0.3}
    row = score_run(ok, _Reference(), "ok", 100.0)
    assert row["verdict"] == "ok" and row["gap_to_dp_pct"] == pytest.approx(3.0)
    # DP cannot return to the initial SOC: the gap against DP to the run's own SOC
    row = score_run(ok, _Reference(back=math.inf), "soc_window_missed", 100.0)
    assert row["gap_to_dp_pct"] == pytest.approx(100 * (93 / 90 - 1))
    assert "final SOC" in row["soc_correction_method"]
    stopped = {"status": "infeasible", "fuel_g": 5.0, "soc_final": 0.0}
    assert score_run(stopped, _Reference(), "ok", 100.0)["verdict"] == "dead_end"
    assert (
        score_run(stopped, _Reference(), "infeasible", 100.0)["verdict"] == "infeasible_for_dp_too"
    )
    assert score_run({"status": "error"}, _Reference(), "ok", 100.0)["verdict"] == "error"


def test_load_factory_names_what_is_wrong():
    assert (
        load_factory("psfhv_opt.benchmark.controllers:launch_reserve") is controllers.launch_reserve
    )
    for spec, match in (
        ("nocolon", "pkg.module:factory"),
        ("no_such_mod_xyz:f", "import"),
        ("psfhv_opt.benchmark.controllers:nope", "has no"),
        ("psfhv_opt.benchmark.controllers:CONSTANT_S", "not callable"),
    ):
        with pytest.raises(ValueError, match=match):
            load_factory(spec)


MY_CONTROLLER = '''
"""A controller outside the package: engine off while braking, else the least fuel
that keeps the SOC up, else the least fuel."""
import numpy as np

class Greedy:
    def choose(self, state, candidates):
        if state.accel_mps2 < 0:
            off = np.flatnonzero(candidates.mode == "engine_off")
            if off.size:
                return int(off[0])
        keep = np.flatnonzero(candidates.soc_next >= state.soc - 0.002)
        pool = keep if keep.size else np.arange(candidates.size)
        return int(pool[np.argmin(candidates.fuel_g[pool])])

def make(params):
    return Greedy()
'''


def test_benchmark_runs_a_controller_written_outside_the_package(tmp_path, monkeypatch, capsys):
    (tmp_path / "my_ems.py").write_text(textwrap.dedent(MY_CONTROLLER))
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "bench"
    csv = short_csv(tmp_path)
    code = main(
        [
            "benchmark",
            "--controller",
            "my_ems:make",
            "--controller",
            "builtin:launch-reserve-ecms",
            "--cycles",
            csv,
            "--soc-grid",
            "51",
            "--ratio-grid",
            "21",
            "--out",
            str(out),
            "--json",
            "--quiet",
            "--oracle",
        ]
    )
    assert code == 0
    payload = json.loads(capsys.readouterr().out)
    rows = {r["controller"]: r for r in payload["rows"]}
    assert set(rows) == {"my_ems:make", "launch-reserve-ecms"}
    for row in rows.values():
        assert row["verdict"] == "ok" and row["cycle"] == "short" and row["design"] == "paper"
        assert math.isfinite(row["gap_to_dp_pct"]) and row["wall_s"] > 0
        assert row["oracle_bounds"] is not None
    for name in ("benchmark.md", "benchmark.csv", "benchmark.json", "benchmark.png"):
        assert (out / name).stat().st_size > 0
    reference = pd.read_parquet(out / "dp" / "paper" / "short.parquet")
    assert len(reference) == 60 and {"soc", "fuel_rate_g_s"} <= set(reference.columns)
    # the DP runs are cached: a second run does not solve DP again
    cached = sorted((out / "cache").glob("dp-*.parquet"))
    assert cached
    mtimes = [p.stat().st_mtime_ns for p in cached]
    assert (
        main(
            [
                "benchmark",
                "--controller",
                "my_ems:make",
                "--cycles",
                csv,
                "--soc-grid",
                "51",
                "--ratio-grid",
                "21",
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    assert [p.stat().st_mtime_ns for p in cached] == mtimes


def test_benchmark_exit_codes(tmp_path, monkeypatch):
    (tmp_path / "broken_ems.py").write_text(
        "def make(params):\n    raise RuntimeError('no controller today')\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    csv = short_csv(tmp_path)
    args = [
        "--cycles",
        csv,
        "--soc-grid",
        "51",
        "--ratio-grid",
        "21",
        "--quiet",
        "--out",
        str(tmp_path / "o"),
    ]
    assert main(["benchmark", "--controller", "broken_ems:make", *args]) == 1
    table = pd.read_csv(tmp_path / "o" / "benchmark.csv")
    assert list(table["verdict"]) == ["error"] and "no controller today" in table["message"][0]
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "psfhv_opt.cli",
            "benchmark",
            "--controller",
            "no_such_module_xyz:make",
            *args,
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "cannot import" in proc.stderr
    assert main(["benchmark", "--controller", "builtin:nope", *args]) == 2


def test_the_cycle_sets_and_the_designs_file(tmp_path):
    from psfhv_opt.benchmark.suite import RANDOM_SEEDS, cycle_set, load_designs

    kinds = [kind for kind, _ in cycle_set()]
    assert kinds.count("standard") == 5 and kinds.count("real-world") >= 3
    assert kinds.count("random") == len(RANDOM_SEEDS)
    assert [c.name for _, c in cycle_set(["UDDS", "udds", "HWFET"])] == ["UDDS", "HWFET"]
    path = tmp_path / "designs.csv"
    path.write_text("name,k1,k_fd\na,0.36,2.3\nb,0.38,\n")
    designs = load_designs(path)
    assert [n for n, _ in designs] == ["a", "b"]
    assert designs[0][1].design.k_fd == 2.3 and designs[1][1].design.k_fd == 2.22
    path.write_text("k9\n1\n")
    with pytest.raises(ValueError, match="k9"):
        load_designs(path)


def test_the_dp_cache_key_follows_dp_and_the_model_not_the_causal_laws():
    from psfhv_opt.benchmark.reference import dp_sources

    files = {p.relative_to(p.parents[1]).as_posix() for p in dp_sources()}
    # DP, the model it replays through and the correction are in (an edit reruns DP)
    assert {"dp/solver.py", "powertrain/engine_on.py", "psfhv_opt/simulation.py"} <= files
    assert "psfhv_opt/soc_correction.py" in files
    # the causal laws are not (an edited law reuses the cached DP runs)
    assert not {"strategies/launch_reserve_ecms.py", "strategies/dead_ends.py"} & files
