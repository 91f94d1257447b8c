"""Every command on the shipped projects, into one folder; and a byte-for-byte diff of two
such folders (a refactoring must leave every result file as it was).

    python scripts/result_snapshot.py run OUT_DIR        # run the commands, write OUT_DIR/
    python scripts/result_snapshot.py diff BEFORE AFTER  # exit 1 and name each file that differs

``run`` calls the ``dgeo`` command as a subprocess (what a user runs) for each case below:
calibrate (linear, nonlinear), compare, every ``convert`` target, ``interpolate`` of a
trajectory written here from the lab project, ``detect``, ``bundle`` (with --eo and
--colmap-out), ``georef``, a batch of two projects and one of a bundle (their wall-clock seconds
written as 0), and ``report`` (HTML and Markdown) of
each result. Each case's stdout, stderr and exit status are kept too (``*.log``).

The files hold two absolute paths that depend on where the repository and the output
folder are (the inputs' provenance; a report's links): ``run`` writes them as
``<repo>`` and ``<out>`` so that two checkouts of the same code give the same bytes. Nothing
else is touched. Results depend on the library versions (recorded in every result file):
compare snapshots taken on one machine.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "datasets"

#: (name, arguments after ``dgeo``); ``{out}`` is the case's folder
CASES = (
    ("calibrate-paper-linear", ["calibrate", "{data}/paper/project.toml", "-o", "{out}/RESULT.json", "--method", "linear"]),
    ("calibrate-paper-nonlinear", ["calibrate", "{data}/paper/project.toml", "-o", "{out}/RESULT.json", "--method", "nonlinear"]),
    ("calibrate-lab-nonlinear", ["calibrate", "{data}/lab_demo/project.toml", "-o", "{out}/RESULT.json", "--method", "nonlinear"]),
    ("compare-lab", ["compare", "{data}/lab_demo/project.toml", "-o", "{out}/COMPARE.json"]),
    ("convert-lab-eo", ["convert", "{data}/lab_demo/project.toml", "-o", "{out}/EO.csv", "--calibration", "{root}/calibrate-lab-nonlinear/RESULT.json"]),
    ("convert-lab-lever", ["convert", "{data}/lab_demo/project.toml", "-o", "{out}/EO.csv", "--misalignment", "0.1,-0.2,0.3", "--lever-arm", "0.1,0.2,-0.3"]),
    ("convert-lab-ypr-error", ["convert", "{data}/lab_demo/project.toml", "-o", "{out}/EO.csv", "--orientation", "ypr"]),
    ("convert-lab-pix4d", ["convert", "{data}/lab_demo/project.toml", "-o", "{out}/pix4d.txt", "--to", "pix4d"]),
    ("convert-lab-metashape", ["convert", "{data}/lab_demo/project.toml", "-o", "{out}/metashape.txt", "--to", "metashape"]),
    ("convert-lab-patb", ["convert", "{data}/lab_demo/project.toml", "-o", "{out}/patb.ori", "--to", "patb"]),
    ("convert-lab-bluh", ["convert", "{data}/lab_demo/project.toml", "-o", "{out}/bluh.txt", "--to", "bluh"]),
    ("convert-lab-opf", ["convert", "{data}/lab_demo/project.toml", "-o", "{out}/opf", "--to", "opf", "--camera", "3060,2036,3111.1"]),
    ("convert-lab-colmap", ["convert", "{data}/lab_demo/project.toml", "-o", "{out}/colmap", "--to", "colmap", "--camera", "3060,2036,3111.1"]),
    ("convert-lab-ypr-pix4d", ["convert", "{data}/lab_demo/project.toml", "-o", "{out}/pix4d.txt", "--to", "pix4d", "--orientation", "ypr"]),
    ("detect-lab", ["detect", "--ins", "{data}/lab_demo/INS.csv", "--photo", "{data}/lab_demo/PHOTO.csv", "--crs", "EPSG:31466", "-o", "{out}/DETECT.json"]),
    (
        "interpolate-csv",
        ["interpolate", "--trajectory", "{root}/trajectory/TRAJ.csv", "--events", "{root}/trajectory/EVENTS.csv", "--crs", "EPSG:31466", "-o", "{out}/INS.csv"],
    ),
    ("bundle-lab", ["bundle", "{data}/lab_bundle/project.toml", "-o", "{out}/BUNDLE.json", "--eo", "{out}/EO.csv"]),
    ("bundle-lab-colmap-out", ["bundle", "{data}/lab_bundle/project.toml", "-o", "{out}/BUNDLE.json", "--colmap-out", "{out}/colmap"]),
    ("bundle-aerial-error", ["bundle", "{data}/aerial_georef/project.toml", "-o", "{out}/BUNDLE.json"]),
    ("bundle-aerial-egm96", ["bundle", "{data}/aerial_egm96/project.toml", "-o", "{out}/BUNDLE.json"]),
    ("bundle-aerial-egm96-heights-mixed", ["bundle", "{data}/aerial_egm96/project.toml", "-o", "{out}/BUNDLE.json", "--points-crs", "EPSG:25832"]),
    ("bundle-aerial-gnss", ["bundle", "{data}/aerial_gnss/project.toml", "-o", "{out}/BUNDLE.json"]),
    ("bundle-aerial-gnss-plain", ["bundle", "{data}/aerial_gnss/project.toml", "-o", "{out}/BUNDLE.json", "--gnss-bias", "none", "--estimate", "misalignment"]),
    ("bundle-lab-selfcal", ["bundle", "{data}/lab_bundle/project.toml", "-o", "{out}/BUNDLE.json", "--estimate", "misalignment,lever-arm,focal"]),
    ("convert-lab-bundle-calibration", ["convert", "{data}/lab_bundle/project.toml", "-o", "{out}/EO.csv", "--calibration", "{root}/bundle-lab/BUNDLE.json"]),
    ("georef-aerial", ["georef", "{data}/aerial_georef/project.toml", "-o", "{out}/GEOREF.json"]),
    ("batch-calibrate", ["batch", "{data}/paper/project.toml", "{data}/lab_demo/project.toml", "-o", "{out}/BATCH", "--workers", "1"]),
    ("batch-bundle", ["batch", "{data}/lab_bundle/project.toml", "--command", "bundle", "-o", "{out}/BATCH", "--workers", "1"]),
)
#: (name, source result file relative to the snapshot root, report suffix)
REPORTS = tuple(
    (f"report-{case}-{suffix}", f"{case}/{result}", suffix)
    for case, result in (
        ("calibrate-paper-nonlinear", "RESULT.json"),
        ("compare-lab", "COMPARE.json"),
        ("bundle-lab", "BUNDLE.json"),
        ("bundle-lab-selfcal", "BUNDLE.json"),
        ("georef-aerial", "GEOREF.json"),
        ("batch-calibrate", "BATCH"),
    )
    for suffix in ("html", "md")
)


def _trajectory(root: Path) -> None:
    """A 10 Hz CSV trajectory through the lab project's INS records, and its events (the
    records' times at a fixed offset): deterministic, written with fixed decimals."""
    import numpy as np

    rows = [line.split(",") for line in (DATA / "lab_demo" / "INS.csv").read_text().splitlines()[1:]]
    values = np.array([[float(v) for v in r[1:]] for r in rows])
    t_rec = 1000.0 + 2.0 * np.arange(len(rows))
    t = np.arange(t_rec[0] - 1.0, t_rec[-1] + 1.0, 0.1)
    cols = [np.interp(t, t_rec, values[:, j]) for j in range(values.shape[1])]
    folder = root / "trajectory"
    folder.mkdir()
    lines = ["time,easting,northing,height,roll,pitch,heading"]
    lines += [",".join([f"{tt:.3f}"] + [f"{c[i]:.6f}" for c in cols]) for i, tt in enumerate(t)]
    (folder / "TRAJ.csv").write_text("\n".join(lines) + "\n")
    events = ["id,time"] + [f"{r[0]},{tt + 0.037:.3f}" for r, tt in zip(rows, t_rec)]
    (folder / "EVENTS.csv").write_text("\n".join(events) + "\n")


