"""``psfhv-opt codesign`` and ``psfhv-opt sensitivity``: JSON contract, the design file
read back by ``--design``, one-line errors."""

import json

import pytest

from psfhv_opt.cli import main

CONFIG = """
[codesign]
name = "cli"
cycles = [{name = "UDDS", weight = 0.55, head_s = 120},
          {name = "HWFET", weight = 0.45, head_s = 120}]
[bounds]
k1 = [0.31, 0.43]
k_fd = [1.9, 2.55]
[constraints]
launch_0_100 = false
[outer]
max_rounds = 1
[dp]
soc_grid = 101
[verify]
soc_grid = 151
"""


@pytest.fixture(scope="module")
def codesign_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("codesign")
    config = out / "cli.toml"
    config.write_text(CONFIG)
    return out, config


def test_codesign_json_and_design_file(codesign_out, capsys):
    out, config = codesign_out
    code = main(["codesign", "--config", str(config), "--json", "--out", str(out / "run")])
    payload = json.loads(capsys.readouterr().out)
    assert code == 0
    for key in (
        "design",
        "fuel_l_per_100km",
        "combined_l_per_100km",
        "constraint_margins",
        "rounds",
        "iterations",
        "wall_s",
        "starts",
        "verification",
    ):
        assert key in payload, key
    assert set(payload["design"]) == {"k1", "k_fd"}
    # The written design reads back through --design.
    code = main(["info", "--design", str(out / "run" / "codesign_design.toml"), "--json"])
    info = json.loads(capsys.readouterr().out)
    assert code == 0
    assert info["design"]["k1"] == pytest.approx(payload["design"]["k1"])
    assert info["design"]["k_fd"] == pytest.approx(payload["design"]["k_fd"])
    # psfhv-opt performance confirms the constraints at the written design.
    code = main(
        [
            "performance",
            "--design",
            str(out / "run" / "codesign_design.toml"),
            "--json",
            "--dt",
            "0.02",
        ]
    )
    perf = json.loads(capsys.readouterr().out)
    assert code == 0
    assert perf["top_speed_kmh"] >= 200.0
    assert perf["gradeability_pct_at_15kmh"] >= 40.0


def test_codesign_bad_config_is_one_line(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text("[codesign]\n[bounds]\nk9 = [1, 2]\n")
    assert main(["codesign", "--config", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "k9" in err and len(err.splitlines()) == 1


def test_sensitivity_json(tmp_path, udds, capsys):
    path = tmp_path / "udds120.csv"
    short = udds.head(120)
    path.write_text(
        "time_s,speed_mps\n" + "\n".join(f"{t},{v}" for t, v in zip(short.time_s, short.speed_mps))
    )
    code = main(["sensitivity", "--cycle", str(path), "--soc-grid", "101", "--json"])
    payload = json.loads(capsys.readouterr().out)
    assert code == 0 and payload["status"] == "ok"
    rows = payload["rows"]
    assert {r["parameter"] for r in rows} == {
        "k1",
        "k2",
        "k3",
        "k_fd",
        "k_fw",
        "flywheel.inertia_kg_m2",
    }
    for r in rows:
        assert set(r) >= {"dfuel_g_per_unit", "dfuel_l_per_100km_per_unit", "elasticity"}
    assert main(["sensitivity", "--nonsense"]) == 2  # a parse error: one line, exit 2
    assert main(["sensitivity", "--cycle", str(path), "--weights", "1,2"]) == 2
