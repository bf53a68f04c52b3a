"""Study: the fuel sensitivities against finite differences (issue 23 item 6).

At the paper's design and at a co-design design (``--optimum FILE``; default
``results/codesign/codesign_design.toml`` where it is committed, else
``results/codesign_physical/codesign_design.toml``; labelled by its folder), on UDDS
and HWFET from SOC 0.6 on DP's schedule (DP's default grid):

* the envelope derivative dF/dtheta of the tight held-design NLP
  (:class:`psfhv_opt.codesign.sensitivity.HeldNLP`) against central differences of the
  same NLP at theta +- 1e-3 theta_i, each re-solved tightly with the base's kink sides,
  and the Richardson extrapolation from +- 2e-3 theta_i; pass = every solve at Ipopt's
  success status and agreement within 2 %;
* the combined (EPA: 0.55 UDDS + 0.45 HWFET) envelope's sign against DP's differences at
  theta +- 3 % theta_i (a fresh DP at each design on the sweep's grid, 1001 nodes equally
  spaced in flywheel speed; one-sided into the lever screen where the design sits on its
  edge), tested wherever DP's difference exceeds its grid noise: twice the distance of
  that grid's fuel from the default grid's (2001 nodes) at the base design, over the
  difference's width.

Writes ``results/sensitivity_check/``: ``fd_nlp.csv`` (design x cycle x parameter),
``fd_dp.csv`` (design x cycle x parameter, and the combined rows), ``dp_points.csv`` (every
DP fuel, the resume cache) and ``summary.json``. Resumable: a rerun skips the NLP rows
and DP points written. Run it with one worker, niced:

    nice -n 10 python studies/sensitivity_check.py [--out DIR] [--only-nlp] [--loose]
    python studies/sensitivity_check.py --table          # the docs' table from the CSVs
    python studies/sensitivity_check.py --steps codesign_physical HWFET k1 k2 k_fw \\
        --optimum results/codesign_physical/codesign_design.toml     # the step study
    python studies/sensitivity_check.py --kinks codesign HWFET k1 k2 k3 k_fd k_fw \\
        --kink-steps 1e-3 3e-4 1e-4 3e-5 1e-5 3e-6 1e-6 \\
        --optimum results/codesign/codesign_design.toml    # one-sided differences, corners
"""

from __future__ import annotations

import argparse
import json
import pickle
import time
from pathlib import Path

import numpy as np
import pandas as pd

from psfhv_opt.codesign.config import EPA_COMBINED
from psfhv_opt.codesign.problem import CycleTerm
from psfhv_opt.codesign.space import DESIGN_FIELDS
from psfhv_opt.codesign.sensitivity import (
    fd_check_dp,
    fd_check_nlp,
    kink_verdict,
    sensitivities,
)
from psfhv_opt.cycles import load_cycle
from psfhv_opt.design_file import load_design
from psfhv_opt.params import default_params
from psfhv_opt.strategies import run_strategy
from psfhv_opt.strategies.dp.problem import SWEEP_SOC_GRID

ROOT = Path(__file__).resolve().parent.parent
OPTIMUM_FILES = (
    "results/codesign/codesign_design.toml",
    "results/codesign_physical/codesign_design.toml",
)
SOC_INITIAL = 0.6
NLP_STEP = 1e-3  # relative step of the NLP's central differences
DP_STEP = 0.03  # relative step of DP's differences
KINK_STEPS = (1e-3, 3e-4)  # relative steps of the one-sided differences of --kinks
DP_GRID = {"soc_grid": SWEEP_SOC_GRID}  # DP's differences: the sweep's grid
NOISE_DP: dict = {}  # DP's default grid (2001 nodes), against which DP_GRID's error is read


