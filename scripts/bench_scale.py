"""Bench the Schur bundle solver against Ceres (pycolmap, SPARSE_SCHUR) over block sizes.

    python scripts/bench_bundle.py --scale [--sizes 400 1600 6400] [--rounds 3] [--no-integrated] [--radius R]
    python scripts/bench_scale.py [the same options]

For each size (photos; 300 observations per photo) the aerial block of
``bench_bundle.aerial_simulation`` and its plain bundle (``bench_bundle.plain_block``), then
``rounds`` interleaved rounds of: our ``solve_bundle``, pycolmap's Ceres adjuster, and (unless
``--no-integrated``) ``adjust_bundle`` of the integrated bundle (boresight + lever arm, data
snooping on, the photos' and points' covariances). Each solver on 1 thread (``--threads``
for ours), both plain solvers from the first trust-region radius ``--radius`` (default
Ceres' 1e4; the integrated bundle starts from its own, ``BundleOptions.initial_trust_region_radius``:
give that value to compare the two at equal radius). One JSON line per size: photos, observations, ours_s, ceres_s, ratio (the median
of the rounds' ours / Ceres; the same of process CPU seconds beside it), iterations, both final costs, ours_peak_mb and ceres_peak_mb (and per observation)
(resident memory above that before the call, the heap's free memory returned first: the
kernel's high-water mark of the call, or where it cannot be reset the resident memory sampled
every 5 ms; the rounds' maximum), the
integrated seconds and integrated ÷ plain (median of the rounds), the load average at the
start and the end, the reduced system's factorisation. Then one line with the exponent of
time in photos (least squares of log time on log photos) for ours and Ceres.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import json
import os
import statistics
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_bundle as bb  # noqa: E402  (this folder's module)

PAGE = os.sysconf("SC_PAGE_SIZE")


def _rss() -> int:
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * PAGE


def _trim() -> None:
    """Garbage-collect and give the heap's free memory back (glibc), so that the next call's
    peak counts the memory it takes rather than reusing what an earlier call freed."""
    gc.collect()
    try:
        ctypes.CDLL(None).malloc_trim(0)
    except (OSError, AttributeError):
        pass


def _reset_peak() -> bool:
    """Set the kernel's resident high-water mark (VmHWM) to the current resident memory
    (Linux: /proc/self/clear_refs); False where that is not possible."""
    try:
        with open("/proc/self/clear_refs", "w") as refs:
            refs.write("5")
        return True
    except OSError:
        return False


def _high_water() -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    return 0


def peak_call(call):
    """(result, wall s, peak MB above the resident memory before the call, process CPU s) of
    call(), the heap trimmed first (:func:`_trim`). The peak is the kernel's high-water mark
    of the call (exact) where /proc/self/clear_refs can reset it, else the resident memory
    sampled every 5 ms."""
    _trim()
    exact = _reset_peak()
    base, peak, done = _rss(), [0], threading.Event()

    def sample():
        while not done.wait(0.005):
            peak[0] = max(peak[0], _rss())

    watcher = threading.Thread(target=sample, daemon=True)
    if not exact:
        watcher.start()
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        out = call()
    finally:
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        done.set()
        if not exact:
            watcher.join()
    peak[0] = max(peak[0], _high_water() if exact else _rss())
    return out, wall, (peak[0] - base) / 2**20, cpu


def bench_size(photos: int, rounds: int, integrated: bool, threads: int, seed: int = 1600, radius: float = 1e4) -> dict:
    """The JSON record of one size (module docstring)."""
    import pycolmap

    from dgeo_graph.estimate.bundle.integrated import BundleOptions, adjust_bundle
    from dgeo_graph.estimate.bundle.models import PinholePoseModel
    from dgeo_graph.estimate.bundle.schur import SolverOptions, solve_bundle

    load0 = os.getloadavg()[0]
    problem = bb.aerial_problem(bb.aerial_simulation(photos, 300 * photos, seed))
    block = bb.plain_block(problem)
    rec, config = bb.plain_reconstruction(block)
    model = PinholePoseModel(block.intrinsics)
    prior = bb.FixedPointObservations(model, block.control_camera, block.control[block.control_index], block.control_pixels)
    options = SolverOptions(threads=threads, initial_trust_region_radius=radius, **bb.TOLERANCES)

    def ours():
        return solve_bundle(model, block.cameras, block.points, block.camera_index, block.point_index, block.pixels, priors=[prior], options=options)

    runs = {"ours": [], "ceres": [], "integrated": []}
    for _ in range(rounds):
        runs["ours"].append(peak_call(ours))
        copy = pycolmap.Reconstruction(rec)
        runs["ceres"].append(peak_call(lambda copy=copy: bb.ceres_solve(copy, config, "SPARSE_SCHUR", 1, radius=radius)[0]))
        del copy
        if integrated:
            runs["integrated"].append(peak_call(lambda: adjust_bundle(problem, BundleOptions(threads=threads, precision=True, points_precision=True))))
    result, summary = runs["ours"][-1][0], runs["ceres"][-1][0]
    record = dict(
        photos=len(block.cameras),
        observations=block.num_observations,
        ours_s=round(statistics.median(r[1] for r in runs["ours"]), 3),
        ceres_s=round(statistics.median(r[1] for r in runs["ceres"]), 3),
        ratio=round(statistics.median(o[1] / c[1] for o, c in zip(runs["ours"], runs["ceres"])), 4),
        ours_cpu_s=round(statistics.median(r[3] for r in runs["ours"]), 3),
        ceres_cpu_s=round(statistics.median(r[3] for r in runs["ceres"]), 3),
        ratio_cpu=round(statistics.median(o[3] / c[3] for o, c in zip(runs["ours"], runs["ceres"])), 4),
        iterations=result.iterations,
        ceres_iterations=bb.steps(summary),
        ours_final_cost=result.final_cost,
        ceres_final_cost=float(summary.final_cost),
        ours_peak_mb=round(max(r[2] for r in runs["ours"]), 1),
        ceres_peak_mb=round(max(r[2] for r in runs["ceres"]), 1),
        ours_bytes_per_observation=round(max(r[2] for r in runs["ours"]) * 2**20 / block.num_observations),
        ceres_bytes_per_observation=round(max(r[2] for r in runs["ceres"]) * 2**20 / block.num_observations),
        rounds=rounds,
        threads=threads,
        initial_trust_region_radius=radius,
        factorization=result.factorization,
        ours_phases={k: round(v, 3) for k, v in result.timings.items()},
    )
    if integrated:
        adj = runs["integrated"][-1][0]
        record.update(
            integrated_s=round(statistics.median(r[1] for r in runs["integrated"]), 3),
            integrated_over_plain=round(statistics.median(i[1] / o[1] for i, o in zip(runs["integrated"], runs["ours"])), 4),
            integrated_over_plain_cpu=round(statistics.median(i[3] / o[3] for i, o in zip(runs["integrated"], runs["ours"])), 4),
            integrated_peak_mb=round(max(r[2] for r in runs["integrated"]), 1),
            integrated_iterations=adj.iterations_total,
            integrated_radius=BundleOptions().initial_trust_region_radius,
            integrated_snooping=adj.normalised_residuals is not None,
            integrated_warnings=list(adj.warnings),
        )
    record.update(load_average_start=round(load0, 2), load_average_end=round(os.getloadavg()[0], 2))
    return record


def exponent(records, key: str) -> float | None:
    """Slope of log(time) on log(photos) over the records (None for fewer than two)."""
    if len(records) < 2:
        return None
    x = np.log([r["photos"] for r in records])
    y = np.log([r[key] for r in records])
    return round(float(np.polyfit(x, y, 1)[0]), 3)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[400, 1600, 6400], metavar="PHOTOS")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1, help="our solver's threads (Ceres: 1)")
    parser.add_argument("--no-integrated", action="store_true", help="skip the integrated bundle")
    parser.add_argument("--radius", type=bb.trust_region_radius, default=1e4, help="the plain solvers' first trust-region radius (Ceres' default 1e4)")
    args = parser.parse_args(argv)
    records = []
    for photos in args.sizes:
        records.append(bench_size(photos, args.rounds, not args.no_integrated, args.threads, radius=args.radius))
        print(json.dumps(records[-1]), flush=True)
    print(
        json.dumps(
            dict(
                exponent_ours=exponent(records, "ours_s"),
                exponent_ceres=exponent(records, "ceres_s"),
                sizes=args.sizes,
                initial_trust_region_radius=args.radius,
            )
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
