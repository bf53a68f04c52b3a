"""The compiled (JAX) DP tied to the numpy recursion: in float64 the same cost-to-go,
decisions and fuel to 1e-9; in float32 the fuel and the value at the initial SOC to 2e-3
(docs/benchmarks.md: float32 rounding differs between XLA and numpy, and the fuel-cut
feasibility edge and the terminal penalty's slope magnify it)."""

import numpy as np
import pytest

jax = pytest.importorskip("jax")

from psfhv_opt.compiled import dp as cdp  # noqa: E402
from psfhv_opt.compiled import model  # noqa: E402
from psfhv_opt.simulation import simulate  # noqa: E402
from psfhv_opt.strategies import dp  # noqa: E402
from psfhv_opt.strategies.dp import jax_backend, stages  # noqa: E402

FEASIBLE = 1e20  # values above this are BIG arithmetic, not fuel (the recursion's BIG is 1e30)


@pytest.fixture(scope="module")
def cycle(udds):
    return udds.head(400)  # a launch, stops, braking and the endgame


def _problem(params, cycle, dtype):
    return dp.build_problem(params, cycle, 0.6, soc_grid=61, ratio_grid=21, dtype=dtype,
                            cost_to_go="linear")


@pytest.fixture(scope="module", params=["float64", "float32"])
def solved(request, params, cycle):
    problem = _problem(params, cycle, request.param)
    ref = dp.backward(problem, workers=1)
    values = cdp.backward(problem, cycle)
    return problem, ref, values


def _fuel(params, cycle, decisions):
    engine_on, n_ratio, regen, soc = decisions
    result = simulate(params, cycle, 0.6, engine_on, np.nan_to_num(n_ratio, nan=1.0), regen,
                      soc_trajectory=soc)
    return result.summary["fuel_g"]


FLOAT32_REL = 2e-3  # the float32 tie (docs/benchmarks.md)


def test_cost_to_go_equals_the_numpy_recursion(solved):
    problem, ref, values = solved
    got = jax_backend.cost_to_go(problem, values)
    for want, have in zip(ref, got):
        np.testing.assert_array_equal(want.nodes, have.nodes)
    value0 = [cost.value_at(0.6) for cost in (ref[0], got[0])]
    if problem.dtype == np.float32:
        assert value0[1] == pytest.approx(value0[0], rel=FLOAT32_REL)
        return
    assert value0[1] == pytest.approx(value0[0], rel=1e-9)
    for want, have in zip(ref, got):
        a, b = want.values, have.values
        np.testing.assert_array_equal(a < FEASIBLE, b < FEASIBLE)  # the same feasible set
        m = a < FEASIBLE
        np.testing.assert_allclose(b[m], a[m], rtol=1e-9, atol=1e-9)


def test_terminal_cost_is_the_numpy_problems(solved):
    problem, _, _ = solved
    spec, _ = cdp.layout(problem)
    soc = np.linspace(0.55, 0.65, 1001)
    with jax.enable_x64(True):
        got = np.asarray(spec.terminal_cost_g(jax.numpy.asarray(soc)))
    np.testing.assert_allclose(got, problem.terminal_cost_g(soc), rtol=1e-15, atol=0.0)


def test_decisions_and_fuel_equal_the_numpy_policy(solved, params, cycle):
    problem, ref, values = solved
    want = dp.forward(problem, ref, 0.6)
    have = cdp.forward(problem, cycle, values, 0.6)
    if problem.dtype == np.float32:
        assert _fuel(params, cycle, have) == pytest.approx(_fuel(params, cycle, want),
                                                           rel=FLOAT32_REL)
        return
    # Decisions may differ only where the numpy policy's two best candidates tie: there
    # either choice gives the same cost, and rounding picks one.
    differ = np.flatnonzero((want[0] != have[0]) | (want[2] != have[2])
                            | (np.nan_to_num(want[1]) != np.nan_to_num(have[1])))
    for k in differ:
        fuel, soc_next = stages.candidates(problem, k, want[3][k])
        to_go = (problem.terminal_cost_g(soc_next) if k == problem.n_steps - 1
                 else ref[k + 1].at(soc_next))
        cost = np.sort(fuel + to_go)
        assert cost[1] - cost[0] <= 1e-6 * max(cost[0], 1.0), k
    assert _fuel(params, cycle, have) == pytest.approx(_fuel(params, cycle, want), rel=1e-9)


