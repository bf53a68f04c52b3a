"""Study: the four-vehicle comparison of the paper's Sec. 4.5 (Figs. 25-27).

Writes results/compare_vehicles/compare_vehicles.csv (one row per vehicle), the radar
chart relative to the conventional car and the loss bars by component.

    python studies/compare_vehicles.py            # full UDDS/HWFET, full grids
    python studies/compare_vehicles.py --quick    # 200 s of each cycle, coarse grids
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from psfhv_opt.vehicles import compare


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short cycles, coarse grids")
    parser.add_argument("--out", default="results/compare_vehicles", help="output directory")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    rows = compare.compare_vehicles(quick=args.quick, progress=not args.quick)
    frame = compare.table_frame(rows)
    frame.to_csv(out / "compare_vehicles.csv", index=False, float_format="%.4g")
    (out / "compare_vehicles.json").write_text(json.dumps(compare.json_rows(rows), indent=2))
    compare.plot_radar(rows, out / "compare_vehicles_radar.png")
    compare.plot_losses(rows, out / "compare_vehicles_losses.png")
    columns = [
        "vehicle",
        "mass_kg",
        "udds_km_per_l",
        "hwfet_km_per_l",
        "udds_ecms_km_per_l",
        "hwfet_ecms_km_per_l",
        "t_0_100_s",
        "t_60_120_s",
    ]
    print(frame[columns].to_string(index=False, float_format=lambda v: f"{v:.2f}"))
    print(f"wrote {out} in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
