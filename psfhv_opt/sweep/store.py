"""The results store: parquet row files with one fixed schema, written atomically by one
writer at a time, readable by pandas, pyarrow and dask at any moment.

Layout under the store directory::

    manifest.json                            the study, and the store's row schema
    .lock                                    the single-writer lock (names its holder)
    rows/<strategy>/part-<key>.parquet       one row each, as each unit finishes
    rows/<strategy>/compact-<hash>.parquet   at most COMPACT_ROWS rows, merged at the end
    quarantine/                              files that failed validation, moved aside

* **One schema.** Every file holds the same columns with the same types (the store's
  schema, fixed when the store is created and kept in ``manifest.json``). A strategy's
  own summary entries that are not columns of the schema go, as canonical JSON, into
  the ``extra_json`` column; :meth:`ResultStore.read` expands them back into columns.
  The strategy directories are plain names, not hive ``key=value`` partitions, so a
  reader finds the ``strategy`` column once, in the files:
  ``pd.read_parquet(DIR / "rows")``, ``pyarrow.dataset.dataset(DIR / "rows")`` and
  ``dask.dataframe.read_parquet(DIR / "rows")`` all give one table.
* **Atomic files.** Each file is written to a hidden, unique temporary name
  (``.<name>.<pid>-<random>.tmp``, which no reader lists) in its directory, flushed to
  disk and renamed over its final name with :func:`os.replace`. A SIGKILL leaves either
  no file or a whole one.
* **Validated by content.** A file counts only if its parquet footer reads, its schema is
  the store's and its ``key`` column is sound; otherwise the writer moves it to
  ``quarantine/`` with a one-line :class:`StoreWarning`, and its units run again.
* **Bounded compaction.** Part files are merged per strategy into chunks of at most
  :data:`COMPACT_ROWS` rows; a merged file is in place before its inputs are removed, and
  the next writer finishes an interrupted compaction. A corrupt chunk loses (and re-runs)
  only its own rows.
* **One writer.** :meth:`ResultStore.lock` takes an exclusive ``flock`` on ``DIR/.lock``;
  a second writer gets :class:`StoreLockedError` naming the holder (pid, host, start).
  The kernel drops the lock when its holder dies, so a killed sweep leaves no stale lock.
"""

from __future__ import annotations

import contextlib
import datetime
import hashlib
import json
import math
import os
import re
import socket
import uuid
import warnings
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

__all__ = [
    "ResultStore",
    "StoreLockedError",
    "StoreWarning",
    "COMPACT_ROWS",
    "EXTRA_COLUMN",
    "row_schema",
    "schema_to_json",
    "schema_from_json",
]

#: Most rows a compacted file holds.
COMPACT_ROWS = 1000
#: The column that holds, as JSON, the scalars of a row that the schema has no column for.
EXTRA_COLUMN = "extra_json"
STORE_FORMAT = 2
_TMP_SUFFIX = ".tmp"
_SAFE = re.compile(r"[^A-Za-z0-9_.-]+")
_TYPES = {"string": pa.string(), "double": pa.float64()}


class StoreLockedError(ValueError):
    """Another process holds the store's single-writer lock."""


class StoreWarning(UserWarning):
    """A store file failed validation and was moved to quarantine (or skipped)."""


def row_schema() -> pa.Schema:
    """The default row schema of a new store: identity, every design parameter, the mode
    points, the metrics, status and ``extra_json`` (strings and doubles only)."""
    from psfhv_opt.sweep.units import schema_columns

    return pa.schema([(name, _TYPES[kind]) for name, kind in schema_columns()])


def schema_to_json(schema: pa.Schema) -> dict[str, str]:
    """{column: "string" | "double"}, in column order."""
    kinds = {v: k for k, v in _TYPES.items()}
    return {f.name: kinds[f.type] for f in schema}


def schema_from_json(columns: dict[str, str]) -> pa.Schema:
    return pa.schema([(name, _TYPES[kind]) for name, kind in columns.items()])


def _json_scalar(value):
    if isinstance(value, (bool, str)) or value is None:
        return value
    if hasattr(value, "item"):
        value = value.item()
    if isinstance(value, (int, float)):
        return value
    return None


