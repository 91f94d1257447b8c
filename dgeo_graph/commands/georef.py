"""``dgeo georef``: the accuracy of direct georeferencing (paper §7): settings -> block -> the
exterior orientation from INS/GNSS and a calibration alone (no adjustment) -> every point
seen in >= 2 photos intersected, compared with the check points and with the error budget
-> GEOREF.json (and the intersected points).

Outputs are checked before any work; nothing here prints or names a flag.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dgeo_graph.errors import InputError
from dgeo_graph.project import inputs
from dgeo_graph.project.block import Block, check_outputs, crs_positions, provenance, provenance_json
from dgeo_graph.project.calibration import check_calibration, georef_calibration, plausibility_warnings, self_calibrated_camera_warnings
from dgeo_graph.project.georef_gnss import apply_gnss_ins, check_gnss_bias, georef_block
from dgeo_graph.project.points import with_height_check
from dgeo_graph.project.settings import Settings

__all__ = ["GeorefRun", "run"]


@dataclass(frozen=True)
class GeorefRun:
    """One direct georeferencing run: block, EO, intersection, statistics, prediction,
    GEOREF.json's dict, the files written and a summary."""

    settings: Settings
    block: Block
    eo: object
    intersection: object
    check_points: object
    predicted: object
    report: dict
    output: str | None
    points_output: str | None
    summary: str
    warnings: tuple = field(default=())
    #: the verdict (:class:`~dgeo_graph.estimate.quality.Quality`), GEOREF.json's ``quality``
    quality: object = None


def _one_camera(settings: Settings) -> None:
    if settings.cameras is not None:
        raise InputError(
            "setting 'cameras': direct georeferencing takes one camera (setting 'camera'); a block of several cameras is adjusted by dgeo bundle", key="cameras"
        )


def run(settings: Settings) -> GeorefRun:
    """Direct georeferencing of the block of ``settings`` with the calibration of setting
    'calibration' alone (no adjustment): every point seen in >= 2 photos intersected,
    compared with the check points and with the error budget; GEOREF.json written to
    setting 'output' and, with setting 'points_out', the intersected points."""
    from dgeo_graph.estimate.accuracy import check_point_statistics, predicted_rmse
    from dgeo_graph.estimate.intersection import intersect
    from dgeo_graph.estimate.quality import georef_quality, quality_json
    from dgeo_graph.georef.camera import ins_exterior_orientation
    from dgeo_graph.io import bundle_results
    from dgeo_graph.io.results import write_json_atomic

    inputs.require(settings, "calibration")
    _one_camera(settings)
    outs = check_outputs(settings, ("points_out",))
    cal = georef_calibration(settings)  # its lever arm, or setting 'lever_arm' for one without
    check_gnss_bias(settings, cal)
    block = georef_block(settings, cal)  # a trajectory: interpolated at the calibration's time offset
    warnings = list(block.warnings) + check_calibration(block, cal) + self_calibrated_camera_warnings(block, cal)
    l_source = cal.path if cal.lever_arm_source == "calibration" else "setting 'lever_arm'"
    warnings += plausibility_warnings(cal.misalignment, cal.path, cal.lever_arm, l_source, convention=block.convention, mounting=block.mounting)
    eo = ins_exterior_orientation(block.ins, block.frame, block.convention, cal.misalignment, cal.lever_arm, block.mounting)
    eo, gnss_ins, gnss_ins_lines = apply_gnss_ins(settings, block, cal, eo)  # the bundle's time offset (and GNSS bias)
    obs = block.observations
    names, pidx = obs.point_index()
    sigma = obs.sigma if obs.sigma is not None else np.full((len(obs), 2), float(settings.image_sigma))
    rot, trans = eo.cam_from_world()
    inter = intersect(block.obs_image, pidx.ravel(), obs.pixels, rot, trans, block.camera, sigma_px=sigma, point_ids=names.astype(object))
    stats = predicted = None
    check = _check_selection(block, inter)
    if check is not None:
        ids, est, ref, rays, ref_sigma = check
        stats = check_point_statistics(est, ref, ids, rays)
        if stats.warning:
            warnings.append(stats.warning)
        if block.position_sigma is None:
            warnings.append("no position sigmas (setting 'position_sigma' or the INS file's sigma columns): no predicted RMSE")
        else:
            predicted = predicted_rmse(
                inter,
                eo,
                attitude_sigma=block.ins_sigma,
                position_sigma=block.position_sigma,
                calibration_covariance=cal.covariance,
                reference_sigma=ref_sigma,
                points=ids,
            )
    else:
        warnings.append("no check point was intersected (role check, seen in >= 2 photos): no accuracy statistics")
    counts = {
        "n_photos": len(block.ins),
        "n_observations": len(obs),
        "points": len(inter),
        "dropped": len(inter.dropped_ids),
        "dropped_ids": [str(i) for i in inter.dropped_ids[:100]],
    }
    observations, rms = _intersection_residuals(block, names, pidx.ravel(), inter, rot, trans)
    report = bundle_results.georef_json({**cal.as_dict(), **gnss_ins}, counts, stats, predicted, provenance(block), warnings, observations, rms)
    quality = with_height_check(georef_quality(stats, predicted, cal.quality, settings.calibration), block, cal.misalignment, cal.lever_arm)
    report = {"quality": quality_json(quality), **report}
    report.update(provenance_json(settings))
    write_json_atomic(outs["output"], report)
    if "points_out" in outs:
        positions = crs_positions(block.frame, block.ins.position_crs, inter.xyz)
        sig = np.sqrt(np.einsum("pii->pi", inter.covariance))
        bundle_results.write_points_table(outs["points_out"], inter.point_ids, positions, block.ins.position_crs.position_columns, inter.rays, sig)
    return GeorefRun(
        settings,
        block,
        eo,
        inter,
        stats,
        predicted,
        report,
        outs["output"],
        outs.get("points_out"),
        "\n".join([bundle_results.georef_summary(report), *gnss_ins_lines]),
        tuple(warnings),
        quality,
    )


