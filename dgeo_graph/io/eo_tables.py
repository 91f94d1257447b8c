"""The bundle's and georef's tables: the adjusted EO CSV (with its σ), the points CSV of
``dgeo georef --points-out`` and of ``dgeo bundle --points-out`` (every adjusted tie and
control point with its σ east, north, up and its rays)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dgeo_graph.io import fastcsv
from dgeo_graph.io.bundle_cameras import lens_values
from dgeo_graph.io.tables import atomic_writer
from dgeo_graph.units import from_rad

__all__ = ["write_eo_table", "write_points_table", "write_bundle_points", "CorrectedTrajectory", "CENTRES_ADJUSTED", "CENTRES_FROM_LEVER_ARM"]

#: what the first line of an EO CSV says of projection centres (after the angles' units)
CENTRES_FROM_LEVER_ARM = "reference point + object_from_body @ lever arm {l} m"
CENTRES_ADJUSTED = "adjusted by dgeo bundle"


@dataclass(frozen=True)
class CorrectedTrajectory:
    """The GNSS/INS record of each exposure corrected by a bundle's GNSS bias and time offset
    (:mod:`dgeo_graph.project.gnss_corrections`): ``positions`` (N, 3) in the CRS's position
    columns, ``angles`` (N, 3) [rad] roll, pitch, heading, written in ``angle_unit``;
    ``correction`` (N, 3) [m] what was added to the GNSS position (east, north, up of the
    tangent plane); ``strip`` (N,) each photo's strip of the bias (None: no bias); ``words``
    what was applied (the file's first line)."""

    positions: np.ndarray
    angles: np.ndarray
    angle_unit: str
    correction: np.ndarray
    strip: tuple | None
    words: str


def _corrected_columns(eo, corrected) -> tuple:
    """(names, columns, comment) of the corrected trajectory's columns of the EO CSV."""
    digits = 12 if corrected.angle_unit == "rad" else 10
    angles = from_rad(corrected.angles, corrected.angle_unit)
    columns = [("shortest", np.asarray(corrected.positions[:, j], float)) for j in range(3)]
    columns += [("fixed", np.asarray(angles[:, j], float), digits) for j in range(3)]
    columns += [("fixed", np.asarray(corrected.correction[:, j], float), 6) for j in range(3)]
    names = (*(f"corrected_{c}" for c in eo.position_columns), "corrected_roll", "corrected_pitch", "corrected_heading")
    names += ("correction_e", "correction_n", "correction_u")
    if corrected.strip is not None:
        columns.append(("text", list(corrected.strip)))
        names += ("strip",)
    comment = (
        f"; corrected_*: the GNSS/INS record of the exposure (reference point, roll, pitch, heading [{corrected.angle_unit}]) "
        f"{corrected.words}; correction_e, _n, _u [m]: what was added to its position (east, north, up)"
    )
    return names, columns, comment


def write_eo_table(path, eo, lever_arm=None, camera=None, corrected=None) -> None:
    """``id`` (``eo`` a :class:`~dgeo_graph.io.bundle_results.AdjustedEO`), the position columns (projection centres) and the angles in ``eo.angle_unit``,
    as ``dgeo convert`` writes an EO CSV, after a first comment line that states the angles'
    unit, system and frame (as :func:`dgeo_graph.io.files.eo_comment` does) and that the
    positions are projection centres (with ``lever_arm`` [m] when given), and, with
    ``camera`` (a self-calibrated one), the camera the EO belongs to; with ``eo.centre_std``
    and ``eo.angle_std``, their columns ``sigma_e, sigma_n, sigma_u`` [m] (the projection
    centre along east, north, up) and ``sigma_<angle>`` (the angles' unit); with
    ``corrected`` (a :class:`CorrectedTrajectory`), after them the corrected GNSS/INS record
    ``corrected_<position column>``, ``corrected_roll, corrected_pitch, corrected_heading``,
    ``correction_e, correction_n, correction_u`` [m] and, with a GNSS bias, ``strip``."""
    digits = 12 if eo.angle_unit == "rad" else 10
    angles = from_rad(eo.angles, eo.angle_unit)
    columns = [("text", list(eo.ids))]
    columns += [("shortest", np.asarray(eo.centres[:, j], float)) for j in range(3)]
    columns += [("fixed", np.asarray(angles[:, j], float), digits) for j in range(3)]
    names = ("id", *eo.position_columns, *eo.angle_names)
    if eo.centre_std is not None and eo.angle_std is not None:  # the adjusted EO's precision
        columns += [("fixed", np.asarray(eo.centre_std[:, j], float), 4) for j in range(3)]
        columns += [("fixed", np.asarray(from_rad(eo.angle_std[:, j], eo.angle_unit), float), digits) for j in range(3)]
        names += ("sigma_e", "sigma_n", "sigma_u", *(f"sigma_{a}" for a in eo.angle_names))
    how = CENTRES_ADJUSTED if lever_arm is None else CENTRES_FROM_LEVER_ARM.format(l=",".join(f"{v:g}" for v in lever_arm))
    comment = (
        f"# angles {', '.join(eo.angle_names)} [{eo.angle_unit}] ({eo.system.upper()}, {eo.frame} frame); "
        f"positions {', '.join(eo.position_columns)}: projection centres ({how}; {eo.crs_name})"
    )
    if camera is not None:
        values = ", ".join(f"{k} {v:.10g}" for k, v in lens_values(camera).items())
        comment += f"; camera self-calibrated ({camera.model}: {values}; BUNDLE.json 'camera')"
    if corrected is not None:
        more, more_columns, words = _corrected_columns(eo, corrected)
        names, columns, comment = names + more, columns + more_columns, comment + words
    with atomic_writer(path, "wb") as fh:
        fh.write((" ".join(comment.split()) + "\n").encode("utf-8"))
        fastcsv.write_csv(fh, names, columns)


def write_points_table(path, ids, positions, position_columns, rays, sigma=None) -> None:
    """Intersected points: ``point_id``, the CRS's position columns, ``rays`` and, with
    ``sigma`` (P, 3) [m], ``sigma_x, sigma_y, sigma_z`` (object axes, from the image sigmas)."""
    columns = [("text", [str(i) for i in ids])]
    columns += [("shortest", np.asarray(positions[:, j], float)) for j in range(3)]  # any CRS: degrees too
    columns += [("text", [str(int(r)) for r in rays])]
    header = ["point_id", *position_columns, "rays"]
    if sigma is not None:
        columns += [("fixed", np.asarray(sigma[:, j], float), 4) for j in range(3)]
        header += ["sigma_x", "sigma_y", "sigma_z"]
    with atomic_writer(path, "wb") as fh:
        fastcsv.write_csv(fh, header, columns)


def write_bundle_points(path, ids, roles, positions, position_columns, sigma, rays) -> None:
    """The adjusted points of a bundle: ``point_id``, ``role`` (tie | control), the CRS's
    position columns, ``sigma_e, sigma_n, sigma_u`` [m] (a priori, along east, north, up of the
    tangent plane; 0 for a fixed control point) and ``rays`` (the image observations of it in
    the adjustment)."""
    columns = [("text", [str(i) for i in ids]), ("text", [str(r) for r in roles])]
    columns += [("shortest", np.asarray(positions[:, j], float)) for j in range(3)]
    columns += [("fixed", np.asarray(sigma[:, j], float), 5) for j in range(3)]
    columns += [("text", [str(int(r)) for r in rays])]
    with atomic_writer(path, "wb") as fh:
        fastcsv.write_csv(fh, ["point_id", "role", *position_columns, "sigma_e", "sigma_n", "sigma_u", "rays"], columns)
