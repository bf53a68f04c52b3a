"""Study: gradient-based co-design of the PS-FHV (issue 14, docs/codesign.md).

Runs the co-design of ``studies/codesign.toml`` from every start (the paper's design, the
best design of the paper-neighbourhood sweep and three more), checks the best design with
DP on the fine grid and with the performance analyses, compares it with the paper's
design, the sweep's best and the three comparison vehicles (UDDS, HWFET, WLTC, 0-100 km/h),
and computes the fuel sensitivities (envelope theorem) at the paper's design and at the
optimum, with their finite-difference checks at the paper's design (NLP and DP; at the
optimum too with ``--fd-optimum``).

Writes to ``results/codesign/``: ``codesign_design.toml`` and ``codesign_summary.json``
(the optimum), ``starts/<start>_summary.json`` (each start, written when it ends),
``starts.csv`` (multi-start table), ``rounds.csv``, ``comparison.csv``,
``sensitivity.csv``, ``fd_nlp.csv``, ``fd_dp.csv``, ``losses.csv`` (CVT and spin-loss
shares), ``tornado.png``, ``tornado_optimum.png``, ``convergence.png``. Every round of
every start is checkpointed under ``starts/`` and every later piece under ``cache/``, so a
rerun after an interruption repeats nothing finished; ``psfhv-opt codesign --out DIR``
shares the checkpoints, and ``--baseline-only`` computes the pieces that do not need the
optimum (they can run beside the co-design).

    python studies/codesign.py [--quick] [--config studies/codesign.toml] [--out DIR]
                               [--baseline-only] [--fd-optimum] [--start NAME ...]

``--quick`` runs ``studies/codesign_quick.toml`` (first 150 s of UDDS and HWFET, coarse
grids, two starts, two rounds), the comparison on those cycles and 150 s of WLTC, and the
finite-difference checks at the paper's design on the first cycle; the tests run it.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import pickle
import time
from pathlib import Path

import numpy as np
import pandas as pd

from psfhv_opt import codesign
from psfhv_opt.codesign import report
from psfhv_opt.codesign.outer import config_fingerprint, cycle_terms, start_slug
from psfhv_opt.codesign.sensitivity import fd_check_dp, fd_check_nlp, sensitivities
from psfhv_opt.codesign.verify import evaluate, fuel_check, performance_check
from psfhv_opt.cycles import load_cycle
from psfhv_opt.params import PSFHV

HERE = Path(__file__).resolve().parent
QUICK_HEAD_S = 150.0  # [s] of WLTC in quick mode, like the objective's cycles there
#: The best design of the paper-neighbourhood sweep (docs/sweeps.md): the paper's gear set
#: with k_fd = 2.55.
SWEEP_BEST = {"k_fd": 2.55}


def print_keys(summary: dict, keys) -> None:
    """Print the entries ``keys`` of a study's summary as JSON (what a run ends with)."""
    print(json.dumps({k: summary[k] for k in keys}, indent=2))


def _comparison_cycles(terms, quick: bool) -> dict:
    """The objective's cycles and WLTC (cut like them in quick mode)."""
    cycles = {term.name: term.cycle for term in terms}
    wltc = load_cycle("WLTC")
    cycles["WLTC"] = wltc.head(QUICK_HEAD_S) if quick else wltc
    return cycles


def _psfhv_row(label: str, params: PSFHV, runs: dict) -> dict:
    """A comparison row of a PS-FHV design from its DP and NLP runs (:func:`evaluate`)."""
    from psfhv_opt import performance

    row = {"vehicle": label}
    for name, (dp, opt) in runs.items():
        row[f"{name}_dp_l_per_100km"] = dp.summary["fuel_l_per_100km"]
        row[f"{name}_l_per_100km"] = opt.summary["fuel_l_per_100km"] if opt.ok else np.nan
        row[f"{name}_km_per_l"] = opt.summary["fuel_economy_km_per_l"] if opt.ok else np.nan
        row[f"{name}_status"] = opt.summary["status"]
    for soc_launch in (0.5, 0.6):
        run = performance.acceleration_run(params, soc_launch, speed_final_kmh=101.0)
        row[f"t_0_100_soc{int(100 * soc_launch)}_s"] = run.summary["t_0_100_s"]
    return row


