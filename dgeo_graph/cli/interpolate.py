"""``dgeo interpolate``: trajectory + exposure events -> one INS record per photo."""

from __future__ import annotations

from dgeo_graph.cli import parser as P
from dgeo_graph.project import pipeline
from dgeo_graph.units import ANGLE_UNITS


def add_parser(sub):
    p = sub.add_parser("interpolate", help="trajectory + exposure events -> per-photo INS file (id,time, positions, roll,pitch,heading)")
    P.add_trajectory_flags(p, required=True)
    p.add_argument("--crs", help="CRS of a CSV trajectory's position columns (CSV only; an SBET is WGS 84, and giving --crs with it is an error)")
    p.add_argument("--ins-angle-unit", choices=ANGLE_UNITS, help="unit of a CSV trajectory's angles (CSV only; default deg)")
    p.add_argument("-o", "--output", required=True, help="INS.csv to write")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    result = pipeline.interpolate(
        args.trajectory,
        args.events,
        args.output,
        fmt=args.format,
        crs=args.crs,
        ins_angle_unit=args.ins_angle_unit,
        latency=args.latency,
        max_gap=args.max_gap,
    )
    print(result.message)
    return 0
