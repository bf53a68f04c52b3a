"""Fuzzing the command line's input contract (issue 25): generated design files (with map
files), cycles and sweep configs, valid and not. Every run ends in exit 0, 1 or 2, never in
a traceback; bad input (2) is exactly one line on stderr, and a run that ran (0, 1) prints
at most one line besides its one-line warnings.

Derandomised, a bounded number of examples, tiny cycles and grids: the same inputs on every
CI run, in a few tens of seconds.
"""

import itertools
import json
import math
import re

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from psfhv_opt.cli import main  # noqa: E402

_COUNTER = itertools.count()
_WARNING = re.compile(r"^psfhv-opt [a-z-]+: warning: ")


def fuzz_settings(examples: int):
    return settings(
        max_examples=examples,
        derandomize=True,
        deadline=None,
        database=None,
        suppress_health_check=[
            HealthCheck.function_scoped_fixture,
            HealthCheck.too_slow,
            HealthCheck.data_too_large,
        ],
    )


def run_cli(capsys, argv: list[str]) -> int:
    capsys.readouterr()
    code = main(argv)
    err = capsys.readouterr().err
    assert code in (0, 1, 2), (argv, code, err)
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.strip()]
    if code == 2:
        assert len(lines) == 1 and re.match(r"^psfhv-opt( [a-z-]+)?: error: ", lines[0]), err
    else:
        others = [line for line in lines if not _WARNING.match(line)]
        assert len(others) <= 1, err
    return code


def fresh(tmp_path, name: str):
    folder = tmp_path / f"ex{next(_COUNTER)}"
    folder.mkdir()
    return folder / name


# --- values -----------------------------------------------------------------------------------


def toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)  # JSON's escapes are TOML's
    if isinstance(value, float):
        return (
            "nan"
            if math.isnan(value)
            else ("inf" if value == math.inf else "-inf" if value == -math.inf else repr(value))
        )
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return (
            "{ " + ", ".join(f"{json.dumps(k)} = {toml_value(v)}" for k, v in value.items()) + " }"
        )
    return repr(value)


def mostly(valid, invalid, weight: int = 3):
    """``valid``, or ``invalid`` about once in ``2 weight + 1`` draws (the middle value of
    the range: hypothesis favours a range's ends, which stay valid)."""
    return st.integers(0, 2 * weight).flatmap(lambda i: invalid if i == weight else valid)


numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.integers(-10, 10**6),
    st.sampled_from([0, 0.0, -1.0, 1e12, 0.37, 2.5]),
)
scalars = st.one_of(
    numbers, st.booleans(), st.text(max_size=6), st.lists(st.floats(-5, 5, width=32), max_size=4)
)
# real keys with plausible values most of the time, so that deep checks are reached
DESIGN_KEYS = {
    "design": {
        "k1": (0.2, 0.6),
        "k2": (0.5, 0.9),
        "k3": (0.2, 0.5),
        "k_fd": (1.0, 4.0),
        "k_fw": (2.0, 9.0),
        "n_min": (0.2, 1.0),
        "n_max": (1.5, 4.0),
        "dn_max_per_s": (0.1, 5.0),
    },
    "vehicle": {
        "mass_kg": (800.0, 3000.0),
        "drag_coefficient": (0.1, 0.6),
        "aux_power_w": (0.0, 3000.0),
        "rolling_coefficient": (0.0, 0.03),
    },
    "engine": {
        "power_max_w": (5e4, 2e5),
        "speed_idle_rpm": (600.0, 1500.0),
        "torque_max_nm": (100.0, 400.0),
    },
    "flywheel": {
        "inertia_kg_m2": (0.01, 0.2),
        "speed_max_rpm": (2e4, 9e4),
        "spin_loss_at_max_w": (0.0, 3000.0),
    },
    "fuel": {"lower_heating_value_j_per_kg": (3e7, 5e7), "density_kg_per_l": (0.6, 0.9)},
    "transmission": {"pgs_efficiency": (0.8, 1.0), "cvt_efficiency_peak": (0.8, 1.0)},
}


@st.composite
def design_value(draw, section, key):
    lo, hi = DESIGN_KEYS[section][key]
    return draw(mostly(st.floats(lo, hi), scalars, 5))


