"""Inputs of any format read as the records the commands take, several files of a kind merged:
image observations, control points, a camera file, oriented photos (formats and their
recognition: :mod:`dgeo_graph.io.formats`).

Several observation files (tie measurements and control measurements are separate files in
IGN's and other tools' blocks) are one set of observations: an (image, point) pair measured
in two files is an error naming both; each observation keeps its file and line for
messages. Several points files likewise (a point in two files is an error). The records'
pixels are the project's (COLMAP's) whatever the file's convention (each reader converts:
IGN's +0.5 px, OPF's and ours as they are).
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from dgeo_graph.errors import DataError, InputError
from dgeo_graph.io.formats import detect

__all__ = ["read_observation_files", "read_point_files", "read_camera_file", "read_oriented", "as_paths"]


def as_paths(value) -> tuple:
    """A setting of one path or several as a tuple of paths (() for None)."""
    if value is None:
        return ()
    if isinstance(value, (str, os.PathLike)):
        return (os.fspath(value),)
    return tuple(os.fspath(v) for v in value)


def _one_observation_file(path: str, fmt: str, camera):
    from dgeo_graph.io.observations import read_observations

    if fmt == "csv":
        return read_observations(path, camera)
    if fmt == "ign-mes":
        from dgeo_graph.io.ign import read_mes

        return read_mes(path)
    from dgeo_graph.io.opf_read import read_opf_control

    return read_opf_control(path, None, observations_only=True)


def read_observation_files(paths, fmt: str | None = None, camera=None, image_sigma: float = 0.5):
    """One :class:`~dgeo_graph.io.observations.ObservationRecords` of every file of ``paths``
    (each of format ``fmt`` if given, else recognised); with ``camera`` every pixel must lie in
    the image. Files without sigma columns take ``image_sigma`` [px] where another file has them."""
    from dgeo_graph.georef.camera import in_image
    from dgeo_graph.io.observations import ObservationRecords

    paths = as_paths(paths)
    formats = [detect("observations", p, fmt) for p in paths]
    parts = [(p, _one_observation_file(p, f, camera)) for p, f in zip(paths, formats)]
    if len(parts) == 1 and (camera is None or formats == ["csv"]):  # (the CSV reader checked the pixels against the camera)
        return parts[0][1]
    n = [len(o) for _, o in parts]
    sigma = None
    if any(o.sigma is not None for _, o in parts):
        sigma = np.concatenate([o.sigma if o.sigma is not None else np.full((len(o), 2), float(image_sigma)) for _, o in parts])
    obs = ObservationRecords(
        np.concatenate([np.asarray(o.image_ids, dtype=object) for _, o in parts]),
        np.concatenate([np.asarray(o.point_ids, dtype=object) for _, o in parts]),
        np.concatenate([np.asarray(o.pixels, float).reshape(-1, 2) for _, o in parts]),
        sigma,
        np.concatenate([o.lines if o.lines is not None else np.zeros(len(o), dtype=np.int64) for _, o in parts]).astype(np.int64),
        " + ".join(paths),
        np.repeat(np.asarray([p for p, _ in parts], dtype=object), n),
    )
    pairs = [] if formats == ["csv"] else list(zip(map(str, obs.image_ids), map(str, obs.point_ids)))  # one CSV file: its reader checked
    if len(dict.fromkeys(pairs)) < len(pairs):  # a pair measured twice: the first one named (the loop only then)
        first = {}
        for k, pair in enumerate(pairs):
            if pair in first:
                raise DataError(f"{obs.where(k)}: point {pair[1]!r} in image {pair[0]!r} is measured again (first at {obs.where(first[pair])})")
            first[pair] = k
    if camera is not None:
        outside = np.flatnonzero(~in_image(obs.pixels, camera))
        if outside.size:
            k = int(outside[0])
            raise InputError(
                f"{obs.where(k)}: pixel ({obs.pixels[k, 0]:g}, {obs.pixels[k, 1]:g}) lies outside the {camera.width:g} x {camera.height:g} image "
                "(COLMAP pixels: 0 <= x < width, 0 <= y < height)"
            )
    return obs


def _one_point_file(path: str, fmt: str, position_crs, check_codes):
    from dgeo_graph.io.observations import read_points

    if fmt == "csv":
        return read_points(path, position_crs)
    if fmt == "ign-app":
        from dgeo_graph.io.ign import read_app

        return read_app(path, position_crs, check_codes)
    from dgeo_graph.io.opf_read import read_opf_control

    return read_opf_control(path, position_crs)[1]


def read_point_files(paths, position_crs, fmt: str | None = None, check_codes=(), point_sigma=None):
    """One :class:`~dgeo_graph.io.observations.PointRecords` of every points file of ``paths``;
    ``point_sigma`` (E, N, U) [m] for the points of files without sigmas (IGN's .app: sigma 0,
    fixed, otherwise)."""
    from dgeo_graph.io.observations import PointRecords

    paths = as_paths(paths)
    parts = []
    for p in paths:
        f = detect("points", p, fmt)
        pts = _one_point_file(p, f, position_crs, check_codes)
        if point_sigma is not None and (f == "ign-app" or not np.any(pts.sigma)):
            pts = dataclasses.replace(pts, sigma=np.tile(np.asarray(point_sigma, float), (len(pts), 1)))
        parts.append(pts)
    if len(parts) == 1:
        return parts[0]
    ids = np.concatenate([np.asarray(p.ids, dtype=object) for p in parts])
    seen = {}
    for k, pid in enumerate(ids):
        if str(pid) in seen:
            raise DataError(f"point {pid!r} is in {seen[str(pid)]} and again in {parts[_part(parts, k)].source}")
        seen[str(pid)] = parts[_part(parts, k)].source
    return PointRecords(
        ids,
        np.concatenate([p.positions for p in parts]),
        None,
        np.concatenate([p.sigma for p in parts]),
        np.concatenate([np.asarray(p.role, dtype=object) for p in parts]),
        parts[0].position_crs,
        " + ".join(paths),
        _row_crs_of(parts),
        _undulation_of(parts),
    )


def _row_crs_of(parts) -> np.ndarray | None:
    """Each row's CRS of several points files (None where every row is in the first file's)."""
    if all(p.row_crs is None and p.position_crs is parts[0].position_crs for p in parts):
        return None
    rows = [p.row_crs if p.row_crs is not None else np.array([p.position_crs] * len(p), dtype=object) for p in parts]
    return np.concatenate(rows)


def _undulation_of(parts) -> np.ndarray | None:
    """The ``geoid_undulation`` column of several points files: all of them have one, or none."""
    have = [p.undulation is not None for p in parts]
    if not any(have):
        return None
    if not all(have):
        given = [p.source for p, h in zip(parts, have) if h]
        missing = [p.source for p, h in zip(parts, have) if not h]
        raise InputError(
            f"{missing[0]}: has no column 'geoid_undulation' and {given[0]} has one; the heights of one block's points files are all "
            "orthometric with an undulation, or none are (give the column in every file, or a vertical CRS)"
        )
    return np.concatenate([p.undulation for p in parts])


def _part(parts, k: int) -> int:
    ends = np.cumsum([len(p) for p in parts])
    return int(np.searchsorted(ends, k, side="right"))


def read_camera_file(path, fmt: str | None = None):
    """The :class:`~dgeo_graph.georef.camera.Camera` of a camera file (IGN sensor XML,
    Metashape calibration XML, an OPF project's sensor, MicMac's calibration XML)."""
    path = os.fspath(path)
    fmt = detect("camera", path, fmt)
    if fmt == "ign-sensor":
        from dgeo_graph.io.ign_camera import read_ign_sensor

        return read_ign_sensor(path)
    if fmt == "metashape-xml":
        from dgeo_graph.io.metashape_camera import read_metashape_calibration

        return read_metashape_calibration(path)
    if fmt == "micmac-xml":
        from dgeo_graph.io.micmac import read_micmac_calibration

        return read_micmac_calibration(path)
    from dgeo_graph.io.opf_read import read_opf_camera

    return read_opf_camera(path)


def read_oriented(path, fmt: str, crs=None, angle_unit: str | None = None):
    """:class:`~dgeo_graph.io.oriented.OrientedPhotos` of a photo file of format ``fmt`` (not
    csv); ``crs`` setting 'crs' (PositionCRS) or None; ``angle_unit`` the unit of a format
    whose files may not say (IGN's orientation files), None: the format's default."""
    if fmt == "ign-opk":
        from dgeo_graph.io.ign import read_ign_opk

        return read_ign_opk(path, crs, angle_unit)
    if fmt == "micmac-ori":
        from dgeo_graph.io.micmac import read_micmac_orientations

        return read_micmac_orientations(path, crs)
    from dgeo_graph.io.readback import read_export

    return read_export(path, fmt, crs)