def _vehicle_rows(cycles: dict, quick: bool) -> list:
    """The comparison vehicles on the same cycles, as ``compare-vehicles`` runs them
    (conventional: optimal gear; the HEVs: DP with ECMS's SOC correction)."""
    from psfhv_opt.params import default_params
    from psfhv_opt.vehicles import make_vehicle
    from psfhv_opt.vehicles.acceleration import acceleration_run
    from psfhv_opt.vehicles.compare import LABELS, VEHICLE_ORDER
    from psfhv_opt.vehicles.control import run

    rows = []
    for name in VEHICLE_ORDER[:3]:
        car = make_vehicle(name, default_params())
        row = {"vehicle": LABELS[name]}
        for cycle_name, cycle in cycles.items():
            if car.battery is None:
                summary = run(car, cycle, "optimal-gear").summary
            else:
                ecms = run(car, cycle, "ecms").summary
                summary = run(
                    car,
                    cycle,
                    "dp",
                    soc_grid=81 if quick else 201,
                    soc_correction_factor=ecms["diagnostics"]["equivalence_factor"],
                ).summary
            row[f"{cycle_name}_km_per_l"] = summary["fuel_economy_km_per_l"]
            row[f"{cycle_name}_l_per_100km"] = 100.0 / summary["fuel_economy_km_per_l"]
            row[f"{cycle_name}_status"] = summary["status"]
        accel = acceleration_run(car, dt_s=0.1 if quick else 0.05)
        row["t_0_100_soc50_s"] = row["t_0_100_soc60_s"] = accel["t_0_100_s"]
        rows.append(row)
    return rows


def _loss_shares(label: str, runs: dict, names) -> list:
    """CVT, spin, PGS and engine losses as shares of the fuel energy, and the CVT loss per
    unit of road work, from the NLP on DP's schedule on each of ``names``."""
    rows = []
    for name in names:
        result = runs[name][1]
        e = result.summary["energy_mj"]
        road = e["rolling"] + e["aero"] + e["grade"]
        rows.append(
            {
                "design": label,
                "cycle": name,
                "fuel_mj": e["fuel"],
                "cvt_loss_share": e["cvt_loss"] / e["fuel"],
                "spin_loss_share": e["spin_loss"] / e["fuel"],
                "pgs_loss_share": e["pgs_loss"] / e["fuel"],
                "engine_loss_share": e["engine_loss"] / e["fuel"],
                "cvt_loss_per_road_work": e["cvt_loss"] / road,
                "status": result.summary["status"],
            }
        )
    return rows


def _cache_key(config, name: str, theta=None) -> str:
    """A cache file's stem: the piece's name and a digest of the config (and design)."""
    text = config_fingerprint(config) + repr(None if theta is None else np.asarray(theta).tolist())
    return f"{start_slug(name)}_{hashlib.sha256(text.encode()).hexdigest()[:12]}"


def _cached(out: Path, key: str, compute):
    """``compute()`` once: its value is pickled to ``out/cache/<key>.pkl`` (our own file)
    and read back by any later run."""
    path = out / "cache" / f"{key}.pkl"
    if path.is_file():
        with path.open("rb") as handle:
            return pickle.load(handle)
    value = compute()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    with tmp.open("wb") as handle:
        pickle.dump(value, handle, protocol=pickle.HIGHEST_PROTOCOL)
    tmp.replace(path)
    return value


def _sensitivity_parts(config, params, terms, runs_at: dict, fd_nlp_terms, fd_dp_terms) -> dict:
    """The envelope sensitivities at ``params`` on the verification grid's schedules, with
    NLP finite differences on ``fd_nlp_terms`` and DP's on ``fd_dp_terms``."""
    soc = config.soc_initial
    schedules = {t.name: runs_at[t.name][0] for t in terms}
    sens = sensitivities(params, terms, soc, schedules=schedules)
    empty = pd.DataFrame()
    return {
        "table": sens["table"],
        "fd_nlp": fd_check_nlp(sens, fd_nlp_terms, soc) if fd_nlp_terms else empty,
        "fd_dp": fd_check_dp(sens, fd_dp_terms, soc, dp_options=config.dp)
        if fd_dp_terms
        else empty,
    }


def _gain(fuels: dict, other: str, method: str) -> float | None:
    """The co-designed design's combined fuel below ``other``'s [%] by ``method`` ("dp" or
    "nlp"); None for the NLP where it did not converge on every cycle of either design."""
    if method == "nlp" and not (fuels["co-designed"]["ok"] and fuels[other]["ok"]):
        return None
    key = f"{method}_combined_l_per_100km"
    return 100.0 * (1.0 - fuels["co-designed"][key] / fuels[other][key])


