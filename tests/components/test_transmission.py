"""Transmission efficiencies: the CVT's peaks at N = 1."""

import numpy as np
import pytest

from psfhv_opt.components import transmission


def test_cvt_efficiency_peaks_at_unity_ratio(params):
    N = np.linspace(0.5, 2.5, 201)
    eta = transmission.cvt_efficiency(params.transmission, N)
    assert N[eta.argmax()] == pytest.approx(1.0, abs=0.01)
    assert np.all((eta > 0.85) & (eta <= params.transmission.cvt_efficiency_peak))