def conform_row(row: dict, schema: pa.Schema) -> dict:
    """``row`` with exactly the schema's columns: values cast to the column type (a value
    that does not cast, and every scalar without a column, goes into ``extra_json``)."""
    types = {f.name: f.type for f in schema}
    extra = {}
    if row.get(EXTRA_COLUMN):
        extra.update(json.loads(row[EXTRA_COLUMN]))
    out = dict.fromkeys(types)
    for name, value in row.items():
        if name == EXTRA_COLUMN:
            continue
        kind = types.get(name)
        if kind == pa.float64():
            if value is None:
                continue
            if isinstance(value, (bool, int, float)) or hasattr(value, "item"):
                scalar = _json_scalar(value)
                if isinstance(scalar, (bool, int, float)):
                    out[name] = float(scalar)
                    continue
            extra[name] = _json_scalar(value)
        elif kind == pa.string():
            out[name] = None if value is None else str(value)
        else:
            scalar = _json_scalar(value)
            if scalar is not None or value is None:
                extra[name] = scalar
    if EXTRA_COLUMN in types:
        out[EXTRA_COLUMN] = json.dumps(extra, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return out


def _write_atomic(table: pa.Table, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{uuid.uuid4().hex[:12]}{_TMP_SUFFIX}")
    try:
        with open(tmp, "wb") as fh:
            pq.write_table(table, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a unique temporary and :func:`os.replace`."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{uuid.uuid4().hex[:12]}{_TMP_SUFFIX}")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


class _Lock:
    """An exclusive, non-blocking lock on ``path`` held while the context is open."""

    def __init__(self, path: Path, store: Path) -> None:
        self.path, self.store, self.fh = path, store, None

    def __enter__(self) -> "_Lock":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fh = open(self.path, "a+")
        try:
            _lock_file(fh)
        except OSError:
            fh.seek(0)
            holder = fh.read().strip() or "unknown holder"
            fh.close()
            raise StoreLockedError(
                f"store {str(self.store)!r} is in use by another sweep ({holder}); wait for "
                f"it to finish or write to another --out (lock file {self.path.name})"
            ) from None
        started = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()} on {socket.gethostname()}, since {started}")
        fh.flush()
        self.fh = fh
        return self

    def __exit__(self, *exc) -> None:
        if self.fh is not None:
            self.fh.seek(0)
            self.fh.truncate()
            _unlock_file(self.fh)
            self.fh.close()
            self.fh = None


def _lock_file(fh) -> None:
    try:
        import fcntl
    except ImportError:  # Windows
        import msvcrt

        fh.seek(0)
        msvcrt.locking(fh.fileno(), msvcrt.LK_NBLCK, 1)
        return
    fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)


def _unlock_file(fh) -> None:
    try:
        import fcntl
    except ImportError:  # Windows
        import msvcrt

        fh.seek(0)
        msvcrt.locking(fh.fileno(), msvcrt.LK_UNLCK, 1)
        return
    fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


