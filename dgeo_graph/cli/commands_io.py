"""CLI adapters for trajectories, exports and the convention detective (``dgeo interpolate``,
``dgeo detect``, and the ``--trajectory/--events`` and ``--to`` flags of convert/calibrate).

Thin: parse, call one library function (:mod:`dgeo_graph.trajectory`,
:mod:`dgeo_graph.exports`, :mod:`dgeo_graph.detect`), write or print. Users' mistakes are
raised as :class:`~dgeo_graph.io.InputError` (one line; the CLI prints it and exits 1).
"""

from __future__ import annotations

import argparse
import dataclasses
import os

import numpy as np

from dgeo_graph.conventions import tools as tool_conventions  # noqa: F401  (registers the tools' conventions)
from dgeo_graph.io.exports import TARGETS, write_export
from dgeo_graph.geometry.crs import PositionCRS
from dgeo_graph.errors import InputError
from dgeo_graph.io.files import position_crs_from_user
from dgeo_graph.estimate.result import write_json_atomic
from dgeo_graph.io.trajectory import DEFAULT_MAX_GAP, OUTPUT_CRS, ins_csv_columns, ins_from_trajectory, trajectory_format, write_ins_csv
from dgeo_graph.units import ANGLE_UNITS

#: Settings keys the trajectory flags fill
IO_KEYS = ("trajectory", "events", "format", "latency", "max_gap")


def add_trajectory_flags(p: argparse.ArgumentParser, *, required: bool = False):
    g = p.add_argument_group("trajectory and exposure events (instead of a per-photo INS file)")
    g.add_argument("--trajectory", required=required, help="trajectory file: Applanix SBET (.out/.sbet) or CSV (time, positions, roll, pitch, heading)")
    g.add_argument("--events", required=required, help="events CSV: id, time [s, trajectory time]")
    g.add_argument("--format", choices=("sbet", "csv"), help="trajectory format (default: from the file extension)")
    g.add_argument("--latency", type=float, help="event latency [s]: exposure time = event time + latency (may be negative; default 0)")
    g.add_argument("--max-gap", type=float, help=f"largest trajectory gap [s] an event may fall in (default {DEFAULT_MAX_GAP})")


def add_export_flags(p: argparse.ArgumentParser):
    p.add_argument("--to", choices=TARGETS, help="write the file this tool imports instead of the EO CSV")
    p.add_argument("--camera", metavar="W,H,F", help="camera width, height [px] and focal length [px] (needed by --to opf and --to colmap)")
    p.add_argument("--orientation", choices=("opk", "ypr"), help="angles of --to pix4d/metashape: opk (projected CRS, grid north) or ypr (true north)")


def check_ins_source(settings) -> None:
    """Refuse settings that would be silently ignored or cannot be right: an INS file *and*
    a trajectory, trajectory options without a trajectory, a latency that is not finite, a
    largest gap that is not a positive number of seconds."""
    trajectory = settings.trajectory is not None or settings.events is not None
    if trajectory and getattr(settings, "ins", None) is not None:
        raise InputError(
            f"give either an INS file ({settings.ins}) or --trajectory/--events, not both "
            "(the INS file would be ignored)"
        )
    if not trajectory:
        for key in ("format", "latency", "max_gap"):
            if getattr(settings, key) is not None:
                raise InputError(f"--{key.replace('_', '-')} ({key!r} in a project file) applies to --trajectory/--events, and none was given")
    _check_seconds(settings.latency, settings.max_gap)


def _check_seconds(latency, max_gap) -> None:
    if latency is not None and not np.isfinite(latency):
        raise InputError(f"--latency: expected a finite number of seconds, got {latency!r}")
    if max_gap is not None and not (np.isfinite(max_gap) and max_gap > 0):
        raise InputError(f"--max-gap: expected a positive number of seconds, got {max_gap!r}")


def check_export_flags(settings, args) -> None:
    """--camera and --orientation only mean something with --to."""
    if settings.to is None:
        for key in ("camera", "orientation"):
            if getattr(args, key, None) is not None:
                raise InputError(f"--{key} applies to an export (--to pix4d|metashape|opf|colmap|patb|bluh), and none was asked for")


def ins_keys(settings) -> tuple:
    """The settings an INS source needs: ('ins',) or ('trajectory', 'events')."""
    if settings.trajectory is not None or settings.events is not None:
        return ("trajectory", "events")
    return ("ins",)


#: largest difference [m] of the semi-major and of the semi-minor axes of the target CRS's
#: ellipsoid from the trajectory's (GRS 1980 and WGS 84: 0 and 0.105 mm)
ELLIPSOID_AXES_TOLERANCE_M = 1e-3


