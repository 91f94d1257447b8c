"""Benchmark of the command itself: ``dgeo convert`` on a generated INS file, next to a floor.

    python scripts/bench_cli.py [--rows 1000000] [--repeat 1] [--keep DIR]

Needs GNU time at /usr/bin/time for the peak memory of each subprocess (Debian: ``apt-get
update && apt-get install -y time``); the script stops with that hint if it is missing.

Generates, in a temporary folder, an INS CSV of ``--rows`` rows (ETRS89 / UTM 32N,
EPSG:25832: ``id,time,easting,northing,height,roll,pitch,heading``, positions to the mm,
roll and pitch of a few degrees, any heading, angles to 1e-6 deg), and a copy whose last
line has a bad cell. Prints one JSON line:

- ``rows``; ``convert_s``, ``convert_peak_mb``: ``dgeo convert INS.csv --crs EPSG:25832
  --system bluh -o EO.csv`` as a subprocess (wall time, peak RSS from ``/usr/bin/time -v``);
- ``pix4d_s``, ``pix4d_peak_mb``: the same with ``--to pix4d``;
- ``bad_last_line_s``: the same command on the file with a bad cell on its last line
  (it must fail naming that line; ``bad_last_line_message`` is its message);
- ``floor_s``, ``floor_peak_mb``: the floor, a subprocess in which pyarrow reads the same
  CSV and writes a CSV of the EO file's shape (id and six float columns);
  ``ratio_to_floor`` = convert_s / floor_s;
- ``library_s``: the library call in this process (read_ins_csv, exterior_orientation,
  write_eo_csv);
- ``stream_s``, ``stream_peak_mb``: the chunked conversion
  (:func:`dgeo_graph.io.stream.convert_ins_csv`, the same bytes) as a subprocess.

- ``startup_s``: ``dgeo convert --help`` (the imports and the parser of the command);
  ``version_s``: ``dgeo --version``;
- ``*_cpu_s``: the CPU seconds (user + system, every thread) of the same subprocesses, and
  ``cpu_ratio_to_floor`` = convert_cpu_s / floor_cpu_s: on a busy machine (other
  processes on the cores) the wall times are mostly waiting and the CPU seconds are the
  comparable figure; ``load_average_1min`` before and after the run says which it was;
  ``bad_last_line_ratio_to_floor`` = bad_last_line_s / floor_s.

The subprocesses run with Python's bytecode cache on (``PYTHONDONTWRITEBYTECODE`` removed
from their environment, one warm-up run first), as an installed package runs: without it
every start compiles the package's modules again (``startup_nocache_s``).

Each time is the best of ``--repeat`` runs; the floor, convert, pix4d and bad-line runs
are made in rounds (one of each per round), and ``ratio_to_floor_rounds`` /
``bad_last_line_ratio_rounds`` give each round's ratio of runs made side by side: on a
machine whose load comes and goes, their median says more than the ratio of the bests.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

GNU_TIME = "/usr/bin/time"
CRS = "EPSG:25832"
HEADER = "id,time,easting,northing,height,roll,pitch,heading"

STREAM = """
import sys
from dgeo_graph.io.stream import convert_ins_csv
convert_ins_csv(sys.argv[1], "EPSG:25832", "deg", "bluh", None, None, None, "exact", sys.argv[2], "gon")
"""

FLOOR = """
import sys, pyarrow as pa, pyarrow.csv as pc
t = pc.read_csv(sys.argv[1])
out = pa.table({"id": t["id"].cast(pa.string()), "easting": t["easting"], "northing": t["northing"], "height": t["height"],
                "phi": t["roll"], "omega": t["pitch"], "kappa": t["heading"]})
