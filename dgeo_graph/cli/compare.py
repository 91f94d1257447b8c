"""``dgeo compare``: the linear and the nonlinear calibration side by side."""

from __future__ import annotations

from dgeo_graph.cli import parser as P
from dgeo_graph.cli import report as R
from dgeo_graph.project import pipeline


def add_parser(sub):
    p = sub.add_parser("compare", help="linear and nonlinear calibration side by side")
    P.add_common(p, positional="project", output_help="COMPARE.json to write (optional; '[compare] output' in a project file)")
    p.add_argument("--ins", help="INS file (CSV); required without a project file")
    p.add_argument("--photo", help="photogrammetric angles (CSV); required without a project file")
    P.add_require_all_ins(p)
    p.add_argument("--truth", help="truth.json of a simulated project (adds each estimate's error)")
    from dgeo_graph.georef.camera import MOUNTINGS_DEG

    p.add_argument(
        "--mounting",
        type=int,
        choices=MOUNTINGS_DEG,
        help="the photos are of a camera turned about its axis by 0|90|180|270 deg (default 0; `dgeo detect` finds it): e is relative to the turned camera",
    )
    P.add_nonlinear(p)
    R.add_report_flag(p)
    P.add_strict_flag(p)
    P.add_progress_flags(p)
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    settings = P.settings_from_args(args, "compare")
    R.check(args, *R.paths_of(settings))
    result = P.with_progress(args, "compare", pipeline.compare, settings)
    P.emit_warnings(result.warnings)
    print(result.table)
    if result.output is not None:
        print(f"written {result.output}")
    R.write(args, result.output or "COMPARE.json (not written)", None if result.output else result.report)
    return P.finish(args, result.report.get("quality"), result.output)