def _semi_minor(ellipsoid) -> float:
    return ellipsoid.a * (1.0 - 1.0 / ellipsoid.rf)


def reproject_ins(ins, position_crs: PositionCRS):
    """Express interpolated records (EPSG:4979, WGS 84) in ``position_crs``'s columns.

    No datum shift is applied: the trajectory's lat, lon and ellipsoidal height are taken
    to be in the target CRS's datum as they stand (an SBET processed against ETRS89 base
    stations is in ETRS89 although the file says nothing of it; one processed in WGS 84 /
    ITRF differs from ETRS89 by decimetres that this does not remove). The target CRS must
    therefore be on an ellipsoid whose semi-major and semi-minor axes agree with WGS 84's
    within 1 mm: WGS 84 itself (UTM zones, geographic, geocentric) or GRS 1980 (ETRS89 /
    UTM, e.g. EPSG:25832; their semi-minor axes differ by 0.1 mm). Anything else (Bessel:
    DHDN, EPSG:31466) is refused with a message.
    """
    if position_crs.crs.equals(ins.position_crs.crs):
        return ins
    e, w = position_crs.ellipsoid, ins.position_crs.ellipsoid
    tol = ELLIPSOID_AXES_TOLERANCE_M
    if abs(e.a - w.a) > tol or abs(_semi_minor(e) - _semi_minor(w)) > tol:
        raise InputError(
            f"--crs {position_crs.name}: the trajectory is on {w.name} and this CRS on {e.name}; "
            f"dgeo does not apply datum shifts -- give a CRS on {w.name} (e.g. a UTM zone) or {OUTPUT_CRS}"
        )
    if position_crs.has_vertical:
        raise InputError(f"--crs {position_crs.name}: gravity-related heights are not produced from a trajectory; give a CRS with ellipsoidal heights")
    p = np.stack(position_crs.positions_from_geodetic(ins.lat, ins.lon, ins.height), axis=-1)
    return dataclasses.replace(ins, positions=p, position_crs=position_crs)


def ins_from_settings(settings):
    """INS records from --trajectory/--events (and --crs: the CSV's CRS, or the target CRS of SBET)."""
    for key in ("trajectory", "events"):
        if getattr(settings, key) is None:
            raise InputError(f"missing setting {key!r}: give --{key} (or {key!r} in the project file); --trajectory and --events go together")
    crs = position_crs_from_user(settings.crs) if settings.crs else None
    fmt = trajectory_format(settings.trajectory, settings.format)
    if fmt == "sbet" and ("ins_angle_unit" in settings.given or settings.ins_angle_unit != "deg"):
        raise InputError(
            f"--ins-angle-unit {settings.ins_angle_unit} ('ins_angle_unit' in a project file) applies to CSV trajectories "
            f"and INS files only; an SBET's angles are radians by definition ({settings.trajectory})"
        )
    ins = ins_from_trajectory(settings.trajectory, settings.events, fmt, crs, settings.ins_angle_unit, settings.latency or 0.0, settings.max_gap)
    if crs is not None:
        ins = reproject_ins(ins, crs)
    return ins


def _camera_option(text):
    if text is None:
        return None
    parts = [s.strip() for s in str(text).split(",")]
    try:
        values = tuple(float(s) for s in parts)
    except ValueError:
        raise InputError(f"--camera: expected W,H,F (three numbers), got {text!r}") from None
    if len(values) != 3:
        raise InputError(f"--camera: expected W,H,F (three numbers), got {text!r}")
    return values


def write_tool_export(settings, args, out, eo) -> str:
    """Write ``eo`` for ``settings.to`` (flags --camera, --orientation from ``args``)."""
    options = {}
    cam = _camera_option(getattr(args, "camera", None))
    if cam is not None:
        options["camera"] = cam
    if getattr(args, "orientation", None):
        options["orientation"] = args.orientation
    write_export(settings.to, out, eo, **options)
    return f"{len(eo.ids)} photos exported for {settings.to}; written {out}"


# -- dgeo interpolate ----------------------------------------------------------------------


def add_interpolate_parser(subparsers):
    p = subparsers.add_parser("interpolate", help="trajectory + exposure events -> per-photo INS file (id,time,lat,lon,height,roll,pitch,heading)")
    add_trajectory_flags(p, required=True)
    p.add_argument("--crs", help="CRS of a CSV trajectory's position columns (CSV only; an SBET is WGS 84, and giving --crs with it is an error)")
    p.add_argument("--ins-angle-unit", choices=ANGLE_UNITS, help="unit of a CSV trajectory's angles (CSV only; default deg)")
    p.add_argument("-o", "--output", required=True, help="INS.csv to write")
    p.set_defaults(func=run_interpolate)
    return p


