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
        got = [
            np.asarray(v)
            for v in (
                xp.abs(x),
                xp.fmax(x, lo),
                xp.fmin(x, hi),
                xp.clip(x, lo, hi),
                xp.clip(x, 0.5),
                xp.clip(x, None, 0.5),
                xp.where(x > 0, x, lo),
                xp.logical_and(x > lo, x < hi),
                xp.logical_or(x < lo, x > hi),
                xp.sqrt(np.abs(x)),
                xp.log(np.abs(x) + 0.1),
            )
        ]
    want = [
        np.abs(x),
        np.maximum(x, lo),
        np.minimum(x, hi),
        np.minimum(np.maximum(x, lo), hi),
        np.maximum(x, 0.5),
        np.minimum(x, 0.5),
        np.where(x > 0, x, lo),
        (x > lo) & (x < hi),
        (x < lo) | (x > hi),
        np.sqrt(np.abs(x)),
        np.log(np.abs(x) + 0.1),
    ]
    for a, b in zip(got, want):
        np.testing.assert_allclose(a, b, rtol=1e-15, atol=0.0)


@pytest.mark.parametrize("design", [{}, {"k1": 0.35, "k_fd": 2.4}, {"k3": 0.34, "k_fw": 6.2}])
def test_traced_candidate_set_equals_the_numpy_one(params, udds, design):
    """The candidate set evaluated with the design as a traced input (one jitted function
    for all designs) gives the numpy set's values and feasibility (float64), part by part,
    and the full evaluations' (evaluate_engine_on/off, evaluate_held). At SOC 0 the free
    flywheel starts from rest (nan: infeasible); the held candidates sit at the engine
    speeds of powertrain.held_engine_speeds_rad_s."""
    variant = params.with_design(**design)
    demand = pt.cycle_demand(variant, udds)
    soc = np.linspace(0.0, 1.0, 41)[:, None]
    ratio = np.linspace(variant.design.n_min, variant.design.n_max, 21)
    cset = pt.CandidateSet.for_ratios(variant, ratio)

    @jax.jit
    def rates(vector, w3, t3, dt):
        traced = model.traced_params(model.static_base(variant), vector)
        traced_set = model.candidate_set(traced, ratio)
        start = traced_set.start_speeds(traced, w3, t3, dt, xp=model.XP)
        parts = traced_set.evaluate(traced, w3, t3, dt, soc, omega_start=start, xp=model.XP)
        return [(p.fuel_rate_g_s, p.soc_rate_per_s, p.feasible, p.n_ratio) for p in parts]

    checked_start = checked_held = 0
    with jax.enable_x64(True):
        for k in (30, 60, 195, 350):  # launch, cruise, braking, rest
            w3, t3 = float(demand.omega_c3_rad_s[k]), float(demand.torque_c3_nm[k])
            dt = float(demand.dt_s[k])
            got = [
                [np.asarray(a) for a in part]
                for part in rates(model.design_vector(variant), w3, t3, dt)
            ]
            want = cset.evaluate(variant, w3, t3, dt, soc)
            for (fuel, rate, feasible, n_ratio), part in zip(got, want):
                shape = np.broadcast_shapes(
                    np.shape(rate), np.shape(part.soc_rate_per_s), np.shape(feasible), soc.shape
                )
                feasible = np.broadcast_to(feasible, shape)
                np.testing.assert_array_equal(feasible, np.broadcast_to(part.feasible, shape))
                for a, b in (
                    (fuel, part.fuel_rate_g_s),
                    (rate, part.soc_rate_per_s),
                    (n_ratio, part.n_ratio),
                ):
                    a, b = np.broadcast_to(a, shape), np.broadcast_to(b, shape)
                    np.testing.assert_allclose(a[feasible], b[feasible], rtol=1e-12, atol=1e-15)
            # the numpy set is the full model's, dispatch included
            start = pt.omega_c2_from_rest_rad_s(variant, w3, t3, ratio, dt)
            omega_c2 = np.where(soc <= pt.SOC_REST, start, pt.omega_c2_rad_s_from_soc(variant, soc))
            on = pt.evaluate_engine_on(variant, w3, t3, 0.0, omega_c2, ratio)
            np.testing.assert_array_equal(want[0].feasible, on["feasible"])
            ok = on["feasible"]
            np.testing.assert_allclose(
                want[0].fuel_rate_g_s[ok], on["fuel_rate_g_s"][ok], rtol=1e-12
            )
            checked_start += int(ok[0].sum())
            want_n = pt.held_ratio(variant, w3, pt.held_engine_speeds_rad_s(variant))
            np.testing.assert_allclose(want[2].n_ratio, want_n, rtol=1e-14)
            held = pt.evaluate_held(variant, w3, t3, 0.0, want_n, soc, dt)
            ok = held["feasible"]
            np.testing.assert_array_equal(np.broadcast_to(want[2].feasible, ok.shape), ok)
            np.testing.assert_allclose(
                np.broadcast_to(want[2].soc_rate_per_s, ok.shape)[ok],
                held["soc_rate_per_s"][ok],
                rtol=1e-12,
                atol=1e-15,
            )
            checked_held += int(ok.sum())
    assert checked_start > 0 and checked_held > 0  # starts from rest and held steps seen


def test_static_part_ignores_the_design(params):
    a = model.static_base(params)
    b = model.static_base(params.with_design(k1=0.35, k_fw=6.0))
    assert a == b and hash(a) == hash(b)  # one compiled program for both
    np.testing.assert_array_equal(
        model.design_vector(params)[:5],
        [
            params.design.k1,
            params.design.k2,
            params.design.k3,
            params.design.k_fd,
            params.design.k_fw,
        ],
    )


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