class DPPoints(dict):
    """DP fuels by (cycle, design, grid options), appended to a CSV as they are computed."""

    def __init__(self, path: Path):
        super().__init__()
        self.path = path
        if path.exists():
            for r in pd.read_csv(path).itertuples():
                key = (r.cycle, json.loads(r.design), json.loads(r.options))
                super().__setitem__(_hashable(key), r.fuel_l_per_100km)

    def __setitem__(self, key, value):
        new = not super().__contains__(_hashable(key))
        super().__setitem__(_hashable(key), value)
        if new:
            row = pd.DataFrame(
                [
                    {
                        "cycle": key[0],
                        "design": json.dumps(list(key[1])),
                        "options": json.dumps([list(o) for o in key[2]]),
                        "fuel_l_per_100km": value,
                    }
                ]
            )
            row.to_csv(self.path, mode="a", header=not self.path.exists(), index=False)

    frozen = False  # only what is written: a missing point reads NaN, no DP runs

    def __contains__(self, key):
        return self.frozen or super().__contains__(_hashable(key))

    def __getitem__(self, key):
        if self.frozen and not super().__contains__(_hashable(key)):
            return float("nan")
        return super().__getitem__(_hashable(key))


def _hashable(key):
    cycle, design, options = key
    return cycle, tuple(float(v) for v in design), tuple(tuple(o) for o in options)


def designs(optimum: str | None = None) -> dict:
    """The two designs checked: label -> (parameter set, source). The co-design design is
    ``optimum`` (a design file) or the first of :data:`OPTIMUM_FILES` that exists; its
    label is its folder's name (``codesign``, ``codesign_physical``)."""
    if optimum is None:
        optimum = next((name for name in OPTIMUM_FILES if (ROOT / name).exists()), None)
        if optimum is None:
            raise FileNotFoundError(f"no co-design optimum among {OPTIMUM_FILES}")
    path = Path(optimum) if Path(optimum).is_absolute() else ROOT / optimum
    return {"paper": (default_params(), "Table 2"), path.parent.name: (load_design(path), optimum)}


def schedule(params, term, cache_dir: Path, design: str):
    """DP's schedule on the default grid (pickled under cache/, reused by a rerun)."""
    path = cache_dir / f"dp_{design}_{term.name}.pkl"
    if path.exists():
        return pickle.loads(path.read_bytes())
    result = run_strategy("dp", params, term.cycle, SOC_INITIAL)
    path.write_bytes(pickle.dumps(result))
    return result


SHORT = {"flywheel.inertia_kg_m2": "I_fw", "k_fd": "k_FD"}


