"""``psfhv-opt info``: a design, its mode points, feasibility and derived numbers."""

from __future__ import annotations

import sys

from psfhv_opt.commands.common import add_common, add_parser, params_from_args, print_json

__all__ = ["add", "run"]


def add(sub) -> None:
    parser = add_parser(
        sub,
        "info",
        "the design, its mode points, feasibility and derived numbers",
        "Print a design: its gear ratios, the mode points N_en = k3/k2 and N_fn = k3/k1, the "
        "full-hybrid verdict, the flywheel's E_max and the reflected inertias; optionally "
        "write it to an editable TOML design file.",
        [
            "psfhv-opt info",
            "psfhv-opt info --write-design my.toml",
            "psfhv-opt info --design my.toml --json",
        ],
    )
    add_common(parser)
    parser.add_argument(
        "--write-design",
        metavar="FILE",
        help="write the design (default or --design) to an editable TOML file",
    )


def run(args) -> int:
    from psfhv_opt.checks import output_file
    from psfhv_opt.design_info import design_info
    from psfhv_opt.design_file import write_design

    params = params_from_args(args)
    if args.write_design:
        output_file(args.write_design, "--write-design", (".toml",))
        path = write_design(params, args.write_design)
        print(f"wrote design to {path}", file=sys.stderr)
    info = design_info(params)
    if args.json:
        print_json(info)
        return 0
    d, mp, der = info["design"], info["mode_points"], info["derived"]
    print("PS-FHV design (Song, Kum, Kim 2018)")
    print(
        f"  k1 = {d['k1']}, k2 = {d['k2']}, k3 = {d['k3']}, k_fd = {d['k_fd']}, k_fw = {d['k_fw']}"
    )
    print(f"  CVT ratio {d['n_min']} .. {d['n_max']}, shift rate <= {d['dn_max_per_s']} 1/s")
    print(
        f"  mode points: N_en = k3/k2 = {mp['n_engine_neutral']:.4f}, "
        f"N_fn = k3/k1 = {mp['n_flywheel_neutral']:.4f}"
    )
    print(
        f"  full hybrid function: {'yes' if info['feasible'] else 'NO'} "
        f"({info['feasibility_reason']})"
    )
    print(
        f"  flywheel E_max = {der['flywheel_energy_max_kj']:.1f} kJ "
        f"({der['flywheel_energy_max_kwh']:.3f} kWh)"
    )
    print(
        f"  reflected inertia: flywheel at carrier 2 = "
        f"{der['inertia_flywheel_at_carrier2_kg_m2']:.3f} kg m^2, vehicle at carrier 3 = "
        f"{der['inertia_vehicle_at_carrier3_kg_m2']:.2f} kg m^2"
    )
    print(
        f"  engine: {der['engine_power_max_kw']:.1f} kW, {der['engine_torque_max_nm']:.1f} N m, "
        f"min BSFC {der['engine_bsfc_min_g_kwh']:.1f} g/kWh at "
        f"{der['engine_bsfc_min_at_rpm']:.0f} rpm / {der['engine_bsfc_min_at_nm']:.0f} N m"
    )
    return 0
