"""Extract the shipped real-world 1 Hz logs from the cycle resources of FASTSim 2.x.

The logs in ``psfhv_opt/data/cycles/rw_*.csv`` were written by this script. Their source
is the ``fastsim/resources/cycles`` folder of NREL's FASTSim 2.1.5 (Apache-2.0,
Copyright 2020 Alliance for Sustainable Energy, LLC), which ships:

- ``TSDC_tripno_42648_cycle.csv``: one trip of NREL's Transportation Secure Data Center
  (TSDC), 1 Hz speed [m/s] and road grade [-];
- ``cmap_subset/<sampno>_<vehno>/<date>.csv``: GPS travel-survey logs of the Chicago
  Metropolitan Agency for Planning (CMAP, 2007), 1 Hz speed [mph], one file per vehicle
  and day. A day holds several trips; a gap of more than 60 s between samples ends a trip.

Each CMAP trip kept here is contiguous (every step 1 s, nothing interpolated): the trip is
cut from its first to its last sample, and the speed is converted from mph. The speed
values are not smoothed.

    pip install "fastsim==2.1.5"          # only to regenerate the files
    python studies/real_world_logs.py [--resources DIR] [--out psfhv_opt/data/cycles]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

MPS_PER_MPH = 0.44704
TRIP_GAP_S = 60.0

#: file -> (vehicle/day file in cmap_subset, first time stamp of the trip, title)
CMAP_TRIPS = {
    "rw_cmap_urban.csv": (
        "4112082_1/2007-07-03.csv",
        "2007-07-03 07:20:05",
        "CMAP 2007 GPS log, vehicle 4112082/1, urban trip",
    ),
    "rw_cmap_suburban.csv": (
        "4116813_1/2007-04-05.csv",
        "2007-04-05 12:46:04",
        "CMAP 2007 GPS log, vehicle 4116813/1, suburban and freeway trip",
    ),
    "rw_cmap_motorway.csv": (
        "4108468_1/2007-06-25.csv",
        "2007-06-25 14:40:28",
        "CMAP 2007 GPS log, vehicle 4108468/1, 77-minute freeway trip",
    ),
}
LICENCE = (
    "source: NREL FASTSim 2.1.5 cycle resources (Apache-2.0, Copyright 2020 "
    "Alliance for Sustainable Energy, LLC); extracted by studies/real_world_logs.py"
)


def cmap_trip(day_csv: Path, first_stamp: str) -> pd.DataFrame:
    """The trip of a CMAP day file that starts at ``first_stamp``: time [s] from 0, speed [m/s]."""
    day = pd.read_csv(day_csv, parse_dates=["timestamp"])
    t = (day["timestamp"] - day["timestamp"].iloc[0]).dt.total_seconds().to_numpy()
    start = int(np.flatnonzero(day["timestamp"] == pd.Timestamp(first_stamp))[0])
    if start > 0 and t[start] - t[start - 1] <= TRIP_GAP_S:
        raise ValueError(f"{day_csv}: {first_stamp} does not start a trip")
    gaps = np.flatnonzero(np.diff(t[start:]) > TRIP_GAP_S)
    stop = start + (int(gaps[0]) + 1 if gaps.size else t.size - start)
    steps = np.diff(t[start:stop])
    if not np.all(steps == 1.0):
        raise ValueError(f"{day_csv}: the trip from {first_stamp} is not contiguous at 1 Hz")
    return pd.DataFrame(
        {
            "time_s": t[start:stop] - t[start],
            "speed_mps": day["speed_mph"].to_numpy()[start:stop] * MPS_PER_MPH,
            "grade_percent": 0.0,
        }
    )


def tsdc_trip(csv: Path) -> pd.DataFrame:
    """The TSDC trip: time [s], speed [m/s], grade [%] (FASTSim stores grade as a fraction)."""
    raw = pd.read_csv(csv)
    return pd.DataFrame(
        {"time_s": raw["time_s"], "speed_mps": raw["mps"], "grade_percent": 100.0 * raw["grade"]}
    )


def write(frame: pd.DataFrame, path: Path, title: str) -> None:
    with path.open("w", encoding="utf-8", newline="\n") as fh:
        fh.write(f"# {title}\n# {LICENCE}\n")
        frame.to_csv(fh, index=False, float_format="%.6f", lineterminator="\n")
    print(f"{path.name}: {len(frame) - 1} s, {frame['speed_mps'].max() * 3.6:.1f} km/h max")


def default_resources() -> Path:
    from importlib import resources

    return Path(str(resources.files("fastsim") / "resources" / "cycles"))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--resources",
        type=Path,
        default=None,
        help="FASTSim 2.x resources/cycles folder (default: the installed fastsim)",
    )
    parser.add_argument("--out", type=Path, default=Path("psfhv_opt/data/cycles"))
    args = parser.parse_args(argv)
    resources_dir = args.resources or default_resources()
    args.out.mkdir(parents=True, exist_ok=True)
    write(
        tsdc_trip(resources_dir / "TSDC_tripno_42648_cycle.csv"),
        args.out / "rw_tsdc_42648.csv",
        "NREL Transportation Secure Data Center (TSDC) trip 42648, 1 Hz, with road grade",
    )
    for name, (day, stamp, title) in CMAP_TRIPS.items():
        write(cmap_trip(resources_dir / "cmap_subset" / day, stamp), args.out / name, title)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
