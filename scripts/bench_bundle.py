"""Bench the Schur bundle solver against Ceres (via pycolmap) on a BAL problem.

    python scripts/bench_bundle.py [--bal FILE]

Both run in this process on the same observations (those in front of their camera at the
start: pycolmap's cost functor gives the others a zero residual, ours drops them), from the
file's parameters, with Ceres' trust-region settings: function tolerance 1e-6, gradient
tolerance 1e-10, parameter tolerance 1e-8, at most 100 iterations; pycolmap with
DENSE_SCHUR on one thread, no loss, f, k1, k2 refined, no camera fixed. Prints one JSON line.
Times: ours = solve_bundle (set-up included); pycolmap = adjuster creation + solve (the
conversion to a Reconstruction excluded, as reading the file is for ours).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from dgeo_graph.io.bal import BalFormatError, read_bal
from dgeo_graph.estimate.bundle.models import BalModel
from dgeo_graph.estimate.bundle.peers import run_pycolmap
from dgeo_graph.estimate.bundle.schur import SolverOptions, solve_bundle

DEFAULT = Path(__file__).resolve().parent.parent / "tests" / "data" / "bal" / "problem-49-7776-pre.txt"


def bench(path: Path, max_iterations: int = 100) -> dict:
    """Run both solvers once on the BAL file; returns the JSON record."""
    problem = read_bal(path)
    options = SolverOptions(max_iterations=max_iterations)
    t0 = time.perf_counter()
    ours = solve_bundle(BalModel(), problem.camera_parameters(), problem.points, problem.camera_index,
                        problem.point_index, problem.observed, options=options)
    ours_s = time.perf_counter() - t0
    peer = run_pycolmap(problem, function_tolerance=options.function_tolerance,
                        gradient_tolerance=options.gradient_tolerance,
                        parameter_tolerance=options.parameter_tolerance, max_iterations=max_iterations)
    return dict(
        problem=path.name, n_cameras=problem.num_cameras, n_points=problem.num_points,
        n_observations=problem.num_observations, initial_cost=ours.initial_cost,
        ours_final_cost=ours.final_cost, pycolmap_final_cost=peer.final_cost,
        ours_s=round(ours_s, 4), pycolmap_s=round(peer.seconds, 4), ratio=round(ours_s / peer.seconds, 4),
        iterations_ours=ours.iterations, iterations_pycolmap=peer.iterations,
        dropped_observations=ours.num_observations_dropped)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bal", type=Path, default=DEFAULT, help="BAL problem file (default: Ladybug-49)")
    parser.add_argument("--max-iterations", type=int, default=100)
    args = parser.parse_args(argv)
    try:
        record = bench(args.bal, args.max_iterations)
    except (OSError, BalFormatError) as error:
        print(f"bench_bundle: {error}", file=sys.stderr)
        return 2
    print(json.dumps(record))
    return 0


if __name__ == "__main__":
    sys.exit(main())
