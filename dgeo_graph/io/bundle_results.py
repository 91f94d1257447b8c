"""BUNDLE.json and GEOREF.json, the adjusted EO CSV and the intersected points CSV.

BUNDLE.json holds every key of RESULT.json (:func:`dgeo_graph.io.results.calibration_json`;
``method`` = ``bundle``, ``misalignment_model`` = ``exact``, ``photos`` [{id, residual_gon}]
with the residual as the paper's Table 5 defines it: the adjusted camera attitude's angle
minus the angle the measured INS attitude gives with the adjusted misalignment, wrapped),
so that ``dgeo convert --calibration BUNDLE.json`` and ``dgeo georef`` read it, and also
``lever_arm_m``, ``lever_arm_std_m``, ``lever_arm_cov_m2``, ``calibration_covariance`` (6 x 6
of e [rad] and l [m]: what the error budget of ``dgeo georef`` needs), ``s0``,
``reprojection_rms_px``, ``observations`` {n, tie_points, dropped_single_ray, blunders:
[{image_id, point_id, w}], snooping, excluded (:func:`snooping_json`), residuals,
residuals_listed} (:func:`residuals_json`), the
per-photo adjusted EO (``photos[*].projection_centre``, ``angles``, ``reference_point``,
described by ``eo``; ``ins_terms``: whether the photo had GNSS/INS terms; without them its
``residual_gon`` is null and its reference point the projection centre moved back by the
adjusted lever arm) and ``check_points`` when there are check points (each point's
``error_m`` and reference ``position_m`` in the frame ``position_frame`` names); ``camera``:
the camera of the adjustment (:func:`camera_json`: the adjusted intrinsics, their sigma and
start values, and the correlation matrix of the estimated intrinsics with the misalignment
and lever arm when the camera was self-calibrated). Radians and metres come in; degrees,
gon and the unit in every key go out.

Every residual and normalised residual here (``dx_px``, ``dy_px``, ``wx``, ``wy``,
``blunders[].w``, ``normalised_residuals[].w``) is observed minus adjusted, as in RESULT.json
(:data:`dgeo_graph.io.results.RESIDUAL_CONVENTION`, key ``residual_convention``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dgeo_graph.io.bundle_cameras import LENS_KEYS, cameras_json, lens_values
from dgeo_graph.io.bundle_gnss import gnss_bias_json, gnss_bias_summary, latency_json, latency_summary  # noqa: F401 (BUNDLE.json's GNSS/INS keys)
from dgeo_graph.io.bundle_precision import add_precision
from dgeo_graph.io.eo_tables import CENTRES_ADJUSTED, CENTRES_FROM_LEVER_ARM, write_eo_table, write_points_table  # noqa: F401 (their old home)
from dgeo_graph.io.results import RESIDUAL_CONVENTION, float_list, float_matrix, global_test_json, jsonable, rad2_to_deg2
from dgeo_graph.units import from_rad

__all__ = ["AdjustedEO", "bundle_payload", "bundle_json", "diagnostics_json", "colmap_json", "camera_json", "bundle_summary", "georef_json"]
__all__ += ["georef_summary", "write_eo_table", "write_points_table", "ObservationIds"]

#: how many of the largest normalised residuals BUNDLE.json lists
MAX_RESIDUALS_LISTED = 50
#: the order of ``calibration_covariance``
CALIBRATION_ORDER = ("e_x [rad]", "e_y [rad]", "e_z [rad]", "l_x [m]", "l_y [m]", "l_z [m]")
#: at most this many image observations are listed in ``observations.residuals`` (a block
#: of 480 000 observations would need ~100 MB of JSON); above it every k-th, the rule stated
MAX_RESIDUAL_ROWS = 20_000
#: residuals and normalised residuals are written rounded to this many decimals
RESIDUAL_DECIMALS = 6
#: the frame of check-point positions and errors (both commands adjust in the tangent plane)
OBJECT_AXES = "object: x east, y north, z up of the tangent plane at settings.origin [m]"


class ObservationIds:
    """The (image_id, point_id) of each image observation of an adjustment, made when asked
    for: ``ids[k]`` is (``photo_ids[photo_of[k]]``, ``str(point_ids[point_of[k]])``). BUNDLE.json
    names at most :data:`MAX_RESIDUAL_ROWS` + :data:`MAX_RESIDUALS_LISTED` of them; the list
    of all 1 916 701 pairs of a 6 384-photo block took 0.9 s to build."""

    def __init__(self, photo_ids, point_ids, photo_of, point_of):
        self._photo_ids, self._point_ids = photo_ids, point_ids
        self._photo_of, self._point_of = np.asarray(photo_of, dtype=np.intp), np.asarray(point_of, dtype=np.intp)
        if self._photo_of.shape != self._point_of.shape:
            raise ValueError("ObservationIds: photo_of and point_of must have the same length")

    def __len__(self) -> int:
        return len(self._photo_of)

    def __getitem__(self, k) -> tuple:
        return self._photo_ids[self._photo_of[k]], str(self._point_ids[self._point_of[k]])

    def __iter__(self):
        return (self[k] for k in range(len(self)))


@dataclass(frozen=True)
class AdjustedEO:
    """The adjusted EO, ready to write: ``ids``; ``centres`` and ``references`` (N, 3) in
    the CRS's ``position_columns``; ``angles`` (N, 3) [rad] of ``angle_names`` in frame
    ``frame``; ``residuals`` (N, 3) [rad] (NaN for a photo without INS); ``angle_unit`` the
    unit to write; ``system`` and ``crs_name`` for the file's first line; ``has_ins`` (N,)
    which photos had GNSS/INS terms (None: all)."""

    ids: tuple
    centres: np.ndarray
    references: np.ndarray
    angles: np.ndarray
    residuals: np.ndarray
    position_columns: tuple
    angle_names: tuple
    frame: str
    angle_unit: str
    system: str = ""
    crs_name: str = ""
    has_ins: np.ndarray | None = None
    #: σ (N, 3) of the projection centres (east, north, up [m]) and of the angles [rad] (None: not computed)
    centre_std: np.ndarray | None = None
    angle_std: np.ndarray | None = None


def _std_corr(cov):
    cov = np.asarray(cov, float)
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.where(np.outer(std, std) > 0, cov / np.outer(std, std), 0.0)
    return std, corr


def bundle_payload(adjustment, eo: AdjustedEO, settings: dict, warnings, diagnostics: dict, *, quality, photos_without_ins, colmap, provenance) -> dict:
    """BUNDLE.json whole, in its key order: ``quality`` (the verdict), the keys of
    :func:`bundle_json`, RESULT.json's counts (``ins_records_unused`` 0: every INS record of a
    bundle is a photo; ``photos_without_ins``: images of a COLMAP model adjusted without
    one), ``colmap`` (:func:`colmap_json`; None: no model), ``provenance`` (inputs, software)."""
    report = {"quality": quality, **bundle_json(adjustment, eo, settings, warnings, diagnostics)}
    if getattr(adjustment, "cameras", ()):  # a rig: every camera, and each photo's
        report["cameras"] = cameras_json(adjustment)
        for photo, cam in zip(report["photos"], adjustment.photo_cameras):
            photo["camera"] = cam
    add_precision(report, adjustment, eo)
    if getattr(adjustment, "gnss_bias", None) is not None:
        report["gnss_bias"] = gnss_bias_json(adjustment.gnss_bias)
    report.update(ins_records_unused=0, photos_without_ins=int(photos_without_ins))
    if colmap is not None:
        report["colmap"] = colmap
    report.update(provenance)
    return report


def colmap_json(colmap, start: str, start_misalignment, start_lever_arm) -> dict:
    """BUNDLE.json's ``colmap``: the model's part of the block (``ColmapBlock.as_dict``), the
    start (``sfm`` | ``ins``) and the start misalignment [rad in, deg out] and lever arm [m]."""
    e_deg = [float(v) for v in np.degrees(start_misalignment)]
    return dict(colmap.as_dict(), start=start, start_misalignment_deg=e_deg, start_lever_arm_m=list(start_lever_arm))


def diagnostics_json(sigmas: dict, robust: str | None, robust_threshold, critical, observation_ids) -> dict:
    """The ``diagnostics`` of :func:`bundle_json`: ``sigmas`` (``ins_sigma_rad`` (N, 3),
    ``position_sigma_m`` (N, 3) or None, ``image_sigma_px`` (M, 2), each written as one triple
    or pair when all agree, else its ``min`` and ``max``; ``ins_sigma_source``,
    ``image_sigma_source``), the robust kernel and threshold (None: least squares), the
    critical |w| (None: no snooping) and the (image, point) ids of the tested observations."""

    def summary(values):
        v = np.asarray(values, float)
        return [float(x) for x in v[0]] if np.all(v == v[0]) else {"min": v.min(0), "max": v.max(0)}

    position = sigmas["position_sigma_m"]
    out = {
        "ins_sigma_deg": summary(from_rad(sigmas["ins_sigma_rad"], "deg")),
        "ins_sigma_source": sigmas["ins_sigma_source"],
        "position_sigma_m": None if position is None else summary(position),
        "image_sigma_px": summary(sigmas["image_sigma_px"]),
        "image_sigma_source": sigmas["image_sigma_source"],
    }
    kernel = None if robust is None else {"kernel": robust, "threshold": robust_threshold, "applied_to": "norm of each image observation's whitened 2-vector"}
    return {"sigmas": out, "robust": kernel, "blunder_threshold": critical, "observation_ids": observation_ids}


def bundle_json(adjustment, eo: AdjustedEO, settings: dict, warnings=None, diagnostics: dict | None = None) -> dict:
    """BUNDLE.json (module docstring) of a
    :class:`~dgeo_graph.estimate.bundle.integrated.BundleAdjustment` and its :class:`AdjustedEO`
    (``warnings``: the run's, default the adjustment's; ``diagnostics``: see :func:`_diagnostics`)."""
    a = adjustment
    e_std, e_corr = _std_corr(a.misalignment_cov)
    l_std, _ = _std_corr(a.lever_arm_cov)
    joint = np.block([[a.misalignment_cov, a.cross_cov], [np.asarray(a.cross_cov).T, a.lever_arm_cov]])
    r_gon = from_rad(eo.residuals, "gon")
    has_ins = np.ones(len(eo.ids), bool) if eo.has_ins is None else np.asarray(eo.has_ins, bool)
    r_ins = r_gon[has_ins]  # a photo without GNSS/INS terms has no residual
    blunders = [dict(b) for b in a.blunders]
    out = {
        "method": "bundle",
        "misalignment_model": "exact",
        "misalignment_deg": float_list(from_rad(a.misalignment, "deg")),
        "misalignment_gon": float_list(from_rad(a.misalignment, "gon")),
        "misalignment_rad": float_list(a.misalignment),
        "misalignment_std_deg": float_list(from_rad(e_std, "deg")),
        "misalignment_std_gon": float_list(from_rad(e_std, "gon")),
        "misalignment_cov_deg2": float_matrix(rad2_to_deg2(a.misalignment_cov)),
        "misalignment_corr": float_matrix(e_corr),
        "lever_arm_m": float_list(a.lever_arm),
        "lever_arm_std_m": float_list(l_std),
        "lever_arm_cov_m2": float_matrix(a.lever_arm_cov),
        "calibration_covariance": {"order": list(CALIBRATION_ORDER), "matrix": float_matrix(joint), "note": "a priori (stated sigmas)"},
        "s0": float(a.s0),
        "redundancy": int(a.redundancy),
        "chi2": float(a.chi2),
        "global_test": None if a.global_test is None else global_test_json(a.global_test),
        "reprojection_rms_px": float(a.reprojection_rms_px),
        "residual_std_gon": float_list(np.std(r_ins, axis=0, ddof=1) if len(r_ins) > 1 else np.zeros(3)),
        "residual_convention": RESIDUAL_CONVENTION,
        "n_photos": len(eo.ids),
        "observations": {
            "n": int(a.n_observations),
            "tie_points": int(a.tie_points),
            "dropped_single_ray": list(a.dropped_single_ray),
            "blunders": blunders,
            **snooping_json(a),
        },
        "blunders": sorted({str(b["image_id"]) for b in blunders}),
        "iterations": int(a.iterations),
        "converged": bool(a.converged),
        "termination": a.termination,
        "eo": {
            "positions": "projection centres",
            "position_columns": list(eo.position_columns),
            "angle_names": list(eo.angle_names),
            "angle_unit": eo.angle_unit,
            "frame": eo.frame,
        },
        "photos": [
            {
                "id": pid,
                "residual_gon": float_list(r),
                "projection_centre": float_list(c),
                "angles": float_list(from_rad(ang, eo.angle_unit)),
                "reference_point": float_list(ref),
                "ins_terms": bool(h),
            }
            for pid, r, c, ang, ref, h in zip(eo.ids, r_gon, eo.centres, eo.angles, eo.references, has_ins)
        ],
        "settings": jsonable(settings),
        "warnings": list(a.warnings if warnings is None else warnings),
    }
    ids = (diagnostics or {}).get("observation_ids")
    if a.residuals_px is not None and ids is not None and len(ids) == len(a.residuals_px):
        what = "observed minus the projection of the adjusted point with the adjusted EO"
        out["observations"].update(residuals_json(ids, a.observed_px, a.residuals_px, what, a.normalised_residuals))
    if a.check_points is not None:
        out["check_points"] = dict(a.check_points.as_dict(), position_frame=OBJECT_AXES)
    if getattr(a, "camera", None) is not None:
        out["camera"] = camera_json(a)
    out.update(_diagnostics(a, diagnostics or {}))
    return jsonable(out)


#: BUNDLE.json's key of each intrinsic (the unit in the key, as elsewhere)
CAMERA_KEYS = LENS_KEYS


def _camera_values(cam) -> dict:
    return lens_values(cam)


def camera_json(a) -> dict:
    """The ``camera`` of BUNDLE.json: ``model``, ``width``, ``height`` and the intrinsics of
    the adjustment (``focal_px``, ``cx_px``, ``cy_px`` and the model's ``k1, k2[, p1, p2]``);
    ``estimated`` (their keys) and, when not empty, ``std`` (a priori, from the inverse
    normal matrix as every other sigma), ``start`` (the given values) and ``correlation``
    {``order``: the estimated ones of e_x, e_y, e_z, l_x, l_y, l_z, focal, cx, cy, k1, k2,
    p1, p2; ``matrix``}: the couplings of focal length and height, principal point and
    boresight."""
    cam = a.camera
    out = {"model": cam.model, "width": float(cam.width), "height": float(cam.height), **_camera_values(cam), "estimated": []}
    names = list(getattr(a, "calibration_names", ()))
    intrinsic = [(k, n) for k, n in enumerate(names) if n.split(" ")[0] in CAMERA_KEYS]
    if not intrinsic:
        return out
    cov = np.asarray(a.calibration_cov, float)
    std, corr = _std_corr(cov)
    keys = [CAMERA_KEYS[n.split(" ")[0]] for _, n in intrinsic]
    rows = [k for k in range(len(names)) if std[k] > 0]
    out.update(
        estimated=keys,
        std={key: float(std[k]) for key, (k, _) in zip(keys, intrinsic)},
        start=_camera_values(a.camera_start) if getattr(a, "camera_start", None) is not None else None,
        correlation={
            "order": [names[k].split(" ")[0] for k in rows],
            "matrix": float_matrix(corr[np.ix_(rows, rows)]),
            "note": "a priori (stated sigmas); e = misalignment [rad], l = lever arm [m], focal/cx/cy [px]",
        },
    )
    return out


def _camera_line(cam: dict) -> str:
    parts = []
    for key in cam["estimated"]:
        name, unit = (key[:-3], " px") if key.endswith("_px") else (key, "")
        parts.append(f"{name} = {cam[key]:.6g} +- {cam['std'][key]:.2g}{unit}")
    return "camera (self-calibrated)  " + "  ".join(parts)


def residuals_json(ids, observed, residuals, what: str, normalised=None) -> dict:
    """``residuals``: [{image_id, point_id, x_px, y_px, dx_px, dy_px[, wx, wy]}] of the image
    observations ``ids`` ((image_id, point_id) each), ``observed`` and ``residuals`` (M, 2)
    [px, the distorted image as observed; ``what`` says residual of what], ``normalised``
    (M, 2) the normalised residuals w of dx, dy (same sign) where data snooping ran; and ``residuals_listed``
    {rows, of, step, rule, residual}: all M rows up to :data:`MAX_RESIDUAL_ROWS`, else one
    in ``step`` (step = ceil(M / MAX_RESIDUAL_ROWS); rows 0, step, 2 step, ...) in the
    observations' order."""
    m = len(residuals)
    step = max(1, -(-m // MAX_RESIDUAL_ROWS))
    take = range(0, m, step)
    xy = np.asarray(observed, float)[take]
    d = np.round(np.asarray(residuals, float)[take], RESIDUAL_DECIMALS)
    keys = ["image_id", "point_id", "x_px", "y_px", "dx_px", "dy_px"]
    columns = [[str(ids[k][0]) for k in take], [str(ids[k][1]) for k in take], xy[:, 0].tolist(), xy[:, 1].tolist(), d[:, 0].tolist(), d[:, 1].tolist()]
    if normalised is not None and len(normalised) == m:
        w = np.round(np.asarray(normalised, float)[take], RESIDUAL_DECIMALS)
        keys += ["wx", "wy"]
        columns += [w[:, 0].tolist(), w[:, 1].tolist()]
    rows = [dict(zip(keys, values)) for values in zip(*columns)]  # column by column: 18 000 rows in ~15 ms
    if step == 1:
        rule = "all image observations, in their order"
    else:
        rule = f"one in {step} of the {m} image observations (numbers 0, {step}, {2 * step}, ... in their order; at most {MAX_RESIDUAL_ROWS} rows are listed)"
    listed = {"rows": len(rows), "of": m, "step": step, "rule": rule, "residual": what + " [px]"}
    return {"residuals": rows, "residuals_listed": listed}


def snooping_json(a) -> dict:
    """``observations.snooping`` (the level of the tests: ``level``, ``tests`` m (the
    normalised-residual components tested, x and y of each image observation with
    redundancy, in the first round), ``alpha_test``, ``critical_w``, ``alpha_block``,
    ``expected_false_alarms`` = m·alpha_test, ``exclude_blunders``, ``flagged`` (kept),
    ``excluded``, ``rounds``; None without snooping) and ``observations.excluded``
    [{image_id, point_id, w (at its exclusion), round, residual_px (observed minus the
    projection with the final adjustment; not in ``residuals``)}]."""
    level = getattr(a, "snooping_level", None)
    excluded = [dict(e) for e in getattr(a, "excluded", ())]
    snoop = None
    if level is not None:
        snoop = {
            "level": level.level,
            "tests": int(level.tests),
            "alpha_test": float(level.alpha_test),
            "critical_w": float(level.critical),
            "alpha_block": level.alpha_block,
            "expected_false_alarms": float(level.expected_false_alarms),
            "exclude_blunders": bool(getattr(a, "exclude_blunders", False)),
            "flagged": len(a.blunders),
            "excluded": len(excluded),
            "rounds": int(getattr(a, "rounds", 1)),
        }
    return {"snooping": snoop, "excluded": excluded}


def _diagnostics(a, extra: dict) -> dict:
    """RESULT.json's diagnostics keys, as they apply to the bundle: the scaled covariance,
    the robust kernel, the snooping threshold and the largest normalised residuals (``extra``:
    ``sigmas``, ``robust``, ``blunder_threshold``, ``observation_ids`` (image_id, point_id) of
    the tested observations in the adjustment's order)."""
    s2 = float(a.s0) ** 2
    out = {
        "covariance": "a priori (stated sigmas), from the bundle's normal equations; the *_scaled_* keys multiply it by s0^2",
        "misalignment_std_scaled_deg": float_list(from_rad(np.sqrt(np.clip(np.diag(a.misalignment_cov), 0, None) * s2), "deg")),
        "misalignment_cov_scaled_deg2": float_matrix(rad2_to_deg2(np.asarray(a.misalignment_cov) * s2)),
        "sigmas": extra.get("sigmas"),
        "robust": extra.get("robust"),
        "blunder_threshold": extra.get("blunder_threshold"),
        "excluded": sorted({str(e["image_id"]) for e in getattr(a, "excluded", ())}),  # photos with an excluded observation
        "rounds": int(getattr(a, "rounds", 1)),
        "iterations_total": int(getattr(a, "iterations_total", None) or a.iterations),
        "optimizer": {
            "name": "integrated bundle (Schur-complement Levenberg-Marquardt)",
            "message": a.termination,
            "initial_error": float(a.cost_history[0]) if a.cost_history else None,
            "final_error": float(a.cost_history[-1]) if a.cost_history else None,
            **(a.solver or {}),
        },
        "snooping": None,
        "normalised_residuals": [],
    }
    w, r, ids = a.normalised_residuals, a.redundancy_numbers, extra.get("observation_ids")
    if w is not None:
        worst = np.max(np.abs(w), axis=1)
        out["snooping"] = {
            "tests": int(len(w)),
            "critical": extra.get("blunder_threshold"),
            "flagged": len(a.blunders),
            "max_abs_w": float(worst.max()) if len(worst) else None,
        }
        if ids is not None and len(ids) == len(w):
            top = np.argsort(-worst)[:MAX_RESIDUALS_LISTED]
            out["normalised_residuals"] = [
                {"image_id": ids[k][0], "point_id": ids[k][1], "w": float_list(w[k]), "redundancy": None if r is None else float_list(r[k])} for k in top
            ]
    return out


def bundle_summary(report: dict) -> str:
    """A few lines of BUNDLE.json for the terminal."""
    e, s = report["misalignment_deg"], report["misalignment_std_deg"]
    lv, ls = report["lever_arm_m"], report["lever_arm_std_m"]
    o = report["observations"]
    lines = [
        f"{report['n_photos']} photos, {o['n']} observations, {o['tie_points']} tie points "
        f"({len(o['dropped_single_ray'])} seen once, dropped), {report['settings'].get('system', '').upper()}",
        "misalignment [deg]  " + "  ".join(f"e_{c} = {v:+.4f} +- {sd:.4f}" for c, v, sd in zip("xyz", e, s)),
        "lever arm [m]       " + "  ".join(f"l_{c} = {v:+.4f} +- {sd:.4f}" for c, v, sd in zip("xyz", lv, ls)),
        f"s0 = {report['s0']:.3g}, reprojection rms {report['reprojection_rms_px']:.3g} px, {report['iterations']} iterations, converged {report['converged']}",
    ]
    if report.get("camera", {}).get("estimated"):
        lines.append(_camera_line(report["camera"]))
    if o.get("snooping"):
        lines.append(_snooping_line(o))
    elif o["blunders"]:
        lines.append(f"blunders: {len(o['blunders'])} observations (photos {', '.join(report['blunders'][:8])})")
    if "check_points" in report:
        lines.append(_check_line(report["check_points"]))
    return "\n".join(lines)


def _snooping_line(o: dict) -> str:
    """The level the image observations were tested at and what it flagged, excluded and kept."""
    sn = o["snooping"]
    text = f"data snooping: {sn['level']} level, critical |w| {sn['critical_w']:.3g} on {sn['tests']} tests"
    if sn["exclude_blunders"]:
        text += f"; {sn['excluded']} observation(s) excluded in {sn['rounds']} round(s)"
    text += f"; {sn['flagged']} flagged" + (" and kept" if sn["flagged"] else "")
    if o["blunders"]:
        text += f" (photos {', '.join(sorted({b['image_id'] for b in o['blunders']})[:8])})"
    return text


def _check_line(cp: dict) -> str:
    r = cp["rmse_m"]
    text = f"check points: n = {cp['n']}, RMSE x/y/z = {r[0]:.3f}/{r[1]:.3f}/{r[2]:.3f} m, horizontal {cp['rmse_horizontal_m']:.3f} m"
    if cp.get("predicted_rmse_m"):
        p = cp["predicted_rmse_m"]
        text += f" (predicted {p[0]:.3f}/{p[1]:.3f}/{p[2]:.3f} m)"
    return text


def georef_json(
    calibration: dict, intersection: dict, check_points, predicted, settings: dict, warnings, observations: dict | None = None, rms_px=None
) -> dict:
    """GEOREF.json: ``calibration`` (what was applied), ``intersection`` (counts),
    ``check_points`` {n, rmse_m, rmse_horizontal_m, mean_m, max_abs_m, predicted_rmse_m,
    predicted_rmse_horizontal_m, predicted_band_99_m, predicted_components_m, points
    [{id, error_m, rays, position_m}], position_frame} or None, ``settings``, ``warnings``;
    ``observations`` {n, residuals, residuals_listed} (:func:`residuals_json` of the
    intersection) and ``reprojection_rms_px`` (``rms_px``, over all of them) when given."""
    out = {
        "method": "direct georeferencing",
        "calibration": calibration,
        "intersection": intersection,
        "check_points": None,
        "axes": OBJECT_AXES.partition(": ")[2],
        "residual_convention": RESIDUAL_CONVENTION,
        "settings": settings,
        "warnings": list(warnings),
    }
    if observations is not None:
        out["observations"] = observations
        out["reprojection_rms_px"] = None if rms_px is None else float(rms_px)
    if check_points is not None:
        cp = dict(check_points.as_dict(), position_frame=OBJECT_AXES)
        cp.pop("warning", None)
        cp["predicted_rmse_m"] = None
        if predicted is not None:
            lo, hi = predicted.band(0.99)
            h_lo, h_hi = predicted.band_horizontal(0.99)
            cp.update(
                {
                    "predicted_rmse_m": float_list(predicted.rmse_m),
                    "predicted_rmse_horizontal_m": float(predicted.rmse_horizontal_m),
                    "predicted_band_99_m": {"low": float_list(lo), "high": float_list(hi), "horizontal": [float(h_lo), float(h_hi)]},
                    "predicted_components_m": {k: float_list(v) for k, v in predicted.components.items()},
                    "effective_n": float_list(predicted.effective_n),
                }
            )
        out["check_points"] = cp
    return jsonable(out)


#: GEOREF.json's calibration.lever_arm_source in the terminal summary
_LEVER_ARM_SOURCES = {"calibration": "the calibration's", "setting": "as given (lever_arm)", "none": "none in the calibration"}


def georef_summary(report: dict) -> str:
    """A few lines of GEOREF.json for the terminal."""
    i = report["intersection"]
    lines = [f"{i['n_photos']} photos, {i['n_observations']} observations; {i['points']} points intersected ({i['dropped']} with fewer than 2 usable rays)"]
    cal = report["calibration"]
    if "lever_arm_source" in cal:
        how = "taken as exact" if cal["lever_arm_taken_as_exact"] else "sigma " + "/".join(f"{v:.4g}" for v in cal["lever_arm_std_m"]) + " m"
        lever = "/".join(f"{v:+.4f}" for v in cal["lever_arm_m"])
        lines.append(f"lever arm x/y/z = {lever} m, {_LEVER_ARM_SOURCES.get(cal['lever_arm_source'], cal['lever_arm_source'])} ({how})")
    if report["check_points"] is not None:
        lines.append(_check_line(report["check_points"]))
    return "\n".join(lines)
