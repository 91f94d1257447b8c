"""The convention detective: which angle convention, unit and object frame do two files use?

Given raw INS angles (three numbers per photo, unit unknown), raw bundle angles (three
numbers per photo, convention and unit unknown) and the photo positions, :func:`detect`
tries a finite, documented set of candidates, fits the misalignment of each with the
paper's linear adjustment (:func:`dgeo_graph.estimate.problem.calibrate_linear`) and ranks them by
the level of their angle residuals. A right guess leaves residuals at the sensors' noise
(thousandths of a gon for the paper's lab); a wrong one leaves residuals of degrees,
because a wrong convention, unit or frame is a rotation that varies from photo to photo
and no constant misalignment can absorb it. Frames, names: :mod:`dgeo_graph.geometry.rotations`;
radians inside (:func:`dgeo_graph.io.results.detection_json` writes DETECT.json).

Candidates (all combinations; implausible units are skipped)
------------------------------------------------------------
* bundle convention: every convention of the core registry (``bluh``, ``patb``, ``opk`` ...)
  with object frame ``tangent`` and, for a projected CRS, ``grid``; the yaw/pitch/roll
  conventions of :mod:`dgeo_graph.conventions.tools` (``ypr``, ``dji-gimbal``) with the
  ``local-level`` frame;
* INS angle unit and photo angle unit: ``deg``, ``gon``, ``rad`` -- a unit is tried only when
  every value of its columns is a possible angle in it (|value| <= 2 pi for rad, 360 for
  deg, 400 for gon);
* INS variants (:data:`INS_VARIANTS`): as given, heading negated, roll negated, pitch
  negated, roll and pitch swapped -- the usual mistakes of hand-made exports;
* camera mounting (:data:`MOUNTS`): the camera turned by 0, 90, 180 or 270 deg about its
  viewing axis relative to the convention's image_from_body, exactly as setting 'mounting'
  of ``convert``, ``calibrate`` and ``bundle`` turns it
  (:func:`dgeo_graph.georef.camera.mounted_convention`: image_from_body =
  rot_z(m)^T T_b^B): a candidate's ``mount_deg`` is the value of setting 'mounting' to use.

Ranking and verdicts
--------------------
The residual level = RMS of the three per-angle residual standard deviations of the
linear fit (paper Table 5 style) [rad]. Candidates are compared by their *score*, the level
in one unit whatever the candidate's unit reading (:func:`unit_scale`): the residuals of the
raw numbers, i.e. the level divided by the scale the candidate's units apply to them.
Reading degrees as gon multiplies every angle, its noise and so its residuals by 0.9, rad as
gon by 1/64: compared in radians such a reading would win by shrinking the noise; compared
in the raw numbers it cannot, and only the true units leave no systematic residual.
Candidates whose scores lie within :data:`TIE_FACTOR` of the lowest cannot be separated by
the residuals; among them the plainest reading wins (INS angles as given and the
convention's own camera mounting before any variant), then the one with the smallest
misalignment (a boresight is a small mounting error, paper §5: "normally < 3 deg"; sizes
compared in the raw numbers too), and among sizes within TIE_FACTOR of each other the usual
units (:attr:`Candidate.usual_units`: INS in degrees, BLUH/PATB photos in gon, the tools'
in degrees), then the lower score; that choice is reported. ``fits`` is true when the winner's level
is at most :data:`FIT_MULTIPLE` times the plausible noise ``noise`` (default
:data:`PLAUSIBLE_NOISE`); ``ambiguous`` is true when the runner-up's score is within
:data:`AMBIGUITY_FACTOR` of the winner's -- the data cannot tell those two apart (e.g.
tangent plane and grid on a small block flown level: the convergence is then an almost
constant rotation that the misalignment absorbs; or, on nearly level photos, two Euler
sequences of the same image axes, such as BLUH and omega-phi-kappa with the camera turned
90 deg, which differ only to second order in the tilts; or yaw/pitch/roll read in degrees
on both sides against gon on both sides, when the photos' yaw and the INS heading are the
same numbers up to a small misalignment: the scale then cancels but for second-order
terms). Roll and pitch that vary by degrees between photos, and strips flown in opposite
directions, separate such pairs; so do headings near +-180 deg, where a wrong unit's wrap
point (+-200) falls elsewhere.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from dgeo_graph import conventions as _conventions
from dgeo_graph.conventions import tools as _tools
from dgeo_graph.errors import DataError, GeodesyError, SingularAttitudeError
from dgeo_graph.estimate.problem import calibrate_linear, make_problem
from dgeo_graph.geometry.crs import check_grid_axes
from dgeo_graph.geometry.rotations import nav_from_body
from dgeo_graph.georef.camera import mounted_convention
from dgeo_graph.records import InsRecords, PhotoRecords
from dgeo_graph.units import to_rad

#: INS variants: name -> function (roll, pitch, heading) -> (roll, pitch, heading)
INS_VARIANTS = {
    "as-given": lambda r, p, h: (r, p, h),
    "heading-negated": lambda r, p, h: (r, p, -h),
    "roll-negated": lambda r, p, h: (-r, p, h),
    "pitch-negated": lambda r, p, h: (r, -p, h),
    "roll-pitch-swapped": lambda r, p, h: (p, r, h),
}
#: camera rotations about its viewing axis [deg] tried for every convention: the values of
#: setting 'mounting' (:func:`dgeo_graph.georef.camera.mounted_convention`)
MOUNTS = (0, 90, 180, 270)
#: |value| limits of the units (a column is tried in a unit only if all values fit)
UNIT_LIMITS = {"rad": 2 * math.pi, "deg": 360.0, "gon": 400.0}
#: plausible angle noise of an INS plus a bundle (0.1 gon = 0.09 deg), and in radians
PLAUSIBLE_NOISE_GON = 0.1
PLAUSIBLE_NOISE = float(to_rad(PLAUSIBLE_NOISE_GON, "gon"))
#: ``fits`` when the best residual level <= FIT_MULTIPLE * noise
FIT_MULTIPLE = 5.0
#: ``ambiguous`` when runner-up level <= AMBIGUITY_FACTOR * best level
AMBIGUITY_FACTOR = 1.5
#: levels within this factor of the lowest are a tie, broken by the misalignment size
TIE_FACTOR = 1.05
#: absolute slack of a tie [rad] (1e-15 gon: noise-free data have a lowest level of 0)
_TIE_SLACK = float(to_rad(1e-15, "gon"))
#: the photogrammetric systems whose angles are usually written in gon (the paper's); the
#: tools' conventions write degrees
_GON_SYSTEMS = ("bluh", "patb")
_DEG_SCALE = math.pi / 180  # unit_scale("deg", "deg"): the slack in raw numbers of about that size


@dataclass(frozen=True)
class AngleTable:
    """Raw angle numbers per photo, unit unknown: ``ids`` (N,), ``values`` (N, 3)."""

    ids: tuple
    values: np.ndarray
    source: str = "<memory>"


@dataclass(frozen=True)
class Candidate:
    """One reading of the two files and the linear fit under it (radians).

    ``system``, ``frame``: the bundle convention and object frame; ``ins_angle_unit``,
    ``photo_angle_unit``: the units the raw numbers were read in; ``ins_variant``: a key of
    :data:`INS_VARIANTS`; ``mount_deg``: the camera's turn about its viewing axis, one of
    :data:`MOUNTS` [deg], in the sense of setting 'mounting' (the value to give it).
    ``residual_std`` (3,) [rad]: the fit's per-angle residual standard deviations, ``residual_level`` [rad] their RMS (inf when the fit
    failed, ``note`` then says why), ``misalignment`` (3,) [rad] the fitted e (None when the
    fit failed); ``tools``: the tools whose angles this reading is (best and runner-up only).
    """

    system: str
    frame: str
    ins_angle_unit: str
    photo_angle_unit: str
    ins_variant: str
    mount_deg: int
    residual_std: np.ndarray | None = None
    residual_level: float = math.inf
    misalignment: np.ndarray | None = None
    note: str | None = None
    tools: tuple | None = None

    @property
    def size(self) -> float:
        """|e| [rad] (inf when the fit failed): a boresight is a small mounting error."""
        return math.inf if self.misalignment is None else float(np.linalg.norm(self.misalignment))

    @property
    def scale(self) -> float:
        """:func:`unit_scale` of this candidate's units."""
        return unit_scale(self.ins_angle_unit, self.photo_angle_unit)

    @property
    def score(self) -> float:
        """The residual level in the raw numbers' units (level / scale; inf when the fit
        failed): what candidates are ranked by (module docstring)."""
        return self.residual_level / self.scale

    @property
    def usual_units(self) -> int:
        """How many of the two units are the ones the files are usually written in: degrees
        for INS angles; gon for BLUH and PATB photo angles, degrees for the others (the
        tools' yaw/pitch/roll and omega/phi/kappa). Decides only between readings that the
        residuals cannot tell apart (module docstring)."""
        return (self.ins_angle_unit == "deg") + (self.photo_angle_unit == ("gon" if self.system in _GON_SYSTEMS else "deg"))

    @property
    def raw_size(self) -> float:
        """|e| in the raw numbers' units (size / scale), for tie-breaking."""
        return self.size / self.scale

    @property
    def plainness(self) -> int:
        """How many departures from the plainest reading (INS as given, convention's mount)."""
        return (self.ins_variant != "as-given") + (self.mount_deg != 0)


