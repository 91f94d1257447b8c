"""`dgeo batch` of simulated aerial bundle projects, serial: the command's wall and CPU time.

    python scripts/bench_bundle_batch.py [--projects 8] [--photos 300] [--observations 90000] [--threads 1]
                                         [--rounds 1] [--against TREE]

Writes ``--projects`` projects of the aerial simulator scaled to about ``--photos`` photos and
``--observations`` observations (:func:`dgeo_graph.datasets.aerial.write_aerial_project` with
:func:`~dgeo_graph.datasets.aerial.scaled_aerial_parameters`, seeds 1, 2, …) into a temporary
folder, then runs ``dgeo batch … --command bundle --workers 1`` on them (the bundle's threads
as ``--threads``, written into each project file; ``auto``: the setting left out, so the
batch chooses) ``--rounds`` times. ``--against TREE``: each round runs the command of another
checkout too (its package first on PYTHONPATH; the order alternates from round to round), on
the same projects, so that old and new code meet the same load.

One JSON line: the projects, their photos and observations, and ``runs``, each with the code
it ran (``tree``: this checkout or TREE), ``batch_s`` (the command's wall time, interpreter
start included), ``cpu_s`` (the command's user + system CPU seconds: its own and its
children's, from ``getrusage(RUSAGE_CHILDREN)``: the fair figure on a shared machine),
``per_project_s``, each project's status and seconds (summary.csv), the load average at its
start and end and whether the BUNDLE.json files were the same bytes as the first run's (the
wall-clock ``seconds`` of BATCH.json aside); ``median`` per tree: ``batch_s``, ``cpu_s``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from dgeo_graph.datasets.aerial import scaled_aerial_parameters, write_aerial_project

HERE = str(Path(__file__).resolve().parents[1])


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _results(out: Path) -> dict:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("BUNDLE.json"))}


def run_batch(files: list, out: Path, tree: str) -> tuple:
    """One ``dgeo batch`` of ``files`` into ``out`` with the package of ``tree``: (record, results)."""
    shutil.rmtree(out, ignore_errors=True)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([tree, *filter(None, [os.environ.get("PYTHONPATH")])]))
    load0 = os.getloadavg()[0]
    cpu0 = _children_cpu()
    t0 = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "dgeo_graph.cli", "batch", *files, "--command", "bundle", "-o", str(out), "--workers", "1"],
        capture_output=True,
        text=True,
        env=env,
        cwd=tree,
    )
    wall = time.perf_counter() - t0
    cpu = _children_cpu() - cpu0
    table = out / "summary.csv"
    rows = list(csv.DictReader(table.read_text().splitlines())) if table.exists() else []
    if done.returncode:
        print(done.stderr[-2000:], file=sys.stderr)
    record = dict(
        tree=tree,
        batch_s=round(wall, 3),
        cpu_s=round(cpu, 3),
        per_project_s=round(wall / max(1, len(files)), 3),
        exit_status=done.returncode,
        statuses=[row.get("status") for row in rows],
        project_seconds=[row.get("seconds") for row in rows],
        load_average_start=round(load0, 2),
        load_average_end=round(os.getloadavg()[0], 2),
    )
    return record, _results(out)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--projects", type=int, default=8)
    parser.add_argument("--photos", type=int, default=300)
    parser.add_argument("--observations", type=int, default=90_000)
    parser.add_argument("--threads", default="1", help="the bundle's threads in each project file, or 'auto' (not set)")
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--against", metavar="TREE", help="another checkout to run in alternation (its repository folder)")
    args = parser.parse_args(argv)
    trees = [HERE] if args.against is None else [HERE, str(Path(args.against).resolve())]
    runs, first = [], None
    with tempfile.TemporaryDirectory() as root:
        files, sizes = [], []
        for seed in range(1, args.projects + 1):
            folder = Path(root) / f"block{seed}"
            sim = write_aerial_project(folder, seed, outputs=False, check_points=False, **scaled_aerial_parameters(args.photos, args.observations))
            project = folder / "project.toml"
            if args.threads != "auto":
                project.write_text(project.read_text().replace("[bundle]\n", f"[bundle]\nthreads = {int(args.threads)}\n"))
            files.append(str(project))
            sizes.append((len(sim.ins.ids), len(sim.observations.image_ids)))
        for k in range(args.rounds):
            for tree in trees if k % 2 == 0 else trees[::-1]:
                record, results = run_batch(files, Path(root) / "OUT", tree)
                first = results if first is None else first
                record["same_results"] = results == first
                runs.append(record)
    median = {tree: {key: statistics.median(r[key] for r in runs if r["tree"] == tree) for key in ("batch_s", "cpu_s")} for tree in trees}
    out = dict(
        projects=args.projects,
        photos=[s[0] for s in sizes],
        observations=[s[1] for s in sizes],
        threads=args.threads,
        runs=runs,
        median=median,
    )
    print(json.dumps(out))
    return max(r["exit_status"] for r in runs)


if __name__ == "__main__":
    sys.exit(main())
