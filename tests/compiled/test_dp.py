"""The compiled (JAX) DP tied to the numpy recursion: in float64 the same cost-to-go,
decisions and fuel to 1e-9 (the linear cost-to-go on SOC nodes, the boundary method's
monotone cubic on nodes spaced in flywheel speed); in float32 the fuel and the value at
the initial SOC to 2e-3 (docs/benchmarks.md: float32 rounding differs between XLA and
numpy, and the fuel-cut feasibility edge and the terminal penalty's slope magnify it)."""

import numpy as np
import pytest

jax = pytest.importorskip("jax")

from psfhv_opt import compiled  # noqa: E402
from psfhv_opt.compiled import dp as cdp  # noqa: E402
from psfhv_opt.compiled import model  # noqa: E402
from psfhv_opt.simulation import simulate  # noqa: E402
from psfhv_opt.strategies import dp  # noqa: E402
from psfhv_opt.strategies.dp import jax_backend, stages  # noqa: E402

FEASIBLE = 1e20  # values above this are BIG arithmetic, not fuel (the recursion's BIG is 1e30)
FLOAT32_REL = 2e-3  # the float32 tie (docs/benchmarks.md)
CASES = [
    ("linear", "uniform", "float64"),
    ("boundary", "speed", "float64"),
    ("boundary", "speed", "float32"),
]


@pytest.fixture(scope="module")
def cycle(udds):
    return udds.head(400)  # a launch, stops, braking and the endgame


def _problem(params, cycle, cost_to_go, spacing, dtype):
    return dp.build_problem(
        params,
        cycle,
        0.6,
        soc_grid=61,
        ratio_grid=21,
        dtype=dtype,
        cost_to_go=cost_to_go,
        soc_spacing=spacing,
    )


@pytest.fixture(scope="module", params=CASES, ids=["-".join(case) for case in CASES])
def solved(request, params, cycle):
    problem = _problem(params, cycle, *request.param)
    ref = dp.recursion.backward_states(problem, workers=1)
    values, edges = cdp.backward(problem, cycle)
    return problem, ref, values, edges


def _fuel(params, cycle, decisions):
    engine_on, n_ratio, regen, soc = decisions
    result = simulate(
        params, cycle, 0.6, engine_on, np.nan_to_num(n_ratio, nan=1.0), regen, soc_trajectory=soc
    )
    return result.summary["fuel_g"]


def test_cost_to_go_equals_the_numpy_recursion(solved):
    problem, ref, values, edges = solved
    assert not edges.any()  # every node of UDDS's head can finish it (the held mode)
    got = jax_backend.cost_to_go(problem, values)
    for want, have in zip(ref, got):
        np.testing.assert_array_equal(want.nodes, have.nodes)
    x0 = float(problem.to_state(0.6))
    value0 = [cost.value_at(x0) for cost in (ref[0], got[0])]
    if problem.dtype == np.float32:
        assert value0[1] == pytest.approx(value0[0], rel=FLOAT32_REL)
        return
    assert value0[1] == pytest.approx(value0[0], rel=1e-9)
    for want, have in zip(ref, got):
        a, b = want.values, have.values
        np.testing.assert_array_equal(a < FEASIBLE, b < FEASIBLE)  # the same feasible set
        m = a < FEASIBLE
        np.testing.assert_allclose(b[m], a[m], rtol=1e-9, atol=1e-9)
    if problem.cost_to_go == "boundary":  # the same cubic between the nodes
        x = np.linspace(problem.grid_nodes[0], problem.grid_nodes[-1], 997)
        for k in (0, 57, 200):
            np.testing.assert_allclose(got[k].at(x), ref[k].at(x), rtol=1e-9, atol=1e-9)


def test_terminal_cost_is_the_numpy_problems(solved):
    problem, _, _, _ = solved
    spec, steps = cdp.layout(problem)
    x = problem.to_state(np.linspace(0.55, 0.65, 1001))
    with jax.enable_x64(True):
        got = np.asarray(spec.terminal_cost_g(jax.numpy.asarray(x), steps.window))
    np.testing.assert_allclose(got, problem.terminal_cost_g(x), rtol=1e-15, atol=0.0)


def test_decisions_and_fuel_equal_the_numpy_policy(solved, params, cycle):
    problem, ref, values, _ = solved
    want = dp.forward(problem, ref, 0.6)
    have = cdp.forward(problem, cycle, values, 0.6)
    if problem.dtype == np.float32:
        assert _fuel(params, cycle, have) == pytest.approx(
            _fuel(params, cycle, want), rel=FLOAT32_REL
        )
        return
    # The first decision that differs must be one where the numpy policy's two best
    # candidates tie (within 1e-5 g: with nodes in flywheel speed the numpy policy carries
    # the state sqrt(SOC), the compiled one the SOC, which round differently): there either
    # choice gives the same cost, and rounding picks one. After it the two trajectories
    # are at different states (UDDS's end: many candidates of zero fuel and zero cost-to-go
    # inside the window), so only the fuel is compared.
    differ = np.flatnonzero(
        (want[0] != have[0])
        | (want[2] != have[2])
        | (np.nan_to_num(want[1]) != np.nan_to_num(have[1]))
    )
    for k in differ[:1]:
        np.testing.assert_allclose(have[3][: k + 1], want[3][: k + 1], rtol=1e-12, atol=0.0)
        fuel, x_next = stages.candidates(problem, k, problem.to_state(want[3][k]))
        to_go = (
            problem.terminal_cost_g(x_next) if k == problem.n_steps - 1 else ref[k + 1].at(x_next)
        )
        cost = np.sort(fuel + to_go)
        assert cost[1] - cost[0] <= 1e-5 * max(cost[0], 1.0), k
    assert _fuel(params, cycle, have) == pytest.approx(_fuel(params, cycle, want), rel=1e-8)


