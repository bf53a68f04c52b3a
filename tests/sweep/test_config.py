"""Study configs: the keys of a study and their errors, and the sweep's strategy defaults."""

import pytest

from psfhv_opt.sweep import study_from_dict


@pytest.mark.parametrize(
    "change, match",
    [
        ({"soc_initial": 1.5}, r"soc_initial = 1.5: allowed range is \[0, 1\]"),
        ({"cycles": []}, "non-empty list"),
        ({"strategies": ["greedy"]}, "strategies\\[0\\] = 'greedy'"),
        ({"strategies": []}, "nothing to run"),
        ({"colour": "red"}, "unknown key"),
        ({"cycles": [{"name": "UDDS", "head_s": -1}]}, "head_s = -1"),
    ],
)
def test_bad_study_keys_name_the_problem(change, match, cheap_config):
    data = cheap_config()
    data["study"].update(change)
    with pytest.raises(ValueError, match=match):
        study_from_dict(data)


def test_settings_for_unlisted_strategy_are_rejected(cheap_config):
    data = cheap_config()
    data["strategy"]["dp"] = {"soc_grid": 11}
    with pytest.raises(ValueError, match=r"\[strategy.dp\]"):
        study_from_dict(data)


def test_sweep_defaults_apply_unless_the_study_sets_them(cheap_config):
    from psfhv_opt.sweep.config import SWEEP_DEFAULTS

    data = cheap_config(strategies=("ecms", "dp"))
    assert study_from_dict(data).settings["dp"] == SWEEP_DEFAULTS["dp"]
    assert SWEEP_DEFAULTS["dp"]["soc_grid"] == 1001 and SWEEP_DEFAULTS["dp"]["ratio_grid"] == 101
    assert SWEEP_DEFAULTS["dp"]["soc_spacing"] == "speed"
    data["strategy"]["dp"] = {"soc_grid": 51}
    settings = study_from_dict(data).settings
    assert settings["dp"] == {**SWEEP_DEFAULTS["dp"], "soc_grid": 51}
    assert settings["ecms"] == {"equivalence_factor": 3.0}  # no sweep default for ECMS
    assert "dp" not in study_from_dict(cheap_config()).settings  # DP not run: no settings
