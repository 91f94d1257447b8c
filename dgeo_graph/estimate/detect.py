"""The convention detective: which angle convention, unit and object frame do two files use?

Given raw INS angles (three numbers per photo, unit unknown), raw bundle angles (three
numbers per photo, convention and unit unknown) and the photo positions, :func:`detect`
tries a finite, documented set of candidates, fits the misalignment of each with the
paper's linear adjustment (:func:`dgeo_graph.calibration.calibrate_linear`) and ranks them by
the level of their angle residuals. A right guess leaves residuals at the sensors' noise
(thousandths of a gon for the paper's lab); a wrong one leaves residuals of degrees,
because a wrong convention, unit or frame is a rotation that varies from photo to photo
and no constant misalignment can absorb it. Frames, names, units: :mod:`dgeo_graph.rotations`.

Candidates (all combinations; implausible units are skipped)
------------------------------------------------------------
* bundle convention: every convention of the core registry (``bluh``, ``patb``, ``opk`` ...)
  with object frame ``tangent`` and, for a projected CRS, ``grid``; the yaw/pitch/roll
  conventions of :mod:`dgeo_graph.tool_conventions` (``ypr``, ``dji-gimbal``) with the
  ``local-level`` frame;
* INS angle unit and photo angle unit: ``deg``, ``gon``, ``rad`` -- a unit is tried only when
  every value of its columns is a possible angle in it (|value| <= 2 pi for rad, 360 for
  deg, 400 for gon);
* INS variants (:data:`INS_VARIANTS`): as given, heading negated, roll negated, pitch
  negated, roll and pitch swapped -- the usual mistakes of hand-made exports;
* camera mounting (:data:`MOUNTS`): the camera turned by 0, 90, 180 or 270 deg about its
  viewing axis relative to the convention's image_from_body.

Ranking and verdicts
--------------------
``residual_level_gon`` = RMS of the three per-angle residual standard deviations of the
linear fit (paper Table 5 style). Candidates whose levels lie within :data:`TIE_FACTOR` of
the lowest cannot be separated by the residuals; among them the plainest reading wins
(INS angles as given and the convention's own camera mounting before any variant), then
the one with the smallest misalignment (a boresight is a small mounting error, paper §5:
"normally < 3 deg"), and that choice is reported. ``fits`` is true when the winner's level is at most
:data:`FIT_MULTIPLE` times the plausible noise ``noise_gon`` (default
:data:`PLAUSIBLE_NOISE_GON`); ``ambiguous`` is true when the runner-up's level is within
:data:`AMBIGUITY_FACTOR` of the winner's -- the data cannot tell those two apart (e.g.
tangent plane and grid on a small block flown level: the convergence is then an almost
constant rotation that the misalignment absorbs; or, on nearly level photos, two Euler
sequences of the same image axes, such as BLUH and omega-phi-kappa with the camera turned
90 deg, which differ only to second order in the tilts). Roll and pitch that vary by
degrees between photos, and strips flown in opposite directions, separate such pairs.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from dgeo_graph import conventions as _conventions
from dgeo_graph.conventions import tools as _tools
from dgeo_graph.estimate.problem import calibrate_linear, make_problem
from dgeo_graph.errors import GeodesyError
from dgeo_graph.geometry.crs import check_grid_axes
from dgeo_graph.records import InsRecords, PhotoRecords
from dgeo_graph.errors import SingularAttitudeError
from dgeo_graph.geometry.rotations import nav_from_body, rot_z
from dgeo_graph.units import from_rad, to_rad

#: INS variants: name -> function (roll, pitch, heading) -> (roll, pitch, heading)
INS_VARIANTS = {
    "as-given": lambda r, p, h: (r, p, h),
    "heading-negated": lambda r, p, h: (r, p, -h),
    "roll-negated": lambda r, p, h: (-r, p, h),
    "pitch-negated": lambda r, p, h: (r, -p, h),
    "roll-pitch-swapped": lambda r, p, h: (p, r, h),
}
#: camera rotations about its viewing axis [deg] tried for every convention
MOUNTS = (0, 90, 180, 270)
#: |value| limits of the units (a column is tried in a unit only if all values fit)
UNIT_LIMITS = {"rad": 2 * math.pi, "deg": 360.0, "gon": 400.0}
#: plausible angle noise of an INS plus a bundle [gon] (0.1 gon = 0.09 deg)
PLAUSIBLE_NOISE_GON = 0.1
#: ``fits`` when the best residual level <= FIT_MULTIPLE * noise
FIT_MULTIPLE = 5.0
#: ``ambiguous`` when runner-up level <= AMBIGUITY_FACTOR * best level
AMBIGUITY_FACTOR = 1.5
#: levels within this factor of the lowest are a tie, broken by the misalignment size
TIE_FACTOR = 1.05


@dataclass(frozen=True)
class AngleTable:
    """Raw angle numbers per photo, unit unknown: ``ids`` (N,), ``values`` (N, 3)."""

    ids: tuple
    values: np.ndarray
    source: str = "<memory>"


def plausible_units(values) -> list:
    v = np.max(np.abs(np.asarray(values, float))) if np.size(values) else 0.0
    return [u for u in ("deg", "gon", "rad") if v <= UNIT_LIMITS[u] * (1 + 1e-12)]


def _level(residual_std_gon) -> float:
    return float(np.sqrt(np.mean(np.square(residual_std_gon))))


def _candidate_key(c):
    return (c["system"], c["frame"], c["ins_angle_unit"], c["photo_angle_unit"], c["ins_variant"], c["mount_deg"])


def detect(
    ins: InsRecords,
    photo_table: AngleTable,
    ins_angles_raw=None,
    *,
    origin=None,
    systems=None,
    ins_units=None,
    photo_units=None,
    noise_gon: float = PLAUSIBLE_NOISE_GON,
) -> dict:
    """Try every candidate (module docstring) and return the DETECT.json dict.

    ``ins``: positions (and ids) of the photos; its angles are ignored when
    ``ins_angles_raw`` (N, 3 raw roll, pitch, heading numbers, in ``ins.ids`` order) is given,
    else they are taken as radians. ``photo_table``: the bundle's raw angle numbers in the
    order of the convention's angle names (phi, omega, kappa; for yaw/pitch/roll
    conventions the same three columns are read as yaw, pitch, roll). ``origin``: tangent
    plane origin in the position columns (default the block centre). ``systems``: names to
    try (default all). Returns keys ``best``, ``runner_up``, ``ambiguous``, ``fits``,
    ``candidates`` (all tried, ranked) and the thresholds used.
    """
    raw_ins = np.stack([ins.roll, ins.pitch, ins.heading], -1) if ins_angles_raw is None else np.asarray(ins_angles_raw, float)
    raw_photo = np.asarray(photo_table.values, float)
    if raw_ins.shape != (len(ins), 3) or raw_photo.shape != (len(photo_table.ids), 3):
        raise ValueError("raw angle arrays must be (N, 3) and match the ids")
    ins_units = list(ins_units or plausible_units(raw_ins))
    photo_units = list(photo_units or plausible_units(raw_photo))
    if not ins_units:
        raise ValueError(f"the INS angles of {ins.source} are no angles in deg, gon or rad (|value| up to {np.max(np.abs(raw_ins)):.6g})")
    if not photo_units:
        raise ValueError(f"the photo angles of {photo_table.source} are no angles in deg, gon or rad (|value| up to {np.max(np.abs(raw_photo)):.6g})")

    object_conventions = [(n, _conventions.get(n)) for n in _conventions.names()]
    nav_conventions = sorted({c.name: c for c in _tools.NAV_CONVENTIONS.values()}.items())
    if systems is not None:
        wanted = {s.lower() for s in systems}
        object_conventions = [(n, c) for n, c in object_conventions if n in wanted]
        nav_conventions = [(n, c) for n, c in nav_conventions if n in wanted]
    frames = ["tangent"] + (["grid"] if ins.position_crs.kind == "projected" else [])
    skipped_grid = None
    if "grid" in frames:
        try:
            check_grid_axes(ins.position_crs)
        except GeodesyError as exc:  # west/south axes (EPSG:22275), Krovak: no grid candidates
            frames.remove("grid")
            skipped_grid = " ".join(str(exc).split(";")[:1])

    photo_ref = PhotoRecords(ids=tuple(photo_table.ids), phi=np.zeros(len(photo_table.ids)), omega=np.zeros(len(photo_table.ids)), kappa=np.zeros(len(photo_table.ids)), source=photo_table.source)
    some = object_conventions[0][1] if object_conventions else _conventions.get("bluh")
    bases = {f: make_problem(ins, photo_ref, some, f, origin) for f in frames}
    if nav_conventions:
        t = bases["tangent"]
        local = _tools.LocalLevelFrame()
        bases["local-level"] = dataclasses.replace(t, frame=local, object_from_nav=local.object_from_nav(t.ins.lat, t.ins.lon))
    # the INS rows in problem order (make_problem matched ids; it raises on mismatches)
    where = {pid: i for i, pid in enumerate(ins.ids)}
    ins_rows = np.array([where[pid] for pid in bases["tangent"].ids])
    photo_rows = np.arange(len(photo_table.ids))
    raw_ins_m = raw_ins[ins_rows]
    raw_photo_m = raw_photo[photo_rows]

    jobs = [(name, conv, f) for name, conv in object_conventions for f in frames] + [(name, conv, "local-level") for name, conv in nav_conventions]
    mounts = {m: rot_z(np.radians(m)) for m in MOUNTS}
    candidates = []
    for ins_unit in ins_units:
        r0, p0, h0 = (to_rad(raw_ins_m[:, k], ins_unit) for k in range(3))
        for variant, fn in INS_VARIANTS.items():
            c_bn = nav_from_body(*fn(r0, p0, h0))
            for photo_unit in photo_units:
                angles = to_rad(raw_photo_m, photo_unit)
                for name, conv, frame in jobs:
                    base = bases[frame]
                    for mount, rz in mounts.items():
                        mounted = dataclasses.replace(conv, image_from_body=rz @ conv.image_from_body)
                        problem = dataclasses.replace(base, convention=mounted, nav_from_body=c_bn, photo_angles=angles)
                        entry = {
                            "system": name,
                            "frame": frame,
                            "ins_angle_unit": ins_unit,
                            "photo_angle_unit": photo_unit,
                            "ins_variant": variant,
                            "mount_deg": mount,
                        }
                        try:
                            with np.errstate(all="ignore"):
                                result = calibrate_linear(problem)
                        except (SingularAttitudeError, np.linalg.LinAlgError) as exc:
                            entry.update(residual_std_gon=None, residual_level_gon=math.inf, misalignment_deg=None, note=str(exc).splitlines()[0])
                            candidates.append(entry)
                            continue
                        std = from_rad(result.residual_std, "gon")
                        level = _level(std) if np.all(np.isfinite(std)) else math.inf
                        entry.update(
                            residual_std_gon=[float(v) for v in std],
                            residual_level_gon=level,
                            misalignment_deg=[float(v) for v in from_rad(result.misalignment, "deg")],
                        )
                        candidates.append(entry)

    def size(c):
        return math.inf if c["misalignment_deg"] is None else float(np.linalg.norm(c["misalignment_deg"]))

    candidates.sort(key=lambda c: (c["residual_level_gon"], size(c)))
    lowest = candidates[0]["residual_level_gon"]
    tied = [c for c in candidates if c["residual_level_gon"] <= lowest * TIE_FACTOR + 1e-15]
    rest = [c for c in candidates if not (c["residual_level_gon"] <= lowest * TIE_FACTOR + 1e-15)]
    tied.sort(key=lambda c: ((c["ins_variant"] != "as-given") + (c["mount_deg"] != 0), size(c), c["residual_level_gon"]))
    ranked = tied + rest
    best = ranked[0]
    runner = ranked[1] if len(ranked) > 1 else None
    fits = bool(math.isfinite(best["residual_level_gon"]) and best["residual_level_gon"] <= FIT_MULTIPLE * noise_gon)
    ambiguous = bool(runner is not None and math.isfinite(runner["residual_level_gon"]) and runner["residual_level_gon"] <= AMBIGUITY_FACTOR * max(best["residual_level_gon"], 1e-300))

    def public(c, with_tools=False):
        if c is None:
            return None
        out = {k: c[k] for k in ("system", "frame", "ins_angle_unit", "photo_angle_unit", "residual_std_gon", "misalignment_deg", "ins_variant", "mount_deg", "residual_level_gon")}
        out["residual_level_gon"] = None if not math.isfinite(out["residual_level_gon"]) else out["residual_level_gon"]
        if with_tools:
            out["tools"] = tools_of(c["system"], c["frame"], ins.position_crs)
        return out

    if not fits:
        verdict = (
            f"nothing fits: the best candidate leaves residuals of {best['residual_level_gon']:.4g} gon, more than "
            f"{FIT_MULTIPLE:g} x the plausible noise {noise_gon:g} gon"
        )
    elif ambiguous:
        verdict = (
            f"ambiguous: {_describe(best)} and {_describe(runner)} fit equally well on this data "
            f"({best['residual_level_gon']:.4g} vs {runner['residual_level_gon']:.4g} gon)"
        )
        if len(tied) > 1:
            verdict += "; the plainest reading with the smallest misalignment is reported first"
    else:
        verdict = f"{_describe(best)} ({best['residual_level_gon']:.4g} gon; runner-up {runner['residual_level_gon']:.4g} gon)" if runner else _describe(best)
    margin = None
    if runner is not None and math.isfinite(runner["residual_level_gon"]) and best["residual_level_gon"] > 0:
        margin = runner["residual_level_gon"] / best["residual_level_gon"]
    return {
        "best": public(best, True),
        "runner_up": public(runner, True),
        "margin": margin,
        "ambiguous": ambiguous,
        "fits": fits,
        "verdict": verdict + (f" (grid frame not tried: {skipped_grid})" if skipped_grid else ""),
        "n_photos": int(len(bases["tangent"])),
        "thresholds": {
            "noise_gon": noise_gon,
            "fit_multiple": FIT_MULTIPLE,
            "ambiguity_factor": AMBIGUITY_FACTOR,
            "tie_factor": TIE_FACTOR,
        },
        "candidates": [public(c) | ({"note": c["note"]} if "note" in c else {}) for c in ranked],
    }


def tools_of(system: str, frame: str, position_crs) -> list:
    """Names of the tools (:data:`dgeo_graph.tool_conventions.TOOLS`) whose angles are
    ``system`` in ``frame`` for positions in ``position_crs``; BLUH and PATB name themselves."""
    names = [t.tool for t in _tools.TOOLS.values() if t.convention == system and t.frame_for(position_crs) == frame]
    return names or [system]


def _describe(c) -> str:
    extra = []
    if c["ins_variant"] != "as-given":
        extra.append(c["ins_variant"])
    if c["mount_deg"]:
        extra.append(f"camera turned {c['mount_deg']} deg")
    tail = f" ({', '.join(extra)})" if extra else ""
    return f"{c['system'].upper()}, {c['frame']} frame, INS {c['ins_angle_unit']}, photo {c['photo_angle_unit']}{tail}"


def detect_files(ins_path, photo_path, crs, origin=None, noise_gon: float = PLAUSIBLE_NOISE_GON) -> dict:
    """Read an INS CSV and a photo CSV by their header names (angles as raw numbers) and detect."""
    from dgeo_graph.io.files import read_ins_csv, read_photo_csv, read_table

    # 'gon' is the widest unit the readers accept (heading up to 400, phi/omega/kappa up to
    # 400): reading in it and converting back returns the raw numbers
    ins = read_ins_csv(ins_path, crs, "gon")
    header = read_table(photo_path).header
    columns = ("phi", "omega", "kappa")
    if not set(columns) <= set(header) and {"yaw", "pitch", "roll"} <= set(header):
        columns = ("yaw", "pitch", "roll")  # a tool's yaw/pitch/roll export, in that order
    photo = read_photo_csv(photo_path, "gon", columns)
    raw_ins = from_rad(np.stack([ins.roll, ins.pitch, ins.heading], -1), "gon")
    raw_photo = from_rad(photo.angles, "gon")
    report = detect(ins, AngleTable(photo.ids, raw_photo, photo.source), raw_ins, origin=origin, noise_gon=noise_gon)
    report["ins_file"] = ins.source
    report["photo_file"] = photo.source
    report["crs"] = ins.position_crs.crs.to_string()
    return report
