"""Design files: the TOML round trip, partial files, and one-line errors naming the problem."""

import pytest

from psfhv_opt.design_file import load_design, read_toml_file, write_design
from psfhv_opt.params import PSFHV, default_params


def test_design_file_round_trip(tmp_path):
    params = default_params().with_design(k1=0.35, k_fw=6.1)
    path = write_design(params, tmp_path / "design.toml")
    text = path.read_text()
    for key in ("k1 = 0.35", "k2 = ", "k3 = ", "k_fd = ", "k_fw = 6.1"):
        assert key in text
    assert load_design(path) == params


def test_design_file_errors(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_design(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[design]\nk9 = 1.0\n")
    with pytest.raises(ValueError, match="k9"):
        load_design(bad)
    bad.write_text("[gearbox]\nk1 = 1.0\n")
    with pytest.raises(ValueError, match="gearbox"):
        load_design(bad)
    bad.write_text("[design]\nk1 = 0.66\n")
    with pytest.raises(ValueError, match="k1"):
        load_design(bad)
    bad.write_text("[design\n")
    with pytest.raises(ValueError, match="TOML"):
        load_design(bad)


def test_partial_design_file_takes_defaults(tmp_path):
    path = tmp_path / "partial.toml"
    path.write_text("[design]\nk3 = 0.34\n")
    loaded = load_design(path)
    assert loaded.design.k3 == 0.34
    assert loaded.vehicle == PSFHV().vehicle


def test_the_design_file_functions_live_on_the_data_floor_without_params_importing_them():
    """params is below design_file (no circle): the names are design_file's, and the
    package's top level re-exports the two a user needs."""
    import psfhv_opt
    from psfhv_opt import design_file, params

    assert all(not hasattr(params, name) for name in design_file.__all__)
    assert psfhv_opt.load_design is design_file.load_design
    assert psfhv_opt.write_design is design_file.write_design


def test_read_toml_file_names_what_it_reads(tmp_path):
    path = tmp_path / "study.toml"
    path.write_text("[study]\nname = 'x'\n")
    assert read_toml_file(path, "study config") == {"study": {"name": "x"}}
    with pytest.raises(ValueError, match="study config .* is a directory"):
        read_toml_file(tmp_path, "study config")
