"""DP's reference runs for the benchmark, cached on disk, and the equal-SOC correction.

For one (design, cycle, initial SOC), :class:`DPReference` is the
:class:`~psfhv_opt.soc_correction.EqualSocCorrection` of ``compare`` (``dp-rerun``: a
run that ends at SOC_f is brought to its initial SOC by D(SOC_0 -> SOC_0) - D(SOC_0 ->
SOC_f), D the fuel of DP runs to those final SOCs) whose DP runs are kept as Result files
(``.parquet`` time series + ``.json`` summary) in a cache folder. A cached run is reused
only under its key (the file name): the SHA-256 of the full parameter set, the cycle's samples, the
initial and final SOC, DP's options and the source of the model and strategies
(:func:`model_fingerprint`), so an edited model or DP runs again.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import PSFHV
from psfhv_opt.result import Result
from psfhv_opt.soc_correction import EqualSocCorrection
from psfhv_opt.sweep.keys import cycle_sha256, stable_hash

__all__ = ["DPReference", "model_fingerprint"]

# Package parts that DP's result cannot depend on (the fingerprint skips them).
_NOT_MODEL = (
    "benchmark",
    "commands",
    "plotting",
    "sweep",
    "codesign",
    "vehicles",
    "performance",
    "env.py",
    "cli.py",
)


@functools.lru_cache(maxsize=1)
def model_fingerprint() -> str:
    """SHA-256 prefix of the package's model and strategy sources (every ``.py`` file of
    :mod:`psfhv_opt` outside the reporting, sweep and command layers)."""
    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        relative = path.relative_to(root)
        if relative.parts[0] in _NOT_MODEL:
            continue
        digest.update(str(relative.as_posix()).encode())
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
