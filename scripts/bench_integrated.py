"""Where the integrated bundle's time goes beside the plain solve, per phase, in CPU seconds.

    python scripts/bench_integrated.py [--sizes 400 1600] [--rounds 3] [--radius R]

For each size (photos; 300 observations per photo) the aerial block of
``bench_bundle.aerial_simulation`` (seed 1600), then ``rounds`` rounds of: the plain
``solve_bundle`` of ``bench_bundle.plain_block`` (as ``bench_scale``'s *ours*) and
``adjust_bundle`` of the integrated bundle (boresight + lever arm, data snooping on, the
photos' and points' precision), one thread each; the plain solve from the first trust-region
radius ``--radius`` (default Ceres' 1e4), the integrated bundle from its own
(``BundleOptions.initial_trust_region_radius``). One JSON line per round: photos, plain and
integrated process CPU seconds, their ratio, and the integrated bundle's phases (start values,
the solver's graph, the LM, the normal system at the solution, its determinacy check, the
snooping statistics, the precision, the rest of the result, and what is left). The phases are
timed by wrapping the functions :mod:`dgeo_graph.estimate.bundle.integrated` calls, so the
script runs on the code before and after a change alike (``PYTHONPATH=<checkout>``):
interleave the two on a busy machine and read the ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_bundle as bb  # noqa: E402  (this folder's module)

#: (module, attribute, phase) wrapped to time the integrated bundle's phases
PHASES = (
    ("integrated", "start_values", "start"),
    ("integrated", "_Graph", "graph"),
    ("integrated", "_solve", "lm"),
    ("integrated", "NormalSystem", "normal_system"),
    ("covariance.NormalSystem", "check_determinacy", "determinacy"),
    ("adjustment", "snooping_results", "snooping"),
    ("adjustment", "adjustment_precision", "precision"),
    ("integrated", "build_adjustment", "result"),
)


def _wrap_phases(spent: dict) -> None:
    """Wrap the functions of :data:`PHASES` to add their CPU seconds to ``spent``."""
    from dgeo_graph.estimate.bundle import adjustment, covariance, integrated

    owners = {"integrated": integrated, "adjustment": adjustment, "covariance.NormalSystem": covariance.NormalSystem}
    for owner, name, phase in PHASES:
        target = owners[owner]
        inner = getattr(target, name)

        def timed(*args, _inner=inner, _phase=phase, **kwargs):
            start = time.process_time()
            try:
                return _inner(*args, **kwargs)
            finally:
                spent[_phase] = spent.get(_phase, 0.0) + time.process_time() - start

        setattr(target, name, timed)


def bench_size(photos: int, rounds: int, radius: float = 1e4) -> list:
    """The JSON records of one size's rounds (module docstring)."""
    from dgeo_graph.estimate.bundle.integrated import BundleOptions, adjust_bundle
    from dgeo_graph.estimate.bundle.models import PinholePoseModel
    from dgeo_graph.estimate.bundle.schur import SolverOptions, solve_bundle

    problem = bb.aerial_problem(bb.aerial_simulation(photos, 300 * photos, 1600))
    block = bb.plain_block(problem)
    model = PinholePoseModel(block.intrinsics)
    prior = bb.FixedPointObservations(model, block.control_camera, block.control[block.control_index], block.control_pixels)
    options = SolverOptions(threads=1, initial_trust_region_radius=radius, **bb.TOLERANCES)
    spent, records = {}, []
    _wrap_phases(spent)
    for _ in range(rounds):
        start = time.process_time()
        plain = solve_bundle(model, block.cameras, block.points, block.camera_index, block.point_index, block.pixels, priors=[prior], options=options)
        plain_s = time.process_time() - start
        spent.clear()
        start = time.process_time()
        adjusted = adjust_bundle(problem, BundleOptions(threads=1, precision=True, points_precision=True))
        integrated_s = time.process_time() - start
        phases = dict(spent)
        phases["result"] -= phases["snooping"] + phases["precision"]
        phases["other"] = integrated_s - sum(phases.values())
        records.append(
            dict(
                photos=len(block.cameras),
                plain_cpu_s=round(plain_s, 3),
                integrated_cpu_s=round(integrated_s, 3),
                integrated_over_plain_cpu=round(integrated_s / plain_s, 4),
                iterations=(plain.iterations, adjusted.iterations_total),
                radius=(radius, BundleOptions().initial_trust_region_radius),
                phases_cpu_s={k: round(v, 3) for k, v in phases.items()},
                load_average=round(os.getloadavg()[0], 2),
            )
        )
    return records


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[400, 1600])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--radius", type=bb.trust_region_radius, default=1e4, help="the plain solve's first trust-region radius")
    args = parser.parse_args(argv)
    for photos in args.sizes:
        for record in bench_size(photos, args.rounds, args.radius):
            print(json.dumps(record), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