@dataclass(frozen=True)
class Detection:
    """Outcome of :func:`detect`: every candidate tried, ranked (module docstring).

    ``candidates``: ranked, best first; ``n_tied``: how many of them tie with the lowest
    level (the first ``n_tied``); ``fits``, ``ambiguous``: the verdicts; ``noise`` [rad]:
    the plausible noise ``fits`` was judged by; ``n_photos``: photos in common;
    ``skipped_grid``: why the grid frame was not tried (None if it was, or does not apply).
    """

    candidates: tuple
    n_tied: int
    fits: bool
    ambiguous: bool
    noise: float
    n_photos: int
    skipped_grid: str | None = None

    @property
    def best(self) -> Candidate:
        return self.candidates[0]

    @property
    def runner_up(self) -> Candidate | None:
        return self.candidates[1] if len(self.candidates) > 1 else None

    @property
    def margin(self) -> float | None:
        """Runner-up's score / best's (None when undefined): the levels compared in one unit."""
        runner = self.runner_up
        if runner is not None and math.isfinite(runner.score) and self.best.score > 0:
            return runner.score / self.best.score
        return None


def unit_scale(ins_unit: str, photo_unit: str) -> float:
    """The scale [rad per raw number] a reading of the INS numbers in ``ins_unit`` and the
    photo numbers in ``photo_unit`` applies to the data: the RMS of the two units' sizes in
    radians (a residual mixes a photo angle and INS angles). Reading the numbers in a unit
    k times smaller shrinks the noise, and so the residuals, by k: residuals divided by this
    scale are those of the raw numbers, the same quantity for every candidate."""
    return math.sqrt(0.5 * (float(to_rad(1.0, ins_unit)) ** 2 + float(to_rad(1.0, photo_unit)) ** 2))