def _dgeo(args: list, log: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "dgeo_graph", *args], capture_output=True, text=True, cwd=REPO)
    log.write_text(f"exit {proc.returncode}\n--- stdout\n{proc.stdout}--- stderr\n{proc.stderr}")


def _batch_seconds(folder: Path) -> None:
    """A batch's wall-clock seconds (summary.csv's ``seconds`` column, each BATCH.json's
    ``seconds``) as 0 and each BATCH.json's ``key`` (it hashes absolute paths) as
    ``<key>``, before the batch reports are rendered from them."""
    import csv

    summary = folder / "summary.csv"
    with open(summary, newline="") as fh:
        rows = list(csv.reader(fh))
    col = rows[0].index("seconds")
    for row in rows[1:]:
        row[col] = "0"
    with open(summary, "w", newline="") as fh:
        csv.writer(fh, lineterminator="\n").writerows(rows)
    for path in folder.rglob("BATCH.json"):
        data = json.loads(path.read_text())
        data["seconds"] = 0
        data["key"] = "<key>"  # a hash of the inputs' absolute paths: the checkout's folder
        path.write_text(json.dumps(data, indent=2) + "\n")


def _normalise(root: Path) -> None:
    """``<repo>`` and ``<out>`` for the two absolute paths (see the module's docstring)."""
    for path in root.rglob("*"):
        if not path.is_file():
            continue
        try:
            text = path.read_text()
        except UnicodeDecodeError:
            continue
        new = text.replace(str(root), "<out>").replace(str(REPO), "<repo>")
        if new != text:
            path.write_text(new)


