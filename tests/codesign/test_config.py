"""Co-design configs: the studies' files parse, bad input names the key."""

from pathlib import Path

import pytest

from psfhv_opt.codesign import config_from_dict, load_config
from psfhv_opt.codesign.config import EPA_COMBINED

STUDIES = Path(__file__).resolve().parents[2] / "studies"


@pytest.mark.parametrize("name", ["codesign.toml", "codesign_quick.toml"])
def test_study_configs_parse(name):
    config = load_config(STUDIES / name)
    assert config.space.size == 6
    assert [c.weight for c in config.cycles] == [w for _, w in EPA_COMBINED]
    assert config.constraints.top_speed_kmh == 200.0
    assert config.constraints.gradeability_pct == 40.0
    assert config.constraints.launch_0_100 == "paper" and config.constraints.launch_soc == 0.5
    names = [name for name, _ in config.start_params()]
    assert names[0] == "paper"


def test_full_config_has_five_starts_with_the_paper_and_the_sweeps_best():
    config = load_config(STUDIES / "codesign.toml")
    starts = dict(config.start_params())
    assert len(starts) >= 5
    assert starts["paper"].design == config.base.design
    assert starts["sweep best"].design.k_fd == 2.55


def _config(**changes):
    data = {"codesign": {"name": "t"}, "bounds": {"k1": [0.3, 0.4]}}
    for key, value in changes.items():
        data[key] = value
    return data


def test_defaults_and_dropped_constraints():
    config = config_from_dict(_config(constraints={"top_speed_kmh": False, "launch_0_100": 9.5}))
    assert [c.name for c in config.cycles] == ["UDDS", "HWFET"]
    assert config.constraints.top_speed_kmh is None
    assert config.constraints.launch_0_100 == 9.5
    assert config.dp["soc_grid"] == 601 and config.verify_dp["soc_grid"] == 2401


@pytest.mark.parametrize(
    "data, match",
    [
        (_config(extra={}), "unknown key"),
        ({"bounds": {"k1": [0.3, 0.4]}}, r"\[codesign\]"),
        (_config(bounds={"k9": [0.3, 0.4]}), "unknown key"),
        (_config(bounds={"k1": [0.4]}), r"\[low, high\]"),
        (_config(bounds={"k1": [0.4, 0.3]}), "low < high"),
        (_config(constraints={"top_speed_kmh": -5}), "top_speed_kmh"),
        (_config(outer={"max_rounds": 0}), "max_rounds"),
        (_config(dp={"soc_grid": 1}), "soc_grid"),
        (_config(starts=[{"name": "x", "k1": 0.5}]), "outside its bounds"),
        # 60 % at 15 km/h: the powertrain could (67.8 %), the tyres cannot (53.1 %)
        (_config(constraints={"gradeability_pct": 60.0}), "above the tyre adhesion limit"),
        (
            {
                "codesign": {"cycles": [{"name": "UDDS", "weight": -1}]},
                "bounds": {"k1": [0.3, 0.4]},
            },
            "weight",
        ),
    ],
)
def test_bad_configs_raise_one_line_errors(data, match):
    with pytest.raises(ValueError, match=match):
        config_from_dict(data)


def test_a_design_file_replaces_the_base_design(tmp_path):
    """`psfhv-opt codesign --design FILE`: the file's design is the base (and the start
    that names no fields), the bounds stay the config's."""
    from pathlib import Path

    from psfhv_opt.codesign import load_config

    design = tmp_path / "d.toml"
    design.write_text("[design]\nk_fd = 2.4\n")
    study = Path(__file__).resolve().parents[2] / "studies" / "codesign.toml"
    config = load_config(study, base_design=design)
    assert config.base.design.k_fd == 2.4
    assert dict(config.start_params())["paper"].design.k_fd == 2.4
    assert load_config(study).base.design.k_fd == 2.22


@pytest.mark.parametrize("name", ["codesign_physical.toml", "codesign_physical_continued.toml"])
def test_the_physical_configs_use_the_physical_bounds(name):
    from psfhv_opt.codesign.limits import physical_bounds

    config = load_config(STUDIES / name)
    rules = physical_bounds(fields=config.space.fields)
    assert "flywheel.inertia_kg_m2" not in config.space.fields  # fixed I_fw there
    for name, lo, hi in zip(config.space.fields, config.space.lower, config.space.upper):
        # the file's bounds are the rules' rounded inward to 0.01
        assert rules[name][0] <= lo <= rules[name][0] + 0.01, name
        assert rules[name][1] - 0.01 <= hi <= rules[name][1], name


def test_the_rotor_config_prices_the_flywheel_by_the_rotor_rule():
    from psfhv_opt.codesign.limits import physical_bounds

    config = load_config(STUDIES / "codesign_rotor.toml")
    assert config.base.flywheel.rotor_scaling
    assert config.space.size == 6
    rules = physical_bounds(fields=config.space.fields)
    for name, lo, hi in zip(config.space.fields, config.space.lower, config.space.upper):
        assert rules[name][0] <= lo <= rules[name][0] + 0.01, name
        assert rules[name][1] - 0.01 <= hi <= rules[name][1], name
    # a start of another inertia carries the rotor's mass and speed limit
    theta = config.space.reference.copy()
    theta[-1] *= 2.0
    moved = config.space.params(theta)
    assert moved.vehicle.mass_kg > config.base.vehicle.mass_kg
    assert moved.flywheel.speed_max_rpm < config.base.flywheel.speed_max_rpm
    with pytest.raises(ValueError, match="rotor_rule"):
        config_from_dict(_config(codesign={"name": "t", "rotor_rule": "yes"}))