@st.composite
def map_csv(draw, kind: str) -> str:
    """A fuel map or spin-loss CSV: a valid one, or one with a typical flaw."""
    if kind == "spin":
        header = ["speed_rpm", "spin_loss_w"]
        rows = [[s, s / 60.0] for s in (0, 20000, 40000, 60000)]
    else:
        header = ["speed_rpm", "torque_nm", draw(st.sampled_from(["fuel_g_s", "bsfc_g_kwh"]))]
        rows = [
            [s, t, 0.5 + s / 4000 + t / 100] for s in (1000, 3500, 6500) for t in (10, 100, 200)
        ]
        if draw(st.booleans()):
            header.append("lhv_j_per_kg")
            lhv = draw(st.one_of(st.just(42.6e6), scalars))
            rows = [r + [lhv] for r in rows]
    text_rows = [[str(v) for v in r] for r in rows]
    flaw = draw(st.sampled_from(["none", "none", "cell", "ragged", "drop_row", "header", "empty"]))
    if flaw == "cell":
        i, j = draw(st.integers(0, len(rows) - 1)), draw(st.integers(0, len(header) - 1))
        text_rows[i][j] = draw(st.sampled_from(["", "nan", "inf", "-1", "abc", "1e400"]))
    elif flaw == "ragged":
        text_rows[draw(st.integers(0, len(rows) - 1))].append("9")
    elif flaw == "drop_row":
        del text_rows[draw(st.integers(0, len(rows) - 1))]
    elif flaw == "header":
        header[draw(st.integers(0, len(header) - 1))] = draw(st.text(max_size=5))
    elif flaw == "empty":
        return ""
    return "\n".join([",".join(header)] + [",".join(r) for r in text_rows]) + "\n"


@st.composite
def design_file(draw, folder) -> str:
    if draw(st.integers(0, 20)) == 10:
        return draw(st.text(max_size=40))  # not TOML at all, most likely
    sections: dict[str, list[str]] = {}
    for section in draw(
        st.lists(
            mostly(st.sampled_from(list(DESIGN_KEYS)), st.just("bogus")), max_size=3, unique=True
        )
    ):
        keys = list(DESIGN_KEYS.get(section, {"x": (0, 1)}))
        for key in draw(
            st.lists(mostly(st.sampled_from(keys), st.just("typo_key")), max_size=3, unique=True)
        ):
            value = (
                draw(design_value(section, key))
                if section in DESIGN_KEYS and key in DESIGN_KEYS[section]
                else draw(scalars)
            )
            sections.setdefault(section, []).append(f"{key} = {toml_value(value)}")
    if draw(st.integers(0, 6)) == 3:
        kind = draw(st.sampled_from(["fuel", "spin"]))
        name = f"{kind}{next(_COUNTER)}.csv"  # a new name: the map loaders cache by path
        (folder / name).write_text(draw(map_csv(kind)))
        section, key = (
            ("engine", "fuel_map_csv") if kind == "fuel" else ("flywheel", "spin_loss_csv")
        )
        sections.setdefault(section, []).append(f'{key} = "{name}"')
    return "".join(f"[{name}]\n" + "\n".join(lines) + "\n" for name, lines in sections.items())


@st.composite
def cycle_csv(draw) -> str:
    """A short cycle CSV: mostly a drivable trace, often with one flaw."""
    unit = draw(st.sampled_from(["speed_mps", "speed_kmh"]))
    header = ["time_s", unit] + (["grade_percent"] if draw(st.booleans()) else [])
    n = draw(st.integers(2, 16))
    step = draw(st.sampled_from([1.0, 1.0, 1.0, 1.0, 0.5, 2.0, 1000.0, 0.001]))
    peak = draw(st.floats(0.0, 12.0)) * (3.6 if unit == "speed_kmh" else 1.0)
    rows = []
    for k in range(n):
        speed = peak * math.sin(math.pi * k / max(n - 1, 1))
        row = [f"{k * step:g}", f"{speed:.3f}"] + (["0"] if len(header) == 3 else [])
        rows.append(row)
    flaw = draw(
        st.sampled_from(
            ["none"] * 6 + ["cell", "ragged", "header", "order", "extra_column", "comment"]
        )
    )
    if flaw == "cell":
        i, j = draw(st.integers(0, n - 1)), draw(st.integers(0, len(header) - 1))
        rows[i][j] = draw(st.sampled_from(["", "nan", "-inf", "-3", "1e300", "x", "200"]))
    elif flaw == "ragged":
        rows[draw(st.integers(0, n - 1))].append("1")
    elif flaw == "header":
        header[draw(st.integers(0, len(header) - 1))] = draw(
            st.sampled_from(["", "time", "speed_mps", "speed_kmh", "grade_percent"])
        )
    elif flaw == "order":
        rows.reverse()
    elif flaw == "extra_column":
        header.append(draw(st.sampled_from(["speed_kmh", "speed_mps", "note"])))
        rows = [r + ["1"] for r in rows]
    elif flaw == "comment":
        rows.insert(draw(st.integers(0, n - 1)), ["# a comment"])
    bom = "\ufeff" if draw(st.booleans()) else ""
    return bom + "\n".join([",".join(header)] + [",".join(r) for r in rows]) + "\n"