class ResultStore:
    """A directory of parquet row files with one schema, keyed by the ``key`` column."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.rows_dir = self.root / "rows"
        self.quarantine_dir = self.root / "quarantine"
        self.manifest_path = self.root / "manifest.json"
        self._schema: pa.Schema | None = None
        if self.root.exists() and not self.root.is_dir():
            raise ValueError(f"store {str(self.root)!r} exists and is not a directory")

    # --- schema and manifest ----------------------------------------------------------------

    def manifest(self) -> dict:
        """The manifest (empty if there is none or it does not parse)."""
        try:
            return json.loads(self.manifest_path.read_text())
        except (OSError, ValueError):
            return {}

    @property
    def schema(self) -> pa.Schema:
        """The store's row schema: the manifest's, else that of the files, else the default."""
        if self._schema is None:
            self._schema = self._find_schema()
        return self._schema

    def _find_schema(self) -> pa.Schema:
        recorded = self.manifest().get("row_schema")
        if recorded:
            return schema_from_json(recorded)
        for path in self.files():
            try:
                return pq.read_schema(path)
            except (OSError, pa.ArrowException):
                continue
        return row_schema()

    def write_manifest(self, content: dict) -> None:
        """Write ``manifest.json`` with ``content`` plus the store format and row schema (the
        schema a store was created with is kept)."""
        self.root.mkdir(parents=True, exist_ok=True)
        manifest = {
            **content,
            "store_format": STORE_FORMAT,
            "row_schema": schema_to_json(self.schema),
        }
        write_text_atomic(self.manifest_path, json.dumps(manifest, indent=2))

    # --- files --------------------------------------------------------------------------------

    def _check_layout(self) -> None:
        if not self.rows_dir.is_dir():
            return
        legacy = [
            p
            for p in self.rows_dir.iterdir()
            if (p.is_file() and p.suffix == ".parquet") or (p.is_dir() and "=" in p.name)
        ]
        if legacy:
            raise ValueError(
                f"store {str(self.root)!r} was written by an earlier psfhv-opt (layout "
                f"rows/strategy=NAME/, e.g. {legacy[0].name}); write the sweep to a new "
                "directory (this version reads and writes rows/NAME/ with one schema)"
            )

    def files(self) -> list[Path]:
        """The row files (``rows/<strategy>/*.parquet``), valid or not."""
        if not self.rows_dir.is_dir():
            return []
        return sorted(
            p for p in self.rows_dir.glob("*/*.parquet") if not p.name.startswith((".", "_"))
        )

    def clean_temporaries(self) -> int:
        """Remove temporaries left by a killed writer; returns how many. Call it only while
        holding the lock: then no temporary can belong to a live writer."""
        stale = [p for p in self.root.glob(f"**/.*{_TMP_SUFFIX}") if p.is_file()]
        for path in stale:
            path.unlink(missing_ok=True)
        return len(stale)

    def _inspect(self, path: Path, schema: pa.Schema) -> tuple[list[str], list[str]] | str:
        """(keys, statuses) of a valid file, or the reason it is not valid."""
        try:
            meta = pq.ParquetFile(path)
            file_schema = meta.schema_arrow
            if not file_schema.equals(schema):
                missing = sorted(set(schema.names) ^ set(file_schema.names))
                return "its schema differs from the store's" + (
                    f" (columns {missing[:3]})" if missing else " (column types)"
                )
            table = meta.read(columns=["key", "status"])
        except (OSError, pa.ArrowException) as exc:
            return f"not a readable parquet file ({str(exc).splitlines()[0][:120]})"
        keys = table.column("key").to_pylist()
        if not keys or any(not isinstance(k, str) or not k for k in keys):
            return "a row without a key"
        if len(set(keys)) != len(keys):
            return "a key repeats inside the file"
        if path.name.startswith("part-") and keys != [path.stem[len("part-") :]]:
            return "its key does not match its file name"
        return keys, table.column("status").to_pylist()

    def _bad_file(self, path: Path, reason: str, quarantine: bool) -> None:
        if quarantine:
            stamp = datetime.datetime.now().strftime("%Y%m%dT%H%M%S")
            target = self.quarantine_dir / f"{stamp}-{path.parent.name}-{path.name}"
            self.quarantine_dir.mkdir(parents=True, exist_ok=True)
            os.replace(path, target)
            warnings.warn(
                f"store file {path.relative_to(self.root)} is invalid ({reason}): "
                f"moved to {target.relative_to(self.root)}; its units run again",
                StoreWarning,
                stacklevel=3,
            )
        else:
            warnings.warn(
                f"store file {path.relative_to(self.root)} is invalid ({reason}): "
                "skipped (the next sweep moves it to quarantine/ and re-runs it)",
                StoreWarning,
                stacklevel=3,
            )

    def scan(self, quarantine: bool = False) -> dict[Path, tuple[list[str], list[str]]]:
        """Keys and statuses of every valid file. An invalid file is skipped with a
        :class:`StoreWarning`, or moved to ``quarantine/`` when ``quarantine`` is set
        (only the lock holder should do that)."""
        self._check_layout()
        schema = self.schema
        valid = {}
        for path in self.files():
            found = self._inspect(path, schema)
            if isinstance(found, str):
                self._bad_file(path, found, quarantine)
            else:
                valid[path] = found
        return valid

    def keys(self) -> set[str]:
        """Keys of every row in a valid file."""
        return {k for keys, _ in self.scan().values() for k in keys}

    def statuses(self, quarantine: bool = False) -> dict[str, str]:
        """Key -> status of every stored row."""
        out = {}
        for keys, statuses in self.scan(quarantine).values():
            out.update(zip(keys, statuses))
        return out

    # --- writing (hold the lock) ------------------------------------------------------------

    def lock(self) -> _Lock:
        """The single-writer lock, as a context manager; raises :class:`StoreLockedError`
        naming the holder if another process has it."""
        return _Lock(self.root / ".lock", self.root)

    def _folder(self, strategy) -> Path:
        return self.rows_dir / _SAFE.sub("_", str(strategy or "unknown"))

    def write_row(self, row: dict) -> Path:
        """Write one row (a dict with a ``key``) as its own parquet file, in the store's
        schema (see :func:`conform_row`)."""
        key = row.get("key")
        if not isinstance(key, str) or not key or _SAFE.search(key):
            raise ValueError(
                f"row key = {key!r}: every row needs a non-empty key of letters, "
                "digits, '_', '.' or '-'"
            )
        self._check_layout()
        schema = self.schema
        folder = self._folder(row.get("strategy"))
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"part-{key}.parquet"
        _write_atomic(pa.Table.from_pylist([conform_row(row, schema)], schema=schema), path)
        return path

    def finish_compaction(self) -> int:
        """Remove part files whose row a compacted file of the same strategy already holds
        (what a compaction killed before it removed its inputs leaves); returns how many."""
        removed = 0
        for path, (keys, _) in self._grouped_compacts().items():
            for key in keys:
                part = path.parent / f"part-{key}.parquet"
                if part.exists():
                    part.unlink()
                    removed += 1
        return removed

    def _grouped_compacts(self) -> dict[Path, tuple[list[str], list[str]]]:
        return {p: v for p, v in self.scan().items() if p.name.startswith("compact-")}

    def remove(self, keys: set[str]) -> int:
        """Remove the rows with these keys (rewriting compacted files without them);
        returns how many rows went."""
        removed = 0
        schema = self.schema
        for path, (file_keys, _) in self.scan().items():
            hit = set(file_keys) & keys
            if not hit:
                continue
            if path.name.startswith("part-"):
                path.unlink()
            else:
                table = pq.read_table(path, schema=schema)
                keep = table.filter(
                    pc.invert(pc.is_in(table.column("key"), value_set=pa.array(sorted(hit))))
                )
                if keep.num_rows:
                    self._write_compact(keep, path.parent)
                path.unlink()
            removed += len(hit)
        return removed

    def _write_compact(self, table: pa.Table, folder: Path) -> Path:
        keys = sorted(table.column("key").to_pylist())
        digest = hashlib.sha256("\n".join(keys).encode()).hexdigest()[:16]
        path = folder / f"compact-{digest}.parquet"
        _write_atomic(table.sort_by("key"), path)
        return path

    def compact(self, chunk_rows: int = COMPACT_ROWS) -> list[Path]:
        """Merge the part files of each strategy into compacted files of at most
        ``chunk_rows`` rows; returns the files written. Each merged file is in place
        before its inputs are removed, so an interruption leaves every row readable."""
        if not isinstance(chunk_rows, int) or chunk_rows < 1:
            raise ValueError(f"chunk_rows = {chunk_rows!r}: must be an integer >= 1")
        schema = self.schema
        by_folder: dict[Path, list[Path]] = {}
        for path in self.scan():
            if path.name.startswith("part-"):
                by_folder.setdefault(path.parent, []).append(path)
        written = []
        for folder, parts in sorted(by_folder.items()):
            if len(parts) < 2:
                continue
            for start in range(0, len(parts), chunk_rows):
                chunk = parts[start : start + chunk_rows]
                table = pa.concat_tables([pq.read_table(p, schema=schema) for p in chunk])
                written.append(self._write_compact(table, folder))
                for part in chunk:
                    part.unlink(missing_ok=True)
        return written

    # --- reading --------------------------------------------------------------------------------

    def read(self, expand_extra: bool = True) -> pd.DataFrame:
        """All rows, one per key, sorted by key (an empty frame if nothing is stored).

        Invalid files are skipped with a warning. ``expand_extra`` turns the entries of
        ``extra_json`` into columns of their own (and drops ``extra_json``).
        """
        schema = self.schema
        tables = []
        for path in self.scan():
            with contextlib.suppress(FileNotFoundError):  # a compaction removed it meanwhile
                tables.append(pq.read_table(path, schema=schema))
        if not tables:
            return pd.DataFrame(columns=["key"])
        frame = pa.concat_tables(tables).to_pandas()
        frame = frame.drop_duplicates(subset="key", keep="first")
        frame = frame.sort_values("key", kind="stable").reset_index(drop=True)
        if expand_extra and EXTRA_COLUMN in frame:
            extras = [json.loads(text) if text else {} for text in frame[EXTRA_COLUMN]]
            names = sorted({k for e in extras for k in e} - set(frame.columns))
            for name in names:
                values = [e.get(name) for e in extras]
                numeric = all(
                    v is None or (isinstance(v, (int, float)) and not isinstance(v, bool))
                    for v in values
                )
                frame[name] = (
                    [math.nan if v is None else float(v) for v in values] if numeric else values
                )
            frame = frame.drop(columns=EXTRA_COLUMN)
        return frame
