"""Misalignment calibration problems and the linear estimator (paper §5).

A :class:`CalibrationProblem` holds, for the photos present in both the INS and the
photogrammetric data, everything the estimators need on arrays: the INS attitude
``nav_from_body`` (C_b^ni), the constant part of the chain ``object_from_nav`` (per
photo), the convention and the photogrammetric angles. Estimators (this module's
:func:`calibrate_linear`, :mod:`dgeo_graph.estimate.angle_graph`) take a problem and return a
:class:`~dgeo_graph.estimate.result.CalibrationResult`. Frames and names: :mod:`dgeo_graph.geometry.rotations`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dgeo_graph import conventions as _conventions
from dgeo_graph.errors import InputError, SingularAttitudeError
from dgeo_graph.estimate import linear
from dgeo_graph.estimate.result import CalibrationResult
from dgeo_graph.geometry.frames import make_object_frame
from dgeo_graph.geometry.rotations import nav_from_body
from dgeo_graph.georef import chain
from dgeo_graph.georef.camera import mounted_convention
from dgeo_graph.georef.origin import block_centre, check_frame, default_frame, resolve_origin  # noqa: F401  (re-exported)
from dgeo_graph.records import InsRecords, PhotoRecords, match_ids
from dgeo_graph.units import wrap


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

    def subset(self, index) -> CalibrationProblem:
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


def make_problem(ins: InsRecords, photo: PhotoRecords, system: str, frame: str | None = None, origin=None, mounting_deg: int = 0) -> CalibrationProblem:
    """Match INS and photo records by id and precompute the chain for each photo.

    ``frame``: default the convention's own (``local-level`` for yaw/pitch/roll), else
    ``tangent``. ``origin``: P0 in the position CRS's columns (tangent and
    grid-differential frames); default the block centre. ``mounting_deg``: the photos are
    of a camera turned by 0, 90, 180 or 270 deg about its axis (setting 'mounting'): the
    problem's convention carries the mounted image_from_body
    (:func:`~dgeo_graph.georef.camera.mounted_convention`), the one place T_b^B enters
    the linear and the nonlinear estimators, so e is the small boresight relative to it.
    """
    conv = _conventions.get_any(system) if isinstance(system, str) else system
    conv = mounted_convention(conv, mounting_deg)
    frame = default_frame(conv, frame)
    check_frame(conv, frame, origin)
    ins_index, photo_index = match_ids(ins, photo)
    if len(photo_index) < 2:  # one photo determines e exactly: no residual, no precision, no check
        raise InputError(
            f"{photo.source}: {len(photo_index)} photo in common with {ins.source}; a calibration needs at least 2 (the paper used 28)",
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
        "origin_geodetic_deg": None
        if frame == "local-level"
        else [float(np.degrees(origin_geodetic[0])), float(np.degrees(origin_geodetic[1])), origin_geodetic[2]],
        "origin": None if origin is None else [float(v) for v in np.asarray(origin, float).reshape(3)],
        "ins_file": ins.source,
        "photo_file": photo.source,
        "mounting_deg": int(mounting_deg),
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
