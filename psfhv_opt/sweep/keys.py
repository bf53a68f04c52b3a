"""The identity of sweep work: stable JSON, its hash, and the content hashes of files and
cycles that go into a work unit's key (so the same work is recognised across runs,
machines and design sets, and an edited cycle or map file runs again)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

__all__ = ["canonical_json", "stable_hash", "file_sha256", "cycle_sha256"]


def canonical_json(value) -> str:
    """JSON with sorted keys, no whitespace and floats in repr form (a stable text)."""
    return json.dumps(
        value,
        sort_keys=True,
        separators=(",", ":"),
        allow_nan=True,
        default=lambda v: v.item() if isinstance(v, np.generic) else list(v),
    )


def stable_hash(value, length: int = 24) -> str:
    """Hex SHA-256 prefix of :func:`canonical_json` of ``value``."""
    return hashlib.sha256(canonical_json(value).encode()).hexdigest()[:length]


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes; ValueError if it cannot be read."""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError as exc:
        raise ValueError(f"cannot read {str(path)!r} ({exc.strerror})") from None


def cycle_sha256(cycle) -> str:
    """Hex SHA-256 of a cycle's samples (time, speed, grade as little-endian float64)."""
    digest = hashlib.sha256()
    for values in (cycle.time_s, cycle.speed_mps, cycle.grade_percent):
        digest.update(np.ascontiguousarray(values, dtype="<f8").tobytes())
    return digest.hexdigest()
