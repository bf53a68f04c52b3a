"""Shared fixtures: the paper's default parameters, the built-in cycles, and a runner for
the study scripts' quick modes."""

import subprocess
import sys
from pathlib import Path

import matplotlib
import pytest

matplotlib.use("Agg")

from psfhv_opt.cycles import load_cycle  # noqa: E402
from psfhv_opt.params import default_params  # noqa: E402


#: The end-to-end runs that are integration tests beside the study scripts, the notebooks
#: and the reference pins (marked where they are): a co-design of several rounds, a sweep
#: killed and resumed across processes, a dask worker that dies, full cycles through every
#: strategy. Each took 50-300 s on the loaded 2-core machine (docs/benchmarks.md, "The test
#: suite"); the units they are built from keep their fast tests in the default suite.
INTEGRATION = (
    "tests/codesign/test_outer.py::",
    "tests/codesign/test_cli.py::test_codesign_json_and_design_file",
    "tests/codesign/test_checkpoint.py::test_a_run_resumes_from_the_last_good_checkpoint",
    # the compiled DP's ties to numpy: a compilation of 10-50 s each on the loaded machine
    "tests/compiled/test_dp.py::",
    "tests/benchmark/test_harness.py::test_benchmark_runs_a_controller_written_outside_the_package",
    "tests/strategies/test_ecms_oracle.py::test_the_oracle_lands_near_dp_at_equal_final_soc",
    "tests/strategies/test_ecms_oracle.py::test_the_policy_oracle_is_dps_policy_on_the_pass_",
    "tests/strategies/test_ecms_oracle.py::test_the_policy_oracle_to_a_causal_laws_final_soc_",
    "tests/strategies/test_launch_reserve_ecms.py::"
    "test_it_never_runs_the_flywheel_empty_on_the_fitting_cycles",
    "tests/strategies/test_launch_reserve_ecms.py::test_on_udds_the_reserve_is_economic_and_",
    "tests/strategies/test_no_dead_ends.py::"
    "test_launch_reserve_ecms_has_no_dead_end_on_200_creeping_cycles",
    "tests/sweep/test_backends.py::test_dask_sweep_whose_only_worker_dies_stops_after_the_timeout",
    "tests/sweep/test_runner.py::test_sigkill_mid_sweep_then_resume_equals_uninterrupted_run",
    "tests/sweep/test_store.py::test_a_corrupt_file_is_quarantined_and_its_units_run_again",
    "tests/sweep/test_studies.py::test_quick_study_strategies_on_a_cycle_head",
    "tests/sweep/test_studies.py::test_the_standard_cycles_study_runs_every_new_cycle",
    "tests/test_cycles.py::test_compare_runs_us06_and_reports_where_each_strategy_stops",
    # 14-70 s each with the machine nearly idle (2026-12-23, docs/benchmarks.md "The test
    # suite"): full-cycle or many-pass runs whose parts have quick tests in the default suite
    "tests/compiled/test_ecms.py::test_batched_passes_are_the_exact_method",
    "tests/compiled/test_ecms.py::test_batched_search_lands_within_the_tolerance",
    "tests/codesign/test_sensitivity.py::test_envelope_agrees_with_nlp_finite_differences",
    "tests/codesign/test_sensitivity.py::test_dp_finite_differences_agree_in_sign_on_the_",
    "tests/codesign/test_problem.py::test_launch_as_a_phase_of_the_nlp",
    "tests/codesign/test_problem.py::test_free_round_improves_within_its_trust_region_and_",
    "tests/codesign/test_launch.py::test_minimum_time_launch_is_no_slower_than_the_rule_based_run",
    "tests/sweep/test_runner.py::test_sweep_rows_resume_and_failed_solve_is_a_row",
    "tests/sweep/test_runner.py::test_loky_workers_exit_when_the_sweep_is_killed",
    "tests/sweep/test_store.py::test_every_file_has_one_schema_and_no_hive_key",
    "tests/test_exit_codes.py::test_run_is_0_when_ok_and_1_when_not",
    "tests/test_cycles.py::test_cli_refuses_a_million_row_log_before_running",
    "tests/test_cycles.py::test_ecms_tunes_on_a_two_second_log",
    "tests/test_cli.py::test_quiet_turns_off_every_progress_bar",
    "tests/test_ecms_neighbourhood_subset.py::test_every_nth_screened_design_starting_with_",
    "tests/performance/test_launch.py::test_launch_ocp_quick_mode_beats_the_rule_and_keeps_",
    "tests/strategies/test_held_mode.py::test_the_first_step_no_mode_can_follow",
)


def pytest_collection_modifyitems(config, items):
    """A test that runs a study script (the ``run_quick_study`` fixture) or is listed in
    :data:`INTEGRATION` is an integration test: off in ``python -m pytest``, run by
    ``.ci/run`` (``-m integration``)."""
    root = Path(__file__).resolve().parents[1]
    for item in items:
        path = Path(str(item.fspath)).resolve()
        nodeid = (
            f"{path.relative_to(root).as_posix()}::{item.name}"
            if path.is_relative_to(root)
            else item.nodeid
        )
        if "run_quick_study" in getattr(item, "fixturenames", ()) or nodeid.startswith(INTEGRATION):
            item.add_marker(pytest.mark.integration)


def pytest_report_header(config):
    """The versions under test of the dependencies whose ranges pyproject.toml caps."""
    from importlib.metadata import PackageNotFoundError, version

    found = []
    for name in ("numpy", "scipy", "pandas", "pyarrow", "casadi", "joblib", "dask", "jax"):
        try:
            found.append(f"{name} {version(name)}")
        except PackageNotFoundError:
            found.append(f"{name} missing")
    return "psfhv-opt dependencies: " + ", ".join(found)


@pytest.fixture(scope="session")
def params():
    return default_params()


@pytest.fixture(scope="session")
def udds():
    return load_cycle("UDDS")


@pytest.fixture(scope="session")
def hwfet():
    return load_cycle("HWFET")


@pytest.fixture
def run_quick_study(tmp_path):
    """Run ``studies/NAME.py --quick --out tmp_path``; fails the test on a non-zero exit.
    Returns the output directory."""

    def run(name: str, timeout_s: float = 300.0) -> Path:
        script = Path(__file__).resolve().parents[1] / "studies" / f"{name}.py"
        done = subprocess.run(
            [sys.executable, str(script), "--quick", "--out", str(tmp_path)],
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )
        assert done.returncode == 0, done.stderr
        return tmp_path

    return run
