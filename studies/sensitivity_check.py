"""Study: the fuel sensitivities against finite differences (issue 23 item 6).

At the paper's design and at the co-design optimum (``results/codesign/codesign_design.toml``
where it is committed, else ``results/codesign_physical/codesign_design.toml``), on UDDS
and HWFET from SOC 0.6 on DP's schedule (DP's default grid):

* the envelope derivative dF/dtheta of the tight held-design NLP
  (:class:`psfhv_opt.codesign.sensitivity.HeldNLP`) against central differences of the
  same NLP at theta +- 1e-3 theta_i, each re-solved tightly with the base's kink sides,
  and the Richardson extrapolation from +- 2e-3 theta_i; pass = every solve at Ipopt's
  success status and agreement within 2 %;
* the combined (EPA: 0.55 UDDS + 0.45 HWFET) envelope's sign against DP's differences at
  theta +- 3 % theta_i (a fresh DP at each design; one-sided into the lever screen where
  the design sits on its edge), tested wherever DP's difference exceeds its grid noise:
  |F(2001 nodes) - F(1001 nodes)| at the base design, twice, over the difference's width.

Writes ``results/sensitivity_check/``: ``fd_nlp.csv`` (design x cycle x parameter),
``fd_dp.csv`` (design x cycle x parameter, and the combined rows), ``dp_points.csv`` (every
DP fuel, the resume cache) and ``summary.json``. Resumable: a rerun skips the NLP rows
and DP points written. Run it with one worker, niced:

    nice -n 10 python studies/sensitivity_check.py [--out DIR] [--only-nlp] [--loose]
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
from psfhv_opt.codesign.sensitivity import fd_check_dp, fd_check_nlp, sensitivities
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
NOISE_DP = {"soc_grid": SWEEP_SOC_GRID}  # the coarser grid that bounds DP's grid error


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
        new = key not in self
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

    def __contains__(self, key):
        return super().__contains__(_hashable(key))

    def __getitem__(self, key):
        return super().__getitem__(_hashable(key))


def _hashable(key):
    cycle, design, options = key
    return cycle, tuple(float(v) for v in design), tuple(tuple(o) for o in options)


def designs() -> dict:
    """The two designs checked: name -> (parameter set, source)."""
    for name in OPTIMUM_FILES:
        if (ROOT / name).exists():
            return {
                "paper": (default_params(), "Table 2"),
                "optimum": (load_design(ROOT / name), name),
            }
    raise FileNotFoundError(f"no co-design optimum among {OPTIMUM_FILES}")


def schedule(params, term, cache_dir: Path, design: str):
    """DP's schedule on the default grid (pickled under cache/, reused by a rerun)."""
    path = cache_dir / f"dp_{design}_{term.name}.pkl"
    if path.exists():
        return pickle.loads(path.read_bytes())
    result = run_strategy("dp", params, term.cycle, SOC_INITIAL)
    path.write_bytes(pickle.dumps(result))
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "results" / "sensitivity_check"))
    parser.add_argument("--only-nlp", action="store_true", help="skip DP's differences")
    parser.add_argument(
        "--loose", action="store_true", help="also the cold tol-1e-6 differences (slow)"
    )
    args = parser.parse_args(argv)
    out = Path(args.out)
    cache_dir = out / "cache"
    cache_dir.mkdir(parents=True, exist_ok=True)
    terms = [CycleTerm(n, load_cycle(n), w) for n, w in EPA_COMBINED]
    fd_path, dp_path = out / "fd_nlp.csv", out / "fd_dp.csv"
    done = pd.read_csv(fd_path) if fd_path.exists() else pd.DataFrame(columns=["design", "cycle"])
    points = DPPoints(out / "dp_points.csv")
    summary = {"soc_initial": SOC_INITIAL, "nlp_step": NLP_STEP, "dp_step": DP_STEP, "designs": {}}
    dp_tables, models = [], {}
    for design, (params, source) in designs().items():
        start = time.perf_counter()
        schedules = {t.name: schedule(params, t, cache_dir, design) for t in terms}
        sens = sensitivities(params, terms, SOC_INITIAL, schedules=schedules, models=models)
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
            "sensitivities_wall_s": time.perf_counter() - start,
        }
        if args.only_nlp:
            continue
        for term in terms:  # the schedule is DP's run at the base design
            key = (term.name, tuple(sens["space"].reference), ())
            if key not in points:
                points[key] = schedules[term.name].summary["fuel_l_per_100km"]
        dp = fd_check_dp(
            sens, terms, SOC_INITIAL, DP_STEP, {}, noise_dp_options=NOISE_DP, cache=points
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
    fd = pd.read_csv(fd_path)
    summary["nlp_passed"] = int(fd["passed"].sum())
    summary["nlp_rows"] = int(len(fd))
    summary["nlp_max_relative_error"] = float(fd["relative_error"].max())
    if dp_tables:
        dp_all = pd.concat(dp_tables, ignore_index=True)
        dp_all = dp_all[["design"] + [c for c in dp_all.columns if c != "design"]]
        dp_all.to_csv(dp_path, index=False)
        tested = dp_all[(dp_all["cycle"] == "combined") & dp_all["sign_tested"]]
        summary["combined_sign_tested"] = int(len(tested))
        summary["combined_sign_agrees"] = int(tested["sign_agrees"].sum())
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    return 0 if summary["nlp_passed"] == summary["nlp_rows"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
