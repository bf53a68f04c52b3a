"""Co-design checkpoints: the outer loop's state after each round, as data (JSON + npz).

A checkpoint never runs code when it is read (the first version's pickles could): the
state is plain JSON (numbers, strings, lists, tables) with its arrays in an ``.npz`` read
without pickle, and the only objects rebuilt are the dataclasses the caller names and
:class:`~psfhv_opt.result.Result`. Layout, for a checkpoint stem ``DIR/<start>.checkpoint``::

    <start>.checkpoint.r0003.json   {"format": 1, "npz": ..., "npz_sha256": ..., "state": ...}
    <start>.checkpoint.r0003.npz    the arrays the state refers to

One generation per write (numbered), the :data:`KEEP` newest kept. The npz is written
first and the JSON, which names the npz and its SHA-256, last, each through a temporary
and an atomic rename, so an interruption leaves the previous generation whole. A
generation that does not read (truncated, empty, foreign, its npz missing or changed) is
renamed ``*.bad`` with one warning line, and the one before it is read instead.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import re
import uuid
import warnings
import zipfile
from pathlib import Path

import numpy as np

__all__ = [
    "FORMAT",
    "KEEP",
    "CheckpointWarning",
    "write_checkpoint",
    "read_checkpoint",
    "check_checkpoint_path",
    "generations",
]

FORMAT = 1
KEEP = 2  # generations kept: the newest and the one a bad newest falls back to
_GENERATION = re.compile(r"\.r(\d{4,})\.json$")


class CheckpointWarning(UserWarning):
    """A checkpoint file did not read; it was set aside and an older one is used."""


def generations(stem: Path) -> list[tuple[int, Path]]:
    """(number, JSON path) of every generation of the checkpoint ``stem``, newest first."""
    stem = Path(stem)
    if not stem.parent.is_dir():
        return []
    found = []
    for path in stem.parent.glob(f"{glob_escape(stem.name)}.r*.json"):
        match = _GENERATION.search(path.name)
        if match and path.name == f"{stem.name}.r{match.group(1)}.json":
            found.append((int(match.group(1)), path))
    return sorted(found, reverse=True)


def glob_escape(text: str) -> str:
    return re.sub(r"([*?\[])", r"[\1]", text)


def check_checkpoint_path(stem: Path, flag: str = "checkpoint") -> None:
    """ValueError (one line) unless checkpoints can be written at ``stem``: its folder is a
    writable directory, and no file of it exists as a directory. Call it before the work."""
    from psfhv_opt.checks import output_dir

    stem = Path(stem)
    output_dir(stem.parent, flag)
    for path in stem.parent.glob(f"{glob_escape(stem.name)}.r*"):
        if path.is_dir():
            raise ValueError(f"{flag}: {str(path)!r} is a directory, not a checkpoint file")


# --- encoding -----------------------------------------------------------------------------


def _encode(value, arrays: dict, classes: dict):
    from psfhv_opt.result import Result

    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        return value
    if isinstance(value, (np.bool_, np.integer, np.floating)):
        return value.item()
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "O":
            raise TypeError("an object array cannot be checkpointed")
        name = f"a{len(arrays)}"
        arrays[name] = value
        return {"__array__": name}
    if isinstance(value, tuple):
        return {"__tuple__": [_encode(v, arrays, classes) for v in value]}
    if isinstance(value, list):
        return [_encode(v, arrays, classes) for v in value]
    if isinstance(value, dict):
        return {
            "__dict__": [
                [_encode(k, arrays, classes), _encode(v, arrays, classes)] for k, v in value.items()
            ]
        }
    if isinstance(value, Result):
        frame = value.timeseries
        columns = []
        for name in frame.columns:
            column = frame[name]
            data = column.to_numpy()
            if data.dtype.kind == "O":
                data = column.astype(str).to_numpy(dtype=str)
            columns.append([str(name), _encode(data, arrays, classes)])
        return {
            "__result__": {"columns": columns, "summary": _encode(value.summary, arrays, classes)}
        }
    if dataclasses.is_dataclass(value) and type(value).__name__ in classes:
        return {
            "__dataclass__": type(value).__name__,
            "fields": {
                f.name: _encode(getattr(value, f.name), arrays, classes)
                for f in dataclasses.fields(value)
            },
        }
    raise TypeError(f"a {type(value).__name__} cannot be checkpointed")


def _decode(value, arrays, classes: dict):
    if isinstance(value, list):
        return [_decode(v, arrays, classes) for v in value]
    if not isinstance(value, dict):
        return value
    if "__array__" in value:
        return np.array(arrays[value["__array__"]])
    if "__tuple__" in value:
        return tuple(_decode(v, arrays, classes) for v in value["__tuple__"])
    if "__dict__" in value:
        return {
            _decode(k, arrays, classes): _decode(v, arrays, classes) for k, v in value["__dict__"]
        }
    if "__result__" in value:
        import pandas as pd

        from psfhv_opt.result import Result

        body = value["__result__"]
        data = {}
        for name, encoded in body["columns"]:
            column = _decode(encoded, arrays, classes)
            data[name] = column.astype(object) if column.dtype.kind == "U" else column
        return Result(pd.DataFrame(data), _decode(body["summary"], arrays, classes))
    if "__dataclass__" in value:
        name = value["__dataclass__"]
        if name not in classes:
            raise ValueError(f"unknown type {name!r}")
        return classes[name](**{k: _decode(v, arrays, classes) for k, v in value["fields"].items()})
    raise ValueError(f"unknown entry {sorted(value)[:3]}")


# --- files ----------------------------------------------------------------------------------


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{uuid.uuid4().hex[:12]}.tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_checkpoint(stem: Path, state: dict, classes: dict) -> Path:
    """Write ``state`` as the next generation of the checkpoint ``stem``; ``classes`` maps
    the names of the dataclasses it holds to their types. Returns the JSON path."""
    stem = Path(stem)
    arrays: dict = {}
    doc = _encode(state, arrays, classes)
    existing = generations(stem)
    number = existing[0][0] + 1 if existing else 1
    npz_path = stem.parent / f"{stem.name}.r{number:04d}.npz"
    json_path = stem.parent / f"{stem.name}.r{number:04d}.json"
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    payload = buffer.getvalue()
    _write_atomic(npz_path, payload)
    _write_atomic(
        json_path,
        json.dumps(
            {
                "format": FORMAT,
                "npz": npz_path.name,
                "npz_sha256": hashlib.sha256(payload).hexdigest(),
                "state": doc,
            }
        ).encode(),
    )
    for _, old in existing[KEEP - 1 :]:
        _remove_generation(old)
    return json_path


def _remove_generation(json_path: Path) -> None:
    json_path.with_suffix(".npz").unlink(missing_ok=True)
    json_path.unlink(missing_ok=True)


def _read_generation(json_path: Path, classes: dict) -> dict:
    try:
        doc = json.loads(json_path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ValueError("not UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"not JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT or "state" not in doc:
        raise ValueError(f"not a psfhv-opt co-design checkpoint of format {FORMAT}")
    npz_path = json_path.with_suffix(".npz")
    if doc.get("npz") != npz_path.name:
        raise ValueError(f"it names another array file ({doc.get('npz')!r})")
    try:
        payload = npz_path.read_bytes()
    except FileNotFoundError:
        raise ValueError(f"its array file {npz_path.name} is missing") from None
    if hashlib.sha256(payload).hexdigest() != doc.get("npz_sha256"):
        raise ValueError(f"its array file {npz_path.name} does not match it")
    try:
        with np.load(io.BytesIO(payload), allow_pickle=False) as arrays:
            state = _decode(doc["state"], {k: arrays[k] for k in arrays.files}, classes)
    except (zipfile.BadZipFile, KeyError, OSError) as exc:
        raise ValueError(f"its array file does not read ({exc})") from None
    except TypeError as exc:
        raise ValueError(f"its state does not fit this version ({exc})") from None
    if not isinstance(state, dict):
        raise ValueError("its state is not a table")
    return state


def read_checkpoint(stem: Path, classes: dict) -> dict | None:
    """The state of the newest generation of ``stem`` that reads, or None if there is none.
    A generation that does not read is renamed ``*.bad`` with a :class:`CheckpointWarning`
    (one line), and the one before it is tried."""
    for _, json_path in generations(Path(stem)):
        try:
            return _read_generation(json_path, classes)
        except (OSError, ValueError) as exc:
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            for path in (json_path, json_path.with_suffix(".npz")):
                if path.exists():
                    os.replace(path, path.with_name(path.name + ".bad"))
            warnings.warn(
                f"co-design checkpoint {str(json_path)!r} is unreadable ({reason}): "
                "renamed *.bad; resuming from the checkpoint before it, if any",
                CheckpointWarning,
                stacklevel=2,
            )
    return None