def run(out: Path) -> None:
    if out.exists():
        raise SystemExit(f"{out}: exists; give a new folder")
    out.mkdir(parents=True)
    out = out.resolve()
    _trajectory(out)
    fill = {"data": str(DATA), "root": str(out)}
    for name, args in CASES:
        case = out / name
        case.mkdir()
        _dgeo([a.format(out=case, **fill) for a in args], out / f"{name}.log")
        if name.startswith("batch-"):
            _batch_seconds(case / "BATCH")
    for name, source, suffix in REPORTS:
        case = out / name
        case.mkdir()
        _dgeo(["report", str(out / source), "-o", str(case / f"report.{suffix}")], out / f"{name}.log")
    _normalise(out)
    print(json.dumps({"snapshot": str(out), "files": sum(1 for p in out.rglob("*") if p.is_file())}))


def diff(before: Path, after: Path) -> int:
    a = {p.relative_to(before) for p in before.rglob("*") if p.is_file()}
    b = {p.relative_to(after) for p in after.rglob("*") if p.is_file()}
    bad = [f"only in {before}: {p}" for p in sorted(a - b)] + [f"only in {after}: {p}" for p in sorted(b - a)]
    bad += [f"differs: {p}" for p in sorted(a & b) if (before / p).read_bytes() != (after / p).read_bytes()]
    for line in bad:
        print(line)
    print(json.dumps({"files": len(a | b), "identical": len(a & b) - sum(1 for x in bad if x.startswith("differs")), "different": len(bad)}))
    return 1 if bad else 0


def main(argv) -> int:
    if len(argv) == 2 and argv[0] == "run":
        run(Path(argv[1]))
        return 0
    if len(argv) == 3 and argv[0] == "diff":
        return diff(Path(argv[1]), Path(argv[2]))
    print(__doc__.split("\n\n")[1], file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
