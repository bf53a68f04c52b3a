"""Work units: screening by the full-hybrid rule, keys stable across runs and distinct across
work, content hashes of map files."""

from psfhv_opt import kinematics
from psfhv_opt.params import default_params
from psfhv_opt.sweep import build_units, stable_hash, study_from_dict


def test_units_screen_designs_and_keys_are_stable_and_distinct(cheap_config):
    study = study_from_dict(cheap_config())
    units = build_units(study)
    assert len(units) == 9  # 8 grid designs + 1 screened-out, x 1 cycle x 1 strategy
    bad = [u for u in units if u.screen_status != "ok"]
    assert len(bad) == 1 and "N_en" in bad[0].screen_message
    assert bad[0].overrides == {"k1": 0.37, "k3": 0.30}
    for u in units:
        ok, _ = kinematics.design_feasibility(u.params.design)
        assert (u.screen_status == "ok") == ok
    keys = [u.key for u in units]
    assert len(set(keys)) == len(keys)
    assert keys == [u.key for u in build_units(study_from_dict(cheap_config()))]
    changed = cheap_config()
    changed["strategy"]["ecms"]["equivalence_factor"] = 3.1
    assert not set(keys) & {u.key for u in build_units(study_from_dict(changed))}
    assert stable_hash({"a": 1, "b": [1.0, 2]}) == stable_hash({"b": [1.0, 2], "a": 1})


def test_invalid_parameters_and_duplicate_designs(cheap_config):
    data = cheap_config(grid=False)
    data["designs"] = [{"kind": "list", "points": [{"k1": 0.66}, {"k1": 0.37}, {"k1": 0.37}]}]
    data["study"]["include_base"] = True  # the base design equals {"k1": 0.37}
    units = build_units(study_from_dict(data))
    assert len(units) == 2
    singular = [u for u in units if u.screen_status != "ok"]
    assert len(singular) == 1 and "invalid parameters" in singular[0].screen_message


def test_an_edited_map_file_changes_the_keys(tmp_path, cheap_config):
    from psfhv_opt.components import engine
    from psfhv_opt.params import RPM_TO_RAD_S

    p = default_params()
    rows = ["speed_rpm,torque_nm,fuel_g_s"] + [
        f"{s},{t},{float(engine.fuel_rate_g_s(p.engine, p.fuel, s * RPM_TO_RAD_S, t))}"
        for s in (1000, 3000, 6500)
        for t in (-20, 100, 200)
    ]
    path = tmp_path / "map.csv"
    path.write_text("\n".join(rows) + "\n")
    design = tmp_path / "design.toml"
    design.write_text(f'[engine]\nfuel_map_csv = "{path.name}"\n')
    data = cheap_config(grid=False)
    data["study"]["base_design"] = str(design)
    data["study"]["include_base"] = True
    keys = [u.key for u in build_units(study_from_dict(data))]
    path.write_text("\n".join(rows) + "\n")  # rewritten, same content: same keys
    assert keys == [u.key for u in build_units(study_from_dict(data))]
    path.write_text("\n".join(rows[:-1] + [rows[-1].rsplit(",", 1)[0] + ",9.9"]) + "\n")
    assert not set(keys) & {u.key for u in build_units(study_from_dict(data))}