def plausible_units(values) -> list:
    """The units in which every value of ``values`` is a possible angle."""
    v = np.max(np.abs(np.asarray(values, float))) if np.size(values) else 0.0
    return [u for u in ("deg", "gon", "rad") if v <= UNIT_LIMITS[u] * (1 + 1e-12)]


def tools_of(system: str, frame: str, position_crs) -> list:
    """Names of the tools (:data:`dgeo_graph.conventions.tools.TOOLS`) whose angles are
    ``system`` in ``frame`` for positions in ``position_crs``; BLUH and PATB name themselves."""
    names = [t.tool for t in _tools.TOOLS.values() if t.convention == system and t.frame_for(position_crs) == frame]
    return names or [system]


def _units(raw, given, what: str, source: str) -> list:
    units = list(given or plausible_units(raw))
    if not units:
        raise DataError(f"the {what} angles of {source} are no angles in deg, gon or rad (|value| up to {np.max(np.abs(raw)):.6g})", file=source)
    return units


def _conventions_to_try(systems) -> tuple:
    """(object conventions, nav conventions) as (name, convention) lists, ``systems`` only."""
    object_conventions = [(n, _conventions.get(n)) for n in _conventions.names()]
    nav_conventions = sorted({c.name: c for c in _tools.NAV_CONVENTIONS.values()}.items())
    if systems is not None:
        wanted = {s.lower() for s in systems}
        object_conventions = [(n, c) for n, c in object_conventions if n in wanted]
        nav_conventions = [(n, c) for n, c in nav_conventions if n in wanted]
    return object_conventions, nav_conventions