def run_interpolate(args) -> int:
    out = args.output
    for given in (args.trajectory, args.events):
        if os.path.exists(out) and os.path.exists(given) and os.path.samefile(given, out):
            raise InputError(f"{out}: the output file is also an input; choose another output path")
    if os.path.isdir(out):
        raise InputError(f"{out}: is a folder; expected an output file path")
    _check_seconds(args.latency, args.max_gap)
    fmt = trajectory_format(args.trajectory, args.format)
    if fmt == "sbet":
        if args.crs is not None:
            raise InputError(
                f"--crs {args.crs}: applies to CSV trajectories only (the CRS of their position columns); the SBET "
                f"{args.trajectory} is on WGS 84 and the INS file is written in {OUTPUT_CRS} (convert/calibrate take --crs as the target CRS)"
            )
        if args.ins_angle_unit is not None:
            raise InputError(f"--ins-angle-unit {args.ins_angle_unit}: applies to CSV trajectories only; the angles of the SBET {args.trajectory} are radians by definition")
    crs = position_crs_from_user(args.crs) if args.crs else None
    ins = ins_from_trajectory(args.trajectory, args.events, fmt, crs, args.ins_angle_unit or "deg", args.latency or 0.0, args.max_gap)
    write_ins_csv(out, ins)
    cols = ",".join(ins_csv_columns(ins))
    print(f"{len(ins)} events interpolated from {args.trajectory}; written {out} ({cols}; {ins.position_crs.name}, degrees)")
    return 0


# -- dgeo detect ---------------------------------------------------------------------------


def add_detect_parser(subparsers):
    p = subparsers.add_parser("detect", help="find the convention, angle units and object frame of an INS file and a bundle's angles")
    p.add_argument("--ins", required=True, help="INS CSV (id, positions, roll, pitch, heading; angle unit unknown)")
    p.add_argument("--photo", required=True, help="bundle angles CSV (id, phi, omega, kappa; convention and unit unknown)")
    p.add_argument("--crs", required=True, help="CRS of the INS positions")
    p.add_argument("--origin", metavar="E,N,H", help="tangent-plane origin in the position columns (default: block centre)")
    p.add_argument("--noise", type=float, metavar="GON", help="plausible angle noise [gon] for the 'fits' verdict (default 0.1)")
    p.add_argument("-o", "--output", help="DETECT.json to write")
    p.set_defaults(func=run_detect)
    return p


def run_detect(args) -> int:
    from dgeo_graph.estimate.detect import PLAUSIBLE_NOISE_GON, detect_files

    origin = None
    if args.origin:
        try:
            origin = tuple(float(s) for s in args.origin.split(","))
        except ValueError:
            raise InputError(f"--origin: expected three numbers E,N,H, got {args.origin!r}") from None
        if len(origin) != 3:
            raise InputError(f"--origin: expected three numbers E,N,H, got {args.origin!r}")
    if args.noise is not None and not (np.isfinite(args.noise) and args.noise > 0):
        raise InputError(f"--noise: expected a positive angle noise in gon, got {args.noise!r}")
    if args.output:
        for given in (args.ins, args.photo):
            if os.path.exists(args.output) and os.path.exists(given) and os.path.samefile(given, args.output):
                raise InputError(f"{args.output}: the output file is also an input; choose another output path")
    try:
        report = detect_files(args.ins, args.photo, args.crs, origin, args.noise if args.noise is not None else PLAUSIBLE_NOISE_GON)
    except ValueError as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(str(exc)) from None
    if args.output:
        write_json_atomic(args.output, report)
    best, runner = report["best"], report["runner_up"]
    print(report["verdict"])
    print(
        f"best: {best['system']} / {best['frame']} / INS {best['ins_angle_unit']} / photo {best['photo_angle_unit']}"
        f"  residual std [gon] {', '.join(f'{v:.4f}' for v in best['residual_std_gon'] or [])}"
        f"  misalignment [deg] {', '.join(f'{v:+.4f}' for v in best['misalignment_deg'] or [])}"
        f"  (as used by: {', '.join(best.get('tools', []))})"
    )
    if runner is not None and runner["residual_level_gon"] is not None:
        print(f"runner-up: {runner['system']} / {runner['frame']} / INS {runner['ins_angle_unit']} / photo {runner['photo_angle_unit']}  level {runner['residual_level_gon']:.4g} gon (best {best['residual_level_gon']:.4g})")
    print(f"fits: {report['fits']}  ambiguous: {report['ambiguous']}  ({len(report['candidates'])} candidates tried)")
    if args.output:
        print(f"written {args.output}")
    return 0