def test_one_program_for_many_designs(params, cycle):
    """vmap over designs gives each design's own recursion (float64, to rounding)."""
    problem = _problem(params, cycle, *CASES[0])
    variants = [
        params,
        params.with_design(k1=0.35, k_fd=2.4),
        params.with_design(k3=0.34, k_fw=6.2),
    ]
    designs = np.stack([model.design_vector(p) for p in variants])
    batch, _ = cdp.backward_designs(problem, cycle, designs)
    for variant, got in zip(variants, batch):
        ref = dp.backward(_problem(variant, cycle, *CASES[0]), workers=1)
        for k in (0, 150, 399):
            a, b = ref[k].values, got[k, : ref[k].values.size]
            m = a < FEASIBLE
            np.testing.assert_array_equal(m, b < FEASIBLE)
            np.testing.assert_allclose(b[m], a[m], rtol=1e-9)


def test_one_program_for_cycles_of_other_lengths(params, cycle):
    """Cycles padded to the same bucket run the same compiled program (padding steps change
    nothing: the shorter cycle's values are its own numpy recursion's)."""
    problem = _problem(params, cycle, *CASES[1])
    cdp.backward(problem, cycle)
    programs = cdp._backward_jit._cache_size()
    short = cycle.head(300)
    values, _ = cdp.backward(_problem(params, short, *CASES[1]), short)
    assert cdp._backward_jit._cache_size() == programs
    ref = dp.recursion.backward_states(_problem(params, short, *CASES[1]), workers=1)
    for k in (0, 100, 299):
        np.testing.assert_allclose(values[k, : ref[k].values.size], ref[k].values, rtol=1e-9)


def test_an_edge_of_the_feasible_set_falls_back_to_numpy(params):
    """US06 at t = 140 s has a band of SOC from which no candidate is feasible (the
    flywheel brake's limit; tests/strategies/dp/test_stages.py): the scan, whose edge
    budget is 0 cells, flags the step, and dp.solve runs the numpy recursion there and
    says so, with the numpy solve's fuel."""
    import psfhv_opt

    cycle = psfhv_opt.load_cycle("US06").head(141)
    options = dict(
        soc_grid=16,
        ratio_grid=41,
        dtype="float64",
        endgame_steps=0,
        fine_at_rest=False,
        soc_spacing="uniform",
    )
    problem = dp.build_problem(params, cycle, 0.6, **options)
    _, edges = cdp.backward(problem, cycle)
    assert edges[-1]
    got = dp.solve(params, cycle, 0.6, backend="jax", **options).summary
    want = dp.solve(params, cycle, 0.6, backend="numpy", **options).summary
    note = got["diagnostics"]["dp_backend_note"]
    assert got["diagnostics"]["dp_backend"] == "numpy" and "edge" in note
    assert got["fuel_g"] == want["fuel_g"]


def test_solve_with_the_jax_backend(params, cycle):
    """dp.solve(backend="jax") replays the compiled policy: the numpy solve's fuel (float64,
    1e-9) and its summary, which names the backend."""
    options = dict(soc_grid=61, ratio_grid=21, dtype="float64", soc_spacing="speed")
    want = dp.solve(params, cycle, 0.6, workers=1, backend="numpy", **options).summary
    got = dp.solve(params, cycle, 0.6, backend="jax", **options).summary
    g, w = got["diagnostics"], want["diagnostics"]
    assert g["dp_backend"] == "jax" and w["dp_backend"] == "numpy"
    assert got["status"] == want["status"] == "ok"
    assert got["fuel_g"] == pytest.approx(want["fuel_g"], rel=1e-9)
    assert g["dp_value_function_fuel_g"] == pytest.approx(w["dp_value_function_fuel_g"], rel=1e-9)