pc.write_csv(out, sys.argv[2])
"""


def make_ins_csv(path: str, rows: int, bad_last: bool = False, seed: int = 1, chunk: int = 1_000_000) -> None:
    """An INS file of ``rows`` rows (see the module docstring), written in chunks."""
    import pyarrow as pa
    import pyarrow.csv as pc

    rng = np.random.default_rng(seed)
    with open(path, "wb") as fh:
        fh.write((HEADER + "\n").encode())
        for start in range(0, rows, chunk):
            n = min(chunk, rows - start)
            k = np.arange(start, start + n)
            table = pa.table(
                {
                    "id": pa.array(k + 1).cast(pa.string()),
                    "time": np.round(400000.0 + 0.5 * k, 3),
                    "easting": np.round(480000 + rng.uniform(0, 40000, n), 3),
                    "northing": np.round(5500000 + rng.uniform(0, 40000, n), 3),
                    "height": np.round(1000 + rng.normal(0, 20, n), 3),
                    "roll": np.round(rng.normal(0, 1.5, n), 6),
                    "pitch": np.round(rng.normal(0, 1.5, n), 6),
                    "heading": np.round(rng.uniform(0, 360, n), 6),
                }
            )
            pc.write_csv(table, fh, pc.WriteOptions(include_header=False, quoting_style="none"))
        if bad_last:  # one more line, whose heading is no number
            fh.write(f"{rows + 1},{400000.0 + 0.5 * rows},500000.0,5520000.0,1000.0,0.5,-0.5,x\n".encode())


#: the subprocesses' environment: bytecode cached, as an installed package runs
CACHED = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def timed(argv: list, env=None) -> tuple:
    """(wall seconds, peak RSS [MB], exit status, stderr, CPU seconds) of ``argv`` under GNU time."""
    start = time.perf_counter()
    proc = subprocess.run([GNU_TIME, "-v", *argv], capture_output=True, text=True, env=CACHED if env is None else env)
    wall = time.perf_counter() - start
    peak = re.search(r"Maximum resident set size \(kbytes\): (\d+)", proc.stderr)
    cpu = re.findall(r"(?:User|System) time \(seconds\): ([0-9.]+)", proc.stderr)
    if peak is None or len(cpu) != 2:
        sys.exit(f"bench_cli: {GNU_TIME} -v gave no peak memory or CPU time: {proc.stderr[-500:]}")
    err = "\n".join(ln for ln in proc.stderr.splitlines() if not ln.startswith(("\t", "Command exited")))
    return wall, int(peak.group(1)) / 1024.0, proc.returncode, err.strip(), sum(map(float, cpu))


def best(argv: list, repeat: int, expect_ok: bool = True, env=None) -> tuple:
    """(best wall, largest peak [MB], the first run's stderr, best CPU seconds) of ``repeat`` runs."""
    runs = [timed(argv, env) for _ in range(repeat)]
    for _, _, code, err, _ in runs:
        if (code == 0) != expect_ok:
            sys.exit(f"bench_cli: {' '.join(map(str, argv))} exited {code}: {err}")
    return min(r[0] for r in runs), max(r[1] for r in runs), runs[0][3], min(r[4] for r in runs)


def rounds(commands: dict, repeat: int) -> dict:
    """{name: the ``repeat`` runs of :func:`timed`} of ``commands`` ({name: (argv, whether
    it should succeed)}), run in rounds of one run each: a load that comes and goes falls on
    all of them alike, and a round's ratios compare runs made side by side."""
    runs = {name: [] for name in commands}
    for _ in range(repeat):
        for name, (argv, expect_ok) in commands.items():
            run = timed(argv)
            if (run[2] == 0) != expect_ok:
                sys.exit(f"bench_cli: {' '.join(map(str, argv))} exited {run[2]}: {run[3]}")
            runs[name].append(run)
    return runs


def summary(runs: list) -> tuple:
    """(best wall, largest peak [MB], the first run's stderr, best CPU seconds) of runs of :func:`timed`."""
    return min(r[0] for r in runs), max(r[1] for r in runs), runs[0][3], min(r[4] for r in runs)


def library_seconds(ins_path: str, out: str, repeat: int) -> float:
    from dgeo_graph.georef.eo import exterior_orientation
    from dgeo_graph.io.files import read_ins_csv, write_eo_csv

    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        ins = read_ins_csv(ins_path, CRS, "deg")
        eo = exterior_orientation(ins, "bluh")
        write_eo_csv(out, eo, "gon")
        times.append(time.perf_counter() - start)
        del ins, eo
    return min(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--keep", help="folder for the generated files (default: a temporary one, removed)")
    args = ap.parse_args(argv)
    if not (os.path.isfile(GNU_TIME) and os.access(GNU_TIME, os.X_OK)):
        sys.exit(f"bench_cli: needs GNU time at {GNU_TIME} for peak memory; on Debian: apt-get update && apt-get install -y time")
    folder = args.keep or tempfile.mkdtemp(prefix="dgeo-bench-cli-")
    os.makedirs(folder, exist_ok=True)
    try:
        ins, bad = os.path.join(folder, "INS.csv"), os.path.join(folder, "INS_bad_last.csv")
        make_ins_csv(ins, args.rows)
        make_ins_csv(bad, args.rows, bad_last=True)
        dgeo = [sys.executable, "-m", "dgeo_graph.cli", "convert"]
        common = ["--crs", CRS, "--system", "bluh"]
        load_before = os.getloadavg()[0]
        timed([*dgeo, "--help"])  # (the warm-up: bytecode written)
        startup_s, _, _, startup_cpu = best([*dgeo, "--help"], max(args.repeat, 3))
        nocache_s, _, _, _ = best([*dgeo, "--help"], max(args.repeat, 3), env={**CACHED, "PYTHONDONTWRITEBYTECODE": "1"})
        version_s, _, _, _ = best([sys.executable, "-m", "dgeo_graph.cli", "--version"], max(args.repeat, 3))
        runs = rounds(
            {
                "floor": ([sys.executable, "-c", FLOOR, ins, os.path.join(folder, "floor.csv")], True),
                "convert": ([*dgeo, ins, *common, "-o", os.path.join(folder, "EO.csv")], True),
                "pix4d": ([*dgeo, ins, *common, "--to", "pix4d", "-o", os.path.join(folder, "pix4d.csv")], True),
                "bad": ([*dgeo, bad, *common, "-o", os.path.join(folder, "EO_bad.csv")], False),
            },
            args.repeat,
        )
        (floor_s, floor_mb, _, floor_cpu), (convert_s, convert_mb, _, convert_cpu) = summary(runs["floor"]), summary(runs["convert"])
        (pix4d_s, pix4d_mb, _, pix4d_cpu), (bad_s, _, bad_message, bad_cpu) = summary(runs["pix4d"]), summary(runs["bad"])
        stream_s, stream_mb, _, _ = best([sys.executable, "-c", STREAM, ins, os.path.join(folder, "EO_stream.csv")], args.repeat)
        library_s = library_seconds(ins, os.path.join(folder, "EO_library.csv"), args.repeat)
        report = {
            "rows": args.rows,
            "convert_s": round(convert_s, 3),
            "convert_cpu_s": round(convert_cpu, 2),
            "convert_peak_mb": round(convert_mb, 1),
            "pix4d_s": round(pix4d_s, 3),
            "pix4d_cpu_s": round(pix4d_cpu, 2),
            "pix4d_peak_mb": round(pix4d_mb, 1),
            "bad_last_line_s": round(bad_s, 3),
            "bad_last_line_cpu_s": round(bad_cpu, 2),
            "bad_last_line_ratio_to_floor": round(bad_s / floor_s, 2),
            "bad_last_line_message": bad_message.splitlines()[-1] if bad_message else "",
            "floor_s": round(floor_s, 3),
            "floor_cpu_s": round(floor_cpu, 2),
            "floor_peak_mb": round(floor_mb, 1),
            "ratio_to_floor": round(convert_s / floor_s, 2),
            "ratio_to_floor_rounds": [round(c[0] / f[0], 2) for c, f in zip(runs["convert"], runs["floor"])],
            "bad_last_line_ratio_rounds": [round(b[0] / f[0], 2) for b, f in zip(runs["bad"], runs["floor"])],
            "cpu_ratio_to_floor": round(convert_cpu / floor_cpu, 2),
            "startup_s": round(startup_s, 3),
            "startup_cpu_s": round(startup_cpu, 2),
            "startup_nocache_s": round(nocache_s, 3),
            "version_s": round(version_s, 3),
            "library_s": round(library_s, 3),
            "stream_s": round(stream_s, 3),
            "stream_peak_mb": round(stream_mb, 1),
            "ins_csv_mb": round(os.path.getsize(ins) / 1e6, 1),
            "load_average_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)],
        }
        print(json.dumps(report))
    finally:
        if not args.keep:
            shutil.rmtree(folder, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
