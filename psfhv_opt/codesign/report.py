"""Outputs of the co-design: the JSON summary, the design file, the multi-start table,
the tornado figure of the elasticities and the convergence against rounds."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from psfhv_opt.design_file import write_design
from psfhv_opt.codesign.config import CodesignConfig
from psfhv_opt.codesign.outer import CodesignRun

__all__ = [
    "run_summary",
    "rounds_table",
    "starts_table",
    "write_run",
    "plot_tornado",
    "plot_convergence",
    "json_safe",
    "active_constraints",
    "nearest_looser_start",
    "multistart_spread",
]


def json_safe(value):
    """Plain JSON types: numpy scalars and arrays to Python, non-finite floats to None."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return [json_safe(v) for v in value.tolist()]
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def rounds_table(config: CodesignConfig, run: CodesignRun) -> pd.DataFrame:
    """One row per round: start design, DP fuel there, the NLP's design and fuel."""
    rows = []
    for r in run.rounds:
        row = {
            "start": run.start,
            "round": r.index,
            "trust_region": r.trust_region,
            "dp_combined_l_per_100km": r.dp_combined_l_per_100km,
            "nlp_combined_l_per_100km": r.nlp_combined_l_per_100km,
            "status": r.status,
            "ipopt_status": r.ipopt_status,
            "iterations": r.iterations,
            "accepted": r.accepted,
            "dp_s": r.dp_s,
            "nlp_s": r.nlp_s,
            "launch_0_100_s": r.launch_s,
            "message": r.message,
        }
        for name, value in zip(config.space.fields, r.theta_start):
            row[f"{name}_start"] = value
        for name, value in zip(config.space.fields, r.theta):
            row[name] = value
        for name, value in r.dp_fuel_l_per_100km.items():
            row[f"dp_{name}_l_per_100km"] = value
        for name, value in r.nlp_fuel_l_per_100km.items():
            row[f"nlp_{name}_l_per_100km"] = value
        for name, value in r.schedule_changes.items():
            row[f"schedule_changes_{name}"] = value
        rows.append(row)
    return pd.DataFrame(rows)


def run_summary(config: CodesignConfig, run: CodesignRun, verification: dict | None = None) -> dict:
    """The JSON summary of one co-design run: design, fuel per cycle, constraint margins,
    rounds, iterations and wall time."""
    out = {
        "name": config.name,
        "start": run.start,
        "status": run.status,
        "stop_reason": run.stop_reason,
        "design": config.space.as_dict(run.theta),
        "design_start": config.space.as_dict(run.theta_start),
        "bounds": {
            name: [float(lo), float(hi)]
            for name, lo, hi in zip(config.space.fields, config.space.lower, config.space.upper)
        },
        "at_bound": {
            name: (
                "lower"
                if math.isclose(v, lo, rel_tol=1e-5)
                else "upper"
                if math.isclose(v, hi, rel_tol=1e-5)
                else None
            )
            for name, v, lo, hi in zip(
                config.space.fields, run.theta, config.space.lower, config.space.upper
            )
        },
        "objective": {c.label: c.weight for c in config.cycles},
        "combined_l_per_100km": run.combined_l_per_100km,
        "fuel_l_per_100km": run.fuel_l_per_100km,
        "fuel_g": {name: r.summary["fuel_g"] for name, r in run.results.items()},
        "rounds": len(run.rounds),
        "iterations": run.iterations,
        "wall_s": run.wall_s,
        "launch_reference_ocp_s": run.launch_reference_s,
        "round_table": rounds_table(config, run).to_dict(orient="records"),
    }
    if verification is not None:
        out["verification"] = verification
        out["constraint_margins"] = verification["performance"]["margins"]
        out["active_constraints"] = active_constraints(config, run.theta, verification)
    return json_safe(out)


#: Relative distance [-] to a bound (of the bound's value) or absolute margin (in the
#: floor's unit) within which a constraint is reported active at an optimum: the outer
#: loop stops on a 0.1 % fuel gain, so a design 0.002 from a bound sits on it.
ACTIVE_RTOL = 1e-3