def markdown(out: Path) -> str:
    """The docs' table from the CSVs in ``out``: per design, cycle and parameter the
    envelope, the NLP's difference, their relative error, pass, DP's difference and noise."""
    fd = pd.read_csv(out / "fd_nlp.csv")
    dp = pd.read_csv(out / "fd_dp.csv") if (out / "fd_dp.csv").exists() else None
    lines = [
        "| design | cycle | parameter | envelope | NLP difference | relative error "
        "| Richardson error | Ipopt (+/-) | pass | DP difference | DP noise | sign |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    keys = ["design", "cycle", "parameter"]
    rows = fd.merge(dp, on=keys, how="outer", suffixes=("", "_dp")) if dp is not None else fd
    rows = rows.assign(
        _d=(rows["design"] != "paper").astype(int),
        _c=rows["cycle"].map({"UDDS": 0, "HWFET": 1, "combined": 2}),
        _p=rows["parameter"].map({name: i for i, name in enumerate(DESIGN_FIELDS)}),
    ).sort_values(["_d", "_c", "_p"], kind="stable")
    for r in rows.itertuples():
        nlp = r.cycle != "combined"
        envelope = r.envelope if nlp else r.envelope_dp
        success = nlp and r.ipopt_plus == r.ipopt_minus == "Solve_Succeeded"
        status = f"success, tol {r.tol_plus_minus}" if success else "-"
        sign = "-"
        if dp is not None and np.isfinite(r.dp_finite_difference):
            sign = ("agrees" if r.sign_agrees else "**disagrees**") if r.sign_tested else "in noise"
        kind = " (one-sided)" if dp is not None and r.kind == "one-sided" else ""
        lines.append(
            f"| {r.design} | {r.cycle} | {SHORT.get(r.parameter, r.parameter)} | {envelope:.5g} | "
            + (
                f"{r.finite_difference:.5g} | {r.relative_error:.1e} | "
                f"{r.relative_error_richardson:.1e} | {status} | "
                f"{'yes' if r.passed else '**no**'} | "
                if nlp
                else "| | | | | "
            )
            + (
                f"{r.dp_finite_difference:.4g}{kind} | {r.dp_noise:.2g} | {sign} |"
                if dp is not None
                else "| | |"
            )
        )
    return "\n".join(lines)


def step_study(
    out: Path,
    design: str,
    cycle: str,
    fields,
    optimum=None,
    rel_steps=(2.5e-4, 1e-3, 4e-3),
    name: str | None = None,
    tight_options: dict | None = None,
):
    """One-sided and central differences of the held NLP at several steps, with the
    envelope at each perturbed design: where the value function bends or has a corner
    near the design. Writes ``steps_<design>_<cycle>.csv`` (or ``name``), a row at a time
    (a rerun skips the rows written). ``tight_options``: extra Ipopt options of the
    held solves."""
    from psfhv_opt.codesign.sensitivity import HeldNLP, sensitivity_space

    path = out / (name or f"steps_{design}_{cycle}.csv")
    done = pd.read_csv(path) if path.exists() else None
    params = designs(optimum)[design][0]
    term = next(CycleTerm(n, load_cycle(n), 1.0) for n, _ in EPA_COMBINED if n == cycle)
    space = sensitivity_space(params)
    theta = space.reference
    (out / "cache").mkdir(parents=True, exist_ok=True)
    nlp = HeldNLP(
        space,
        term,
        schedule(params, term, out / "cache", design),
        theta,
        SOC_INITIAL,
        tight_options=tight_options,
    )
    f0, g0 = nlp.objective_l_per_100km, nlp.gradient_l_per_100km
    print(f"base: {nlp.tight['status']} tol {nlp.tight['tol']:.0e}", flush=True)
    for field in fields:
        i = space.fields.index(field)
        for r in rel_steps:
            if (
                done is not None
                and ((done["parameter"] == field) & np.isclose(done["rel_step"], r)).any()
            ):
                continue
            step = np.zeros(space.size)
            step[i] = r * theta[i]
            plus, minus = nlp.solve(theta + step), nlp.solve(theta - step)
            right = (plus["objective_l_per_100km"] - f0) / step[i]
            left = (f0 - minus["objective_l_per_100km"]) / step[i]
            row = {
                "design": design,
                "cycle": cycle,
                "parameter": field,
                "rel_step": r,
                "envelope": g0[i],
                "right_difference": right,
                "left_difference": left,
                "central_difference": 0.5 * (right + left),
                "envelope_plus": plus["gradient_l_per_100km"][i],
                "envelope_minus": minus["gradient_l_per_100km"][i],
                "ipopt_base": nlp.tight["status"],
                "ipopt_plus": plus["status"],
                "ipopt_minus": minus["status"],
                "tol_plus_minus": f"{plus['tol']:.0e}/{minus['tol']:.0e}",
            }
            pd.DataFrame([row]).to_csv(path, mode="a", header=not path.exists(), index=False)
            print(row, flush=True)
    return pd.read_csv(path)


def saved_sensitivities(out: Path, design: str, params) -> dict:
    """What :func:`fd_check_dp` reads of :func:`sensitivities`, from the table written
    (``sensitivity_<design>.csv``): the space and each cycle's envelope and fuel."""
    from types import SimpleNamespace

    from psfhv_opt.codesign.sensitivity import sensitivity_space

    table = pd.read_csv(out / f"sensitivity_{design}.csv")
    space = sensitivity_space(params)
    held = {}
    for cycle, rows in table[table["cycle"] != "combined"].groupby("cycle"):
        rows = rows.set_index("parameter").loc[list(space.fields)]
        held[cycle] = SimpleNamespace(
            gradient_l_per_100km=rows["dfuel_l_per_100km_per_unit"].to_numpy(),
            objective_l_per_100km=float(rows["fuel_l_per_100km"].iloc[0]),
        )
    paths = {t: out / "cache" / f"dp_{design}_{t}.pkl" for t in held}
    schedules = {t: pickle.loads(p.read_bytes()) for t, p in paths.items() if p.exists()}
    return {"space": space, "held": held, "table": table, "schedules": schedules}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "results" / "sensitivity_check"))
    parser.add_argument("--only-nlp", action="store_true", help="skip DP's differences")
    parser.add_argument(
        "--dp-only",
        action="store_true",
        help="only DP's differences, against the sensitivity tables written",
    )
    parser.add_argument(
        "--cached", action="store_true", help="DP's differences from dp_points.csv only"
    )
    parser.add_argument(
        "--table", action="store_true", help="print the docs' table from the CSVs written"
    )
    parser.add_argument(
        "--loose", action="store_true", help="also the cold tol-1e-6 differences (slow)"
    )
    parser.add_argument(
        "--optimum",
        metavar="FILE",
        help="the co-design design file (default: the first of "
        + ", ".join(OPTIMUM_FILES)
        + " that exists)",
    )
    parser.add_argument(
        "--steps",
        nargs="+",
        metavar="X",
        help="LABEL CYCLE PARAMETER...: the step study of those parameters (steps_*.csv)",
    )
    parser.add_argument(
        "--kinks",
        nargs="+",
        metavar="X",
        help="LABEL CYCLE PARAMETER...: one-sided differences at 1e-3 and 3e-4 theta and the "
        "kink verdict (kinks_*.csv)",
    )
    parser.add_argument(
        "--kink-steps",
        nargs="+",
        type=float,
        default=list(KINK_STEPS),
        metavar="H",
        help="with --kinks: the relative steps (the verdict reads the two smallest)",
    )
    parser.add_argument(
        "--full-multiplier-step",
        action="store_true",
        help="with --kinks: the held solves with Ipopt's alpha_for_y = full (kinks_*_full.csv)",
    )
    args = parser.parse_args(argv)
    out = Path(args.out)
    if args.steps:
        step_study(out, args.steps[0], args.steps[1], args.steps[2:], args.optimum)
        return 0
    if args.kinks:
        design, cycle, fields = args.kinks[0], args.kinks[1], args.kinks[2:]
        tag = "_full" if args.full_multiplier_step else ""
        opts = {"alpha_for_y": "full"} if args.full_multiplier_step else None
        steps = step_study(
            out,
            design,
            cycle,
            fields,
            args.optimum,
            args.kink_steps,
            f"kinks_{design}_{cycle}{tag}_steps.csv",
            opts,
        )
        verdict = kink_verdict(steps)
        verdict.to_csv(out / f"kinks_{design}_{cycle}{tag}.csv", index=False)
        print(verdict.to_string())
        return 0
    if args.table:
        print(markdown(out))
        return 0
    cache_dir = out / "cache"
    cache_dir.mkdir(parents=True, exist_ok=True)
    terms = [CycleTerm(n, load_cycle(n), w) for n, w in EPA_COMBINED]
    fd_path, dp_path = out / "fd_nlp.csv", out / "fd_dp.csv"
    done = pd.read_csv(fd_path) if fd_path.exists() else pd.DataFrame(columns=["design", "cycle"])
    points = DPPoints(out / "dp_points.csv")
    points.frozen = args.cached
    summary = {"soc_initial": SOC_INITIAL, "nlp_step": NLP_STEP, "dp_step": DP_STEP, "designs": {}}
    dp_tables, all_sens = [], {}
    if args.dp_only and (out / "summary.json").exists():  # keep the other designs' entries
        summary = {**json.loads((out / "summary.json").read_text()), **summary}
        summary["designs"] = json.loads((out / "summary.json").read_text())["designs"]
    if dp_path.exists():  # DP rows of designs not rerun are kept
        kept = pd.read_csv(dp_path)
        dp_tables.append(kept[~kept["design"].isin(list(designs(args.optimum)))])
    for design, (params, source) in designs(args.optimum).items():  # the NLP's checks first
        if args.dp_only:
            break
        written = set(done.loc[done["design"] == design, "cycle"])
        if args.only_nlp and written >= {t.name for t in terms}:
            continue  # nothing left to do at this design
        start = time.perf_counter()
        models = {}  # step functions of this design's space
        schedules = {t.name: schedule(params, t, cache_dir, design) for t in terms}
        sens = sensitivities(params, terms, SOC_INITIAL, schedules=schedules, models=models)
        all_sens[design] = sens
        table = sens["table"].assign(design=design)
        table.to_csv(out / f"sensitivity_{design}.csv", index=False)
        for term in terms:
            if ((done["design"] == design) & (done["cycle"] == term.name)).any():
                continue
            rows = fd_check_nlp(
                sens, [term], SOC_INITIAL, NLP_STEP, models, richardson=True, loose=args.loose
            )
            rows.insert(0, "design", design)
            rows.to_csv(fd_path, mode="a", header=not fd_path.exists(), index=False)
            print(rows[["design", "cycle", "parameter", "relative_error", "passed"]], flush=True)
        summary["designs"][design] = {
            "source": source,
            "values": dict(zip(sens["space"].fields, map(float, sens["space"].reference))),
            "status": sens["status"],
            "tol": {name: nlp.tight["tol"] for name, nlp in sens["held"].items()},
            "sensitivities_wall_s": time.perf_counter() - start,
        }
    if args.dp_only:
        all_sens = {
            name: saved_sensitivities(out, name, p)
            for name, (p, _) in designs(args.optimum).items()
        }
        for name, (_, source) in designs(args.optimum).items():
            values = all_sens[name]["space"].reference
            summary["designs"].setdefault(name, {}).update(
                source=source,
                values=dict(zip(all_sens[name]["space"].fields, map(float, values))),
            )
    for design, sens in all_sens.items():  # then DP's differences
        if args.only_nlp:
            break
        for term in terms:  # the schedule is DP's run at the base design
            key = (term.name, tuple(sens["space"].reference), ())
            if term.name in sens["schedules"] and not dict.__contains__(points, _hashable(key)):
                points[key] = sens["schedules"][term.name].summary["fuel_l_per_100km"]
        dp = fd_check_dp(
            sens, terms, SOC_INITIAL, DP_STEP, DP_GRID, noise_dp_options=NOISE_DP, cache=points
        )
        weights = {t.name: t.weight for t in terms}
        combined = sens["table"][sens["table"]["cycle"] == "combined"].set_index("parameter")
        per = {c: dp[dp["cycle"] == c].set_index("parameter") for c in weights}
        comb = pd.DataFrame(
            {
                "cycle": "combined",
                "parameter": combined.index,
                "value": combined["value"].to_numpy(),
                "envelope": combined["dfuel_l_per_100km_per_unit"].to_numpy(),
                "dp_finite_difference": sum(
                    w * per[c]["dp_finite_difference"] for c, w in weights.items()
                ).to_numpy(),
                "dp_noise": sum(w * per[c]["dp_noise"] for c, w in weights.items()).to_numpy(),
                "kind": per["UDDS"]["kind"].to_numpy(),
                "elasticity": combined["elasticity"].to_numpy(),
            }
        )
        comb["sign_agrees"] = np.sign(comb["dp_finite_difference"]) == np.sign(comb["envelope"])
        comb["sign_tested"] = comb["dp_finite_difference"].abs() > comb["dp_noise"]
        dp_tables.append(pd.concat([dp, comb], ignore_index=True).assign(design=design))
        dp_all = pd.concat(dp_tables, ignore_index=True)
        dp_all[["design"] + [c for c in dp_all.columns if c != "design"]].to_csv(
            dp_path, index=False
        )
    fd = pd.read_csv(fd_path)
    summary["nlp_passed"] = int(fd["passed"].sum())
    summary["nlp_rows"] = int(len(fd))
    summary["nlp_max_relative_error"] = float(fd["relative_error"].max())
    if dp_tables:
        tested = dp_all[(dp_all["cycle"] == "combined") & dp_all["sign_tested"]]
        summary["combined_sign_tested"] = int(len(tested))
        summary["combined_sign_agrees"] = int(tested["sign_agrees"].sum())
        summary["dp_designs"] = list(dict.fromkeys(dp_all["design"]))
        summary["combined_sign_by_design"] = {
            d: {"tested": int(len(g)), "agrees": int(g["sign_agrees"].sum())}
            for d, g in tested.groupby("design", sort=False)
        }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    return 0 if summary["nlp_passed"] == summary["nlp_rows"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
