"""Misalignment calibration problems and the linear estimator (paper §5).

A :class:`CalibrationProblem` holds, for the photos present in both the INS and the
photogrammetric data, everything the estimators need on arrays: the INS attitude
``nav_from_body`` (C_b^ni), the constant part of the chain ``object_from_nav`` (per
photo), the convention and the photogrammetric angles. Estimators (this module's
:func:`calibrate_linear`, :mod:`dgeo_graph.nonlinear`) take a problem and return a
:class:`~dgeo_graph.results.CalibrationResult`. Frames and names: :mod:`dgeo_graph.rotations`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dgeo_graph.georef import chain
from dgeo_graph.estimate import linear
from dgeo_graph import conventions as _conventions
from dgeo_graph.geometry.frames import make_object_frame
from dgeo_graph.geometry.geodesy import ecef_from_geodetic, geodetic_from_ecef
from dgeo_graph.errors import InputError
from dgeo_graph.records import InsRecords, PhotoRecords, match_ids
from dgeo_graph.estimate.result import CalibrationResult
from dgeo_graph.errors import SingularAttitudeError
from dgeo_graph.geometry.rotations import nav_from_body
from dgeo_graph.units import wrap


def block_centre(ins: InsRecords):
    """Default origin P0: the centre of the block (lat, lon [rad] of the mean ECEF
    position's ellipsoid normal; mean ellipsoidal height)."""
    x, y, z = ecef_from_geodetic(ins.lat, ins.lon, ins.height, ins.position_crs.ellipsoid)
    lat0, lon0, _ = geodetic_from_ecef(np.mean(x), np.mean(y), np.mean(z), ins.position_crs.ellipsoid)
    return float(lat0), float(lon0), float(np.mean(ins.height))


#: farthest a user's origin P0 may lie from the nearest photo, horizontally [m]. The
#: tangent plane's z axis is the plumb line of P0 only: at a distance d it is tilted from
#: the photo's vertical by d / R (100 km: 0.9 deg = 1.0 gon), so phi and omega stop reading
#: as tilts; the default P0 is the block centre, and an origin this far from every photo is
#: a mistake (northing and easting swapped, wrong zone, a typo), not a design choice.
MAX_ORIGIN_DISTANCE_M = 100e3

#: largest |ellipsoidal height| of a user's origin P0 [m] (aerial blocks fly below 20 km)
MAX_ORIGIN_HEIGHT_M = 100e3


def _fmt(v) -> str:
    return f"{float(v):.10g}"


def check_frame(convention, frame: str, origin=None) -> None:
    """A convention that fixes its object frame (yaw/pitch/roll: ``local-level``) takes only
    that one, and the others never take it; the local level frame has no origin."""
    own = getattr(convention, "object_frame", None)
    if own is not None and frame != own:
        raise InputError(
            f"setting 'system' = {convention.name}: its angles refer to the {own} frame (ENU at each photo, true north); "
            f"setting 'frame' = {frame} does not apply (leave it out)",
            key="frame",
        )
    if own is None and frame == "local-level":
        raise InputError(
            f"setting 'frame' = local-level is the frame of the yaw/pitch/roll conventions; {convention.name} angles refer to a tangent plane or a map grid",
            key="frame",
        )
    if frame == "local-level" and origin is not None:
        raise InputError("origin: the local level frame of yaw/pitch/roll is at each photo and has no origin; leave it out", key="origin")


def resolve_origin(ins: InsRecords, origin=None):
    """Origin P0 as geodetic (lat, lon [rad], h [m]): from ``origin`` given in the position
    CRS's columns (e.g. easting, northing, height), else the block centre.

    A given origin must convert to a finite point on the ellipsoid, within
    :data:`MAX_ORIGIN_HEIGHT_M` of it and within :data:`MAX_ORIGIN_DISTANCE_M`
    (horizontally) of the nearest photo; else :class:`~dgeo_graph.io.InputError`.
    """
    if origin is None:
        return block_centre(ins)
    pcrs = ins.position_crs
    columns = ", ".join(pcrs.position_columns)
    crs_name = pcrs.crs.to_string()
    try:
        p = np.asarray(origin, dtype=float).reshape(3)
    except (TypeError, ValueError):
        raise InputError(f"origin: expected three numbers ({columns} in {crs_name}), got {origin!r}", key="origin") from None
    given = f"setting 'origin' = {','.join(_fmt(v) for v in p)} ({columns} in {crs_name})"
    if not np.all(np.isfinite(p)):
        raise InputError(f"{given}: expected three finite numbers", key="origin")
    with np.errstate(all="ignore"):
        lat0, lon0, h0 = (float(v) for v in pcrs.geodetic_from_positions(p[0], p[1], p[2]))
    if not (math.isfinite(lat0) and math.isfinite(lon0) and math.isfinite(h0) and abs(lat0) <= math.pi / 2):
        raise InputError(f"{given}: does not convert to a point on the ellipsoid in CRS {crs_name}; expected a point near the block (default: its centre)", key="origin")
    if abs(h0) > MAX_ORIGIN_HEIGHT_M:
        raise InputError(
            f"{given}: its ellipsoidal height {h0:.0f} m is more than {MAX_ORIGIN_HEIGHT_M / 1e3:.0f} km from the ellipsoid; "
            f"expected a point near the block (default: its centre)",
            key="origin",
        )
    if len(ins.lat):
        # horizontal distance: the chord between the points' feet on the ellipsoid, as an
        # arc of a sphere of radius a (within 1 % of the geodesic at any distance)
        ell = pcrs.ellipsoid
        x, y, z = ecef_from_geodetic(np.asarray(ins.lat, float), np.asarray(ins.lon, float), np.zeros(len(ins.lat)), ell)
        x0, y0, z0 = ecef_from_geodetic(lat0, lon0, 0.0, ell)
        chord = float(np.min(np.sqrt((x - x0) ** 2 + (y - y0) ** 2 + (z - z0) ** 2)))
        nearest = 2.0 * ell.a * math.asin(min(chord / (2.0 * ell.a), 1.0))
        if not nearest <= MAX_ORIGIN_DISTANCE_M:
            raise InputError(
                f"{given}: is {nearest / 1e3:.0f} km from the nearest photo (more than {MAX_ORIGIN_DISTANCE_M / 1e3:.0f} km); "
                f"expected a point near the block (default: its centre)",
                key="origin",
            )
    return lat0, lon0, h0


@dataclass(frozen=True)
class CalibrationProblem:
    """Matched INS and photogrammetric data of one calibration, on arrays (radians)."""

    ids: tuple
    convention: _conventions.PhotoConvention
    frame: object
    nav_from_body: np.ndarray  # (N, 3, 3) C_b^ni
    object_from_nav: np.ndarray  # (N, 3, 3)
    photo_angles: np.ndarray  # (N, 3) phi, omega, kappa [rad]
    ins: InsRecords
    photo: PhotoRecords
    settings: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def body_from_object(self) -> np.ndarray:
        """D_i (paper eq. 3-4), (N, 3, 3)."""
        return np.swapaxes(self.nav_from_body, -1, -2) @ np.swapaxes(self.object_from_nav, -1, -2)

    @property
    def image_from_object_photo(self) -> np.ndarray:
        """C_E^B from the photogrammetric angles, (N, 3, 3)."""
        a = self.photo_angles
        return self.convention.image_from_object(a[:, 0], a[:, 1], a[:, 2])

    @property
    def camera_body_from_object_photo(self) -> np.ndarray:
        """B_i = (T_b^B)^T C_E^B (paper eq. 4), (N, 3, 3)."""
        return self.convention.image_from_body.T @ self.image_from_object_photo

    def computed_angles(self, misalignment, model: str) -> np.ndarray:
        """(phi, omega, kappa) [rad] computed from the INS with ``misalignment`` under ``model``."""
        m = self.convention.image_from_body @ chain.misalignment_matrix(misalignment, model) @ self.body_from_object
        try:
            return np.stack(self.convention.angles(m), axis=-1)
        except SingularAttitudeError as exc:
            shown = ", ".join(repr(self.ids[int(i)]) for i in exc.indices[:5])
            raise SingularAttitudeError(
                f"{self.ins.source}: {self.convention.name} angles computed from the INS are singular (gimbal lock) for photo id(s) {shown}",
                exc.indices,
                file=self.ins.source,
                photo_id=self.ids[int(exc.indices[0])],
            ) from None

    def residuals(self, misalignment, model: str) -> np.ndarray:
        """delta = photogrammetric - computed, wrapped to (-pi, pi] (paper Table 5 sign); (N, 3)."""
        return wrap(self.photo_angles - self.computed_angles(misalignment, model), "rad")

    def subset(self, index) -> "CalibrationProblem":
        index = np.asarray(index, dtype=int)
        return CalibrationProblem(
            ids=tuple(self.ids[i] for i in index),
            convention=self.convention,
            frame=self.frame,
            nav_from_body=self.nav_from_body[index],
            object_from_nav=self.object_from_nav[index],
            photo_angles=self.photo_angles[index],
            ins=self.ins.take(index),
            photo=self.photo.take(index),
            settings=self.settings,
        )


def default_frame(convention, frame: str | None = None) -> str:
    """``frame``, or the convention's own (yaw/pitch/roll: ``local-level``), or ``tangent``."""
    if frame is not None:
        return frame
    return getattr(convention, "object_frame", None) or "tangent"


def make_problem(ins: InsRecords, photo: PhotoRecords, system: str, frame: str | None = None, origin=None) -> CalibrationProblem:
    """Match INS and photo records by id and precompute the chain for each photo.

    ``frame``: default the convention's own (``local-level`` for yaw/pitch/roll), else
    ``tangent``. ``origin``: P0 in the position CRS's columns (tangent and
    grid-differential frames); default the block centre.
    """
    conv = _conventions.get_any(system) if isinstance(system, str) else system
    frame = default_frame(conv, frame)
    check_frame(conv, frame, origin)
    ins_index, photo_index = match_ids(ins, photo)
    if len(photo_index) < 2:  # one photo determines e exactly: no residual, no precision, no check
        raise InputError(
            f"{photo.source}: {len(photo_index)} photo in common with {ins.source}; a calibration needs at least 2 "
            f"(the paper used 28)",
            file=photo.source,
        )
    ins_m = ins.take(ins_index)
    photo_m = photo.take(photo_index)
    origin_geodetic = resolve_origin(ins, origin)
    object_frame = make_object_frame(frame, ins.position_crs, origin_geodetic)
    settings = {
        "system": conv.name,
        "frame": frame,
        "crs": ins.position_crs.crs.to_string(),
        "angle_names": list(conv.angle_names),
        # the local level frame is at each photo: no origin
        "origin_geodetic_deg": None if frame == "local-level" else [float(np.degrees(origin_geodetic[0])), float(np.degrees(origin_geodetic[1])), origin_geodetic[2]],
        "origin": None if origin is None else [float(v) for v in np.asarray(origin, float).reshape(3)],
        "ins_file": ins.source,
        "photo_file": photo.source,
    }
    return CalibrationProblem(
        ids=photo_m.ids,
        convention=conv,
        frame=object_frame,
        nav_from_body=nav_from_body(ins_m.roll, ins_m.pitch, ins_m.heading),
        object_from_nav=object_frame.object_from_nav(ins_m.lat, ins_m.lon),
        photo_angles=photo_m.angles,
        ins=ins_m,
        photo=photo_m,
        settings=settings,
    )


def calibrate_linear(problem: CalibrationProblem) -> CalibrationResult:
    """The paper's closed-form adjustment (eq. 5) on a problem; model ``first-order``.

    Standard deviations come from the cofactor matrix scaled by s0 (paper §5); residuals
    are per-photo angle residuals in the paper's sign, with the first-order model that
    the adjustment assumes (as the paper computed Table 5).
    """
    sol = linear.adjust(problem.camera_body_from_object_photo, problem.body_from_object)
    residuals = problem.residuals(sol.misalignment, "first-order")
    return CalibrationResult(
        method="linear",
        misalignment_model="first-order",
        misalignment=sol.misalignment,
        misalignment_cov=sol.covariance,
        s0=sol.s0,
        photo_ids=problem.ids,
        residuals=residuals,
        settings=dict(problem.settings),
        redundancy=sol.redundancy,
    )
