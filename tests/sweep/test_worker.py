"""One work unit into one row: a screened-out design runs nothing, and a failing run is a row
with status "error", never an exception."""

import dataclasses
import math

from psfhv_opt.sweep import build_units, study_from_dict
from psfhv_opt.sweep.worker import run_unit


def test_a_screened_out_design_is_a_row_that_ran_nothing(cheap_config):
    bad = next(u for u in build_units(study_from_dict(cheap_config())) if u.screen_status != "ok")
    row = run_unit(bad)
    assert row["status"] == "infeasible_design" and row["wall_s"] == 0.0
    assert "N_en" in row["message"] and math.isnan(row["fuel_g"])
    assert row["key"] == bad.key and row["k3"] == 0.30


def test_a_failing_run_is_an_error_row(cheap_config):
    unit = next(u for u in build_units(study_from_dict(cheap_config())) if u.screen_status == "ok")
    # a plug-in that cannot take a strategy's arguments: json.loads(params, cycle, ...)
    row = run_unit(dataclasses.replace(unit, strategy="json:loads"))
    assert row["status"] == "error" and row["message"].startswith("TypeError: ")
    assert ".py:" in row["message"]  # where it was raised
    edited = run_unit(dataclasses.replace(unit, cycle_sha256="0" * 64))
    assert edited["status"] == "error" and "changed on disk" in edited["message"]
