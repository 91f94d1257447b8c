"""`dgeo bundle` on production-sized projects, as a subprocess, beside its library call.

    python scripts/bench_bundle_command.py [--sizes 1600 6400] [--rounds 1] [--threads N]
                                           [--keep DIR] [--against TREE]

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

``--against TREE``: each round runs the command of another checkout too (its package first on
PYTHONPATH; the order alternates from round to round), on the same files, reported as
``against_command_s``, ``against_command_cpu_s``, ``against_outside_s`` and
``command_over_against`` (the median of the rounds' ratios), and its BUNDLE.json compared
with this tree's (``same_bundle_json``: equal but for ``provenance``).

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


def run_command(project: Path, threads: int, tree: Path | None = None, output: str = "BUNDLE.json") -> dict:
    """Wall s, CPU s (user + system) and peak RSS [MB] of ``dgeo bundle project --threads N``
    (``tree``: that checkout's package first on PYTHONPATH; ``output``: its BUNDLE.json)."""
    cmd = [sys.executable, "-m", "dgeo_graph.cli", "bundle", str(project), "--threads", str(threads), "-o", output]
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(tree)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=project.parent, env=env)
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

    from dgeo_graph.commands.bundle import bundle_options, bundle_problem, start_of
    from dgeo_graph.project.block import read_block
    from dgeo_graph.project.gnss_ins import gnss_ins_parameters
    from dgeo_graph.project.toml import settings_for

    settings = settings_for(str(project), "bundle", threads=threads)
    block = read_block(settings)
    problem = bundle_problem(block, None, start_of(settings))
    extras = gnss_ins_parameters(block, problem)
    return dataclasses.replace(problem, gnss_bias=extras.bias, latency=extras.latency), bundle_options(settings)


def _same_results(a: Path, b: Path) -> bool:
    """Whether two BUNDLE.json files hold the same values but for ``provenance``."""
    one, two = json.loads(a.read_text()), json.loads(b.read_text())
    one.pop("provenance", None)
    two.pop("provenance", None)
    return one == two


def bench_size(photos: int, rounds: int, threads: int, folder: Path, against: Path | None = None) -> dict:
    from dgeo_graph.datasets.aerial import scaled_aerial_parameters, write_aerial_project
    from dgeo_graph.estimate.bundle.integrated import adjust_bundle

    folder.mkdir(parents=True, exist_ok=True)
    project = folder / "project.toml"
    if not project.exists():
        write_aerial_project(folder, 1600, outputs=True, check_points=False, **scaled_aerial_parameters(photos, 300 * photos))
    os.sync()  # the written files' dirty pages go to disk now, not during the first round (12 797 photos: 81 s against 57 s)
    problem, options = library_problem(project, threads)
    load0 = os.getloadavg()[0]
    commands, library, others = [], [], []
    for k in range(rounds):
        if against is not None and k % 2:
            others.append(run_command(project, threads, against, "BUNDLE_against.json"))
        commands.append(run_command(project, threads))
        if against is not None and not k % 2:
            others.append(run_command(project, threads, against, "BUNDLE_against.json"))
        adjusted, wall, peak, cpu = bs.peak_call(lambda: adjust_bundle(problem, options))
        library.append(dict(s=wall, cpu_s=cpu, peak_mb=peak))
        del adjusted
    med = statistics.median
    record = dict(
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
    )
    if against is not None:
        record.update(
            against=str(against),
            against_command_s=round(med(r["s"] for r in others), 3),
            against_command_cpu_s=round(med(r["cpu_s"] for r in others), 3),
            against_outside_s=round(med(o["s"] - lib["s"] for o, lib in zip(others, library)), 3),
            command_over_against=round(med(c["s"] / o["s"] for c, o in zip(commands, others)), 4),
            against_peak_mb=round(max(r["peak_mb"] for r in others), 1),
            same_bundle_json=_same_results(folder / "BUNDLE.json", folder / "BUNDLE_against.json"),
        )
    record.update(load_average_end=round(os.getloadavg()[0], 2))
    return record


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1600, 6400], metavar="PHOTOS")
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument(
        "--threads", type=int, default=os.cpu_count() or 1, help="the command's --threads and the library call's (default: the cores, the command's default)"
    )
    parser.add_argument("--keep", type=Path, default=None, help="write the projects into DIR/p<photos> and keep them (a later run reuses them)")
    parser.add_argument("--against", type=Path, default=None, help="another checkout whose command runs beside this one's, alternately")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_bundle_command_") as tmp:
        root = args.keep if args.keep is not None else Path(tmp)
        for photos in args.sizes:
            print(json.dumps(bench_size(photos, args.rounds, args.threads, root / f"p{photos}", args.against)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
