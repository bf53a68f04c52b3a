"""The DP grid's measured bias: how far the DP fuel on a grid lies above the fine reference.

The table ``psfhv_opt/data/dp_grid_bias.csv`` is written by ``studies/dp_grid_bias.py``
(at the default design, from SOC 0.6 back to it, against 4801 nodes equally spaced in SOC
with 101 ratio nodes). ``sweep-report`` puts the bias of the grid its DP rows ran on beside
every gap column, so that a gap smaller than the ruler's own error is seen as such.
"""

from __future__ import annotations

import functools
from importlib import resources

import pandas as pd

__all__ = ["bias_table", "measured_bias_pct", "BIAS_BASIS"]

#: What the bias column means (the report prints it beside the numbers).
BIAS_BASIS = (
    "DP fuel on the row's grid above the 4801-node reference [%], measured at the "
    "default design on that cycle (studies/dp_grid_bias.py); empty where that grid "
    "and cycle were not measured"
)


@functools.lru_cache(maxsize=1)
def bias_table() -> pd.DataFrame:
    """The committed bias table: cycle, spacing, nodes, ratio_grid, fuel_g,
    reference_fuel_g, reference_nodes, bias_pct [%], backend."""
    with resources.files("psfhv_opt").joinpath("data/dp_grid_bias.csv").open("r") as handle:
        return pd.read_csv(handle)


def measured_bias_pct(
    cycle: str, spacing: str, soc_grid: int, ratio_grid: int, backend: str | None = None
) -> float | None:
    """The measured bias [%] of the DP on ``soc_grid`` SOC nodes (``spacing``: "uniform"
    or "speed") and ``ratio_grid`` ratio nodes on ``cycle``, or None where the table has no
    such row. The row of ``backend`` ("numpy" or "jax": their policies may differ by a
    few tenths of a percent on one grid) where the table has it, else the other's."""
    table = bias_table()
    hit = table[
        (table.cycle == cycle)
        & (table.spacing == spacing)
        & (table.nodes == int(soc_grid))
        & (table.ratio_grid == int(ratio_grid))
    ]
    if backend is not None and (hit.backend == backend).any():
        hit = hit[hit.backend == backend]
    return float(hit.bias_pct.median()) if len(hit) else None
