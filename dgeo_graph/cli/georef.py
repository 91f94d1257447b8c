"""``dgeo georef``: direct georeferencing accuracy (paper §7): EO from INS/GNSS and a
calibration alone, multi-ray intersection, check-point statistics and the error budget."""

from __future__ import annotations

from dgeo_graph.cli import parser as P
from dgeo_graph.cli import report as R
from dgeo_graph.cli.bundle import add_block_flags
from dgeo_graph.cli.run import run_command


def add_parser(sub):
    p = sub.add_parser("georef", help="direct georeferencing accuracy: intersect with the INS/GNSS EO and a calibration, compare with check points")
    P.add_common(p, positional="project", output_help="GEOREF.json to write (required; '[georef] output' in a project file)")
    add_block_flags(p)
    p.add_argument(
        "--calibration",
        metavar="BUNDLE.json",
        help="the calibration to apply (BUNDLE.json with its lever arm, or a RESULT.json: misalignment only, give --lever-arm)",
    )
    p.add_argument(
        "--lever-arm",
        metavar="X,Y,Z",
        help="lever arm [m], INS body frame, reference point -> projection centre, for a --calibration without one (a RESULT.json); "
        "0,0,0 if it is zero or already applied to the positions",
    )
    p.add_argument(
        "--lever-arm-sigma", metavar="X,Y,Z", help="standard deviations of --lever-arm [m] in the error budget (default 0: the lever arm taken as exact)"
    )
    p.add_argument(
        "--apply-gnss-bias",
        action="store_true",
        default=None,
        help="also apply the --calibration's GNSS shifts (and drifts) per strip (its gnss_bias; photos matched by id, else by the strip "
        "column or the strips found from time gaps and turns); its time offset latency_s is always applied",
    )
    p.add_argument("--points-out", metavar="POINTS.csv", help="also write the intersected points (CRS positions, rays, sigmas)")
    P.add_trajectory_flags(p)
    R.add_report_flag(p)
    P.add_strict_flag(p)
    P.add_progress_flags(p)
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    return run_command(args, "georef", _lines, quality=lambda run: run.report.get("quality"))  # no LM: a big trajectory's read shows


def _lines(run) -> list:
    from dgeo_graph.cli.errors import render_error

    summary = "\n".join(render_error(Exception(line)) if "setting '" in line else line for line in run.summary.splitlines())  # a setting as its flag
    return [summary, f"written {run.output}" + (f" and {run.points_output}" if run.points_output else "")]
