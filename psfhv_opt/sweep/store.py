"""The results store: one small parquet file per finished work unit, written atomically.

Layout under the store directory::

    rows/strategy=<name>/part-<key>.parquet   one row each (hive-style partitions)
    rows/compact-<hash>.parquet              many rows, merged by :meth:`ResultStore.compact`

Each file is written to a hidden temporary name in the same directory, flushed to disk and
then renamed over its final name with :func:`os.replace`, which is atomic on POSIX. A
SIGKILL therefore leaves either no file or a whole one (a stray temporary, which readers
ignore and the next writer removes), and a written row is never lost. Reading concatenates
all files and keeps one row per key, so a unit that happens to be written twice (e.g. a
compaction interrupted before it removed its inputs) still appears once.

One sweep process should write to a store at a time.
"""

from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

__all__ = ["ResultStore"]

_TMP_PREFIX = ".tmp-"
_SAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def _write_atomic(table: pa.Table, path: Path) -> None:
    tmp = path.with_name(f"{_TMP_PREFIX}{os.getpid()}-{path.name}")
    with open(tmp, "wb") as fh:
        pq.write_table(table, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


class ResultStore:
    """A directory of parquet row files keyed by the ``key`` column."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.rows_dir = self.root / "rows"

    def _files(self) -> list[Path]:
        if not self.rows_dir.is_dir():
            return []
        return sorted(p for p in self.rows_dir.rglob("*.parquet")
                      if not p.name.startswith(_TMP_PREFIX))

    def clean_temporaries(self) -> int:
        """Remove temporaries left by a killed writer; returns how many."""
        if not self.rows_dir.is_dir():
            return 0
        stale = [p for p in self.rows_dir.rglob(f"{_TMP_PREFIX}*")]
        for path in stale:
            path.unlink(missing_ok=True)
        return len(stale)

    def write_row(self, row: dict) -> Path:
        """Write one row (a dict with a ``key``) as its own parquet file."""
        key = row.get("key")
        if not isinstance(key, str) or not key:
            raise ValueError(f"row key = {key!r}: every row needs a non-empty string key")
        strategy = _SAFE.sub("_", str(row.get("strategy", "unknown")))
        folder = self.rows_dir / f"strategy={strategy}"
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"part-{key}.parquet"
        _write_atomic(pa.Table.from_pandas(pd.DataFrame([row]), preserve_index=False), path)
        return path

    def keys(self) -> set[str]:
        """Keys of every row already stored (reads only the key column)."""
        keys: set[str] = set()
        for path in self._files():
            if path.name.startswith("part-"):
                keys.add(path.stem[len("part-"):])
            else:
                keys.update(pq.read_table(path, columns=["key"], partitioning=None)
                            .column("key").to_pylist())
        return keys

    def read(self) -> pd.DataFrame:
        """All rows, one per key, sorted by key (an empty frame if nothing is stored)."""
        frames = [pq.read_table(p, partitioning=None).to_pandas() for p in self._files()]
        frames = [f for f in frames if not f.empty]
        if not frames:
            return pd.DataFrame(columns=["key"])
        frame = pd.concat(frames, ignore_index=True, sort=False)
        frame = frame.drop_duplicates(subset="key", keep="first")
        return frame.sort_values("key", kind="stable").reset_index(drop=True)

    def compact(self) -> Path | None:
        """Merge all row files into one parquet file and remove the merged inputs.

        The merged file is in place (atomically) before any input is removed, so an
        interruption at any point leaves every row readable.
        """
        inputs = self._files()
        if len(inputs) < 2:
            return None
        frame = self.read()
        digest = hashlib.sha256("\n".join(frame["key"]).encode()).hexdigest()[:16]
        path = self.rows_dir / f"compact-{digest}.parquet"
        _write_atomic(pa.Table.from_pandas(frame, preserve_index=False), path)
        for old in inputs:
            if old != path:
                old.unlink(missing_ok=True)
        for folder in self.rows_dir.iterdir():
            if folder.is_dir() and not any(folder.iterdir()):
                folder.rmdir()
        return path
