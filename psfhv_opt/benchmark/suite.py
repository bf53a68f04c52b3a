"""What the benchmark runs on: its cycle sets and the designs of a designs file.

Cycle sets (``--cycles``; :func:`cycle_set`):

* ``standard``: the built-in regulatory cycles (UDDS, HWFET, WLTC3b, US06, NEDC);
* ``real-world``: the shipped public real-world 1 Hz logs (``RW_*``,
  :func:`psfhv_opt.cycles.real_world_logs`);
* ``random``: :data:`RANDOM_SEEDS` seeded random cycles with creeping, short stops and
  grades (:func:`psfhv_opt.random_cycles.creeping`, :data:`RANDOM_DURATION_S` each);
* any built-in cycle name, or a CSV file (:func:`psfhv_opt.cycles.load_cycle`).

The default set is the three sets together.

Designs (``--designs FILE``; :func:`load_designs`): a design file (TOML, ``psfhv-opt
info --write-design``), a sweep study (TOML with ``[[designs]]``: every design that passes
the lever screen), or a CSV with one design per row, its columns design parameters as a
sweep names them (``k1``, ``k_fd``, ``flywheel.inertia_kg_m2``, ...) and an optional
``name``, applied to the paper's design.
"""

from __future__ import annotations

import math
from pathlib import Path

from psfhv_opt.cycles import DriveCycle, builtin_cycles, load_cycle, real_world_logs
from psfhv_opt.params import PSFHV, default_params
from psfhv_opt.random_cycles import creeping

__all__ = ["cycle_set", "load_designs", "SETS", "DEFAULT_SETS", "RANDOM_SEEDS", "RANDOM_DURATION_S"]

#: Names of the cycle sets; the default is all three.
SETS = ("standard", "real-world", "random")
DEFAULT_SETS = SETS
#: Seeds and length [s] of the ``random`` set.
RANDOM_SEEDS = tuple(range(5))
RANDOM_DURATION_S = 120.0


def _standard() -> list[DriveCycle]:
    return [load_cycle(name) for name in builtin_cycles()]


def cycle_set(tokens=DEFAULT_SETS) -> list[tuple[str, DriveCycle]]:
    """(kind, cycle) for each set name, built-in cycle or CSV file in ``tokens``; kind is
    ``standard``, ``real-world``, ``random`` or ``file``. A cycle named twice runs once."""
    out: list[tuple[str, DriveCycle]] = []
    for token in tokens:
        if token == "standard":
            out.extend(("standard", c) for c in _standard())
        elif token == "real-world":
            out.extend(("real-world", load_cycle(name)) for name in real_world_logs())
        elif token == "random":
            out.extend(
                ("random", creeping(seed, duration_s=RANDOM_DURATION_S)) for seed in RANDOM_SEEDS
            )
        else:
            cycle = load_cycle(token)
            kind = (
                "file"
                if Path(token).suffix.lower() == ".csv"
                else ("real-world" if cycle.name in real_world_logs() else "standard")
            )
            out.append((kind, cycle))
    seen, unique = set(), []
    for kind, cycle in out:
        if cycle.name not in seen:
            seen.add(cycle.name)
            unique.append((kind, cycle))
    if not unique:
        raise ValueError("--cycles: no cycle to run")
    return unique


def _csv_designs(path: Path) -> list[tuple[str, PSFHV]]:
    import pandas as pd

    from psfhv_opt.sweep.design_sets import apply_design, canonical_field

    table = pd.read_csv(path)
    if table.empty:
        raise ValueError(f"designs file {str(path)!r}: no rows")
    columns = [c for c in table.columns if c != "name"]
    for column in columns:
        canonical_field(column)  # ValueError naming the unknown parameter
    base = default_params()
    out = []
    for i, row in table.iterrows():
        overrides = {}
        for column in columns:
            value = row[column]
            if isinstance(value, float) and math.isnan(value):
                continue
            overrides[column] = value.item() if hasattr(value, "item") else value
        name = str(row["name"]) if "name" in table.columns else f"design {i}"
        try:
            out.append((name, apply_design(base, overrides)))
        except ValueError as exc:
            raise ValueError(f"designs file {str(path)!r}, row {i}: {exc}") from None
    return out


def load_designs(path: str | Path | None) -> list[tuple[str, PSFHV]]:
    """(name, params) of each design in ``path`` (None: the paper's design alone)."""
    if path is None:
        return [("paper", default_params())]
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"designs file {str(path)!r} does not exist")
    if path.suffix.lower() == ".csv":
        return _csv_designs(path)
    from psfhv_opt.design_file import read_toml_file

    data = read_toml_file(path, "designs file")
    if "study" in data:
        from psfhv_opt.sweep import load_study
        from psfhv_opt.sweep.runner import screen

        study = load_study(path)
        out, counts = [], {}
        for set_name, overrides in study.designs():
            index = counts[set_name] = counts.get(set_name, -1) + 1
            params, status, _ = screen(study.base, overrides)
            if status == "ok":
                out.append((f"{set_name}-{index}" if set_name != "base" else "base", params))
        if not out:
            raise ValueError(f"designs file {str(path)!r}: no design passes the lever screen")
        return out
    from psfhv_opt.params import load_design

    return [(path.stem, load_design(path))]
