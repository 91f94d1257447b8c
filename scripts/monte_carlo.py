"""Monte-Carlo check of the calibration's reported precision on the lab simulator.

    python scripts/monte_carlo.py [--runs 200] [--seed 2024] [-q/--quiet] [--log-json FILE]

Runs :func:`dgeo_graph.datasets.monte_carlo.calibration_runs` and prints one JSON line
(:func:`~dgeo_graph.datasets.monte_carlo.summary`: per component the empirical std over
the mean reported std and its 3-standard-error band, whether all three lie in it, the mean
error in standard errors, the mean s0, the run count and seed). A bar of the runs done goes
to stderr when it is a terminal (not with --quiet); --log-json writes the events (start,
one step per run done, finish).
"""

from __future__ import annotations

import argparse
import json

from dgeo_graph.datasets.monte_carlo import calibration_runs, summary
from dgeo_graph.progress import Progress


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=200, help="simulated calibrations (default 200)")
    parser.add_argument("--seed", type=int, default=2024, help="seed of the simulations (default 2024)")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bar (there is none when stderr is not a terminal)")
    parser.add_argument("--log-json", metavar="FILE", help="write one JSON object per event (start, step, finish) to FILE")
    args = parser.parse_args(argv)
    if args.runs < 2:
        parser.error("--runs: at least 2")
    with Progress(quiet=args.quiet, log_json=args.log_json) as progress:
        progress.start("monte-carlo", total=args.runs, unit="run", seed=args.seed)
        interrupted = True
        try:
            runs = calibration_runs(args.runs, args.seed, callback=progress.step)
            interrupted = False
        finally:
            progress.finish(interrupted=interrupted)
    print(json.dumps(summary(runs)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