def _intersection_residuals(block: Block, names, point_index, inter, rot, trans) -> tuple:
    """GEOREF.json's ``observations`` (:func:`~dgeo_graph.io.bundle_results.residuals_json`
    of every observation of an intersected point: observed minus the projection of the
    intersected point with the direct EO) and their RMS [px] (None without any);
    ``names`` the sorted point names that ``point_index`` (one per observation) indexes."""
    from dgeo_graph.georef.camera import project, world_to_camera
    from dgeo_graph.io.bundle_results import residuals_json

    slot = np.full(len(names), -1, dtype=np.int64)
    slot[np.searchsorted(names, np.asarray(inter.point_ids, dtype=str))] = np.arange(len(inter))
    index = slot[point_index]
    rows = np.flatnonzero(index >= 0)
    img = block.obs_image[rows]
    observed = block.observations.pixels[rows]
    residuals = observed - project(world_to_camera(inter.xyz[index[rows]], rot[img], trans[img]), block.camera)
    ids = np.stack([np.asarray(block.ins.ids, dtype=object)[img], np.asarray(names, dtype=object)[point_index[rows]]], axis=1)
    out = {"n": len(rows)}
    out.update(residuals_json(ids, observed, residuals, "observed minus the projection of the intersected point with the direct EO"))
    return out, (float(np.sqrt(np.mean(residuals**2))) if len(rows) else None)


def _check_selection(block: Block, inter):
    """(ids, intersected, reference, rays, reference sigma) of the intersected check points, or None."""
    if block.points is None:
        return None
    where = {str(pid): k for k, pid in enumerate(inter.point_ids)}
    rows = [(k, where[str(pid)]) for k, pid in enumerate(block.points.ids) if block.points.role[k] == "check" and str(pid) in where]
    if not rows:
        return None
    k, j = (np.array(v, dtype=int) for v in zip(*rows))
    pts = block.points
    return inter.point_ids[j], inter.xyz[j], pts.object[k], inter.rays[j], pts.sigma[k]
