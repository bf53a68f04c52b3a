"""DP's reference runs for the benchmark, cached on disk, and the equal-SOC correction.

For one (design, cycle, initial SOC), :class:`DPReference` is the
:class:`~psfhv_opt.soc_correction.EqualSocCorrection` of ``compare`` (``dp-rerun``: a
run that ends at SOC_f is brought to its initial SOC by D(SOC_0 -> SOC_0) - D(SOC_0 ->
SOC_f), D the fuel of DP runs to those final SOCs) whose DP runs are kept as Result files
(``.parquet`` time series + ``.json`` summary) in a cache folder. A cached run is reused
only under its key (the file name): the SHA-256 of the full parameter set, the cycle's samples, the
initial and final SOC, DP's options and the sources DP depends on
(:func:`model_fingerprint`), so an edited model or DP runs again and an edited causal law
does not.
"""

from __future__ import annotations

import ast
import functools
import hashlib
from pathlib import Path

from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import PSFHV
from psfhv_opt.result import Result
from psfhv_opt.soc_correction import EqualSocCorrection
from psfhv_opt.sweep.keys import cycle_sha256, stable_hash

__all__ = ["DPReference", "model_fingerprint"]

#: Where DP's result comes from: these modules and every package module they import,
#: transitively (:func:`dp_sources`). A controller's or a law's source is not among them,
#: so a change to a causal law reuses the DP runs cached before it.
DP_ROOTS = ("strategies/dp", "soc_correction.py")


def _imported(path: Path, root: Path):
    """The ``psfhv_opt`` modules (dotted names, with each imported name) that ``path``
    imports anywhere in its body."""
    # the package a relative import starts from (a package's own for its __init__)
    package = list(path.relative_to(root.parent).parts[:-1])
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            module = node.module or ""
            if node.level:
                base = package[: len(package) - node.level + 1]
                module = ".".join(base + ([module] if module else []))
            yield module
            yield from (f"{module}.{a.name}" for a in node.names)


def dp_sources() -> list[Path]:
    """The package files DP's result depends on: :data:`DP_ROOTS` and the package modules
    they import, transitively (imports inside functions included)."""
    root = Path(__file__).resolve().parents[1]
    todo = []
    for entry in DP_ROOTS:
        path = root / entry
        todo += sorted(path.glob("*.py")) if path.is_dir() else [path]
    seen: set[Path] = set()
    while todo:
        path = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        for name in _imported(path, root):
            if not name.startswith("psfhv_opt"):
                continue
            target = root.parent.joinpath(*name.split("."))
            for candidate in (target / "__init__.py", target.with_suffix(".py")):
                if candidate.is_file() and candidate not in seen:
                    todo.append(candidate)
    return sorted(seen)


@functools.lru_cache(maxsize=1)
def model_fingerprint() -> str:
    """SHA-256 prefix of the sources DP's result depends on (:func:`dp_sources`: DP, the
    model and what they import; not the causal laws, the reporting or the commands)."""
    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for path in dp_sources():
        digest.update(str(path.relative_to(root).as_posix()).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:24]


class DPReference(EqualSocCorrection):
    """The DP runs of one (design, cycle, initial SOC), cached in ``cache_dir`` (None: in
    memory only). ``dp_options`` are :func:`psfhv_opt.strategies.dp.solve`'s grid options.
    :meth:`reference` is the run back to the initial SOC, the gap's denominator."""

    def __init__(
        self,
        params: PSFHV,
        cycle: DriveCycle,
        soc_initial: float,
        *,
        dp_options: dict | None = None,
        cache_dir: str | Path | None = None,
    ) -> None:
        super().__init__(params, cycle, soc_initial, dp_options=dp_options)
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        self.cache_hits = 0

    def key(self, soc_final: float) -> str:
        """The cache key of the run to ``soc_final`` [-]."""
        return stable_hash(
            {
                "params": self.params.to_dict(),
                "cycle": cycle_sha256(self.cycle),
                "soc_initial": self.soc_initial,
                "soc_final": float(soc_final),
                "dp_options": self.dp_options,
                "model": model_fingerprint(),
            }
        )

    def dp_run(self, soc_final: float) -> Result:
        if soc_final in self._results or self.cache_dir is None:
            return super().dp_run(soc_final)
        # the file's name is the key: a file of another model, design, cycle or grid has
        # another name
        path = self.cache_dir / f"dp-{self.key(soc_final)}.parquet"
        if path.is_file() and path.with_suffix(".json").is_file():
            result = Result.load(path)
            self.cache_hits += 1
            self._results[soc_final] = result
            return result
        result = super().dp_run(soc_final)
        tmp = path.with_name(path.stem + ".tmp.parquet")
        result.save(tmp)  # written aside, then moved: an interrupted run leaves no half file
        tmp.with_suffix(".json").replace(path.with_suffix(".json"))
        tmp.replace(path)
        return result

    def reference(self) -> Result:
        """DP's run from the initial SOC back to it (+-0.001)."""
        return self.dp_run(self.soc_initial)