def active_constraints(config: CodesignConfig, theta, verification: dict) -> list:
    """Every design bound and design constraint at ``theta``, with its margin, whether it is
    active (within :data:`ACTIVE_RTOL`) and its class: a field's bound is ``physical``
    where it is the rule's of :func:`psfhv_opt.codesign.limits.physical_bounds` (to 0.01,
    the rounding of the studies' files) and ``box`` otherwise; the lever screen (the CVT's
    ratio range) and the performance floor are physical."""
    from psfhv_opt.codesign.limits import BOX, PHYSICAL, physical_bounds

    rules = physical_bounds(fields=config.space.fields)
    rows = []
    for name, value, lo, hi in zip(
        config.space.fields, theta, config.space.lower, config.space.upper
    ):
        for side, bound in (("lower", lo), ("upper", hi)):
            rule = rules.get(name)
            physical = rule is not None and abs(bound - rule[0 if side == "lower" else 1]) <= 0.01
            margin = (value - bound) if side == "lower" else (bound - value)
            rows.append(
                {
                    "constraint": f"{name} {side} bound",
                    "value": float(value),
                    "bound": float(bound),
                    "margin": float(margin),
                    "active": bool(margin <= ACTIVE_RTOL * abs(bound)),
                    "class": PHYSICAL if physical else BOX,
                    "what": "tooth counts / gear mesh / rotor rule (limits.py)"
                    if physical
                    else "the config's box",
                }
            )
    perf = verification["performance"]
    floors = {
        "lever_n_en_above_n_min": (perf["margin_n_en_above_n_min"], "CVT lowest ratio n_min"),
        "lever_n_fn_below_n_max": (perf["margin_n_fn_below_n_max"], "CVT highest ratio n_max"),
    }
    for key, what in (
        ("top_speed_kmh", "top speed floor [km/h]"),
        ("gradeability_pct", "gradeability floor [%], min(powertrain, adhesion)"),
        ("t_0_100_s", "0-100 km/h no slower than the reference [s]"),
    ):
        if key in perf["margins"]:
            floors[key] = (perf["margins"][key], what)
    for key, (margin, what) in floors.items():
        rows.append(
            {
                "constraint": key,
                "margin": float(margin),
                "active": bool(margin <= ACTIVE_RTOL),
                "class": PHYSICAL,
                "what": what,
            }
        )
    return rows


