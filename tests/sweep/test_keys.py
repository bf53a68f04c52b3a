"""Keys of sweep work: canonical JSON, its hash, and the content hashes of cycles and files."""

import numpy as np
import pytest

from psfhv_opt.cycles import DriveCycle
from psfhv_opt.sweep.keys import canonical_json, cycle_sha256, file_sha256, stable_hash


def test_canonical_json_is_one_text_for_one_value():
    assert canonical_json({"b": [1.0, 2], "a": 0.1}) == '{"a":0.1,"b":[1.0,2]}'
    # numpy scalars are the numbers they hold: a design built from numpy keys the same
    assert canonical_json({"k1": np.float64(0.35)}) == canonical_json({"k1": 0.35})
    assert stable_hash({"a": 1, "b": [1.0, 2]}) == stable_hash({"b": [1.0, 2], "a": 1})
    assert stable_hash({"a": 1}) != stable_hash({"a": 1.0000000001})
    assert len(stable_hash({"a": 1}, 16)) == 16


def test_cycle_hash_follows_the_samples_not_the_name():
    time = np.arange(0.0, 5.0)
    speed = np.array([0.0, 1.0, 2.0, 1.0, 0.0])
    grade = np.zeros(5)
    base = cycle_sha256(DriveCycle("a", time, speed, grade))
    assert cycle_sha256(DriveCycle("b", time, speed, grade)) == base
    faster = speed.copy()
    faster[2] += 1e-9
    assert cycle_sha256(DriveCycle("a", time, faster, grade)) != base


def test_file_hash_is_of_the_bytes_and_a_missing_file_is_named(tmp_path):
    path = tmp_path / "map.csv"
    path.write_text("speed_rpm,torque_nm,fuel_g_s\n")
    first = file_sha256(path)
    path.write_text("speed_rpm,torque_nm,fuel_g_s\n")
    assert file_sha256(path) == first
    path.write_text("speed_rpm,torque_nm,fuel_g_s\n1000,10,0.1\n")
    assert file_sha256(path) != first
    with pytest.raises(ValueError, match="cannot read .*missing.csv"):
        file_sha256(tmp_path / "missing.csv")
