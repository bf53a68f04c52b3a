"""``psfhv-opt cycles``: the built-in drive cycles and their statistics."""

from __future__ import annotations

from psfhv_opt.commands.common import add_common, add_parser, print_json

__all__ = ["add", "run"]


def add(sub) -> None:
    parser = add_parser(
        sub,
        "cycles",
        "the built-in drive cycles and real-world logs: duration, distance, speed, acceleration",
        "List the built-in drive cycles and the shipped real-world logs (RW_*; "
        "psfhv_opt/data/README.md gives their provenance and licence) "
        "with duration [s], distance [km], top and mean speed [km/h] and peak acceleration "
        "and deceleration [m/s^2]. Names are case-insensitive and have aliases (wltc = WLTC3b).",
        ["psfhv-opt cycles", "psfhv-opt cycles --json"],
    )
    add_common(parser, design=False)


def run(args) -> int:
    from psfhv_opt.cycles import builtin_cycle_info

    rows = builtin_cycle_info()
    if args.json:
        print_json(rows)
        return 0
    print(
        f"{'cycle':<16} {'kind':<10} {'duration':>9} {'distance':>9} {'top speed':>10} "
        f"{'mean':>10} {'max accel':>11} {'max decel':>11}  aliases"
    )
    for r in rows:
        print(
            f"{r['name']:<16} {r['kind']:<10} {r['duration_s']:>7.0f} s "
            f"{r['distance_km']:>6.2f} km "
            f"{r['speed_max_kmh']:>5.1f} km/h {r['speed_mean_kmh']:>5.1f} km/h "
            f"{r['accel_max_mps2']:>6.2f} m/s2 {r['decel_max_mps2']:>6.2f} m/s2  "
            f"{', '.join(r['aliases'])}"
        )
    return 0