def test_one_program_for_many_designs(params, cycle):
    """vmap over designs gives each design's own recursion (float64, to rounding)."""
    problem = _problem(params, cycle, "float64")
    variants = [params, params.with_design(k1=0.35, k_fd=2.4),
                params.with_design(k3=0.34, k_fw=6.2)]
    designs = np.stack([model.design_vector(p) for p in variants])
    batch = cdp.backward_designs(problem, cycle, designs)
    for variant, got in zip(variants, batch):
        ref = dp.backward(_problem(variant, cycle, "float64"), workers=1)
        for k in (0, 150, 399):
            a, b = ref[k].values, got[k, :ref[k].values.size]
            m = a < FEASIBLE
            np.testing.assert_array_equal(m, b < FEASIBLE)
            np.testing.assert_allclose(b[m], a[m], rtol=1e-9)


def test_the_scan_refuses_the_boundary_cost_to_go_in_one_line(params, cycle):
    problem = dp.build_problem(params, cycle, 0.6, soc_grid=61, ratio_grid=21)
    assert problem.cost_to_go == "boundary"
    with pytest.raises(ValueError, match="cost_to_go = 'boundary'"):
        cdp.backward(problem, cycle)


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_boundary_recursion_on_compiled_stages_equals_the_numpy_one(params, cycle, dtype):
    """jax_backend.backward_boundary (compiled stages, numpy boundary recursion) against the numpy
    recursion: float64 node values, feasible weight intervals and cubic coefficients to
    1e-9; float32 the value at the initial SOC to the float32 tie."""
    problem = dp.build_problem(params, cycle, 0.6, soc_grid=61, ratio_grid=21, dtype=dtype)
    assert problem.cost_to_go == "boundary"
    ref = dp.backward(problem, workers=1)
    got = jax_backend.backward_boundary(problem, cycle)
    value0 = [cost.value_at(0.6) for cost in (ref[0], got[0])]
    assert value0[0] < FEASIBLE
    if dtype == "float32":
        assert value0[1] == pytest.approx(value0[0], rel=FLOAT32_REL)
        return
    assert value0[1] == pytest.approx(value0[0], rel=1e-9)
    for k, (want, have) in enumerate(zip(ref[:-1], got[:-1])):
        a, b = want.values, have.values
        np.testing.assert_array_equal(a < FEASIBLE, b < FEASIBLE, err_msg=f"step {k}")
        m = a < FEASIBLE
        np.testing.assert_allclose(b[m], a[m], rtol=1e-9, atol=1e-9, err_msg=f"step {k}")
        cells = want.wlo <= want.whi
        np.testing.assert_array_equal(cells, have.wlo <= have.whi, err_msg=f"step {k}")
        np.testing.assert_allclose(have.wlo[cells], want.wlo[cells], atol=1e-9)
        np.testing.assert_allclose(have.whi[cells], want.whi[cells], atol=1e-9)


def test_solve_with_the_jax_backend_and_the_boundary_cost_to_go(params, cycle):
    options = dict(soc_grid=61, ratio_grid=21, dtype="float64")
    want = dp.solve(params, cycle, 0.6, workers=1, **options).summary
    got = dp.solve(params, cycle, 0.6, backend="jax", **options).summary
    assert got["diagnostics"]["dp_backend"] == "jax" and got["diagnostics"]["dp_cost_to_go"] == "boundary"
    assert got["status"] == want["status"] == "ok"
    assert got["fuel_g"] == pytest.approx(want["fuel_g"], rel=1e-9)


def test_unsupported_inputs_say_why(params, cycle, tmp_path):
    problem = _problem(params.with_design(k1=0.35), cycle, "float32")
    table = tmp_path / "map.csv"
    table.write_text("speed_rpm,torque_nm,fuel_g_s\n1000,0,0.1\n1000,100,1\n3000,0,0.3\n"
                     "3000,100,3\n")
    import dataclasses
    mapped = dataclasses.replace(problem, params=dataclasses.replace(
        params, engine=dataclasses.replace(params.engine, fuel_map_csv=str(table))))
    with pytest.raises(ValueError, match="fuel_map_csv"):
        cdp.layout(mapped)


def test_solve_with_the_jax_backend(params, cycle):
    """dp.solve(backend="jax") replays the compiled policy: the numpy solve's fuel (float64,
    1e-9) and its summary, which names the backend."""
    options = dict(soc_grid=61, ratio_grid=21, dtype="float64", cost_to_go="linear")
    want = dp.solve(params, cycle, 0.6, workers=1, **options).summary
    got = dp.solve(params, cycle, 0.6, backend="jax", **options).summary
    assert got["diagnostics"]["dp_backend"] == "jax" and want["diagnostics"]["dp_backend"] == "numpy"
    assert got["status"] == want["status"] == "ok"
    assert got["fuel_g"] == pytest.approx(want["fuel_g"], rel=1e-9)
    assert got["diagnostics"]["dp_value_function_fuel_g"] == pytest.approx(want["diagnostics"]["dp_value_function_fuel_g"],
                                                            rel=1e-9)