def _frames(position_crs) -> tuple:
    """(object frames to try, why the grid frame was skipped or None)."""
    frames = ["tangent"] + (["grid"] if position_crs.kind == "projected" else [])
    if "grid" in frames:
        try:
            check_grid_axes(position_crs)
        except GeodesyError as exc:  # west/south axes (EPSG:22275), Krovak: no grid candidates
            return ["tangent"], " ".join(str(exc).split(";")[:1])
    return frames, None


def _base_problems(ins: InsRecords, photo_table: AngleTable, frames, some_convention, origin, with_local_level: bool) -> dict:
    """One problem per frame (angles to be replaced per candidate): frame -> problem."""
    n = len(photo_table.ids)
    photo_ref = PhotoRecords(ids=tuple(photo_table.ids), phi=np.zeros(n), omega=np.zeros(n), kappa=np.zeros(n), source=photo_table.source)
    bases = {f: make_problem(ins, photo_ref, some_convention, f, origin) for f in frames}
    if with_local_level:
        t = bases["tangent"]
        local = _tools.LocalLevelFrame()
        bases["local-level"] = dataclasses.replace(t, frame=local, object_from_nav=local.object_from_nav(t.ins.lat, t.ins.lon))
    return bases


def _fit(problem, labels: dict) -> Candidate:
    """The linear fit of one candidate's problem."""
    try:
        with np.errstate(all="ignore"):
            result = calibrate_linear(problem)
    except (SingularAttitudeError, np.linalg.LinAlgError) as exc:
        return Candidate(**labels, note=str(exc).splitlines()[0])
    std = np.asarray(result.residual_std, dtype=float)
    level = float(np.sqrt(np.mean(np.square(std)))) if np.all(np.isfinite(std)) else math.inf
    return Candidate(**labels, residual_std=std, residual_level=level, misalignment=np.asarray(result.misalignment, dtype=float))


def _candidates(bases: dict, jobs, raw_ins, raw_photo, ins_units, photo_units) -> list:
    """Every combination of INS unit, INS variant, photo unit, convention/frame and mount."""
    out = []
    for ins_unit in ins_units:
        r0, p0, h0 = (to_rad(raw_ins[:, k], ins_unit) for k in range(3))
        for variant, fn in INS_VARIANTS.items():
            c_bn = nav_from_body(*fn(r0, p0, h0))
            for photo_unit in photo_units:
                angles = to_rad(raw_photo, photo_unit)
                for name, conv, frame in jobs:
                    for mount in MOUNTS:
                        mounted = mounted_convention(conv, mount)  # setting 'mounting' = mount
                        problem = dataclasses.replace(bases[frame], convention=mounted, nav_from_body=c_bn, photo_angles=angles)
                        labels = dict(system=name, frame=frame, ins_angle_unit=ins_unit, photo_angle_unit=photo_unit, ins_variant=variant, mount_deg=mount)
                        out.append(_fit(problem, labels))
    return out