def _baseline(config, out: Path, quick: bool, cycles: dict, sweep_best: PSFHV) -> dict:
    """Everything that does not depend on the co-design's result: DP and the NLP at the
    paper's design and the sweep's best, the comparison vehicles, and the sensitivities at
    the paper's design with their finite-difference checks (``--baseline-only`` runs just
    this, beside the co-design)."""
    terms = cycle_terms(config)
    fd_terms = terms[:1] if quick else terms
    runs_at = {
        label: _cached(out, _cache_key(config, label), lambda p=params: evaluate(config, p, cycles))
        for label, params in (("paper", config.base), ("sweep best", sweep_best))
    }
    vehicles = _cached(out, _cache_key(config, "vehicles"), lambda: _vehicle_rows(cycles, quick))
    sensitivity = _cached(
        out,
        _cache_key(config, "sensitivity paper"),
        lambda: _sensitivity_parts(
            config, config.base, terms, runs_at["paper"], fd_terms, fd_terms
        ),
    )
    return {"runs_at": runs_at, "vehicles": vehicles, "sensitivity": sensitivity}


def run_and_write_starts(config, out: Path, progress: bool, names=None):
    """(runs, best run, starts table) of the co-design from the starts of ``config`` (or
    those ``names``d); every round is checkpointed under ``out/starts``, so a rerun after an
    interruption resumes; writes ``starts.csv``, ``rounds.csv`` and ``convergence.png``."""
    runs, _ = codesign.run_starts(
        config,
        names,
        progress=progress,
        checkpoint_dir=out / "starts",
        on_run=lambda r: report.write_run(config, r, out / "starts", stem=start_slug(r.start)),
    )
    starts = report.starts_table(config, runs)
    starts.to_csv(out / "starts.csv", index=False)
    pd.concat([report.rounds_table(config, r) for r in runs]).to_csv(
        out / "rounds.csv", index=False
    )
    report.plot_convergence(config, runs, out / "convergence.png")
    return runs, codesign.best_run(runs), starts


