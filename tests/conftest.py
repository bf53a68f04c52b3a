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


def pytest_collection_modifyitems(config, items):
    """A test that runs a study script (the ``run_quick_study`` fixture) is an integration
    test: off in ``python -m pytest``, run by ``.ci/run`` (``-m integration``)."""
    for item in items:
        if "run_quick_study" in getattr(item, "fixturenames", ()):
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
        done = subprocess.run([sys.executable, str(script), "--quick", "--out", str(tmp_path)],
                              capture_output=True, text=True, timeout=timeout_s)
        assert done.returncode == 0, done.stderr
        return tmp_path

    return run