def _rank(candidates) -> tuple:
    """(ranked candidates, how many tie with the lowest score): by score, the tied ones by
    plainness, then raw size, sizes within TIE_FACTOR of the smallest left decided by the
    usual units, then the score (module docstring)."""
    candidates = sorted(candidates, key=lambda c: (c.score, c.raw_size))
    lowest = candidates[0].score
    if not math.isfinite(lowest):  # no fit at all: plainest first
        return sorted(candidates, key=lambda c: c.plainness), len(candidates)
    limit = lowest * TIE_FACTOR + _TIE_SLACK / _DEG_SCALE
    tied = [c for c in candidates if c.score <= limit]
    rest = candidates[len(tied) :]
    keyed = [(c.plainness, c.raw_size, -c.usual_units, c.score, i) for i, c in enumerate(tied)]
    ordered = []
    for plain in sorted({k[0] for k in keyed}):
        group = sorted((k for k in keyed if k[0] == plain), key=lambda k: k[1])
        while group:  # the next one among the sizes close to the smallest left (a sorted prefix)
            end = 1
            while end < len(group) and group[end][1] <= group[0][1] * TIE_FACTOR:
                end += 1
            j = min(range(end), key=lambda m: (group[m][2], group[m][3], group[m][1]))
            ordered.append(tied[group.pop(j)[4]])
    return ordered + rest, len(ordered)


def detect(
    ins: InsRecords,
    photo_table: AngleTable,
    ins_angles_raw=None,
    *,
    origin=None,
    systems=None,
    ins_units=None,
    photo_units=None,
    noise: float = PLAUSIBLE_NOISE,
) -> Detection:
    """Try every candidate (module docstring) and rank them: a :class:`Detection`.

    ``ins``: positions (and ids) of the photos; its angles are ignored when
    ``ins_angles_raw`` (N, 3 raw roll, pitch, heading numbers, in ``ins.ids`` order) is given,
    else they are taken as radians. ``photo_table``: the bundle's raw angle numbers in the
    order of the convention's angle names (phi, omega, kappa; for yaw/pitch/roll
    conventions the same three columns are read as yaw, pitch, roll). ``origin``: tangent
    plane origin in the position columns (default the block centre). ``systems``: names to
    try (default all). ``noise`` [rad]: the plausible angle noise ``fits`` is judged by.
    """
    raw_ins = np.stack([ins.roll, ins.pitch, ins.heading], -1) if ins_angles_raw is None else np.asarray(ins_angles_raw, float)
    raw_photo = np.asarray(photo_table.values, float)
    if raw_ins.shape != (len(ins), 3) or raw_photo.shape != (len(photo_table.ids), 3):
        raise ValueError("raw angle arrays must be (N, 3) and match the ids")
    ins_units = _units(raw_ins, ins_units, "INS", ins.source)
    photo_units = _units(raw_photo, photo_units, "photo", photo_table.source)
    object_conventions, nav_conventions = _conventions_to_try(systems)
    frames, skipped_grid = _frames(ins.position_crs)
    some = object_conventions[0][1] if object_conventions else _conventions.get("bluh")
    bases = _base_problems(ins, photo_table, frames, some, origin, bool(nav_conventions))
    # the INS rows in problem order (make_problem matched ids; it raises on mismatches)
    where = {pid: i for i, pid in enumerate(ins.ids)}
    ins_rows = np.array([where[pid] for pid in bases["tangent"].ids])
    jobs = [(name, conv, f) for name, conv in object_conventions for f in frames] + [(name, conv, "local-level") for name, conv in nav_conventions]
    ranked, n_tied = _rank(_candidates(bases, jobs, raw_ins[ins_rows], raw_photo, ins_units, photo_units))
    best = ranked[0]
    runner = ranked[1] if len(ranked) > 1 else None
    fits = bool(math.isfinite(best.residual_level) and best.residual_level <= FIT_MULTIPLE * noise)
    ambiguous = bool(runner is not None and math.isfinite(runner.score) and runner.score <= AMBIGUITY_FACTOR * max(best.score, 1e-300))
    for i in range(min(2, len(ranked))):  # the tools that read their angles this way: best and runner-up
        ranked[i] = dataclasses.replace(ranked[i], tools=tuple(tools_of(ranked[i].system, ranked[i].frame, ins.position_crs)))
    return Detection(tuple(ranked), n_tied, fits, ambiguous, float(noise), int(len(bases["tangent"])), skipped_grid)
