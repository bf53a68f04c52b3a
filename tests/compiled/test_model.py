"""The JAX namespace and the traced model: the numpy model's values (float64 to 1e-12),
with the design values as traced inputs."""

import numpy as np
import pytest

jax = pytest.importorskip("jax")
jnp = pytest.importorskip("jax.numpy")

from psfhv_opt import powertrain as pt  # noqa: E402
from psfhv_opt.backend import JaxNamespace, jax_namespace  # noqa: E402
from psfhv_opt.compiled import available, model  # noqa: E402

RNG = np.random.default_rng(5)


def test_jax_operations_match_numpy():
    xp = jax_namespace()
    assert isinstance(xp, JaxNamespace) and xp.symbolic and not xp.is_numpy and available()
    x = RNG.normal(size=200) * 3.0
    lo, hi = x - 1.0, x + RNG.uniform(-2.0, 2.0, 200)
    with jax.enable_x64(True):
        got = [np.asarray(v) for v in (
            xp.abs(x), xp.fmax(x, lo), xp.fmin(x, hi), xp.clip(x, lo, hi), xp.clip(x, 0.5),
            xp.clip(x, None, 0.5), xp.where(x > 0, x, lo), xp.logical_and(x > lo, x < hi),
            xp.logical_or(x < lo, x > hi), xp.sqrt(np.abs(x)), xp.log(np.abs(x) + 0.1))]
    want = [np.abs(x), np.maximum(x, lo), np.minimum(x, hi), np.minimum(np.maximum(x, lo), hi),
            np.maximum(x, 0.5), np.minimum(x, 0.5), np.where(x > 0, x, lo),
            (x > lo) & (x < hi), (x < lo) | (x > hi), np.sqrt(np.abs(x)), np.log(np.abs(x) + 0.1)]
    for a, b in zip(got, want):
        np.testing.assert_allclose(a, b, rtol=1e-15, atol=0.0)


@pytest.mark.parametrize("design", [{}, {"k1": 0.35, "k_fd": 2.4}, {"k3": 0.34, "k_fw": 6.2}])
def test_traced_rates_equal_the_numpy_model(params, udds, design):
    """engine_on/off rates with the design as a traced input: one jitted function for all
    designs, the numpy model's values and feasibility (float64)."""
    variant = params.with_design(**design)
    demand = pt.cycle_demand(variant, udds)
    soc = np.linspace(0.0, 1.0, 41)[:, None]
    ratio = np.linspace(variant.design.n_min, variant.design.n_max, 21)

    @jax.jit
    def rates(vector, w3, t3):
        traced = model.traced_params(model.static_base(variant), vector)
        on = model.engine_on_rates(traced, w3, t3, soc, ratio)
        off = model.engine_off_rates(traced, w3, t3, soc, np.array([1.0, 0.0]))
        return on + off

    with jax.enable_x64(True):
        for k in (30, 60, 195, 350):  # launch, cruise, braking, rest
            w3, t3 = float(demand.omega_c3_rad_s[k]), float(demand.torque_c3_nm[k])
            fuel, soc_rate, feasible, off_rate, off_feasible, off_ratio = (
                np.asarray(a) for a in rates(model.design_vector(variant), w3, t3))
            omega_c2 = pt.omega_c2_rad_s_from_soc(variant, soc)
            on = pt.engine_on_rates(variant, w3, t3, omega_c2, ratio)
            off = pt.engine_off_rates(variant, w3, t3, omega_c2, np.array([1.0, 0.0]))
            np.testing.assert_array_equal(feasible, on["feasible"])
            np.testing.assert_allclose(fuel[feasible], on["fuel_rate_g_s"][feasible], rtol=1e-12)
            np.testing.assert_allclose(soc_rate[feasible], on["soc_rate_per_s"][feasible],
                                       rtol=1e-12)
            np.testing.assert_array_equal(np.broadcast_to(off_feasible, off_rate.shape),
                                          np.broadcast_to(off["feasible"], off_rate.shape))
            np.testing.assert_allclose(off_rate, np.broadcast_to(off["soc_rate_per_s"],
                                                                 off_rate.shape), rtol=1e-12)
            np.testing.assert_allclose(np.broadcast_to(off_ratio, off_rate.shape),
                                       np.broadcast_to(off["n_ratio"], off_rate.shape),
                                       rtol=1e-12)


def test_static_part_ignores_the_design(params):
    a = model.static_base(params)
    b = model.static_base(params.with_design(k1=0.35, k_fw=6.0))
    assert a == b and hash(a) == hash(b)  # one compiled program for both
    np.testing.assert_array_equal(model.design_vector(params)[:5],
                                  [params.design.k1, params.design.k2, params.design.k3,
                                   params.design.k_fd, params.design.k_fw])


def test_missing_jax_is_one_line_with_the_install_command(monkeypatch):
    """Without jax, the compiled path says how to get it (the tests of this package skip)."""
    import builtins

    from psfhv_opt.compiled import require_jax

    real_import = builtins.__import__

    def no_jax(name, *args, **kwargs):
        if name == "jax" or name.startswith("jax."):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_jax)
    with pytest.raises(ImportError, match=r'pip install "psfhv-opt\[fast\]"'):
        require_jax()