@st.composite
def sweep_config(draw, folder) -> str:
    good_cycle = st.sampled_from(
        [
            {"name": "UDDS", "head_s": 12},
            {"name": "HWFET", "head_s": 10},
            "trip.csv",
            {"name": "trip.csv", "resample_s": 1},
        ]
    )
    bad_cycle = st.one_of(
        st.sampled_from(
            [{"name": "UDDS", "head_s": -5}, "missing.csv", {"name": "UDDS", "head_s": 0.5}, ""]
        ),
        scalars,
    )
    (folder / "trip.csv").write_text(draw(cycle_csv()))
    cycles = draw(
        mostly(
            st.lists(good_cycle, min_size=1, max_size=2, unique_by=str),
            st.lists(st.one_of(good_cycle, bad_cycle), max_size=2),
        )
    )
    strategies = draw(
        mostly(
            st.lists(st.sampled_from(["ecms", "dp"]), min_size=1, max_size=2, unique=True),
            st.lists(st.sampled_from(["ecms", "nonsense", 5, "dp"]), max_size=2),
        )
    )
    lines = [
        "[study]",
        f"cycles = {toml_value(cycles)}",
        f"strategies = {toml_value(strategies)}",
        f"include_base = {toml_value(draw(st.booleans()))}",
    ]
    if draw(st.booleans()):
        lines.append(f"soc_initial = {toml_value(draw(mostly(st.floats(0.3, 0.9), scalars)))}")
    if "ecms" in strategies:
        lines += [
            "[strategy.ecms]",
            "equivalence_factor = " + toml_value(draw(mostly(st.just(3.0), scalars))),
        ]
    if "dp" in strategies:
        lines += [
            "[strategy.dp]",
            "soc_grid = "
            + toml_value(
                draw(mostly(st.sampled_from([11, 21]), st.one_of(st.integers(-2, 3), scalars)))
            ),
        ]
    good_value = st.sampled_from([0.35, 0.37, 0.30, 0.9])
    for _ in range(draw(st.integers(0, 2))):
        kind = draw(mostly(st.sampled_from(["grid", "list", "lhs"]), st.just("bogus")))
        lines.append("[[designs]]")
        lines.append(f'kind = "{kind}"')
        key = draw(
            mostly(
                st.sampled_from(["k1", "k3"]),
                st.sampled_from(["vehicle.mass_kg", "nope", "engine.fmep_bar"]),
            )
        )
        values = draw(
            mostly(
                st.lists(good_value, min_size=1, max_size=2, unique=True),
                st.lists(st.one_of(good_value, scalars), max_size=2),
            )
        )
        if kind == "grid":
            lines.append(f"values = {{ {key} = {toml_value(values)} }}")
        elif kind == "list":
            lines.append(f"points = [{{ {key} = {toml_value(values[0] if values else 0.36)} }}]")
        elif kind == "lhs":
            n = draw(mostly(st.integers(1, 2), st.one_of(st.integers(-1, 0), scalars)))
            bounds = draw(mostly(st.just([0.34, 0.38]), st.just(values)))
            lines += [
                f"n = {toml_value(n)}",
                "seed = 1",
                f"bounds = {{ {key} = {toml_value(bounds)} }}",
            ]
    return "\n".join(lines) + "\n"


# --- the tests --------------------------------------------------------------------------------


@fuzz_settings(40)
@given(data=st.data())
def test_generated_design_files_keep_the_contract(tmp_path, capsys, data):
    path = fresh(tmp_path, "design.toml")
    path.write_text(data.draw(design_file(path.parent)))
    run_cli(capsys, ["info", "--design", str(path), "--json"])


@fuzz_settings(40)
@given(
    text=cycle_csv(),
    strategy=st.sampled_from(["ecms", "dp"]),
    resample=st.sampled_from([None, None, None, None, 1.0, 0.0, 100.0]),
)
def test_generated_cycles_keep_the_contract(tmp_path, capsys, text, strategy, resample):
    path = fresh(tmp_path, "trip.csv")
    path.write_text(text, encoding="utf-8")
    argv = ["run", "--cycle", str(path), "--strategy", strategy, "--quiet"]
    if strategy == "dp":
        argv += ["--soc-grid", "11", "--ratio-grid", "11"]
    if resample is not None:
        argv += ["--resample", str(resample)]
    run_cli(capsys, argv)


@fuzz_settings(20)
@given(data=st.data())
def test_generated_sweep_configs_keep_the_contract(tmp_path, capsys, data):
    path = fresh(tmp_path, "study.toml")
    path.write_text(data.draw(sweep_config(path.parent)))
    out = path.parent / "out"
    code = run_cli(capsys, ["sweep", "--config", str(path), "--out", str(out), "--quiet"])
    if code == 2:
        assert not out.exists()  # bad input: nothing was written
