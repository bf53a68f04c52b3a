"""Array namespaces: exact numpy fast paths, CasADi (exact or smoothed |x|), passed in."""

import casadi as ca
import numpy as np
import pytest

from psfhv_opt import powertrain as pt
from psfhv_opt.backend import NUMPY, CasadiNamespace, NumpyNamespace, casadi_namespace

RNG = np.random.default_rng(11)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("size", [1, 101, 30401])  # around the fill and np.clip thresholds
def test_numpy_clip_is_fmin_of_fmax_bit_for_bit(dtype, size):
    x = (RNG.normal(size=size) * 3.0).astype(dtype)
    x[::7] = 0.5  # on the bound
    lo_arr, hi_arr = (x - 1.0).astype(dtype), (x + RNG.uniform(-2.0, 2.0, size)).astype(dtype)
    for lo, hi in ((-1.25, 2.5), (lo_arr, hi_arr), (0.5, None), (None, 0.5), (lo_arr, None)):
        got = NUMPY.clip(x, lo, hi)
        want = x
        if lo is not None:
            want = np.maximum(want, lo)
        if hi is not None:
            want = np.minimum(want, hi)
        assert got.dtype == want.dtype == dtype
        np.testing.assert_array_equal(got, want)
    assert NUMPY.clip(3.0, 0.5, 2.5) == 2.5 and NUMPY.clip(-1.0, 0.0) == 0.0


def test_numpy_fmax_fills_a_scalar_for_large_float32_arrays_with_the_same_values():
    x = RNG.normal(size=(301, 101)).astype(np.float32)  # above the fill threshold
    for op, ufunc in ((NUMPY.fmax, np.maximum), (NUMPY.fmin, np.minimum)):
        for got, want in (
            (op(x, 0.1), ufunc(x, np.float32(0.1))),
            (op(0.1, x), ufunc(np.float32(0.1), x)),
        ):
            assert got.dtype == np.float32
            np.testing.assert_array_equal(got, want)


def test_namespaces_hold_no_mutable_state():
    with pytest.raises(AttributeError):
        NUMPY.abs = np.negative  # the numpy namespace cannot be patched
    assert isinstance(NUMPY, NumpyNamespace) and NUMPY.is_numpy and not NUMPY.symbolic
    smooth, exact = casadi_namespace(abs_epsilon=0.5), casadi_namespace()
    x = ca.SX.sym("x")
    absolute = ca.Function("a", [x], [exact.abs(x), smooth.abs(x)])
    # Two namespaces are independent: building a smoothed one leaves the exact one exact.
    exact_at_0, smooth_at_0 = absolute(0.0)
    assert float(exact_at_0) == 0.0 and float(smooth_at_0) == pytest.approx(0.5)


def test_casadi_operations_match_numpy():
    xp = casadi_namespace()
    x, lo, hi = ca.SX.sym("x"), ca.SX.sym("lo"), ca.SX.sym("hi")
    ops = ca.Function(
        "ops",
        [x, lo, hi],
        [
            xp.abs(x),
            xp.fmax(x, lo),
            xp.fmin(x, hi),
            xp.clip(x, lo, hi),
            xp.clip(x, lo),
            xp.clip(x, None, hi),
            xp.where(x > 0, x, lo),
            xp.logical_and(x > lo, x < hi),
            xp.logical_or(x < lo, x > hi),
            xp.sqrt(hi - lo),
            xp.log(hi - lo),
        ],
    )
    for value in (-3.0, -0.5, 0.0, 0.7, 4.0):
        want = [
            abs(value),
            max(value, -1.0),
            min(value, 2.0),
            min(max(value, -1.0), 2.0),
            max(value, -1.0),
            min(value, 2.0),
            value if value > 0 else -1.0,
            float(-1.0 < value < 2.0),
            float(value < -1.0 or value > 2.0),
            np.sqrt(3.0),
            np.log(3.0),
        ]
        got = [float(v) for v in ops(value, -1.0, 2.0)]
        assert got == pytest.approx(want, rel=1e-15, abs=0.0)


def test_smoothed_abs_stays_within_epsilon():
    epsilon = 2.0
    xp = casadi_namespace(abs_epsilon=epsilon)
    x = ca.SX.sym("x")
    smooth = ca.Function("s", [x], [xp.abs(x), ca.jacobian(xp.abs(x), x)])
    for value in np.linspace(-50.0, 50.0, 41):
        magnitude, slope = (float(v) for v in smooth(value))
        assert abs(value) <= magnitude <= abs(value) + epsilon
        assert abs(slope) < 1.0  # differentiable through 0
    # clip is a clamp, not a branch: it stays exact in a smoothed namespace
    assert float(ca.Function("c", [x], [xp.clip(x, 0.0)])(-1.0)) == 0.0


@pytest.mark.parametrize("epsilon", [0.0, -1.0, float("nan"), float("inf"), "1", True])
def test_bad_abs_epsilon_is_rejected(epsilon):
    with pytest.raises(ValueError, match="abs_epsilon"):
        CasadiNamespace(epsilon)


def test_the_physics_uses_the_namespace_it_is_given(params, udds):
    # A namespace passed in reaches every component (no inference from the argument types,
    # no global): counting calls through a subclass changes no value and sees each kind.
    class Counting(NumpyNamespace):
        def __init__(self):
            self.calls = {}

        def __getattribute__(self, name):
            if name in (
                "abs",
                "fmax",
                "fmin",
                "clip",
                "where",
                "log",
                "sqrt",
                "logical_and",
                "logical_or",
            ):
                calls = object.__getattribute__(self, "calls")
                calls[name] = calls.get(name, 0) + 1
            return object.__getattribute__(self, name)

    demand = pt.cycle_demand(params, udds.head(100))
    soc = np.linspace(0.2, 0.9, demand.n_steps)
    counting = Counting()
    args = (
        demand.omega_c3_rad_s,
        demand.torque_c3_nm,
        demand.pwr_wheel_w,
        pt.omega_c2_rad_s_from_soc(params, soc, xp=counting),
    )
    on = pt.evaluate_engine_on(params, *args, np.full(demand.n_steps, 1.1), xp=counting)
    off = pt.evaluate_engine_off(params, *args, 0.8, xp=counting)
    want_on = pt.evaluate_engine_on(params, *args, np.full(demand.n_steps, 1.1))
    want_off = pt.evaluate_engine_off(params, *args, 0.8)
    for got, want in ((on, want_on), (off, want_off)):
        for key in want:
            np.testing.assert_array_equal(got[key], want[key], err_msg=key)
    for name in ("abs", "fmax", "clip", "where", "log", "sqrt", "logical_and", "logical_or"):
        assert counting.calls.get(name, 0) > 0, name
