"""Design files: a parameter set written to and read from an editable TOML file, the TOML
reader every config shares, and the check of the map files a design names (read by
:mod:`psfhv_opt.map_files`, without the physics).
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

from psfhv_opt.map_files import load_fuel_map_csv, spin_loss_table
from psfhv_opt.params import PSFHV

__all__ = ["write_design", "read_toml_file", "load_design", "check_map_files"]


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(float(value)) if isinstance(value, float) else repr(value)


def write_design(params: PSFHV, path: str | Path) -> Path:
    """Write a parameter set as an editable TOML file; returns the path."""
    path = Path(path)
    lines = [
        "# PS-FHV design file (psfhv-opt). Units are in the key names.",
        "# Song, Kum, Kim, Energies 2018, 11, 1744, Table 2; gaps: docs/assumptions.md",
        "",
    ]
    for name, values in params.to_dict().items():
        lines.append(f"[{name}]")
        lines.extend(f"{key} = {_toml_value(val)}" for key, val in values.items())
        lines.append("")
    path.write_text("\n".join(lines))
    return path


def read_toml_file(path: str | Path, what: str) -> dict:
    """Parse a TOML file; ValueError naming ``what`` (e.g. "design file") if it is missing
    or invalid."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{what} {str(path)!r} is a directory, not a file")
    if not path.is_file():
        raise ValueError(f"{what} {str(path)!r} does not exist")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ValueError(
            f"{what} {str(path)!r} is not UTF-8 text ({exc.reason} at byte {exc.start})"
        ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{what} {str(path)!r} is not valid TOML: {exc}") from None


def load_design(path: str | Path) -> PSFHV:
    """Read a TOML design file; missing keys take the defaults. Map files it names are
    read and checked here, so that a bad map is an error before any run."""
    path = Path(path)
    try:
        params = PSFHV.from_dict(read_toml_file(path, "design file"))
    except ValueError as exc:
        message = str(exc)
        if not message.startswith("design file"):
            message = f"design file {str(path)!r}: {message}"
        raise ValueError(message) from None
    # a relative map path is relative to the design file, so a design travels with its maps
    for section, key in (("engine", "fuel_map_csv"), ("flywheel", "spin_loss_csv")):
        rel = getattr(getattr(params, section), key)
        if rel and not Path(rel).is_absolute():
            resolved = str((path.parent / rel).resolve())
            params = dataclasses.replace(
                params,
                **{section: dataclasses.replace(getattr(params, section), **{key: resolved})},
            )
    check_map_files(params)
    return params


def check_map_files(params: PSFHV) -> None:
    """Load the engine map and spin-loss curve a parameter set names (ValueError if one is
    missing or malformed); nothing to do for the built-in models."""
    if params.engine.fuel_map_csv:
        load_fuel_map_csv(params.engine.fuel_map_csv)
    if params.flywheel.spin_loss_csv:
        spin_loss_table(params.flywheel.spin_loss_csv)