@pytest.mark.parametrize("dtype", ["float64"])
def test_boundary_recursion_on_compiled_stages_equals_the_numpy_one(params, cycle, dtype):
    """jax_backend.backward_boundary (compiled stages, numpy boundary recursion) against
    the numpy recursion: float64 node values and feasible weight intervals to 1e-9."""
    options = dict(soc_grid=61, ratio_grid=21, dtype=dtype)
    speed = dp.build_problem(params, cycle, 0.6, soc_spacing="speed", **options)
    with pytest.raises(ValueError, match="soc_spacing='uniform'"):
        jax_backend.backward_boundary(speed, cycle)
    problem = dp.build_problem(params, cycle, 0.6, soc_spacing="uniform", **options)
    ref = dp.backward(problem, workers=1)
    got = jax_backend.backward_boundary(problem, cycle)
    assert got[0].value_at(0.6) == pytest.approx(ref[0].value_at(0.6), rel=1e-9)
    for k, (want, have) in enumerate(zip(ref[:-1], got[:-1])):
        a, b = want.values, have.values
        np.testing.assert_array_equal(a < FEASIBLE, b < FEASIBLE, err_msg=f"step {k}")
        m = a < FEASIBLE
        np.testing.assert_allclose(b[m], a[m], rtol=1e-9, atol=1e-9, err_msg=f"step {k}")
        cells = want.wlo <= want.whi
        np.testing.assert_array_equal(cells, have.wlo <= have.whi, err_msg=f"step {k}")
        np.testing.assert_allclose(have.wlo[cells], want.wlo[cells], atol=1e-9)
        np.testing.assert_allclose(have.whi[cells], want.whi[cells], atol=1e-9)


def test_unsupported_inputs_say_why(params, cycle, tmp_path):
    problem = _problem(params.with_design(k1=0.35), cycle, *CASES[2])
    table = tmp_path / "map.csv"
    table.write_text(
        "speed_rpm,torque_nm,fuel_g_s\n1000,0,0.1\n1000,100,1\n3000,0,0.3\n3000,100,3\n"
    )
    import dataclasses

    mapped = dataclasses.replace(
        problem,
        params=dataclasses.replace(
            params, engine=dataclasses.replace(params.engine, fuel_map_csv=str(table))
        ),
    )
    with pytest.raises(ValueError, match="fuel_map_csv"):
        cdp.layout(mapped)


_PROGRAM_SCRIPT = """
import sys
import jax, jax.numpy as jnp, numpy as np
from psfhv_opt import compiled

def program(_static, x):
    return jnp.sin(x) * 2.0 + x.sum()

out = compiled.run_program("probe", jax.jit(program, static_argnums=0), None, np.arange(3.0))
np.testing.assert_allclose(out, np.sin(np.arange(3.0)) * 2.0 + 3.0, rtol=1e-6)
"""


def test_a_program_compiled_once_is_kept_on_disk(tmp_path):
    """run_program keeps the compiled program in the cache directory: a second process
    finds it there and adds nothing, with the same result."""
    import os
    import subprocess
    import sys

    env = dict(os.environ, **{compiled.CACHE_ENV: str(tmp_path)})
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    files = []
    for _ in range(2):
        subprocess.run(
            [sys.executable, "-c", _PROGRAM_SCRIPT],
            env=env,
            check=True,
            capture_output=True,
            text=True,
        )
        files.append(sorted(p.name for p in tmp_path.rglob("*") if p.is_file()))
    assert files[0] and files[1] == files[0]


def test_the_pruned_scan_gives_the_full_scans_values(params, cycle):
    """prune_candidates in the compiled scan: the coarse moving steps that do not brake
    evaluate only the chunks of engine-on candidates that may be a node's best (the
    traced fuel bound of the candidate set), each in the smallest node budget that holds
    its survivors (all nodes where none does), and every value stays the full scan's."""
    options = dict(soc_grid=61, ratio_grid=21, dtype="float64", soc_spacing="speed")
    full = dp.build_problem(params, cycle, 0.6, **options)
    pruned = dp.build_problem(params, cycle, 0.6, prune_candidates=True, **options)
    want, want_edges = cdp.backward(full, cycle)
    got, edges, stats = cdp.backward(pruned, cycle, with_stats=True)
    np.testing.assert_array_equal(edges, want_edges)
    feasible = want < FEASIBLE
    np.testing.assert_array_equal(got < FEASIBLE, feasible)
    np.testing.assert_allclose(got[feasible], want[feasible], rtol=1e-12)
    moving = ~np.asarray(pruned.at_rest[: pruned.n_steps], dtype=bool)
    braking = np.asarray(pruned.demand.torque_c3_nm) < 0
    assert stats.pruned.sum() > 100 and not np.any(stats.pruned & (braking | ~moving))
    spec = cdp.layout(pruned)[0]
    pairs = spec.prune_chunks * pruned.grid_nodes.size
    assert np.all(stats.survivors[stats.pruned] <= pairs)
    # every survivor evaluated, in budgets of whole chunks, and fewer than all
    assert np.all(stats.evaluated >= stats.survivors * cdp.PRUNE_CHUNK)
    assert np.any(stats.evaluated[stats.pruned] < pairs * cdp.PRUNE_CHUNK)
    evaluated, grid = stats.engine_on_evaluated(pruned)
    assert grid == pruned.ratio_nodes.size * sum(
        pruned.nodes_at(k).size for k in np.flatnonzero(moving)
    )
    assert evaluated > np.sum(stats.evaluated)  # with the steps not pruned
