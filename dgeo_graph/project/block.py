"""A block of photos with image observations, read for ``dgeo bundle`` and ``dgeo georef``.

:func:`read_block` reads INS records (file, or trajectory + events), image observations,
control/check points and the camera of a run's settings and expresses them in the tangent
plane (ENU) at setting 'origin' (default the block centre), the Cartesian frame the
adjustment and the intersection run in. Position sigmas of the INS/GNSS reference points
(setting 'position_sigma' or the INS file's ``sigma_<column>``; the columns win) and of
control points are taken along the object axes east, north, up. The points come in their own
CRS and height system (setting 'points_crs', a ``crs`` column, a geoid undulation), which
:mod:`dgeo_graph.project.points` takes to the positions' datum. Messages name settings,
never flags.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
from dataclasses import dataclass

import numpy as np

from dgeo_graph.errors import DataError, InputError
from dgeo_graph.project import checks, inputs
from dgeo_graph.project.rig_block import read_rig
from dgeo_graph.project.settings import Settings

__all__ = ["Block", "check_outputs", "check_points_settings", "read_block", "sigmas_of", "object_points", "crs_positions", "provenance", "provenance_json"]


@dataclass(frozen=True)
class Block:
    """A block read and expressed in the tangent frame (see the module docstring).

    ``ins`` (N photos, INS order), ``convention``, ``frame`` (TangentFrame), ``output_frame``
    (the frame EO angles are written in) and its name, ``origin_geodetic``; ``camera``;
    ``observations`` and ``obs_image`` (M,) into the photos; ``points`` (PointRecords with
    ``object`` filled, or None); ``ins_sigma`` (N, 3) [rad]; ``position_sigma`` (N, 3) [m]
    or None (no GNSS); ``mounting``; ``warnings``; ``has_ins`` (N,) bool or None (all): the
    photos with GNSS/INS terms (a COLMAP model's images without an INS record have NaN INS
    angles and sigmas, and their lat/lon/height from the model's similarity);
    ``points_heights``: the height systems of the points file (docs/heights.md).
    """

    settings: Settings
    ins: object
    convention: object
    frame: object
    output_frame: object
    output_frame_name: str
    origin_geodetic: tuple
    camera: object
    observations: object
    obs_image: np.ndarray
    points: object
    ins_sigma: np.ndarray
    position_sigma: np.ndarray | None
    mounting: int
    warnings: tuple = ()
    has_ins: np.ndarray | None = None
    #: the points' part of the result files' ``heights`` (:func:`dgeo_graph.project.points.heights_json`)
    points_heights: list | None = None
    #: several cameras (setting 'cameras'): their :class:`~dgeo_graph.io.cameras.CameraSpec`,
    #: each photo's camera (N,) and exposure (N,) indices and the exposures' ids (None: one camera)
    cameras: tuple | None = None
    photo_camera: np.ndarray | None = None
    photo_exposure: np.ndarray | None = None
    exposure_ids: tuple | None = None


# --------------------------------------------------------------------------------------
# Outputs and the block
# --------------------------------------------------------------------------------------


def check_outputs(settings: Settings, extra: tuple) -> dict:
    """{key: path} of setting 'output' (required) and the ``extra`` output keys that are set,
    each checked before any work: not an input, not each other, in a writable folder."""
    from dgeo_graph.io.readers import as_paths

    ins_paths = [*as_paths(settings.observations), *as_paths(settings.points), *as_paths(settings.camera_file)]
    out = {"output": inputs.check_output(settings)}
    for key in extra:
        path = getattr(settings, key)
        if path is not None:
            out[key] = inputs.check_output(dataclasses.replace(settings, output=path))
    seen = {}
    for key, path in out.items():
        real = os.path.realpath(path)
        if real in (os.path.realpath(p) for p in ins_paths):
            raise InputError(f"{path}: the output file is also an input; choose another output path", file=path, key=key)
        if real in seen:
            raise InputError(f"setting {key!r} and setting {seen[real]!r} are the same file {path}; choose two paths", key=key)
        seen[real] = key
    return out


def sigmas_of(settings: Settings, ins) -> tuple:
    """(INS sigma (N, 3) [rad], position sigma (N, 3) [m] or None, warnings): per-photo
    columns win; a setting they override is named in a warning (it is not used)."""
    from dgeo_graph.estimate.options import DEFAULT_INS_SIGMA
    from dgeo_graph.io.observations import read_position_sigma
    from dgeo_graph.units import to_rad

    n = len(ins)
    for key in ("ins_sigma", "position_sigma"):
        value = getattr(settings, key)
        if value is not None and not all(v > 0 for v in value):
            raise InputError(f"setting {key!r}: standard deviations must be > 0, got {','.join(f'{v:g}' for v in value)}", key=key)
    warnings = ()
    if ins.sigma is not None:
        ins_sigma = np.asarray(ins.sigma, float)
        if settings.ins_sigma is not None:
            warnings += (_overridden("ins_sigma", settings.ins_sigma, settings.ins_sigma_unit, ins.source, "attitude sigma columns"),)
    elif settings.ins_sigma is not None:
        ins_sigma = np.tile(to_rad(np.asarray(settings.ins_sigma, float), settings.ins_sigma_unit), (n, 1))
    else:
        ins_sigma = np.tile(np.asarray(DEFAULT_INS_SIGMA, float), (n, 1))
    csv = settings.ins is not None and inputs.ins_format_of(settings) == "csv"
    columns = read_position_sigma(settings.ins, ins.position_crs) if csv else None
    if columns is not None:
        if settings.position_sigma is not None:
            names = ", ".join(f"sigma_{c}" for c in ins.position_crs.position_columns)
            warnings += (_overridden("position_sigma", settings.position_sigma, "m", settings.ins, names),)
        return ins_sigma, columns, warnings
    if settings.position_sigma is not None:
        return ins_sigma, np.tile(np.asarray(settings.position_sigma, float), (n, 1)), warnings
    return ins_sigma, None, warnings


def _overridden(key: str, value, unit: str, source, columns: str) -> str:
    values = ", ".join(f"{v:g}" for v in value)
    return f"setting {key!r} ({values} {unit}) is not used: {source} has per-photo {columns}, which win"


def _photo_index(ins, obs) -> np.ndarray:
    where = {str(pid): k for k, pid in enumerate(ins.ids)}
    names, inverse = obs.image_index()  # a look-up per image, not per observation
    index = np.fromiter(map(where.get, names.tolist(), itertools.repeat(-1)), dtype=int, count=len(names))[inverse]
    unknown = np.flatnonzero(index < 0)
    if unknown.size:
        k = int(unknown[0])
        raise DataError(
            f"{obs.where(k)}: observation in image {obs.image_ids[k]!r}, which the INS data ({ins.source}) do not have", photo_id=str(obs.image_ids[k])
        )
    return index


def object_points(points, frame, observed) -> tuple:
    """Points with ``object`` filled (from their ``geodetic`` where given: on the positions'
    datum, :func:`dgeo_graph.project.points.read_block_points`); a control point no photo sees
    is an error, an unseen check point a warning (it cannot be evaluated)."""
    pcrs = points.position_crs
    if points.geodetic is not None:
        lat, lon, h = points.geodetic
    else:
        lat, lon, h = pcrs.geodetic_from_positions(points.positions[:, 0], points.positions[:, 1], points.positions[:, 2])
    obj = frame.object_coordinates(np.asarray(lat, float), np.asarray(lon, float), np.asarray(h, float))
    unseen = [k for k, pid in enumerate(points.ids) if str(pid) not in observed]
    control = [points.ids[k] for k in unseen if points.role[k] == "control"]
    if control:
        raise DataError(
            f"{points.source}: control point {control[0]!r} is observed in no image of the observations"
            + (f" (and {len(control) - 1} more)" if len(control) > 1 else "")
        )
    warnings = ()
    if unseen:
        warnings = (f"{points.source}: {len(unseen)} check point(s) observed in no image ({', '.join(map(str, points.ids[unseen][:5]))}); not evaluated",)
    return dataclasses.replace(points, object=obj), warnings


def read_block(settings: Settings) -> Block:
    """The block of ``settings`` (module docstring); one-line errors for unknown images,
    duplicate or outside observations and unseen control points."""
    from dgeo_graph.geometry.frames import TangentFrame, make_object_frame
    from dgeo_graph.georef.origin import resolve_origin
    from dgeo_graph.io.readers import read_observation_files
    from dgeo_graph.project.points import read_block_points

    if settings.cameras is not None and (settings.camera is not None or settings.camera_file is not None):
        key = "camera" if settings.camera is not None else "camera_file"
        raise InputError(f"setting {key!r} and setting 'cameras' both give the camera; keep one (a rig: 'cameras')", key="cameras")
    camera = inputs.camera_of(settings) if settings.cameras is None else None
    inputs.require(settings, *inputs.ins_keys(settings), "observations", "crs", "system")
    check_points_settings(settings)
    conv = inputs.convention(settings)
    if conv.object_frame is not None:
        raise InputError(
            f"setting 'system' = {conv.name}: the bundle needs a photogrammetric system (bluh, patb, ...), not a yaw/pitch/roll convention", key="system"
        )
    frame_name, origin = inputs.frame_and_origin(settings, conv)
    ins = inputs.read_ins(settings)
    origin_geodetic = resolve_origin(ins, origin)
    tangent = TangentFrame(*origin_geodetic, ins.position_crs.ellipsoid)
    output_frame = make_object_frame(frame_name, ins.position_crs, origin_geodetic)
    ins_sigma, position_sigma, overridden = sigmas_of(settings, ins)
    obs = read_observation_files(settings.observations, settings.observations_format, camera, settings.image_sigma)
    obs_image = _photo_index(ins, obs)
    rig = None if settings.cameras is None else read_rig(settings, ins, obs, obs_image)
    points, points_heights, warnings = None, None, checks.travel_warnings(ins) + overridden
    if settings.points is not None:
        points, points_heights, more = read_block_points(settings, ins.position_crs)
        points, unseen = object_points(points, tangent, set(obs.point_index()[0].tolist()))
        warnings += more + unseen
    return Block(
        settings,
        ins,
        conv,
        tangent,
        output_frame,
        frame_name,
        origin_geodetic,
        camera if rig is None else rig[0][0].camera,
        obs,
        obs_image,
        points,
        ins_sigma,
        position_sigma,
        int(settings.mounting) if rig is None else rig[0][0].mounting_deg,
        warnings,
        points_heights=points_heights,
        **({} if rig is None else dict(cameras=rig[0], photo_camera=rig[1], photo_exposure=rig[2], exposure_ids=rig[3])),
    )


def check_points_settings(settings: Settings) -> None:
    """Settings 'points_crs' and 'geoid_undulation' describe setting 'points': refused without it."""
    for key in ("points_crs", "geoid_undulation"):
        if getattr(settings, key) is not None and settings.points is None:
            raise InputError(f"setting {key!r} describes the heights of setting 'points', and no points file is given", key=key)


def crs_positions(frame, position_crs, xyz) -> np.ndarray:
    """CRS position columns (..., 3) of tangent-frame points ``xyz`` (..., 3) [m]."""
    from dgeo_graph.geometry.geodesy import ecef_from_geodetic, geodetic_from_ecef

    x0 = np.array(ecef_from_geodetic(frame.lat0, frame.lon0, frame.h0, frame.ellipsoid), dtype=float)
    ecef = np.asarray(xyz, dtype=float) @ frame.object_from_ecef + x0
    lat, lon, h = geodetic_from_ecef(ecef[..., 0], ecef[..., 1], ecef[..., 2], frame.ellipsoid)
    return np.stack(position_crs.positions_from_geodetic(lat, lon, h), axis=-1)


def provenance(block: Block) -> dict:
    """The settings a result records (system, frame, CRS, origin, mounting, camera ...)."""
    from dgeo_graph.project.points import heights_json

    s, cam = block.settings, block.camera
    lat0, lon0, h0 = block.origin_geodetic
    origin = crs_positions(block.frame, block.ins.position_crs, np.zeros(3))
    return {
        "system": block.convention.name,
        "frame": block.output_frame_name,
        "adjustment_frame": "tangent",
        "crs": block.ins.position_crs.crs.to_string(),
        "origin": [float(v) for v in origin],
        "origin_geodetic_deg": [float(np.degrees(lat0)), float(np.degrees(lon0)), float(h0)],
        "mounting_deg": block.mounting,
        "ins_angle_unit": s.ins_angle_unit,
        "image_sigma_px": float(s.image_sigma),
        "camera": {k: getattr(cam, k) for k in ("width", "height", "focal", "cx", "cy", "model", "k1", "k2", "p1", "p2")},
        "estimate": list(s.estimate),
        "heights": heights_json(block.ins.position_crs, block.points_heights),
    }


def provenance_json(settings: Settings) -> dict:
    """``inputs`` (role, path, SHA-256, bytes of every input file; a COLMAP model folder
    (setting 'colmap') as the files of it that are read, each with role ``colmap``) and
    ``software`` (versions), as RESULT.json carries them."""
    from dgeo_graph.io.colmap_model import model_files
    from dgeo_graph.io.provenance import input_files_json, software_json

    files = inputs.input_files(settings, ("ins", "observations", "points", "camera_file", "calibration", "trajectory", "events", "truth"))
    if settings.colmap is not None:
        files += [("colmap", f, "colmap") for f in model_files(settings.colmap)]
    return {"inputs": input_files_json(files + [("project", settings.project, "toml")]), "software": software_json()}
