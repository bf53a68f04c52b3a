"""Transmission efficiencies: CVT against ratio, PGS constant [-]."""

from __future__ import annotations

from psfhv_opt.backend import NUMPY
from psfhv_opt.params import Transmission

__all__ = ["cvt_efficiency"]


def cvt_efficiency(transmission: Transmission, n_ratio, *, xp=NUMPY):
    """CVT efficiency [-] at ratio N: eta_peak - c (ln N)^2, peak at N = 1 (cf. paper Fig. 10)."""
    log_n = xp.log(n_ratio)
    return transmission.cvt_efficiency_peak - transmission.cvt_efficiency_log_curvature * log_n**2
