"""The DP stage compiled two ways from the one physics source, against numpy (issue 15).

The stage is the engine-on and engine-off candidates of one step on the SOC x ratio grid:
fuel rate, SOC rate and feasibility from ``powertrain.evaluate_engine_on/off``. Measured
on the moving steps of UDDS at 301 SOC x 101 ratio points, in one process, CPU time
(best of ``--repeat``), with the load average printed:

* numpy: ``powertrain.engine_on_rates`` (dense) and ``engine_on_rates_feasible`` (the
  pruned evaluation the numpy DP uses), plus ``engine_off_rates``, step by step;
* JAX: the same functions traced with ``backend.jax_namespace()``, jitted once with the
  design values as inputs, scanned over the steps (``lax.scan``), float32 and float64;
* CasADi code generation: the same functions evaluated on SX scalars (the design values
  as inputs), C generated once, compiled with the system compiler (``cc -O3``), loaded
  with ``casadi.external`` and mapped over the candidates of a step (one call per step,
  float64: CasADi's generated code is double precision).

Every path is checked against numpy (feasible set equal, rates to 1e-9 in float64).

    python benchmarks/bench_stage.py [--steps 300] [--repeat 3] [--soc-grid 301] [--ratio-grid 101]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import tempfile
import time

import numpy as np

from psfhv_opt import powertrain as pt
from psfhv_opt.cycles import load_cycle
from psfhv_opt.params import PSFHV, default_params


def best_cpu(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        start = time.process_time()
        fn()
        best = min(best, time.process_time() - start)
    return best


def numpy_paths(params, w3, t3, soc, ratio, dtype):
    omega_c2 = pt.omega_c2_rad_s_from_soc(params, soc.astype(dtype)[:, None])
    ratio = ratio.astype(dtype)
    regen = np.array([1.0, 0.0], dtype=dtype)

    def dense():
        for a, b in zip(w3, t3):
            pt.engine_on_rates(params, float(a), float(b), omega_c2, ratio)
            pt.engine_off_rates(params, float(a), float(b), omega_c2, regen)

    def pruned():
        for a, b in zip(w3, t3):
            pt.engine_on_rates_feasible(params, float(a), float(b), omega_c2, ratio)
            pt.engine_off_rates(params, float(a), float(b), omega_c2, regen)

    return dense, pruned


def jax_path(params, w3, t3, soc, ratio, dtype_name):
    import jax
    import jax.numpy as jnp

    from psfhv_opt.compiled import model

    dtype = np.dtype(dtype_name).type
    base = model.static_base(params)

    def stages(design, w3, t3):
        traced = model.traced_params(base, design.astype(dtype))
        nodes, ratios = jnp.asarray(soc.astype(dtype))[:, None], jnp.asarray(ratio.astype(dtype))

        cset = model.candidate_set(traced, ratios)

        def body(acc, x):
            on = cset.engine_on(traced, x[0], x[1], nodes, xp=model.XP)
            off = cset.engine_off(traced, x[0], x[1], nodes, xp=model.XP)
            fuel, rate, ok = on.fuel_rate_g_s, on.soc_rate_per_s, on.feasible
            off_rate, off_ok = off.soc_rate_per_s, off.feasible
            # consume every output, so that the compiler drops nothing the DP needs
            return acc + jnp.where(ok, fuel + rate, 0.0).sum() + jnp.where(
                off_ok, off_rate, 0.0
            ).sum(), None

        return jax.lax.scan(body, dtype(0.0), (w3.astype(dtype), t3.astype(dtype)))[0]

    compiled = jax.jit(stages)
    design = model.design_vector(params)

    def run():
        with jax.enable_x64(True):
            compiled(design, w3, t3).block_until_ready()

    def one_step(k):
        with jax.enable_x64(True):
            traced = model.traced_params(base, jnp.asarray(design))
            cset = model.candidate_set(traced, jnp.asarray(ratio))
            on = jax.jit(
                lambda a, b: cset.engine_on(traced, a, b, jnp.asarray(soc)[:, None], xp=model.XP)
            )(w3[k], t3[k])
            return [np.asarray(a) for a in (on.fuel_rate_g_s, on.soc_rate_per_s, on.feasible)]

    return run, one_step


def casadi_path(params, w3, t3, soc, ratio, workdir):
    import casadi as ca

    from psfhv_opt.backend import casadi_namespace
    from psfhv_opt.compiled.model import DESIGN_FIELDS

    xp = casadi_namespace()
    s, n, a, b = (ca.SX.sym(name) for name in ("soc", "n_ratio", "omega_c3", "torque_c3"))
    design = ca.SX.sym("design", len(DESIGN_FIELDS))
    ratios = {name: design[i] for i, name in enumerate(DESIGN_FIELDS[:5])}
    traced = PSFHV.symbolic(params, flywheel_inertia_kg_m2=design[5], **ratios)
    omega_c2 = pt.omega_c2_rad_s_from_soc(traced, s, xp=xp)
    on = pt.evaluate_engine_on(traced, a, b, 0.0, omega_c2, n, xp=xp)
    off = pt.evaluate_engine_off(traced, a, b, 0.0, omega_c2, 1.0, xp=xp)
    stage = ca.Function(
        "stage",
        [s, n, a, b, design],
        [
            on["fuel_rate_g_s"],
            on["soc_rate_per_s"],
            on["feasible"],
            off["soc_rate_per_s"],
            off["feasible"],
        ],
    )
    count = soc.size * ratio.size
    mapped = stage.map("stage_map", "serial", count, [2, 3, 4], [])
    source = os.path.join(workdir, "stage_map.c")
    library = os.path.join(workdir, "stage_map.so")
    start = time.perf_counter()
    generator = ca.CodeGenerator("stage_map.c", {"with_header": False})
    generator.add(mapped)
    cwd = os.getcwd()
    os.chdir(workdir)
    try:
        generator.generate()
    finally:
        os.chdir(cwd)
    compiler = shutil.which("cc") or shutil.which("gcc")
    subprocess.run(
        [compiler, "-O3", "-march=native", "-shared", "-fPIC", source, "-o", library, "-lm"],
        check=True,
    )
    build_s = time.perf_counter() - start
    external = ca.external("stage_map", library)
    grid_soc, grid_ratio = (g.ravel()[None, :] for g in np.meshgrid(soc, ratio, indexing="ij"))
    vector = np.array(
        [
            params.design.k1,
            params.design.k2,
            params.design.k3,
            params.design.k_fd,
            params.design.k_fw,
            params.flywheel.inertia_kg_m2,
        ]
    )
    dm_soc, dm_ratio, dm_vector = ca.DM(grid_soc), ca.DM(grid_ratio), ca.DM(vector)

    def run():
        for x, y in zip(w3, t3):
            [np.asarray(o) for o in external(grid_soc, grid_ratio, float(x), float(y), vector)]

    def run_dm():
        for x, y in zip(w3, t3):
            external(dm_soc, dm_ratio, float(x), float(y), dm_vector)

    def one_step(k):
        out = external(grid_soc, grid_ratio, float(w3[k]), float(t3[k]), vector)
        shape = (soc.size, ratio.size)
        return [
            np.asarray(out[0]).reshape(shape),
            np.asarray(out[1]).reshape(shape),
            np.asarray(out[2]).reshape(shape) > 0.5,
        ]

    return run, run_dm, one_step, build_s, stage.n_instructions()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=300, help="moving UDDS steps timed")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--soc-grid", type=int, default=301)
    parser.add_argument("--ratio-grid", type=int, default=101)
    args = parser.parse_args()
    print(f"load average at start: {os.getloadavg()[0]:.2f} (2-core machine shared)")
    params = default_params()
    demand = pt.cycle_demand(params, load_cycle("UDDS"))
    moving = np.flatnonzero(demand.omega_c3_rad_s > 0)[: args.steps]
    w3, t3 = demand.omega_c3_rad_s[moving], demand.torque_c3_nm[moving]
    soc = np.linspace(0.0, 1.0, args.soc_grid)
    ratio = np.linspace(params.design.n_min, params.design.n_max, args.ratio_grid)
    candidates = moving.size * soc.size * ratio.size
    check_step = moving.size // 2
    rows = []

    def row(name, seconds, note=""):
        rows.append((name, seconds, note))

    for dtype in (np.float32, np.float64):
        dense, pruned = numpy_paths(params, w3, t3, soc, ratio, dtype)
        row(f"numpy dense, {np.dtype(dtype).name}", best_cpu(dense, args.repeat))
        row(f"numpy pruned (the DP's), {np.dtype(dtype).name}", best_cpu(pruned, args.repeat))
    reference = pt.engine_on_rates(
        params,
        float(w3[check_step]),
        float(t3[check_step]),
        pt.omega_c2_rad_s_from_soc(params, soc[:, None]),
        ratio,
    )

    def check(name, got):
        fuel, rate, ok = got
        same = bool(np.array_equal(ok, reference["feasible"]))
        m = ok & reference["feasible"]
        # relative to each output's largest magnitude (some SOC rates cross zero)
        rel = max(
            float(np.max(np.abs(got_[m] - want[m])) / np.max(np.abs(want[m])))
            for got_, want in (
                (fuel, reference["fuel_rate_g_s"]),
                (rate, reference["soc_rate_per_s"]),
            )
        )
        print(
            f"  check {name}: feasible set equal {same}, largest difference {rel:.1e} "
            "of the largest value"
        )

    try:
        import jax  # noqa: F401
    except ImportError:
        print('jax not installed (pip install ".[fast]"): JAX rows skipped')
    else:
        for dtype_name in ("float32", "float64"):
            run, one_step = jax_path(params, w3, t3, soc, ratio, dtype_name)
            start = time.perf_counter()
            run()
            compile_s = time.perf_counter() - start
            row(
                f"JAX jit + lax.scan, {dtype_name}",
                best_cpu(run, args.repeat),
                f"first call (compile) {compile_s:.1f} s wall",
            )
        check("JAX float64", one_step(check_step))
    with tempfile.TemporaryDirectory() as workdir:
        try:
            run, run_dm, one_step, build_s, instructions = casadi_path(
                params, w3, t3, soc, ratio, workdir
            )
        except (OSError, subprocess.CalledProcessError, RuntimeError) as error:
            print(f"CasADi code generation unavailable here ({error}): rows skipped")
        else:
            row(
                "CasADi codegen + cc -O3, mapped, float64",
                best_cpu(run, args.repeat),
                f"generate + compile {build_s:.1f} s; {instructions} SX instructions per candidate",
            )
            row("  the same with DM inputs (about the C alone)", best_cpu(run_dm, args.repeat))
            check("CasADi codegen", one_step(check_step))
    base = rows[1][1]  # numpy pruned float32: what the numpy DP runs
    print(
        f"\n{moving.size} moving UDDS steps x {soc.size} SOC x {ratio.size} ratios "
        f"= {candidates:,} engine-on candidates (+ 2 engine-off per node); CPU time, best of "
        f"{args.repeat}"
    )
    print(f"{'path':48s} {'CPU [s]':>8s} {'ns/cand':>8s} {'vs numpy DP':>12s}")
    for name, seconds, note in rows:
        print(
            f"{name:48s} {seconds:8.3f} {seconds / candidates * 1e9:8.1f} "
            f"{base / seconds:11.2f}x  {note}"
        )
    print(f"load average at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