def run(
    quick: bool = False,
    config_path: Path | None = None,
    out: Path | None = None,
    progress: bool = True,
    baseline_only: bool = False,
    fd_optimum: bool = False,
    starts=None,
) -> dict:
    started = time.perf_counter()
    config_path = config_path or HERE / ("codesign_quick.toml" if quick else "codesign.toml")
    out = Path(out or "results/codesign")
    out.mkdir(parents=True, exist_ok=True)
    config = codesign.load_config(config_path)
    terms = cycle_terms(config)

    # --- multi-start co-design (each start's rounds written as soon as it ends) -------------
    if baseline_only:
        sweep_best = config.space.params(
            [SWEEP_BEST.get(f, v) for f, v in zip(config.space.fields, config.space.reference)]
        )
        _baseline(config, out, quick, _comparison_cycles(terms, quick), sweep_best)
        return {}
    runs, best, starts = run_and_write_starts(config, out, progress, starts)
    ok = [r for r in runs if r.status == "ok"]
    spread = (
        (max(r.combined_l_per_100km for r in ok) - min(r.combined_l_per_100km for r in ok))
        / best.combined_l_per_100km
        if ok
        else np.nan
    )
    distance = (
        max(float(np.max(np.abs(r.theta - best.theta) / config.space.reference)) for r in ok)
        if ok
        else np.nan
    )

    # --- the optimum, the paper's design and the sweep's best on the same footing ----------
    # DP on the verification grid and the NLP on its schedule, on the objective's cycles and
    # WLTC; the performance analyses of `psfhv-opt performance`. Each piece is cached under
    # cache/ as it ends, so that a rerun after an interruption repeats none of them.
    sweep_best = config.space.params(
        [SWEEP_BEST.get(f, v) for f, v in zip(config.space.fields, config.space.reference)]
    )
    designs = {
        "co-designed": config.space.params(best.theta),
        "paper": config.base,
        "sweep best": sweep_best,
    }
    cycles = _comparison_cycles(terms, quick)
    baseline_parts = _baseline(config, out, quick, cycles, sweep_best)
    key = _cache_key(config, "co-designed", best.theta)
    runs_at = {
        "co-designed": _cached(out, key, lambda: evaluate(config, designs["co-designed"], cycles)),
        **baseline_parts["runs_at"],
    }
    base_launch = performance_check(config, config.base, None)["t_0_100_s"]
    verification = codesign.verify_design(
        config, best.theta, terms, base_launch, results=runs_at["co-designed"]
    )
    fuels = {
        label: fuel_check(config, designs[label], terms, results=runs_at[label])
        for label in designs
    }
    comparison = pd.DataFrame(
        [_psfhv_row(f"PS-FHV {label}", designs[label], runs_at[label]) for label in designs]
        + baseline_parts["vehicles"]
    )
    comparison.to_csv(out / "comparison.csv", index=False)
    losses = pd.DataFrame(
        [
            row
            for label in ("paper", "co-designed")
            for row in _loss_shares(label, runs_at[label], [t.name for t in terms])
        ]
    )
    losses.to_csv(out / "losses.csv", index=False)

    # --- sensitivities (on the verification grid's schedules) and their checks ---------------
    # At the paper's design: NLP and DP finite differences on every cycle (quick: the first);
    # at the optimum the envelope derivatives (and NLP differences with --fd-optimum).
    fd_terms = terms[:1] if quick else terms
    optimum = _cached(
        out,
        _cache_key(config, "sensitivity co-designed", best.theta),
        lambda: _sensitivity_parts(
            config,
            designs["co-designed"],
            terms,
            runs_at["co-designed"],
            fd_terms if fd_optimum else [],
            [],
        ),
    )
    paper = baseline_parts["sensitivity"]
    sens_table = pd.concat(
        [paper["table"].assign(design="paper"), optimum["table"].assign(design="co-designed")]
    )
    sens_table.to_csv(out / "sensitivity.csv", index=False)
    fd_nlp = pd.concat(
        [paper["fd_nlp"].assign(design="paper")]
        + ([optimum["fd_nlp"].assign(design="co-designed")] if len(optimum["fd_nlp"]) else [])
    )
    fd_dp = paper["fd_dp"].assign(design="paper")
    fd_nlp.to_csv(out / "fd_nlp.csv", index=False)
    fd_dp.to_csv(out / "fd_dp.csv", index=False)
    report.plot_tornado(
        sens_table[sens_table["design"] == "paper"],
        out / "tornado.png",
        title="Fuel elasticities at the paper's design",
    )
    report.plot_tornado(
        sens_table[sens_table["design"] == "co-designed"],
        out / "tornado_optimum.png",
        title="Fuel elasticities at the optimum",
    )

    strong = fd_nlp[fd_nlp["elasticity"].abs() > 0.01]
    summary = report.write_run(
        config,
        best,
        out,
        verification,
        extra={
            "starts": starts.to_dict(orient="records"),
            "multistart_fuel_spread_rel": spread,
            "multistart_design_distance_max": distance,
            "fuel_at": fuels,
            # The gain by DP on the verification grid (every design on the same footing), and
            # by the NLP on DP's schedule where that converged at both designs (else None).
            "improvement_over_paper_pct": _gain(fuels, "paper", "dp"),
            "improvement_over_sweep_best_pct": _gain(fuels, "sweep best", "dp"),
            "improvement_over_paper_nlp_pct": _gain(fuels, "paper", "nlp"),
            "improvement_over_sweep_best_nlp_pct": _gain(fuels, "sweep best", "nlp"),
            "fd_nlp_max_relative_error": float(strong["relative_error"].max())
            if len(strong)
            else None,
            "fd_dp_sign_agreement": float(fd_dp["sign_agrees"].mean()),
            "comparison_cycles": list(cycles),
            "losses": losses.to_dict(orient="records"),
            "wall_s_study": time.perf_counter() - started,
            "config": str(config_path.name),
        },
    )
    with pd.option_context("display.width", 200, "display.max_columns", 40):
        print(starts.to_string(index=False, float_format=lambda x: f"{x:.4g}"))
        print(comparison.to_string(index=False, float_format=lambda x: f"{x:.4g}"))
    print_keys(
        summary,
        (
            "design",
            "combined_l_per_100km",
            "improvement_over_paper_pct",
            "improvement_over_sweep_best_pct",
            "constraint_margins",
            "fd_nlp_max_relative_error",
            "fd_dp_sign_agreement",
        ),
    )
    return summary


