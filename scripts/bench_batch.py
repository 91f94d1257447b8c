"""Batch speed: simulated lab projects on 1 worker, a pool of 2, and a Dask LocalCluster of 2.

    python scripts/bench_batch.py [--projects 200] [--strips 4] [--per-strip 7] [--method linear]

Prints one JSON line: ``projects``, ``serial_s``, ``pool2_s``, ``dask2_s``,
``speedup_pool2``, ``speedup_dask2`` (serial / parallel), ``overhead_ms`` (the runner's cost
per project on 1 worker beyond the pipeline's own work, measured on trivial 3-photo
projects: batch wall time minus the same pipeline calls made directly in a loop, divided
by the number of projects; the least of 3 alternated runs of each), and the project size and method. Each mode writes into a
fresh output folder (nothing skipped); the pool's start (fork server, imports) and the
Dask workers' first imports are inside the timings, the Dask cluster's own start is not
(a user's cluster is running before a batch is sent to it). The projects are the lab
simulator's (:func:`dgeo_graph.datasets.lab.simulate_lab`, :func:`~dgeo_graph.datasets.lab.write_lab`,
as in ``scripts/make_demo_data.py``), seeded.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

import numpy as np

from dgeo_graph import batch
from dgeo_graph.datasets.lab import simulate_lab, write_lab
from dgeo_graph.progress import Progress
from dgeo_graph.project import pipeline

SEED = 20011001
MISALIGNMENT_DEG = (0.5120, -0.3870, 1.2040)
REPEATS = 3


def make_projects(root: str, n: int, *, n_strips: int, per_strip: int, method: str) -> list:
    rng = np.random.default_rng(SEED)
    paths = []
    for k in range(n):
        e = np.radians(MISALIGNMENT_DEG) + rng.normal(0.0, np.radians(0.01), 3)
        sim = simulate_lab(rng, e, n_strips=n_strips, per_strip=per_strip)
        folder = os.path.join(root, f"p{k:04d}")
        write_lab(sim, folder)
        path = os.path.join(folder, "project.toml")
        if method != "linear":
            with open(path, "a") as fh:
                fh.write(f'[calibrate]\nmethod = "{method}"\n')
        paths.append(path)
    return paths


def timed(projects, out, **kwargs) -> float:
    t0 = time.perf_counter()
    with Progress() as progress:  # a bar when run on a terminal
        run = batch.run(projects, out_dir=out, progress=progress, **kwargs)
    seconds = time.perf_counter() - t0
    bad = run.failed
    if bad:
        raise SystemExit(f"{len(bad)} projects failed: {bad[0].error}")
    return seconds


def overhead_ms(root: str, n: int) -> float:
    """The runner's cost per trivial project beyond the pipeline's (module docstring)."""
    paths = make_projects(os.path.join(root, "trivial"), n, n_strips=1, per_strip=3, method="linear")
    for p in paths[:3]:  # warm caches (pyproj) for both measurements
        pipeline.calibrate(pipeline.settings_for(p, "calibrate"))
    direct, runner = [], []
    for repeat in range(REPEATS):  # alternated, the least of each: a busy machine's noise is one-sided
        t0 = time.perf_counter()
        for k, p in enumerate(paths):
            pipeline.calibrate(pipeline.settings_for(p, "calibrate", output=os.path.join(root, f"direct{k}.json")))
        direct.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        batch.run(paths, workers=1, out_dir=os.path.join(root, f"trivial_out{repeat}"))
        runner.append(time.perf_counter() - t0)
    return (min(runner) - min(direct)) / n * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--projects", type=int, default=200)
    parser.add_argument("--strips", type=int, default=4)
    parser.add_argument("--per-strip", type=int, default=7)
    parser.add_argument("--method", choices=("linear", "nonlinear"), default="linear")
    args = parser.parse_args()
    from dask.distributed import LocalCluster

    with tempfile.TemporaryDirectory(prefix="dgeo-bench-batch-") as root:
        projects = make_projects(os.path.join(root, "projects"), args.projects, n_strips=args.strips, per_strip=args.per_strip,
                                 method=args.method)
        timed(projects[:2], os.path.join(root, "warm"), workers=1)  # this process's imports and caches
        serial = timed(projects, os.path.join(root, "serial"), workers=1)
        pool2 = timed(projects, os.path.join(root, "pool2"), workers=2)
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=":0") as cluster:
            dask2 = timed(projects, os.path.join(root, "dask2"), scheduler=cluster.scheduler_address)
        overhead = overhead_ms(root, args.projects)
    print(json.dumps({
        "projects": args.projects, "serial_s": round(serial, 3), "pool2_s": round(pool2, 3), "dask2_s": round(dask2, 3),
        "speedup_pool2": round(serial / pool2, 2), "speedup_dask2": round(serial / dask2, 2), "overhead_ms": round(overhead, 2),
        "photos_per_project": args.strips * args.per_strip, "method": args.method, "cpus": os.cpu_count(),
    }))


if __name__ == "__main__":
    main()
