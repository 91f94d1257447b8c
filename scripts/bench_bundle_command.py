"""`dgeo bundle` on production-sized projects, as a subprocess, beside its library call.

    python scripts/bench_bundle_command.py [--sizes 1600 6400] [--rounds 1] [--threads N]
                                           [--keep DIR]

For each size (photos; 300 observations per photo) the aerial simulator's project
(:func:`dgeo_graph.datasets.aerial.write_aerial_project` with
:func:`~dgeo_graph.datasets.aerial.scaled_aerial_parameters`, seed 1600: INS.csv,
observations.csv, points.csv, project.toml naming BUNDLE.json and EO.csv) is written into a
temporary folder (``--keep``: into DIR/p<photos>, kept), then ``--rounds`` rounds of:

- *command*: ``python -m dgeo_graph.cli bundle project.toml --threads N`` as a subprocess,
  interpreter start, reading, the adjustment, BUNDLE.json and EO.csv included; its wall
  time, CPU seconds and peak resident memory (``os.wait4``'s ``ru_maxrss``);
- *library*: in this process, :func:`~dgeo_graph.estimate.bundle.integrated.adjust_bundle`
  of the problem the command builds from the same files (read, problem and options as
  :func:`dgeo_graph.commands.bundle.run` makes them; built before the clock starts) with
  ``bench_scale.peak_call`` (wall, CPU, peak above the resident memory before the call).

One JSON line per size: photos, observations, threads, the medians ``command_s``,
``command_cpu_s``, ``library_s``, ``library_cpu_s``, ``outside_s`` (command − library: what
the command adds around the adjustment), ``command_over_library`` (the median of the
rounds' ratios), the peaks ``command_peak_mb`` (the whole process) and ``library_peak_mb``
(above the process before the call), the size of BUNDLE.json and the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_scale as bs  # noqa: E402  (this folder's module)


def run_command(project: Path, threads: int) -> dict:
    """Wall s, CPU s (user + system) and peak RSS [MB] of ``dgeo bundle project --threads N``."""
    cmd = [sys.executable, "-m", "dgeo_graph.cli", "bundle", str(project), "--threads", str(threads)]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=project.parent)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    out, err = proc.stdout.read().decode(), proc.stderr.read().decode()
    proc.stdout.close()
    proc.stderr.close()
    if proc.returncode != 0:
        raise SystemExit(f"bench_bundle_command: dgeo bundle exited {proc.returncode}: {err.strip()[-500:]}")
    return dict(s=wall, cpu_s=usage.ru_utime + usage.ru_stime, peak_mb=usage.ru_maxrss / 1024, summary=out.strip().splitlines()[-1] if out.strip() else "")


def library_problem(project: Path, threads: int):
    """(problem, options) as :func:`dgeo_graph.commands.bundle.run` makes them from ``project``."""
    import dataclasses

    from dgeo_graph.commands.bundle import bundle_problem, start_of
    from dgeo_graph.estimate.bundle.integrated import BundleOptions
    from dgeo_graph.project.block import read_block
    from dgeo_graph.project.gnss_ins import gnss_ins_parameters
    from dgeo_graph.project.toml import settings_for

    settings = settings_for(str(project), "bundle", threads=threads)
    block = read_block(settings)
    problem = bundle_problem(block, None, start_of(settings))
    extras = gnss_ins_parameters(block, problem)
    problem = dataclasses.replace(problem, gnss_bias=extras.bias, latency=extras.latency)
    options = BundleOptions(
        blunder_threshold=settings.blunder_threshold,
        exclude_blunders=settings.exclude_blunders,
        precision=True,
        points_precision=settings.points_out is not None,
        threads=threads,
    )
    return problem, options


def bench_size(photos: int, rounds: int, threads: int, folder: Path) -> dict:
    from dgeo_graph.datasets.aerial import scaled_aerial_parameters, write_aerial_project
    from dgeo_graph.estimate.bundle.integrated import adjust_bundle

    folder.mkdir(parents=True, exist_ok=True)
    project = folder / "project.toml"
    if not project.exists():
        write_aerial_project(folder, 1600, outputs=True, check_points=False, **scaled_aerial_parameters(photos, 300 * photos))
    problem, options = library_problem(project, threads)
    load0 = os.getloadavg()[0]
    commands, library = [], []
    for _ in range(rounds):
        commands.append(run_command(project, threads))
        adjusted, wall, peak, cpu = bs.peak_call(lambda: adjust_bundle(problem, options))
        library.append(dict(s=wall, cpu_s=cpu, peak_mb=peak))
        del adjusted
    med = statistics.median
    return dict(
        photos=len(problem.photo_ids),
        observations=len(problem.obs_image),
        threads=threads,
        rounds=rounds,
        command_s=round(med(r["s"] for r in commands), 3),
        command_cpu_s=round(med(r["cpu_s"] for r in commands), 3),
        library_s=round(med(r["s"] for r in library), 3),
        library_cpu_s=round(med(r["cpu_s"] for r in library), 3),
        outside_s=round(med(c["s"] - lib["s"] for c, lib in zip(commands, library)), 3),
        command_over_library=round(med(c["s"] / lib["s"] for c, lib in zip(commands, library)), 4),
        command_peak_mb=round(max(r["peak_mb"] for r in commands), 1),
        library_peak_mb=round(max(r["peak_mb"] for r in library), 1),
        bundle_json_mb=round((folder / "BUNDLE.json").stat().st_size / 2**20, 2),
        command_summary=commands[-1]["summary"],
        load_average_start=round(load0, 2),
        load_average_end=round(os.getloadavg()[0], 2),
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1600, 6400], metavar="PHOTOS")
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="the command's --threads and the library call's (default: the cores, the command's default)")
    parser.add_argument("--keep", type=Path, default=None, help="write the projects into DIR/p<photos> and keep them (a later run reuses them)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_bundle_command_") as tmp:
        root = args.keep if args.keep is not None else Path(tmp)
        for photos in args.sizes:
            print(json.dumps(bench_size(photos, args.rounds, args.threads, root / f"p{photos}")), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
