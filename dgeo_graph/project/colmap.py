"""A COLMAP sparse model as the block of ``dgeo bundle`` (setting 'colmap'): the model's
images are the photos, matched to the INS records by name (:mod:`dgeo_graph.io.colmap_model`),
its tracks the observations, its camera the camera; the similarity from the model's frame
to the tangent frame is fitted from the matched images' centres to their INS/GNSS
reference points moved by the start lever arm: setting 'lever_arm', or with the SfM start
(setting 'start', :func:`start_of`) and the lever arm estimated but not given, the lever
arm that the model tied to its control points implies (:func:`lever_arm_from_control`;
else 0).

An image without an INS record stays in the bundle (unless setting 'require_all_ins'): its
photo id is the image name, its INS angles and sigmas are NaN and it has no GNSS/INS terms
(``Block.has_ins`` False); its lat/lon/height are those of its SfM centre taken over by the
similarity (what the output frame's convergence is evaluated at). Its start pose is the SfM
pose taken over by the similarity (:meth:`~dgeo_graph.io.colmap_model.ColmapBlock.start_values`).
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from dgeo_graph.errors import DataError, InputError
from dgeo_graph.project import checks, inputs
from dgeo_graph.project.block import Block, check_points_settings, object_points, sigmas_of
from dgeo_graph.project.rig_block import exposures_of
from dgeo_graph.project.settings import Settings

__all__ = ["read_colmap_block", "start_of", "START_WORDS", "lever_arm_from_control"]


def read_colmap_block(settings: Settings) -> tuple:
    """(Block, :class:`~dgeo_graph.io.colmap_model.ColmapBlock`) of setting 'colmap' (module
    docstring); the images without an INS record named in one warning, or one error with
    setting 'require_all_ins'."""
    from dgeo_graph.geometry.frames import TangentFrame, make_object_frame
    from dgeo_graph.geometry.rotations import nav_from_body
    from dgeo_graph.georef.origin import resolve_origin
    from dgeo_graph.io import colmap_model as cm
    from dgeo_graph.project.points import read_block_points

    inputs.require(settings, *inputs.ins_keys(settings), "colmap", "crs", "system")
    check_points_settings(settings)
    check_settings(settings.observations, settings.camera, settings.colmap_out)
    if settings.camera_file is not None:
        raise InputError("give setting 'colmap' or setting 'camera_file', not both (the model has the camera)", key="camera_file")
    conv = inputs.convention(settings)
    if conv.object_frame is not None:
        raise InputError(
            f"setting 'system' = {conv.name}: the bundle needs a photogrammetric system (bluh, patb, ...), not a yaw/pitch/roll convention", key="system"
        )
    model = cm.read_colmap_model(settings.colmap)
    frame_name, origin = inputs.frame_and_origin(settings, conv)
    all_ins = inputs.read_ins(settings)
    index = cm.match_images(model, all_ins.ids)
    warnings = checks.travel_warnings(all_ins)
    unmatched = cm.unmatched_message(model, index, all_ins.source)
    if unmatched and settings.require_all_ins:
        raise DataError(unmatched + "; every image needs one (setting 'require_all_ins')", key="require_all_ins")
    if unmatched:
        warnings += (unmatched + "; adjusted with their image observations only (no GNSS/INS terms)",)
    obs = cm.observation_records(model, index, all_ins.ids)
    matched = np.flatnonzero(index >= 0)
    ins_sigma, position_sigma, overridden = sigmas_of(settings, all_ins)
    warnings += overridden
    matched_ins = all_ins.take(index[matched])
    origin_geodetic = resolve_origin(matched_ins, origin)
    tangent = TangentFrame(*origin_geodetic, matched_ins.position_crs.ellipsoid)
    points = points_heights = None
    if settings.points is not None:
        points, points_heights, more = read_block_points(settings, matched_ins.position_crs)
        points, unseen = object_points(points, tangent, set(obs.point_index()[0].tolist()))
        warnings += more + unseen
    lever = np.zeros(3) if settings.lever_arm is None else np.asarray(settings.lever_arm, float)
    body_from_object = np.swapaxes(
        tangent.object_from_nav(matched_ins.lat, matched_ins.lon) @ nav_from_body(matched_ins.roll, matched_ins.pitch, matched_ins.heading), 1, 2
    )
    reference = tangent.object_coordinates(matched_ins.lat, matched_ins.lon, matched_ins.height)
    lever_start = None
    if start_of(settings) == "sfm" and "lever-arm" in settings.estimate and settings.lever_arm is None:
        lever_start = lever_arm_from_control(model, matched, body_from_object, reference, points)
        lever = lever if lever_start is None else lever_start
    colmap = cm.ColmapBlock.fit(model, index, reference + np.einsum("nji,j->ni", body_from_object, lever), lever_start)
    ins = _photos(all_ins, index, cm.photo_ids(model, index, all_ins.ids), tangent, colmap.similarity.apply(model.centres))
    has_ins = index >= 0
    ins_sigma = np.where(has_ins[:, None], ins_sigma[np.maximum(index, 0)], np.nan)
    position_sigma = None if position_sigma is None else np.where(has_ins[:, None], position_sigma[np.maximum(index, 0)], np.nan)
    block = Block(
        settings,
        ins,
        conv,
        tangent,
        make_object_frame(frame_name, ins.position_crs, origin_geodetic),
        frame_name,
        origin_geodetic,
        model.camera,
        obs,
        colmap.obs_image,
        points,
        ins_sigma,
        position_sigma,
        int(settings.mounting),
        warnings,
        has_ins,
        points_heights,
    )
    if model.cameras:  # several cameras: COLMAP's multi-camera model, rigs and frames
        block = dataclasses.replace(block, **_model_rig(settings, model, colmap, block))
        block = dataclasses.replace(block, camera=block.cameras[0].camera, mounting=block.cameras[0].mounting_deg)
    return block, colmap


def _model_rig(settings, model, colmap, block) -> dict:
    """The Block fields of a model of several cameras: a camera per COLMAP camera (id its
    camera id as text; the lens the model's), each with setting 'cameras'' mounting, tilt and
    start values where it names that id, else its tilt from the SfM attitudes against the INS
    attitudes (the chordal mean of cam_from_body over its images: e starts at 0 about it);
    the exposures are COLMAP's frames (the photos of one frame share the INS pose)."""
    from dgeo_graph.geometry.rotations import nav_from_body, roll_pitch_heading_from_nav_from_body
    from dgeo_graph.georef.camera import IMAGE_FROM_CAMERA, image_from_body
    from dgeo_graph.io.cameras import CameraSpec, read_cameras

    given = {}
    if settings.cameras is not None:
        specs = settings.cameras if isinstance(settings.cameras, tuple) else read_cameras(settings.cameras)
        given = {s.id: s for s in specs}
        unknown = sorted(set(given) - {str(c) for c in model.cameras})
        if unknown:
            raise InputError(
                f"setting 'cameras': camera {unknown[0]!r} is none of the COLMAP model's cameras ({', '.join(map(str, model.cameras))})", key="cameras"
            )
    ids = sorted(model.cameras)
    photo_camera = np.searchsorted(ids, model.image_camera_ids)
    ins, has = block.ins, np.asarray(block.has_ins, bool)
    if not np.all(has):
        raise DataError(f"{model.source}: every image of a COLMAP rig needs an INS record ({int(np.count_nonzero(~has))} have none)", key="colmap")
    body = np.swapaxes(block.frame.object_from_nav(ins.lat, ins.lon) @ nav_from_body(ins.roll, ins.pitch, ins.heading), 1, 2)
    cam_from_object = colmap.object_poses()[0]
    m = IMAGE_FROM_CAMERA @ image_from_body(block.convention.image_from_body, 0)
    cameras = []
    for k, cid in enumerate(ids):
        lens = model.cameras[cid][0]
        if str(cid) in given:
            cameras.append(dataclasses.replace(given[str(cid)], camera=lens))
            continue
        u, _, vt = np.linalg.svd(np.sum(cam_from_object[photo_camera == k] @ np.swapaxes(body[photo_camera == k], 1, 2), axis=0))
        mean = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt  # cam_from_body = m·tiltᵀ
        tilt = np.degrees(np.array(roll_pitch_heading_from_nav_from_body((mean.T @ m)[None])).ravel())
        cameras.append(CameraSpec(str(cid), lens, 0, tuple(float(v) for v in tilt)))
    exposure, exposure_ids = exposures_of(settings, ins, np.array([str(f) for f in model.image_frame_ids], dtype=object))
    return dict(cameras=tuple(cameras), photo_camera=photo_camera, photo_exposure=exposure, exposure_ids=exposure_ids)


def lever_arm_from_control(model, matched, body_from_object, reference, points):
    """The lever arm (3,) [m] that the model implies when its control points tie it to the
    object frame: the similarity from the model's control points to their known coordinates
    takes the matched images' centres C (``matched`` into the images) over, and
    l = mean of body_from_object·(C − X_ref) over them (``body_from_object`` (K_matched, 3, 3)
    of the INS, ``reference`` X_ref (K_matched, 3) [tangent frame]); None with fewer than 3
    control points in the model or collinear ones (then the start lever arm stays)."""
    from dgeo_graph.estimate.similarity import similarity_from_points

    if points is None:
        return None
    where = {str(p): j for j, p in enumerate(model.point_ids)}
    rows = [(where[str(pid)], k) for k, pid in enumerate(points.ids) if points.role[k] == "control" and str(pid) in where]
    if len(rows) < 3:
        return None
    j, k = (np.array(v, dtype=np.int64) for v in zip(*rows))
    try:
        sim = similarity_from_points(model.points[j], points.object[k], what="control points of the COLMAP model")
    except DataError:
        return None
    return np.mean(np.einsum("nij,nj->ni", body_from_object, sim.apply(model.centres[matched]) - reference), axis=0)


#: words for each start (setting 'start'; choices: settings.START_CHOICES)
START_WORDS = {"sfm": "the SfM model's poses and points", "ins": "the INS/GNSS chain and triangulated tie points"}


def start_of(settings: Settings) -> str:
    """Setting 'start': ``sfm`` (the COLMAP model's poses and points after the similarity;
    the default with setting 'colmap': the SfM relative geometry is usually closer than the
    INS attitudes' with their noise and the unknown boresight; the model's attitudes against
    the INS's then give the misalignment start, its centres tied to control points the lever
    arm start, unless those are given) or ``ins`` (the INS/GNSS chain with the start
    misalignment and lever arm, tie points triangulated; the default and only choice
    without a model)."""
    if settings.start is None:
        return "sfm" if settings.colmap is not None else "ins"
    if settings.start == "sfm" and settings.colmap is None:
        raise InputError("setting 'start' = sfm takes the poses and points of setting 'colmap', which is not given", key="start")
    return settings.start


def _photos(all_ins, index, ids, tangent, sfm_centres):
    """InsRecords of every image (``index`` into ``all_ins``, -1: none): an image without an
    INS record has NaN angles, sigmas and time and the position of its SfM centre taken over
    by the similarity (``sfm_centres`` (K, 3) [tangent frame])."""
    from dgeo_graph.geometry.geodesy import ecef_from_geodetic, geodetic_from_ecef

    ins = all_ins.take(np.maximum(index, 0))
    without = np.flatnonzero(np.asarray(index) < 0)
    if not without.size:
        return dataclasses.replace(ins, ids=tuple(ids))
    x0 = np.array(ecef_from_geodetic(tangent.lat0, tangent.lon0, tangent.h0, tangent.ellipsoid), dtype=float)
    ecef = sfm_centres[without] @ tangent.object_from_ecef + x0
    lat, lon, h = (np.asarray(v, float) for v in geodetic_from_ecef(ecef[:, 0], ecef[:, 1], ecef[:, 2], tangent.ellipsoid))
    pcrs = ins.position_crs
    fields = {}
    for name, value in (("lat", lat), ("lon", lon), ("height", h), ("positions", np.stack(pcrs.positions_from_geodetic(lat, lon, h), axis=-1))):
        fields[name] = np.array(getattr(ins, name), dtype=float)
        fields[name][without] = value
    for name in ("roll", "pitch", "heading", "sigma", "time", "cov"):
        if getattr(ins, name) is not None:
            fields[name] = np.array(getattr(ins, name), dtype=float)
            fields[name][without] = np.nan
    return dataclasses.replace(ins, ids=tuple(ids), **fields)


def check_settings(observations, camera, out) -> None:
    """Before any work: a model comes without observations and camera settings (it has both),
    and its output folder ``out`` (or None) is new or empty."""
    for key, value in (("observations", observations), ("camera", camera)):
        if value is not None:
            raise InputError(f"give setting 'colmap' or setting {key!r}, not both (the model has the observations and the camera)", key=key)
    if out is not None and os.path.exists(out) and (not os.path.isdir(out) or os.listdir(out)):
        raise InputError(f"{out}: exists; the COLMAP model is written into a new (or empty) folder", file=out, key="colmap_out")