def lean(config_path: Path, out: Path, progress: bool = True) -> dict:
    """The co-design's answer without the comparison vehicles, WLTC and the sensitivities
    (``--lean``; issue 23 item 3): every start (resumed from its checkpoints), the best
    design verified by DP on the ``[verify]`` grid and the NLP on its schedule (reused from
    ``codesign_summary.json`` where ``psfhv-opt codesign --out`` wrote it for the same
    design), the paper's design, the sweep's best and every start by DP on the same grid
    (cached), the active constraints named and classed; writes the summary, the design file,
    ``starts.csv``, ``rounds.csv`` and ``convergence.png``."""
    from psfhv_opt.strategies import run_strategy

    started = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    config = codesign.load_config(config_path)
    terms = cycle_terms(config)
    runs, best, starts = run_and_write_starts(config, out, progress)
    previous = out / "codesign_summary.json"
    verification = None
    if previous.is_file():
        old = json.loads(previous.read_text())
        if old.get("design") == config.space.as_dict(best.theta) and "verification" in old:
            verification = old["verification"]
    if verification is None:
        base_launch = performance_check(config, config.base, None)["t_0_100_s"]
        verification = _cached(
            out,
            _cache_key(config, "verification", best.theta),
            lambda: codesign.verify_design(config, best.theta, terms, base_launch),
        )
    sweep_best = config.space.params(
        [SWEEP_BEST.get(f, v) for f, v in zip(config.space.fields, config.space.reference)]
    )
    fuel_at = {"co-designed": dict(verification["fuel"]["cycles"])}
    fuel_at["co-designed"]["dp_combined_l_per_100km"] = verification["fuel"][
        "dp_combined_l_per_100km"
    ]
    # the starts too, so that the gain over each is stated on the same grid
    starts_at = [(f"start {name}", params) for name, params in config.start_params()]
    for label, params in [("paper", config.base), ("sweep best", sweep_best)] + starts_at:
        row, combined = {}, 0.0
        for term in terms:
            dp = _cached(
                out,
                _cache_key(config, f"dp {label} {term.name}"),
                lambda t=term, p=params: (
                    run_strategy("dp", p, t.cycle, config.soc_initial, **config.verify_dp).summary
                ),
            )
            row[term.name] = {
                "dp_fuel_l_per_100km": dp["fuel_l_per_100km"],
                "dp_status": dp["status"],
            }
            combined += term.weight * dp["fuel_l_per_100km"]
        row["dp_combined_l_per_100km"] = combined
        fuel_at[label] = row
    gain = {
        other: 100.0
        * (
            1.0
            - fuel_at["co-designed"]["dp_combined_l_per_100km"]
            / fuel_at[other]["dp_combined_l_per_100km"]
        )
        for other in ["paper", "sweep best"] + [label for label, _ in starts_at]
    }
    active = report.active_constraints(config, best.theta, verification)
    summary = report.write_run(
        config,
        best,
        out,
        verification,
        extra={
            "starts": starts.to_dict(orient="records"),
            "fuel_at": fuel_at,
            "improvement_over_paper_pct": gain["paper"],
            "improvement_over_sweep_best_pct": gain["sweep best"],
            "improvement_over_start_pct": {
                label[len("start ") :]: gain[label] for label, _ in starts_at
            },
            "active": [r["constraint"] + f" ({r['class']})" for r in active if r["active"]],
            "verify_dp": config.verify_dp,
            "wall_s_study": time.perf_counter() - started,
            "config": str(Path(config_path).name),
        },
    )
    print_keys(
        summary,
        (
            "design",
            "combined_l_per_100km",
            "improvement_over_paper_pct",
            "improvement_over_sweep_best_pct",
            "active",
        ),
    )
    return summary


#: 0-100 km/h floors [s] of the epsilon-constraint front (the launch OCP's time at SOC 0.5,
#: 8 intervals per second, as the co-design's row; the paper's design takes 8.60 s, the
#: rotor optimum 6.64 s, the tyre limit about 5.2 s); None: the floor of the config. Run in
#: this order, each point from the end design of the nearest looser floor run before it
#: (:func:`_pareto_start`): the first four were the first front, the next four fill it in
#: from their neighbours, the last two go below it (5.75 s: docs/codesign.md).
PARETO_FLOORS_S = (None, 6.5, 6.35, 6.2, 6.6, 6.42, 6.27, 6.12, 6.05, 5.9)
#: Flywheel inertias [kg m^2] of the energy-capacity front, each held by bounds 0.1 % wide.
ENERGY_INERTIAS = (0.02, 0.035, 0.08, 0.12)
INERTIA = "flywheel.inertia_kg_m2"
#: DP of each front point on the full cycles: the sweep's grid (1001 nodes spaced in
#: flywheel speed, +0.48 % / +0.03 % against 4801 nodes on UDDS / HWFET at the paper's
#: design, assumption D1), half the cost of the default 2001.
PARETO_VERIFY_DP = {"soc_grid": 1001, "ratio_grid": 101}
#: Further one-round runs of a front point whose feasibility phase has not yet met its
#: floor (each from the previous run's last design; each got about 0.04 s faster near
#: 6.1 s). A round that gets no faster ends the point, so this only bounds the cost.
PARETO_RETRIES = 8


