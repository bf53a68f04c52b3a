"""Up-front validation: config mistakes exit 2 before any unit runs."""

import pytest

from psfhv_opt.cli import main
from psfhv_opt.sweep import ResultStore


@pytest.mark.parametrize(
    "change, needle",
    [
        (
            {"study": {"cycles": ["UDDS", "FTP75"]}},
            "study.cycles[1] = 'FTP75': not a built-in cycle",
        ),
        (
            {"strategy": {"ecms": {"equivalence_factr": 3.0}}},
            "unknown option(s) ['equivalence_factr']",
        ),
        (
            {"study": {"strategies": ["ecms", "dp"]}, "strategy": {"dp": {"soc_grid": 1}}},
            "[strategy.dp] on cycle 'UDDS[:200s]': strategy 'dp': soc_grid = 1",
        ),
        (
            {"study": {"strategies": ["ecms", "psfhv_opt.sweep:no_such_solver"]}},
            "has no function 'no_such_solver'",
        ),
        (
            {
                "study": {"strategies": ["ecms", "performance"]},
                "strategy": {"performance": {"dt": 0.1}},
            },
            "[strategy.performance]: unknown option(s) ['dt']",
        ),
    ],
)
def test_config_mistakes_exit_2_before_any_unit_runs(
    tmp_path, capsys, change, needle, cheap_config, write_toml
):
    data = cheap_config()
    data["study"].update(change.get("study", {}))
    data["strategy"].update(change.get("strategy", {}))
    config = write_toml(tmp_path / "study.toml", data)
    out = tmp_path / "out"
    assert main(["sweep", "--config", str(config), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err
    assert not ResultStore(out).files()
