"""``dgeo bundle``: the integrated bundle: settings -> block (image observations, or a COLMAP
model) -> one adjustment of boresight, lever arm and optionally the camera's intrinsics from
image measurements, control, GNSS and INS -> BUNDLE.json (and the adjusted EO, the adjusted
COLMAP model).

Outputs are checked before any work; nothing here prints or names a flag. Conventions
(pixels, camera frame, image_from_camera, mounting, misalignment, lever arm):
:mod:`dgeo_graph.georef.camera`; the estimator's contract:
:mod:`dgeo_graph.estimate.bundle.integrated`.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field

import numpy as np

from dgeo_graph.errors import DataError, InputError
from dgeo_graph.project import inputs
from dgeo_graph.project.block import Block, check_outputs, crs_positions, provenance, provenance_json, read_block
from dgeo_graph.project.calibration import bundle_start_warnings
from dgeo_graph.project.colmap import START_WORDS, read_colmap_block, start_of
from dgeo_graph.project.gnss_ins import gnss_ins_parameters
from dgeo_graph.project.points import with_height_check
from dgeo_graph.project.settings import Settings

__all__ = ["BundleRun", "run", "bundle_problem", "bundle_options", "bundle_diagnostics", "adjusted_eo"]

#: fewest points a photo of a bundle must see
MIN_POINTS_PER_PHOTO = 3


@dataclass(frozen=True)
class BundleRun:
    """One integrated bundle: its block, problem, adjustment, BUNDLE.json's dict, the files
    written and a summary."""

    settings: Settings
    block: Block
    problem: object
    adjustment: object
    report: dict
    output: str | None
    eo_output: str | None
    summary: str
    warnings: tuple = field(default=())
    #: the verdict (:class:`~dgeo_graph.estimate.quality.Quality`), BUNDLE.json's ``quality``
    quality: object = None


def _points_of(block: Block) -> tuple:
    """(point_ids, obs_point, role, object, cov) of every observed point (sorted ids)."""
    obs = block.observations
    ids, obs_point = obs.point_index()
    p = len(ids)
    role = np.full(p, "tie", dtype=object)
    xyz = np.full((p, 3), np.nan)
    cov = np.zeros((p, 3, 3))
    if block.points is not None and len(block.points.ids) and p:
        given = np.asarray([str(pid) for pid in block.points.ids], dtype=str)
        slot = np.minimum(np.searchsorted(ids, given), p - 1)  # ids are sorted: the given points' places
        for k in np.flatnonzero(ids[slot] == given):
            j = slot[k]
            role[j], xyz[j] = block.points.role[k], block.points.object[k]
            cov[j] = np.diag(block.points.sigma[k] ** 2)
    return tuple(ids), obs_point, role, xyz, cov


def _check_gauge(block: Block, obs_point, role) -> None:
    if block.position_sigma is None and not np.any(role == "control"):
        raise DataError(
            "no control points and no GNSS positions: the bundle has no datum; give control points (setting 'points', "
            "role control) or position sigmas (setting 'position_sigma', or sigma_<column> columns in the INS file)",
            key="position_sigma",
        )
    used = ~(role == "check")[obs_point]  # check points never enter the adjustment (compared per point, not per observation)
    counts = np.bincount(block.obs_image[used], minlength=len(block.ins))
    few = np.flatnonzero(counts < MIN_POINTS_PER_PHOTO)
    if few.size:
        k = int(few[0])
        raise DataError(
            f"photo {block.ins.ids[k]!r} sees {counts[k]} tie or control point(s) in {block.observations.source}; "
            f"a photo of the bundle needs at least {MIN_POINTS_PER_PHOTO} (check points do not count)",
            photo_id=str(block.ins.ids[k]),
        )


def bundle_problem(block: Block, colmap=None, start: str = "ins"):
    """The :class:`~dgeo_graph.estimate.bundle.integrated.BundleProblem` of a block; with a
    :class:`~dgeo_graph.io.colmap_model.ColmapBlock`, its poses and points (taken over by the
    similarity) as start values: for the photos without an INS record always, for all with
    ``start`` = ``sfm`` (``ins``: the INS/GNSS chain and triangulated tie points); with
    ``sfm``, an estimated misalignment without a start value (setting 'misalignment') starts
    from the SfM attitudes against the INS attitudes. The start lever arm is setting
    'lever_arm' (default 0), or ``colmap.lever_arm_start`` where
    :func:`~dgeo_graph.project.colmap.read_colmap_block` chose one (the SfM start, the lever
    arm estimated and not given: the model tied to its control points), the lever arm its
    similarity was fitted with."""
    from dgeo_graph.estimate.bundle.integrated import BundleProblem
    from dgeo_graph.units import to_rad

    s, ins, frame = block.settings, block.ins, block.frame
    point_ids, obs_point, role, xyz, cov = _points_of(block)
    _check_gauge(block, obs_point, role)
    obs = block.observations
    sigma = obs.sigma if obs.sigma is not None else np.full((len(obs), 2), float(s.image_sigma))
    e0 = np.zeros(3) if s.misalignment is None else np.asarray(to_rad(s.misalignment, s.misalignment_unit), float)
    l0 = np.zeros(3) if s.lever_arm is None else np.asarray(s.lever_arm, float)
    if colmap is not None and colmap.lever_arm_start is not None:
        l0 = colmap.lever_arm_start  # the model tied to its control points (chosen by read_colmap_block)
    reference = frame.object_coordinates(ins.lat, ins.lon, ins.height)
    if block.has_ins is not None:
        reference[~block.has_ins] = np.nan  # no GNSS/INS terms: no reference point measured
    start_poses, start_points = (None, None) if colmap is None else colmap.start_values(len(ins), point_ids)
    rig = rig_of(block, e0, l0) if block.cameras is not None or block.camera.model == "brown" else None
    problem = BundleProblem(
        photo_ids=tuple(str(i) for i in ins.ids),
        convention=block.convention,
        mounting_deg=block.mounting,
        camera=block.camera,
        frame=frame,
        reference_object=reference,
        roll=np.asarray(ins.roll, float),
        pitch=np.asarray(ins.pitch, float),
        heading=np.asarray(ins.heading, float),
        object_from_nav=frame.object_from_nav(ins.lat, ins.lon),
        ins_angle_cov=np.einsum("ni,ij->nij", block.ins_sigma**2, np.eye(3)),
        position_cov=None if block.position_sigma is None else np.einsum("ni,ij->nij", block.position_sigma**2, np.eye(3)),
        obs_image=block.obs_image,
        obs_point=obs_point,
        pixels=obs.pixels,
        pixel_sigma=sigma,
        point_ids=point_ids,
        point_role=role,
        point_object=xyz,
        point_cov=cov,
        misalignment=e0,
        lever_arm=l0,
        estimate=frozenset(s.estimate) - {"latency"},  # the time offset: gnss_ins_parameters
        robust=s.robust,
        robust_threshold=s.robust_threshold,
        settings=provenance(block),
        ins_photos=block.has_ins,
        start_poses=start_poses,
        start_points=start_points,
        start="given" if start == "sfm" else "ins",
        rig=rig,
    )
    if problem.start == "given" and "misalignment" in s.estimate and s.misalignment is None:
        # the SfM attitudes against the INS attitudes measure the boresight: its start value
        from dgeo_graph.estimate.bundle.start import misalignment_from_start_poses

        problem = dataclasses.replace(problem, misalignment=misalignment_from_start_poses(problem))
    return problem


def _calibration_names(s) -> tuple:
    """Setting 'estimate' without ``latency`` (not a camera's: :mod:`dgeo_graph.project.gnss_ins`)."""
    return tuple(e for e in s.estimate if e != "latency")


def rig_of(block: Block, e0, l0):
    """The :class:`~dgeo_graph.estimate.bundle.rig.Rig` of a block with several cameras
    (setting 'cameras'): every camera's lens, mounting, tilt, start e and l (their a-priori σ)
    and what setting 'estimate' estimates of it (a name for every camera, name@camera for one).
    A block of one camera of model ``brown`` (setting 'camera') is a rig of that one camera
    (``camera``; start e0, l0): the rig's model has the Brown lens."""
    from dgeo_graph.estimate.bundle.rig import Rig, RigCamera, split_estimate
    from dgeo_graph.geometry.rotations import nav_from_body

    s = block.settings
    if block.cameras is None:
        n = len(block.ins)
        one = RigCamera(
            "camera", block.camera, block.mounting, np.asarray(e0, float), np.asarray(l0, float), split_estimate(_calibration_names(s), ["camera"])["camera"]
        )
        return Rig((one,), np.zeros(n, dtype=np.int64), np.arange(n), tuple(str(i) for i in block.ins.ids))
    for key in ("misalignment", "lever_arm"):
        if getattr(s, key) is not None:
            raise InputError(f"setting {key!r} with setting 'cameras': give each camera's start {key} in its [[camera]] table", key=key)
    ids = [c.id for c in block.cameras]
    per = split_estimate(_calibration_names(s), ids, {c.id: c.camera.model for c in block.cameras})
    cams = []
    for c in block.cameras:
        tilt = np.radians(np.asarray(c.tilt_deg, float))
        cams.append(
            RigCamera(
                c.id,
                c.camera,
                c.mounting_deg,
                np.radians(np.asarray(c.misalignment_deg, float)),
                np.asarray(c.lever_arm_m, float),
                per[c.id],
                None if c.misalignment_sigma_deg is None else np.radians(np.asarray(c.misalignment_sigma_deg, float)),
                None if c.lever_arm_sigma_m is None else np.asarray(c.lever_arm_sigma_m, float),
                nav_from_body(tilt[None, 0], tilt[None, 1], tilt[None, 2])[0],
            )
        )
    return Rig(tuple(cams), np.asarray(block.photo_camera), np.asarray(block.photo_exposure), tuple(block.exposure_ids))


def bundle_options(settings: Settings):
    """The :class:`~dgeo_graph.estimate.bundle.integrated.BundleOptions` of ``settings``
    (threads: the setting, else the machine's cores; the points' σ when 'points_out' is set)."""
    from dgeo_graph.estimate.bundle.integrated import BundleOptions

    if settings.blunder_threshold is not None and not settings.blunder_threshold > 0:
        raise InputError(f"setting 'blunder_threshold': must be > 0, got {settings.blunder_threshold:g}", key="blunder_threshold")
    options = BundleOptions(
        blunder_threshold=settings.blunder_threshold,
        exclude_blunders=settings.exclude_blunders,
        precision=True,
        points_precision=settings.points_out is not None,
        threads=settings.threads or os.cpu_count() or 1,
    )
    if settings.snooping_level is not None:
        options = dataclasses.replace(options, snooping_level=settings.snooping_level)
    return options


def run(settings: Settings, callback=None) -> BundleRun:
    """Adjust the block of ``settings`` in one integrated bundle; BUNDLE.json written to
    setting 'output' and, with setting 'eo', the adjusted EO as an EO CSV (with its σ), with
    setting 'points_out' the adjusted points (with their σ and rays).
    ``callback(iteration, cost)`` after each accepted LM step (a progress display)."""
    from dgeo_graph.estimate.bundle.integrated import adjust_bundle
    from dgeo_graph.estimate.quality import bundle_quality, quality_json
    from dgeo_graph.io import bundle_results
    from dgeo_graph.io.results import write_json_atomic

    outs = check_outputs(settings, ("eo", "points_out", "camera_out"))
    start = start_of(settings)
    block, colmap = read_colmap_block(settings) if settings.colmap is not None else (read_block(settings), None)
    check_colmap_out(settings, block, colmap)
    problem = bundle_problem(block, colmap, start)
    extras = gnss_ins_parameters(block, problem)
    problem = dataclasses.replace(problem, gnss_bias=extras.bias, latency=extras.latency)
    adjustment = adjust_bundle(problem, bundle_options(settings), callback=callback)
    eo = adjusted_eo(block, adjustment)
    warnings = tuple(block.warnings) + bundle_start_warnings(settings, block.convention) + tuple(adjustment.warnings)
    cp_warning = getattr(adjustment.check_points, "warning", None)
    if cp_warning and cp_warning not in warnings:
        warnings += (cp_warning,)
    quality = with_height_check(bundle_quality(adjustment, problem.estimate), block, problem.misalignment, problem.lever_arm)
    report = bundle_results.bundle_payload(
        adjustment,
        eo,
        provenance(block),
        warnings,
        bundle_diagnostics(block, problem, adjustment),
        quality=quality_json(quality),
        photos_without_ins=0 if block.has_ins is None else np.count_nonzero(~np.asarray(block.has_ins, bool)),
        colmap=None if colmap is None else bundle_results.colmap_json(colmap, start, problem.misalignment, problem.lever_arm),
        provenance=provenance_json(settings),
    )
    summary = bundle_results.bundle_summary(report)
    if "cameras" in report:
        from dgeo_graph.io.bundle_cameras import cameras_summary

        summary += "\n" + cameras_summary(report)
    if colmap is not None:
        summary += "\n" + colmap.summary() + f"; start values: {START_WORDS[start]}"
    if extras.bias is not None:
        report["gnss_bias"] = bundle_results.gnss_bias_json(adjustment.gnss_bias, extras.bias, problem.photo_ids)  # with each strip's photos
        report["gnss_bias_strips"] = extras.strips
        summary += "\n" + bundle_results.gnss_bias_summary(report)
    if extras.latency is not None:
        report.update(bundle_results.latency_json(adjustment.latency, extras.latency.source))
        summary += "\n" + bundle_results.latency_summary(report)
    write_json_atomic(outs["output"], report)
    if "eo" in outs:
        from dgeo_graph.project.gnss_corrections import bundle_corrected_trajectory

        corrected = bundle_corrected_trajectory(block, problem, adjustment, extras)  # None without a GNSS bias or time offset
        bundle_results.write_eo_table(outs["eo"], eo, camera=adjustment.camera if report["camera"]["estimated"] else None, corrected=corrected)
    if "points_out" in outs:
        write_points(outs["points_out"], block, adjustment)
    if colmap is not None and settings.colmap_out is not None:
        colmap.write_adjusted(settings.colmap_out, adjustment, block.frame, block.ins.position_crs.ellipsoid.name)
    elif settings.colmap_out is not None:
        write_block_colmap(settings.colmap_out, block, problem, adjustment)
    if "camera_out" in outs:
        write_camera_file(outs["camera_out"], adjustment.camera or block.camera, settings.camera_out_format)
    return BundleRun(settings, block, problem, adjustment, report, outs["output"], outs.get("eo"), summary, warnings, quality)


def check_colmap_out(settings: Settings, block: Block, colmap) -> None:
    """Before the adjustment: setting 'colmap_out' is a new or empty, writable folder, and a
    block of several cameras writes a model only from setting 'colmap' (its rig and frames)."""
    if settings.colmap_out is None:
        return
    from dgeo_graph.project.colmap import check_settings

    check_settings(None, None, settings.colmap_out)
    inputs.check_writable_folder(settings.colmap_out)
    if colmap is None and block.cameras is not None:
        raise InputError(
            "setting 'colmap_out': a COLMAP model of a block of several cameras is written only from setting 'colmap' (its rig and frames)",
            key="colmap_out",
        )


def write_points(path, block: Block, adjustment) -> None:
    """Setting 'points_out': every adjusted tie and control point (CRS positions, σ east, north,
    up [m], rays) of an adjustment with its precision."""
    from dgeo_graph.io.eo_tables import write_bundle_points

    pr = adjustment.precision
    role = np.asarray(adjustment.point_role).astype(str)
    rows = np.flatnonzero((role != "check") & (pr.rays > 0) & np.all(np.isfinite(adjustment.points), axis=1))
    std = np.sqrt(np.clip(np.einsum("kii->ki", pr.point_cov[rows]), 0.0, None))
    positions = crs_positions(block.frame, block.ins.position_crs, adjustment.points[rows])
    ids = [adjustment.point_ids[k] for k in rows]
    write_bundle_points(path, ids, role[rows], positions, block.ins.position_crs.position_columns, std, pr.rays[rows])


def write_camera_file(path, camera, fmt: str) -> None:
    """The adjustment's camera (self-calibrated, or the given one) as a Metashape calibration
    XML or an IGN sensor XML (setting 'camera_out_format')."""
    if fmt == "ign-sensor":
        from dgeo_graph.io.ign_camera import write_ign_sensor

        write_ign_sensor(path, camera, name="dgeo bundle")
    else:
        from dgeo_graph.io.metashape_camera import write_metashape_calibration

        write_metashape_calibration(path, camera)


def write_block_colmap(path, block: Block, problem, adjustment) -> None:
    """The adjusted block as a full COLMAP model (:mod:`dgeo_graph.io.colmap_write`): every
    photo's adjusted pose, the adjusted tie and control points with the tracks of the image
    observations in the adjustment (check points and the observations excluded as blunders
    are not in it), the adjustment's camera."""
    from dgeo_graph.io.colmap_write import write_block_model

    idx = np.asarray(adjustment.observation_index if adjustment.observation_index is not None else np.arange(len(problem.obs_image)))
    points = np.asarray(adjustment.points, float)
    where = {str(p): j for j, p in enumerate(adjustment.point_ids) if np.all(np.isfinite(points[j]))}
    names = [str(problem.point_ids[j]) for j in problem.obs_point[idx]]
    used = np.array([n in where for n in names], dtype=bool)
    keep = sorted({where[n] for n, u in zip(names, used) if u})
    renum = {j: k for k, j in enumerate(keep)}
    write_block_model(
        path,
        photo_ids=problem.photo_ids,
        image_from_object=adjustment.image_from_object,
        centres=adjustment.projection_centres,
        camera=adjustment.camera or block.camera,
        point_ids=[adjustment.point_ids[j] for j in keep],
        points=points[keep],
        obs_photo=np.asarray(problem.obs_image)[idx][used],
        obs_point=np.array([renum[where[n]] for n, u in zip(names, used) if u], dtype=np.int64),
        pixels=np.asarray(problem.pixels)[idx][used],
        frame=block.frame,
        ellipsoid_name=block.ins.position_crs.ellipsoid.name,
        roles=[adjustment.point_role[j] for j in keep],
    )


def bundle_diagnostics(block: Block, problem, adjustment) -> dict:
    """What BUNDLE.json says of the stochastic model and the snooping
    (:func:`~dgeo_graph.io.bundle_results.diagnostics_json`): the sigmas of the photos with
    GNSS/INS terms and of the image observations, their sources, the robust kernel, the
    critical |w| and the (image, point) ids of the image observations in the adjustment (tie
    and control, single-ray ties dropped; the rows of its residuals and normalised residuals,
    in the problem's order)."""
    from dgeo_graph.io.bundle_results import ObservationIds, diagnostics_json

    s, ins = block.settings, block.ins
    has_ins = slice(None) if block.has_ins is None else block.has_ins
    sigmas = {
        "ins_sigma_rad": block.ins_sigma[has_ins],
        "ins_sigma_source": "INS file columns" if ins.sigma is not None else ("setting 'ins_sigma'" if s.ins_sigma is not None else "default"),
        "position_sigma_m": None if block.position_sigma is None else block.position_sigma[has_ins],
        "image_sigma_px": problem.pixel_sigma,
        "image_sigma_source": "observation file columns" if block.observations.sigma is not None else "setting 'image_sigma'",
    }
    index = np.asarray(adjustment.observation_index, dtype=np.intp)
    ids = ObservationIds(problem.photo_ids, problem.point_ids, np.asarray(problem.obs_image)[index], np.asarray(problem.obs_point)[index])
    level = getattr(adjustment, "snooping_level", None)  # the critical |w| tested at (None: no snooping ran)
    return diagnostics_json(sigmas, s.robust, s.robust_threshold, None if level is None else level.critical, ids)


def output_image_from_object(block: Block, image_from_tangent, lat, lon):
    """image_from_output_frame (N, 3, 3) of attitudes in the tangent frame, at the photos'
    lat, lon [rad]: image_from_tangent @ tangent_from_nav @ nav_from_output."""
    if block.output_frame_name == "tangent":
        return np.asarray(image_from_tangent, float)
    nav_from_out = np.swapaxes(block.output_frame.object_from_nav(lat, lon), -1, -2)
    return np.asarray(image_from_tangent, float) @ block.frame.object_from_nav(lat, lon) @ nav_from_out


def adjusted_eo(block: Block, adjustment):
    """The :class:`~dgeo_graph.io.bundle_results.AdjustedEO` of an adjustment: projection
    centres and reference points in the CRS, angles of the system in the output frame, and
    the paper's residuals (adjusted camera angle minus the angle of the measured INS attitude
    with the adjusted e, wrapped)."""
    from dgeo_graph.georef.camera import ins_exterior_orientation
    from dgeo_graph.io.bundle_results import AdjustedEO
    from dgeo_graph.units import wrap

    ins, conv, pcrs = block.ins, block.convention, block.ins.position_crs
    centres = crs_positions(block.frame, pcrs, adjustment.projection_centres)
    refs = crs_positions(block.frame, pcrs, adjustment.reference_object)
    angles = np.stack(conv.angles(output_image_from_object(block, adjustment.image_from_object, ins.lat, ins.lon)), axis=-1)
    if adjustment.ins_image_from_object is not None:  # a rig: each photo's camera
        ins_image = adjustment.ins_image_from_object
    else:
        ins_image = ins_exterior_orientation(ins, block.frame, conv, adjustment.misalignment, adjustment.lever_arm, block.mounting).image_from_object
    ins_angles = np.stack(conv.angles(output_image_from_object(block, ins_image, ins.lat, ins.lon)), axis=-1)
    unit = inputs.photo_angle_unit(block.settings, conv)
    residuals = wrap(angles - ins_angles)
    if block.has_ins is not None:
        residuals[~block.has_ins] = np.nan  # no INS attitude: no residual
    centre_std = angle_std = None
    pr = getattr(adjustment, "precision", None)
    if pr is not None:
        from dgeo_graph.estimate.bundle.precision import angle_sigmas

        centre_std = np.sqrt(np.clip(np.einsum("nii->ni", pr.position_cov), 0.0, None))
        angle_std = angle_sigmas(
            lambda m: np.stack(conv.angles(output_image_from_object(block, m, ins.lat, ins.lon)), axis=-1), adjustment.image_from_object, pr.rotation_cov
        )
    return AdjustedEO(
        tuple(str(i) for i in ins.ids),
        centres,
        refs,
        angles,
        residuals,
        pcrs.position_columns,
        tuple(conv.angle_names),
        block.output_frame_name,
        unit,
        conv.name,
        pcrs.name,
        block.has_ins,
        centre_std,
        angle_std,
    )
