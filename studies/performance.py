"""Study: the paper's feasibility and performance analyses (Sec. 4.2-4.3, Figs. 13-17).

Writes into ``results/performance/`` (or ``--out``): the five figures, a table that sets our
numbers beside the paper's (``performance_table.csv``) and the acceleration times against
initial SOC (``acceleration_vs_soc.csv``), for the default throughput loss model and the
paper's lumped one. ``--quick`` runs three SOCs at a coarser time step (used by the tests).

    python studies/performance.py [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import pandas as pd

from psfhv_opt import performance
from psfhv_opt.params import default_params
from psfhv_opt.plotting import performance as figures

PAPER = {
    "top_speed_kmh": "220",
    "gradeability_pct_at_15kmh": ">= 40 (45 in the conclusions)",
    "t_0_100_s": "falls with SOC (Fig. 17)",
    "t_0_160_s": "falls with SOC (Fig. 17)",
}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="3 SOCs, dt 0.02 s (for tests)")
    parser.add_argument("--out", default="results/performance", help="output directory")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    params = default_params()
    lumped = dataclasses.replace(
        params, transmission=dataclasses.replace(params.transmission, loss_model="lumped")
    )
    socs = (0.0, 0.5, 1.0) if args.quick else tuple(np.round(np.linspace(0.0, 1.0, 11), 2))
    dt_s = 0.02 if args.quick else 0.01
    variants = {"throughput losses (default)": params, "lumped losses (paper)": lumped}
    tables, rows, runs_default = {}, [], None
    for label, p in variants.items():
        start = time.perf_counter()
        table, runs = performance.acceleration_sweep(p, socs, progress=not args.quick, dt_s=dt_s)
        wall_s = time.perf_counter() - start
        tables[label] = table
        runs_default = runs if runs_default is None else runs_default
        top = performance.top_speed(p)
        grade = performance.gradeability(p, 15.0)
        by_soc = table.set_index("soc_initial")
        rows.append(
            {
                "model": label,
                "top_speed_kmh": top["top_speed_kmh"],
                "top_speed_engine_rpm": top["speed_e_rpm"],
                "gradeability_steady_pct_at_15kmh": grade["steady_pct"],
                "gradeability_adhesion_pct_at_15kmh": grade["adhesion_pct"],
                **{
                    f"t_0_100_s_soc{int(s * 100)}": by_soc.loc[s, "t_0_100_s"]
                    for s in (0.0, 0.5, 1.0)
                },
                **{
                    f"t_0_160_s_soc{int(s * 100)}": by_soc.loc[s, "t_0_160_s"]
                    for s in (0.0, 0.5, 1.0)
                },
                "max_abs_energy_residual_rel": float(table["energy_residual_rel"].abs().max()),
                "acceleration_wall_s": wall_s,
            }
        )
        print(
            f"{label}: top speed {top['top_speed_kmh']:.1f} km/h, gradeability "
            f"{grade['steady_pct']:.1f} % steady / {grade['adhesion_pct']:.1f} % adhesion, "
            f"{len(socs)} acceleration runs in {wall_s:.1f} s"
        )
    rows.append(
        {
            "model": "paper (Song et al. 2018)",
            "top_speed_kmh": PAPER["top_speed_kmh"],
            "gradeability_steady_pct_at_15kmh": PAPER["gradeability_pct_at_15kmh"],
        }
    )
    summary = pd.DataFrame(rows)
    summary.to_csv(out / "performance_table.csv", index=False, float_format="%.4g")
    columns = [
        "soc_initial",
        "t_0_100_s",
        "t_0_160_s",
        "speed_flywheel_drive_end_kmh",
        "flywheel_energy_used_kj",
        "fuel_kj",
        "transmission_loss_kj",
        "energy_residual_rel",
    ]
    long = pd.concat([t[columns].assign(model=label) for label, t in tables.items()])
    long.to_csv(out / "acceleration_vs_soc.csv", index=False, float_format="%.5g")
    traces = {s: runs_default[s] for s in (0.0, 0.5, 1.0)}
    for path in figures.write_figures(params, out, traces, tables):
        print(f"wrote {path}")
    print(f"wrote {out / 'performance_table.csv'} and {out / 'acceleration_vs_soc.csv'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
