"""``dgeo batch``: one command on many projects (a process pool or a Dask cluster).

Prints one line per project and a total; exit status 1 when any project failed. Ctrl-C
stops the runs, keeps the finished projects and their summary (exit status 130).
Layout of OUT_DIR: :mod:`dgeo_graph.batch`.
"""

from __future__ import annotations

import sys

from dgeo_graph import batch
from dgeo_graph.cli import parser as P
from dgeo_graph.progress import Progress


def add_parser(sub):
    p = sub.add_parser("batch", help="run a command on many projects (process pool or Dask)")
    p.add_argument("projects", nargs="+", metavar="PROJECT", help="PROJECT.toml files, or folders searched recursively for them")
    p.add_argument("--command", choices=batch.COMMANDS, default="calibrate", help="what to run on each project (default calibrate)")
    p.add_argument(
        "-o", "--output", default="BATCH", metavar="OUT_DIR", help="output folder: OUT_DIR/<name>/RESULT.json ..., OUT_DIR/summary.csv (default BATCH)"
    )
    p.add_argument("--workers", type=int, metavar="N", help="local worker processes (default: the CPU count; 1: in this process)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on this Dask scheduler instead (needs the 'dask' extra)")
    p.add_argument("--force", action="store_true", help="re-run projects whose inputs and settings have not changed")
    P.add_progress_flags(p)
    p.set_defaults(func=run)
    return p


def _line(o) -> str:
    if o.status == "failed":
        return f"failed   {o.project}: {o.error}"
    e = "" if o.misalignment_deg is None else "  e = " + ", ".join(f"{v:+.4f}" for v in o.misalignment_deg) + " deg"
    return f"{o.status:<8} {o.project}{e}"


def run(args) -> int:
    from dgeo_graph.cli.main import Terminated

    with Progress(quiet=args.quiet, log_json=args.log_json) as progress:
        try:
            result = batch.run(
                args.projects, args.command, workers=args.workers, scheduler=args.scheduler, out_dir=args.output, force=args.force, progress=progress
            )
        except (KeyboardInterrupt, Terminated) as exc:
            progress.close()
            how = "interrupted (Ctrl-C)" if isinstance(exc, KeyboardInterrupt) else "stopped by a signal"
            print(f"dgeo: {how}; the finished projects and their summary are in {args.output}", file=sys.stderr)
            return 130 if isinstance(exc, KeyboardInterrupt) else 128 + exc.signum
    for o in result:
        print(_line(o))
    counts = ", ".join(f"{len(result.with_status(s))} {s}" for s in ("ok", "failed", "skipped"))
    print(f"{len(result)} projects: {counts}; written {result.summary}")
    return 1 if result.failed else 0
