"""Fixtures of the sweep tests: a cheap study and the helpers that write, read and
compare its stores.

The machinery tests run ECMS with a fixed equivalence factor on the first 200 s of UDDS:
a real, cheap and deterministic unit.
"""

import tomllib
from pathlib import Path

import pandas as pd
import pytest

# Columns that legitimately differ between two runs of the same unit.
VOLATILE = ("wall_s",)


def _cheap_config(n_lhs=0, grid=True, strategies=("ecms",), head_s=200.0):
    """A study dict: ECMS (fixed s) on the first ``head_s`` s of UDDS over small design sets."""
    designs = []
    if grid:
        designs.append(
            {
                "name": "grid",
                "kind": "grid",
                "values": {"k1": [0.34, 0.37], "k3": [0.33, 0.35], "k_fd": [2.22, 2.6]},
            }
        )
        designs.append({"name": "bad", "kind": "list", "points": [{"k1": 0.37, "k3": 0.30}]})
    if n_lhs:
        designs.append(
            {
                "name": "lhs",
                "kind": "lhs",
                "n": n_lhs,
                "seed": 7,
                "bounds": {"k1": [0.33, 0.40], "k3": [0.33, 0.36], "k_fd": [2.0, 2.6]},
            }
        )
    return {
        "study": {
            "name": "cheap",
            "cycles": [{"name": "UDDS", "head_s": head_s}],
            "strategies": list(strategies),
            "include_base": False,
        },
        "strategy": {"ecms": {"equivalence_factor": 3.0}},
        "designs": designs,
    }


def _write_toml(path: Path, data: dict) -> Path:
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, dict):
            return "{ " + ", ".join(f'"{k}" = {value(x)}' for k, x in v.items()) + " }"
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    lines = []
    for table in ("study", "strategy"):
        if table == "strategy":
            for name, opts in data.get("strategy", {}).items():
                lines.append(f'[strategy."{name}"]')
                lines.extend(f"{k} = {value(v)}" for k, v in opts.items())
        else:
            lines.append("[study]")
            lines.extend(f"{k} = {value(v)}" for k, v in data["study"].items())
    for entry in data.get("designs", []):
        lines.append("[[designs]]")
        lines.extend(f"{k} = {value(v)}" for k, v in entry.items())
    path.write_text("\n".join(lines) + "\n")
    assert tomllib.loads(path.read_text()) == data
    return path


def _stable_columns(frame: pd.DataFrame) -> pd.DataFrame:
    # DP's summary also times its passes (dp_backward_s, dp_forward_s, ...)
    cols = sorted(
        c
        for c in frame.columns
        if c not in VOLATILE and not (c.startswith("dp_") and c.endswith("_s"))
    )
    return frame[cols].sort_values("key").reset_index(drop=True)


def _read_with_every_tool(out: Path, still_writing: bool = False) -> dict:
    """The rows directory as pandas, pyarrow.dataset and dask read it, with no help (while
    a sweep still writes, each may see a few more rows than the one before)."""
    import pyarrow.dataset as ds

    rows = out / "rows"
    tables = {
        "pandas": pd.read_parquet(rows),
        "pyarrow": ds.dataset(rows, format="parquet", partitioning="hive").to_table().to_pandas(),
    }
    dd = pytest.importorskip("dask.dataframe")
    tables["dask"] = dd.read_parquet(str(rows)).compute()
    for tool, table in tables.items():
        assert table["key"].is_unique, tool
        assert table["strategy"].map(type).eq(str).all(), tool  # one plain string column
    keys = [set(t["key"]) for t in tables.values()]
    if still_writing:
        assert keys[0] <= keys[1] <= keys[2]
    else:
        assert keys[0] == keys[1] == keys[2]
    return tables


@pytest.fixture(scope="session")
def cheap_config():
    """cheap_config(n_lhs=0, grid=True, strategies=("ecms",), head_s=200.0) -> a study dict."""
    return _cheap_config


@pytest.fixture(scope="session")
def write_toml():
    """write_toml(path, data) -> path: a study dict written as TOML (checked by reading it back)."""
    return _write_toml


@pytest.fixture(scope="session")
def stable_columns():
    """stable_columns(frame): the rows sorted by key, without the columns that time a run."""
    return _stable_columns


@pytest.fixture(scope="session")
def read_with_every_tool():
    """read_with_every_tool(out, still_writing=False): the store as pandas, pyarrow and
    dask read it."""
    return _read_with_every_tool