def _point_config(config, label: str, theta, launch_s=None, inertia=None):
    """``config`` with one start at ``theta``, the 0-100 floor ``launch_s`` [s] (None: the
    config's) and the flywheel inertia held near ``inertia`` [kg m^2] (None: free)."""
    import dataclasses

    from psfhv_opt.codesign.space import DesignSpace

    theta = np.asarray(theta, dtype=float).copy()
    space = config.space
    lower, upper = space.lower.copy(), space.upper.copy()
    if inertia is not None:
        i = space.fields.index(INERTIA)
        lower[i], upper[i] = inertia * (1.0 - 5e-4), inertia * (1.0 + 5e-4)
        theta[i] = inertia
    theta = np.clip(theta, lower, upper)
    constraints = config.constraints
    if launch_s is not None:
        constraints = dataclasses.replace(constraints, launch_0_100=float(launch_s))
    return dataclasses.replace(
        config,
        space=DesignSpace(space.base, space.fields, lower, upper),
        constraints=constraints,
        starts=((label, dict(zip(space.fields, theta.tolist()))),),
    )


def _dp_full(full_config, out: Path, theta) -> dict:
    """DP on the full cycles of ``full_config`` at design ``theta`` on the sweep's grid
    (:data:`PARETO_VERIFY_DP`, cached): per-cycle fuel [L/100 km] and status, combined."""
    from psfhv_opt.strategies import run_strategy

    params = full_config.space.params(theta)
    row, combined = {}, 0.0
    for term in cycle_terms(full_config):
        dp = _cached(
            out,
            _cache_key(full_config, f"dp1001 {term.name}", theta),
            lambda t=term: (
                run_strategy(
                    "dp", params, t.cycle, full_config.soc_initial, **PARETO_VERIFY_DP
                ).summary
            ),
        )
        row[f"dp_{term.name}_l_per_100km"] = dp["fuel_l_per_100km"]
        row[f"dp_{term.name}_status"] = dp["status"]
        combined += term.weight * dp["fuel_l_per_100km"]
    row["dp_combined_l_per_100km"] = combined
    return row


def _point_row(
    config, full_config, out: Path, front: str, label: str, run, value, theta=None
) -> dict:
    """One front point: the design (``theta``, default the run's), its launch (OCP and
    rule-based), its flywheel and, where the run ended ok, the fuel by DP on the full
    cycles on the verification grid (cached)."""
    from psfhv_opt import performance
    from psfhv_opt.codesign.launch import launch_time
    from psfhv_opt.codesign.outer import launch_spec

    theta = run.theta if theta is None else theta
    params = config.space.params(theta)
    row = {"front": front, "point": label, "floor": value, "status": run.status}
    row["stop"], row["rounds"] = run.stop_reason, len(run.rounds)
    row.update(config.space.as_dict(theta))
    row["energy_max_kj"] = params.flywheel.energy_max_j / 1e3
    row["flywheel_speed_max_rpm"] = params.flywheel.speed_max_rpm
    row["vehicle_mass_kg"] = params.vehicle.mass_kg
    row["t_0_100_ocp_s"] = launch_time(params, launch_spec(config), ())["t_s"]
    accel = performance.acceleration_run(
        params, config.constraints.launch_soc, speed_final_kmh=101.0
    )
    row["t_0_100_rule_s"] = accel.summary["t_0_100_s"]
    row["nlp_short_combined_l_per_100km"] = run.combined_l_per_100km
    if run.status != "ok":  # no design that meets the floor: nothing to verify
        return row
    row.update(_dp_full(full_config, out, theta))
    return row