def write_run(
    config: CodesignConfig,
    run: CodesignRun,
    out_dir,
    verification: dict | None = None,
    stem: str = "codesign",
    extra: dict | None = None,
) -> dict:
    """Write ``<stem>_design.toml`` (readable by ``--design``) and ``<stem>_summary.json``
    (the :func:`run_summary`, with ``extra`` entries); returns the summary."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = run_summary(config, run, verification)
    summary.update(json_safe(extra or {}))
    if run.status == "ok":
        write_design(config.space.params(run.theta), out / f"{stem}_design.toml")
    (out / f"{stem}_summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False))
    return summary


def starts_table(config: CodesignConfig, runs) -> pd.DataFrame:
    """The multi-start table: one row per start with its start and final design."""
    rows = []
    for run in runs:
        row = {
            "start": run.start,
            "status": run.status,
            "stop_reason": run.stop_reason,
            "combined_l_per_100km": run.combined_l_per_100km,
            "rounds": len(run.rounds),
            "iterations": run.iterations,
            "wall_s": run.wall_s,
        }
        row.update({f"{k}_start": v for k, v in zip(config.space.fields, run.theta_start)})
        row.update(dict(zip(config.space.fields, run.theta)))
        row.update({f"{k}_l_per_100km": v for k, v in run.fuel_l_per_100km.items()})
        rows.append(row)
    return pd.DataFrame(rows)


def plot_tornado(table: pd.DataFrame, path, title: str = "Fuel elasticities") -> Path:
    """Horizontal bars of the elasticities (combined if present), per-cycle markers."""
    import matplotlib.pyplot as plt

    cycles = list(dict.fromkeys(table["cycle"]))
    main = "combined" if "combined" in cycles else cycles[0]
    bars = table[table["cycle"] == main].copy()
    bars["size"] = bars["elasticity"].abs()
    bars = bars.sort_values("size")
    fig, ax = plt.subplots(figsize=(7, 0.5 * len(bars) + 1.5))
    y = np.arange(len(bars))
    colors = ["C3" if v > 0 else "C0" for v in bars["elasticity"]]
    ax.barh(y, bars["elasticity"], color=colors, alpha=0.8, label=main)
    for j, name in enumerate(c for c in cycles if c != main):
        sub = table[table["cycle"] == name].set_index("parameter").loc[bars["parameter"]]
        ax.plot(sub["elasticity"], y, marker="os^v"[j % 4], linestyle="none", color="k", label=name)
    ax.set_yticks(y, bars["parameter"])
    ax.axvline(0.0, color="k", linewidth=0.8)
    ax.set_xlabel("elasticity (theta/F) dF/dtheta [-] (red: more fuel when it grows)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(True, axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_convergence(config: CodesignConfig, runs, path) -> Path:
    """Combined fuel (DP at the round's start design, NLP at its end design) and the
    design against rounds, one line per start."""
    import matplotlib.pyplot as plt

    fig, (ax_fuel, ax_design) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for i, run in enumerate(runs):
        table = rounds_table(config, run)
        if table.empty:
            continue
        ax_fuel.plot(
            table["round"],
            table["nlp_combined_l_per_100km"],
            "o-",
            color=f"C{i}",
            label=f"{run.start}: NLP",
        )
        ax_fuel.plot(
            table["round"],
            table["dp_combined_l_per_100km"],
            "x--",
            color=f"C{i}",
            alpha=0.6,
            label=f"{run.start}: DP at the round's start",
        )
        for j, name in enumerate(config.space.fields):
            ax_design.plot(
                table["round"],
                table[name] / config.space.reference[j],
                "os^v<>"[j % 6] + "-",
                color=f"C{i}",
                alpha=0.7,
                label=name if i == 0 else None,
            )
    ax_fuel.set_ylabel("combined fuel [L/100 km]")
    ax_fuel.grid(True, alpha=0.3)
    ax_design.set_ylabel("design / base design [-]")
    ax_design.set_xlabel("round")
    if runs:
        ax_fuel.legend(fontsize=7)
        ax_design.legend(fontsize=7, ncol=3)
    ax_design.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def nearest_looser_start(ends: dict, floor_s: float, theta0):
    """The start of an epsilon-constraint point at the 0-100 km/h floor ``floor_s`` [s]:
    the end design of the point with the nearest looser floor among ``ends`` (floor [s] ->
    design), else ``theta0`` (the Pareto front of ``studies/codesign.py --pareto``)."""
    looser = [f for f in ends if f > floor_s]
    return ends[min(looser)] if looser else theta0


def multistart_spread(table: pd.DataFrame, fields, reference) -> dict:
    """The spread of the multi-start's ends that ended ok in ``table`` (a row per start,
    the design ``fields``, ``dp_combined_l_per_100km``): the best start, the DP fuel's
    spread (max - min) / min [%], and each end's distance to the best end (the largest
    over the fields of |d theta| / ``reference``, NaN for a start that did not end ok)."""
    ok = table[table["status"] == "ok"]
    if ok.empty:
        raise ValueError("no start of the multi-start ended ok")
    fuel = ok["dp_combined_l_per_100km"]
    best = ok.loc[fuel.idxmin()]
    ends = table[list(fields)].to_numpy(float)
    distance = np.max(np.abs(ends - best[list(fields)].to_numpy(float)) / reference, axis=1)
    distance[(table["status"] != "ok").to_numpy()] = np.nan
    return {
        "best_start": str(best["start"]),
        "best_dp_combined_l_per_100km": float(fuel.min()),
        "dp_spread_pct": float(100.0 * (fuel.max() - fuel.min()) / fuel.min()),
        "nlp_short_spread_pct": float(
            100.0
            * (
                ok["nlp_short_combined_l_per_100km"].max()
                - ok["nlp_short_combined_l_per_100km"].min()
            )
            / ok["nlp_short_combined_l_per_100km"].min()
        ),
        "max_distance_to_best": float(np.nanmax(distance)),
        "starts_ok": int(len(ok)),
        "starts": int(len(table)),
        "distance_to_best": distance,
    }