def pareto(config_path: Path, full_config_path: Path, out: Path, progress: bool = True):
    """The two fronts (issue 23 item 4): combined fuel against the 0-100 km/h time (an
    epsilon-constraint over the floor, each point chained from the previous one's end) and
    against the flywheel's energy capacity (the inertia held at each of
    :data:`ENERGY_INERTIAS`). Every point is checkpointed under ``out/pareto/`` and its DP
    verification cached, so a rerun resumes; writes ``pareto.csv`` and ``pareto.png``."""
    from psfhv_opt.codesign.outer import launch_reference

    config = codesign.load_config(config_path)
    full = codesign.load_config(full_config_path)
    folder = out / "pareto"
    theta0 = config.space.values(config.start_params()[0][1])
    free_floor_s = launch_reference(config)["t_s"]
    rows, ends = [], {}  # ends: floor [s] -> end design of each launch point that ended ok
    jobs = [("launch", f"floor {t:g} s" if t else "floor paper", t, None) for t in PARETO_FLOORS_S]
    jobs += [("energy", f"inertia {i:g}", None, i) for i in ENERGY_INERTIAS]
    for front, label, launch_s, inertia in jobs:
        floor_s = free_floor_s if launch_s is None else launch_s
        start = report.nearest_looser_start(ends, floor_s, theta0) if front == "launch" else theta0
        fastest = (np.inf, start, "")  # the fastest launch [s] any round reached, design
        for attempt in range(1 + PARETO_RETRIES):
            # a start still slower than the floor after its round (the feasibility phase
            # made progress) goes on from that round's design
            name = label if attempt == 0 else f"{label} (again {attempt})"
            point = _point_config(config, name, start, launch_s, inertia)
            try:
                runs, _ = codesign.run_starts(point, progress=progress, checkpoint_dir=folder)
            except ValueError as exc:  # a start outside the narrowed bounds or the screen
                runs, error = None, str(exc)
                break
            run = runs[0]
            for r in run.rounds:
                if r.status == "ok" and r.launch_s is not None and r.launch_s < fastest[0]:
                    fastest = (r.launch_s, r.theta, r.message)
            last = run.rounds[-1] if run.rounds else None
            if run.status == "ok" or last is None or last.status != "ok":
                break
            start = last.theta
        if runs is None:
            rows.append({"front": front, "point": label, "status": "error", "stop": error})
            continue
        # a point that did not meet its floor shows the fastest design its rounds reached
        theta_row = None if run.status == "ok" or not np.isfinite(fastest[0]) else fastest[1]
        row = _point_row(point, full, out, front, label, run, launch_s or inertia, theta_row)
        row["runs"] = attempt + 1
        row["last_message"] = last.message if last is not None else ""
        rows.append(row)
        print(f"{front} {label}: {row['status']} DP {row.get('dp_combined_l_per_100km')}")
        if front == "launch" and run.status == "ok":
            ends[floor_s] = run.theta
        pd.DataFrame(rows).to_csv(out / "pareto.csv", index=False)
        _plot_pareto(pd.DataFrame(rows), out / "pareto.png")  # a stopped run keeps both
    table = pd.DataFrame(rows)
    table.to_csv(out / "pareto.csv", index=False)
    _plot_pareto(table, out / "pareto.png")
    return table


#: Further runs of a multi-start start that stopped on its round limit, each from the
#: previous run's end (the trust region starts again at the config's).
MULTISTART_CONTINUATIONS = 2
#: The start that is the committed design (results/codesign/codesign_design.toml).
MULTISTART_COMMITTED = "rotor optimum"


def multistart(
    config_path: Path, full_config_path: Path, out: Path, progress: bool = True, names=None
):
    """The spread of the co-design's ends from several starts (issue 23 item 5): every
    start of ``config_path``, continued from its end (up to
    :data:`MULTISTART_CONTINUATIONS` more runs) while it stops on its round limit, every
    round checkpointed under ``out/multistart/`` (a rerun resumes); each end run by DP on
    the full cycles of ``full_config_path`` on the sweep's grid (cached). Writes
    ``multistart/<start>_row.json`` as each start ends and, from those of every start
    that has one, ``multistart.csv`` and ``multistart_summary.json`` (the spread of the
    ends' DP fuel [%] and their largest distance to the best end, per field relative to the
    reference design). ``names``: run only these starts (another process may run the
    others into the same ``out``)."""
    import dataclasses

    from psfhv_opt.codesign.launch import launch_time
    from psfhv_opt.codesign.outer import launch_spec

    config = codesign.load_config(config_path)
    full = codesign.load_config(full_config_path)
    folder = out / "multistart"
    starts = [name for name, _ in config.start_params()]
    for name in names or starts:
        runs, _ = codesign.run_starts(config, [name], progress=progress, checkpoint_dir=folder)
        run, rounds, wall_s, continued = runs[0], len(runs[0].rounds), runs[0].wall_s, 0
        theta_start = run.theta_start
        while (
            run.status == "ok"
            and run.stop_reason == "max_rounds"
            and continued < MULTISTART_CONTINUATIONS
        ):
            continued += 1
            label = f"{name} (continued {continued})"
            again = dataclasses.replace(config, starts=((label, config.space.as_dict(run.theta)),))
            run = codesign.run_starts(again, progress=progress, checkpoint_dir=folder)[0][0]
            rounds, wall_s = rounds + len(run.rounds), wall_s + run.wall_s
        row = {"start": name, "status": run.status, "stop": run.stop_reason}
        row["rounds"], row["runs"], row["wall_s"] = rounds, 1 + continued, wall_s
        row.update({f"{k}_start": v for k, v in config.space.as_dict(theta_start).items()})
        row.update(config.space.as_dict(run.theta))
        row["t_0_100_ocp_s"] = launch_time(config.space.params(run.theta), launch_spec(config), ())[
            "t_s"
        ]
        row["nlp_short_combined_l_per_100km"] = run.combined_l_per_100km
        if run.status == "ok":
            row.update(_dp_full(full, out, run.theta))
        (folder / f"{start_slug(name)}_row.json").write_text(json.dumps(row, indent=1) + "\n")
        print(
            f"{name}: {run.status} after {rounds} rounds, DP {row.get('dp_combined_l_per_100km')}"
        )
    paths = [folder / f"{start_slug(name)}_row.json" for name in starts]
    table = pd.DataFrame([json.loads(path.read_text()) for path in paths if path.is_file()])
    summary = report.multistart_spread(table, config.space.fields, config.space.reference)
    table["distance_to_best"] = summary.pop("distance_to_best")
    table.to_csv(out / "multistart.csv", index=False)
    summary["config"] = Path(config_path).name
    summary["verify_dp"] = PARETO_VERIFY_DP
    # the committed design on the same DP grid, for the ends to be set against
    committed = dict(config.start_params()).get(MULTISTART_COMMITTED)
    if committed is not None:
        dp = _dp_full(full, out, config.space.values(committed))
        summary["committed_dp_combined_l_per_100km"] = dp["dp_combined_l_per_100km"]
    (out / "multistart_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    return table


def _plot_pareto(table: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, front, x, xlabel in (
        (axes[0], "launch", "t_0_100_ocp_s", "0-100 km/h at SOC 0.5, launch OCP [s]"),
        (axes[1], "energy", "energy_max_kj", "flywheel energy capacity E_max [kJ]"),
    ):
        part = table[(table["front"] == front) & (table["status"] == "ok")]
        if front == "energy":  # the free point of the launch front is on both
            free = table[(table["front"] == "launch") & table["floor"].isna()]
            part = pd.concat([part, free]).sort_values(x)
        else:
            part = part.sort_values(x)
        ax.plot(part[x], part["dp_combined_l_per_100km"], "o-", label="epsilon-constraint")
        if front == "launch":  # the energy front's points in the same plane
            held = table[(table["front"] == "energy") & (table["status"] == "ok")]
            ax.plot(held[x], held["dp_combined_l_per_100km"], "x", label="I_fw held")
            ax.legend(loc="upper right")
        failed = table[(table["front"] == front) & (table["status"] == "failed")]
        if front == "launch" and len(failed):  # the fastest design a failed floor reached
            fastest_s = failed[x].min()
            ax.axvline(fastest_s, color="grey", ls=":", label=f"fastest reached {fastest_s:.2f} s")
            ax.legend(loc="upper right")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("EPA combined by DP [L/100 km]")
        ax.grid(True, alpha=0.3)
    axes[0].set_title("fuel against acceleration")
    axes[1].set_title("fuel against storage size (rotor rule)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short cycles, coarse grids (tests)")
    parser.add_argument("--config", type=Path, help="co-design config (default by mode)")
    parser.add_argument("--out", type=Path, default=Path("results/codesign"))
    parser.add_argument(
        "--baseline-only",
        action="store_true",
        help="only the parts that do not need the optimum (paper's design, "
        "sweep's best, vehicles, sensitivities at the paper's design); "
        "a later full run reads them from the cache",
    )
    parser.add_argument(
        "--start",
        action="append",
        metavar="NAME",
        help="run only this start of the config (repeatable; default all)",
    )
    parser.add_argument(
        "--fd-optimum",
        action="store_true",
        help="also check the sensitivities at the optimum by NLP differences",
    )
    parser.add_argument(
        "--pareto",
        action="store_true",
        help="the Pareto fronts of studies/codesign_rotor_pareto.toml (fuel against "
        "0-100 km/h time and against flywheel energy capacity), to OUT/pareto.csv",
    )
    parser.add_argument(
        "--lean",
        action="store_true",
        help="the starts, the best design's verification and the paper's design and "
        "sweep's best by DP only (no vehicles, WLTC or sensitivities)",
    )
    parser.add_argument(
        "--multistart",
        action="store_true",
        help="the spread of the ends from the starts of studies/codesign_rotor_multistart.toml"
        " (the paper's design, the sweep's top designs), to OUT/multistart.csv",
    )
    args = parser.parse_args(argv)
    if args.multistart:
        multistart(
            args.config or HERE / "codesign_rotor_multistart.toml",
            HERE / "codesign_rotor.toml",
            args.out,
            progress=False,
            names=args.start,
        )
        return 0
    if args.lean:
        lean(args.config or HERE / "codesign_rotor.toml", args.out, progress=False)
        return 0
    if args.pareto:
        pareto(
            args.config or HERE / "codesign_rotor_pareto.toml",
            HERE / "codesign_rotor.toml",
            args.out,
        )
        return 0
    run(
        quick=args.quick,
        config_path=args.config,
        out=args.out,
        progress=not args.quick,
        baseline_only=args.baseline_only,
        fd_optimum=args.fd_optimum,
        starts=args.start,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
