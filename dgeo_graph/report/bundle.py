"""The report of an integrated bundle (BUNDLE.json) and of direct georeferencing (GEOREF.json).

BUNDLE.json holds every key of RESULT.json (:mod:`dgeo_graph.io.bundle_results`), so its
estimate, global test and per-photo residuals are read as a calibration's; this module adds
the bundle's own section: the lever arm with its σ, the joint correlation of (e, l), the
image observations (reprojection RMS, tie points, blunders) and, in both files, the check
points as the ASPRS Positional Accuracy Standards (Edition 2, 2023) report them (RMSE_x,
RMSE_y, RMSE_H, RMSE_V) beside the error budget's prediction, and the image residuals
(``observations.residuals``: the bundle's, or in GEOREF.json the intersection's with the
direct EO). GEOREF.json's calibration applied is shown with its σ and correlations where the
file has its covariance. The photo centres of the plan view are BUNDLE.json's adjusted
projection centres.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from dgeo_graph.report.bundle_gnss import applied_gnss_rows, gnss_markdown_lines, gnss_of
from dgeo_graph.report.bundle_rig import cameras_of, control_points_of, rig_markdown_lines
from dgeo_graph.report.calibration import angle_names_of, calibration_report
from dgeo_graph.report.data import COMPONENTS, Report, float_or_none, floats_of, missing_provenance, provenance_of
from dgeo_graph.report.text import escape, num, table, text_of

#: fewer check points than this draw the ASPRS warning (estimate.accuracy.ASPRS_MIN_CHECK_POINTS)
ASPRS_MIN_CHECK_POINTS = 30


@dataclass(frozen=True)
class CheckPoints:
    """Check-point statistics [m] in x, y, z of the object frame; ``errors`` (n, 3) and
    ``position`` (n, 2, or None where the file has no positions) per point."""

    n: int
    rmse_m: tuple
    rmse_horizontal_m: float | None
    mean_m: tuple | None
    max_abs_m: tuple | None
    predicted_rmse_m: tuple | None
    predicted_rmse_horizontal_m: float | None
    band_low_m: tuple | None
    band_high_m: tuple | None
    band_horizontal_m: tuple | None
    components: tuple  # (source, (x, y, z) [m]) of the error budget
    ids: tuple
    errors: np.ndarray
    position: np.ndarray | None
    position_frame: str | None = None


@dataclass(frozen=True)
class ImageResiduals:
    """Image residuals as the file lists them [px]: the observed pixel ``xy`` (m, 2), the
    residual ``d`` (m, 2), the normalised residual ``w`` (m, 2; None where the file has
    none); ``n`` observations in all, ``rule`` how the listed ones were chosen and
    ``definition`` what a residual is, as the file says."""

    xy: np.ndarray
    d: np.ndarray
    w: np.ndarray | None
    n: int
    rule: str
    definition: str

    @property
    def rms_px(self) -> float:
        """RMS of the listed residuals' components (the file's RMS when all are listed)."""
        return float(np.sqrt(np.mean(self.d**2)))


def image_residuals_of(obs) -> ImageResiduals | None:
    """The ``observations.residuals`` rows of a BUNDLE.json or GEOREF.json (None without any)."""
    if not isinstance(obs, dict):
        return None
    rows = [r for r in obs.get("residuals") or () if isinstance(r, dict)]
    values = np.array([[float_or_none(r.get(k)) for k in ("x_px", "y_px", "dx_px", "dy_px")] for r in rows], dtype=float).reshape(-1, 4)
    good = np.isfinite(values).all(axis=1)
    if not good.any():
        return None
    w = np.array([[float_or_none(r.get("wx")), float_or_none(r.get("wy"))] for r in rows], dtype=float).reshape(-1, 2)[good]
    listed = obs.get("residuals_listed") if isinstance(obs.get("residuals_listed"), dict) else {}
    n = listed.get("of") if isinstance(listed.get("of"), int) else int(good.sum())
    return ImageResiduals(
        xy=values[good, :2],
        d=values[good, 2:],
        w=w if np.isfinite(w).all() else None,
        n=n,
        rule=str(listed.get("rule") or "as listed in the file"),
        definition=str(listed.get("residual") or "observed minus projected [px]"),
    )


@dataclass(frozen=True)
class BundleSection:
    """What a bundle or georeferencing file adds to the page (absent parts None)."""

    kind: str
    lever_arm_m: tuple | None = None
    lever_arm_std_m: tuple | None = None
    calibration_order: tuple = ()
    calibration_corr: tuple | None = None  # 6 x 6 of (e, l)
    reprojection_rms_px: float | None = None
    image_sigma_px: float | None = None
    observations: tuple = ()  # (label, value) pairs
    observation_blunders: tuple = ()  # (image_id, point_id, w)
    calibration_applied: tuple = ()  # (label, value) pairs of GEOREF.json's calibration
    intersection: tuple = ()  # (label, value) pairs
    check_points: CheckPoints | None = None
    camera: dict | None = None
    image_residuals: ImageResiduals | None = None
    applied_misalignment_deg: tuple | None = None  # GEOREF.json: the calibration applied, with σ
    applied_misalignment_std_deg: tuple | None = None
    camera_estimated: tuple = ()  # (key, adjusted, σ, start) of BUNDLE.json's self-calibrated intrinsics
    cameras: tuple = ()  # a rig's cameras: (id, model, photos, rows) (report.bundle_rig)
    control_points: tuple = ()  # (id, residual, σ, rays, fixed) of the control points
    gnss: object | None = None  # the GNSS shifts per strip and the time offset (report.bundle_gnss)


def _corr(matrix) -> tuple | None:
    a = np.asarray(matrix, dtype=float) if isinstance(matrix, list) else None
    if a is None or a.ndim != 2 or a.shape[0] != a.shape[1]:
        return None
    s = np.sqrt(np.clip(np.diag(a), 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.where(np.outer(s, s) > 0, a / np.outer(s, s), np.nan)
    return tuple(tuple(float(v) for v in row) for row in c)


def check_points_of(cp) -> CheckPoints | None:
    """A GEOREF.json / BUNDLE.json ``check_points`` object (None when absent)."""
    if not isinstance(cp, dict) or not isinstance(cp.get("n"), int):
        return None
    points = [p for p in cp.get("points") or () if isinstance(p, dict)]
    errors = np.array([floats_of(p.get("error_m"), 3) or (np.nan,) * 3 for p in points], dtype=float).reshape(-1, 3)
    positions = [floats_of(p.get("position_m")) for p in points]
    band = cp.get("predicted_band_99_m") if isinstance(cp.get("predicted_band_99_m"), dict) else {}
    components = cp.get("predicted_components_m") if isinstance(cp.get("predicted_components_m"), dict) else {}
    return CheckPoints(
        n=cp["n"],
        rmse_m=floats_of(cp.get("rmse_m"), 3) or (np.nan,) * 3,
        rmse_horizontal_m=float_or_none(cp.get("rmse_horizontal_m")),
        mean_m=floats_of(cp.get("mean_m"), 3),
        max_abs_m=floats_of(cp.get("max_abs_m"), 3),
        predicted_rmse_m=floats_of(cp.get("predicted_rmse_m"), 3),
        predicted_rmse_horizontal_m=float_or_none(cp.get("predicted_rmse_horizontal_m")),
        band_low_m=floats_of(band.get("low"), 3),
        band_high_m=floats_of(band.get("high"), 3),
        band_horizontal_m=floats_of(band.get("horizontal"), 2),
        components=tuple((str(k), floats_of(v, 3)) for k, v in components.items() if floats_of(v, 3)),
        ids=tuple(str(p.get("id")) for p in points),
        errors=errors,
        position=np.array([v[:2] for v in positions], dtype=float) if points and all(v is not None and len(v) >= 2 for v in positions) else None,
        position_frame=str(cp["position_frame"]) if isinstance(cp.get("position_frame"), str) else None,
    )


def _check_point_missing(cp: CheckPoints | None) -> list:
    if cp is None or cp.position is not None or not len(cp.ids):
        return []
    return ["check-point positions: check_points.points[].position_m [x, y, z, m] for the error vectors on a plan view"]


def _bundle_section(payload: dict) -> BundleSection:
    obs = payload.get("observations") if isinstance(payload.get("observations"), dict) else {}
    cal = payload.get("calibration_covariance") if isinstance(payload.get("calibration_covariance"), dict) else {}
    settings = payload.get("settings") if isinstance(payload.get("settings"), dict) else {}
    blunders = tuple((str(b.get("image_id")), str(b.get("point_id")), float_or_none(b.get("w"))) for b in obs.get("blunders") or () if isinstance(b, dict))
    rows = [("image observations", text_of(obs.get("n"))), ("tie points", text_of(obs.get("tie_points")))]
    if obs.get("dropped_single_ray") is not None:
        rows.append(("tie points seen once (dropped)", str(len(obs["dropped_single_ray"]))))
    rows.append(("blunder observations", str(len(blunders))))
    if isinstance(obs.get("snooping"), dict):
        sn = obs["snooping"]
        critical = float_or_none(sn.get("critical_w"))
        rows.append(
            ("data snooping", f"{sn.get('level')} level, critical |w| {'-' if critical is None else f'{critical:.3g}'} on {text_of(sn.get('tests'))} tests")
        )
        rows.append(("excluded observations", str(len(obs.get("excluded") or ()))))
    if payload.get("termination"):
        rows.append(("termination", str(payload["termination"])))
    camera, estimated = _self_calibration(payload.get("camera"))
    if estimated and isinstance(camera.get("correlation"), dict):
        cal = camera["correlation"]  # the correlations of e, l and the estimated intrinsics
    return BundleSection(
        kind="bundle",
        lever_arm_m=floats_of(payload.get("lever_arm_m"), 3),
        lever_arm_std_m=floats_of(payload.get("lever_arm_std_m"), 3),
        calibration_order=tuple(str(o) for o in cal.get("order") or ()),
        calibration_corr=_corr(cal.get("matrix")),
        camera_estimated=estimated,
        reprojection_rms_px=float_or_none(payload.get("reprojection_rms_px")),
        image_sigma_px=float_or_none(settings.get("image_sigma_px")),
        observations=tuple(rows),
        observation_blunders=blunders,
        check_points=check_points_of(payload.get("check_points")),
        camera=settings.get("camera") if isinstance(settings.get("camera"), dict) else None,
        image_residuals=image_residuals_of(obs),
        cameras=cameras_of(payload),
        control_points=control_points_of(payload),
        gnss=gnss_of(payload),
    )


def _self_calibration(camera) -> tuple:
    """(BUNDLE.json's ``camera`` dict, ((key, adjusted, σ, start), ...) of its estimated intrinsics)."""
    if not isinstance(camera, dict) or not isinstance(camera.get("estimated"), list):
        return {}, ()
    std = camera.get("std") if isinstance(camera.get("std"), dict) else {}
    start = camera.get("start") if isinstance(camera.get("start"), dict) else {}
    rows = tuple((str(k), float_or_none(camera.get(k)), float_or_none(std.get(k)), float_or_none(start.get(k))) for k in camera["estimated"])
    return camera, rows


def _photo_positions(payload: dict) -> dict:
    """BUNDLE.json's adjusted projection centres as the plan view's photo positions
    (axes named by the CRS's position columns)."""
    eo = payload.get("eo") if isinstance(payload.get("eo"), dict) else {}
    columns = eo.get("position_columns") or ["x", "y"]
    photos = [dict(p, position=p.get("projection_centre")) if "position" not in p else p for p in payload.get("photos") or () if isinstance(p, dict)]
    return dict(payload, photos=photos), (str(columns[0]), str(columns[1]))


def block_rows(payload: dict) -> list:
    """Provenance rows of a block of images: the camera, its mounting, the image and GNSS
    sigmas and what was estimated (as the file states them)."""
    settings = payload.get("settings") if isinstance(payload.get("settings"), dict) else {}
    sigmas = payload.get("sigmas") if isinstance(payload.get("sigmas"), dict) else {}
    rows = []
    cam = settings.get("camera")
    if isinstance(cam, dict):
        text = f"{cam.get('model', '?')}, {text_of(cam.get('width'))} × {text_of(cam.get('height'))} px, focal {text_of(cam.get('focal'))} px, "
        text += f"principal point {text_of(cam.get('cx'))}, {text_of(cam.get('cy'))} px"
        distortion = [(k, cam.get(k)) for k in ("k1", "k2", "p1", "p2") if float_or_none(cam.get(k))]
        rows.append(("camera", text + "".join(f", {k} {text_of(v)}" for k, v in distortion)))
    if settings.get("mounting_deg") is not None:
        rows.append(("camera mounting [deg]", text_of(settings["mounting_deg"])))
    image_sigma = sigmas.get("image_sigma_px", settings.get("image_sigma_px"))
    if image_sigma is not None:
        source = sigmas.get("image_sigma_source")
        rows.append(("image sigma [px]", text_of(image_sigma) + (f" ({source})" if source else "")))
    if sigmas.get("position_sigma_m") is not None:
        rows.append(("GNSS position sigma [m]", text_of(sigmas["position_sigma_m"])))
    if payload.get("method") == "bundle" and settings.get("estimate") is not None:
        rows.append(("estimated", text_of(settings["estimate"]) or "nothing (calibration held fixed)"))
    return rows + height_rows(settings.get("heights"))


def height_rows(heights) -> list:
    """Provenance rows of ``settings.heights``: the height system of the positions and of
    each points file, the geoid applied (a grid file or an undulation), a datum
    transformation and what the adjustment ran in (as the file states them)."""
    if not isinstance(heights, dict):
        return []

    def system(entry) -> str:
        text = f"{text_of(entry.get('crs'))}, {text_of(entry.get('height_system'))}"
        geoid, shown = entry.get("geoid"), None
        if isinstance(geoid, dict) and isinstance(geoid.get("grids"), list):
            shown = ", ".join(f"grid {text_of(g.get('grid'))} ({text_of(g.get('file'))})" for g in geoid["grids"] if isinstance(g, dict))
        elif isinstance(geoid, dict) and geoid.get("undulation_m") is not None:
            span = geoid["undulation_m"]
            span = " to ".join(text_of(v) for v in span) if isinstance(span, list) else text_of(span)
            shown = f"undulation N {span} m ({text_of(geoid.get('source'))})"
        return text + (f"; geoid: {shown}" if shown else "")

    rows = []
    if isinstance(heights.get("positions"), dict):
        rows.append(("heights of the positions", system(heights["positions"])))
    for entry in heights.get("points") or ():
        if isinstance(entry, dict):
            more = f"; datum transformation: {text_of(entry['datum_transformation'])}" if entry.get("datum_transformation") else ""
            rows.append((f"heights of the points ({text_of(entry.get('points'))})", system(entry) + more))
    if heights.get("adjustment"):
        rows.append(("heights in the adjustment", text_of(heights["adjustment"])))
    return rows


def _residuals_missing(section: BundleSection) -> list:
    if section.image_residuals is not None:
        return []
    return ["image residuals: observations.residuals [{image_id, point_id, x_px, y_px, dx_px, dy_px}] for the residual vectors on the image format"]


def bundle_report(payload: dict, source: str, kind: str) -> Report:
    """The :class:`Report` of a BUNDLE.json (``kind`` bundle) or GEOREF.json (georef) dict."""
    if kind == "georef":
        return georef_report(payload, source)
    with_positions, axes = _photo_positions(payload)
    base = calibration_report(with_positions, source)
    residuals = base.residuals
    if residuals is not None and residuals.position is not None:
        residuals = replace(residuals, position_axes=axes)
    if residuals is not None and residuals.w_photo is not None and not np.isfinite(residuals.w_photo).any():
        residuals = replace(residuals, w_photo=None, w_ins=None)  # BUNDLE.json's w are per image observation, not per photo angle
    section = _bundle_section(payload)
    missing = [m for m in base.missing if not m.startswith("photo positions")]
    missing += _residuals_missing(section) + _check_point_missing(section.check_points)
    provenance = replace(base.provenance, settings=base.provenance.settings + tuple(block_rows(payload)))
    n = base.estimates[0].n_photos
    title = f"Integrated bundle: {n} photos, misalignment and lever arm"
    return replace(base, kind="bundle", title=title, bundle=section, residuals=residuals, provenance=provenance, missing=tuple(missing))


def _applied_calibration(cal: dict) -> dict:
    """GEOREF.json's calibration applied as BundleSection fields (σ and correlations where
    the file has the covariance)."""
    cov = cal.get("covariance") if isinstance(cal.get("covariance"), dict) else {}
    return dict(
        applied_misalignment_deg=floats_of(cal.get("misalignment_deg"), 3),
        applied_misalignment_std_deg=floats_of(cal.get("misalignment_std_deg"), 3),
        lever_arm_m=floats_of(cal.get("lever_arm_m"), 3),
        lever_arm_std_m=floats_of(cal.get("lever_arm_std_m"), 3),
        calibration_order=tuple(str(o) for o in cov.get("order") or ()),
        calibration_corr=_corr(cov.get("matrix")),
    )


def georef_report(payload: dict, source: str) -> Report:
    """The :class:`Report` of a GEOREF.json dict: the calibration applied, the intersection,
    its image residuals and the check points against the error budget."""
    cal = payload.get("calibration") if isinstance(payload.get("calibration"), dict) else {}
    applied = [
        ("calibration file", text_of(cal.get("file"))),
        ("misalignment model", text_of(cal.get("misalignment_model"))),
        ("its covariance in the error budget", text_of(cal.get("covariance_used"))),
        ("lever arm from", text_of(cal.get("lever_arm_source"))),
        ("lever arm taken as exact (sigma 0)", text_of(cal.get("lever_arm_taken_as_exact"))),
    ]
    applied += applied_gnss_rows(cal)
    inter = payload.get("intersection") if isinstance(payload.get("intersection"), dict) else {}
    counts = [
        ("photos", text_of(inter.get("n_photos"))),
        ("image observations", text_of(inter.get("n_observations"))),
        ("points intersected", text_of(inter.get("points"))),
        ("points with fewer than 2 usable rays", text_of(inter.get("dropped"))),
    ]
    settings = payload.get("settings") if isinstance(payload.get("settings"), dict) else {}
    section = BundleSection(
        kind="georef",
        calibration_applied=tuple(applied),
        intersection=tuple(counts),
        check_points=check_points_of(payload.get("check_points")),
        camera=settings.get("camera") if isinstance(settings.get("camera"), dict) else None,
        image_residuals=image_residuals_of(payload.get("observations")),
        reprojection_rms_px=float_or_none(payload.get("reprojection_rms_px")),
        image_sigma_px=float_or_none(settings.get("image_sigma_px")),
        **_applied_calibration(cal),
    )
    provenance = provenance_of(payload, block_rows(payload))
    missing = missing_provenance(payload, provenance) + _residuals_missing(section) + _check_point_missing(section.check_points)
    notes = [f"warning: {w}" for w in payload.get("warnings") or () if isinstance(w, str)]
    if section.check_points is None:
        notes.append("no check points: accuracy is not tested (give points with role check)")
    return Report(
        kind="georef",
        title=f"Direct georeferencing: {inter.get('n_photos', '?')} photos, {inter.get('points', '?')} points",
        source=source,
        provenance=provenance,
        bundle=section,
        notes=tuple(notes),
        missing=tuple(missing),
        angle_names=angle_names_of(payload),
    )


def asprs_rows(cp: CheckPoints) -> list:
    """(label, tested, predicted, 99 % band) rows of the ASPRS-style accuracy table [m]."""

    def band(k):
        if cp.band_low_m is None or cp.band_high_m is None:
            return None
        return (cp.band_low_m[k], cp.band_high_m[k])

    predicted = cp.predicted_rmse_m or (None,) * 3
    return [
        ("RMSE_x", cp.rmse_m[0], predicted[0], band(0)),
        ("RMSE_y", cp.rmse_m[1], predicted[1], band(1)),
        ("RMSE_H (horizontal)", cp.rmse_horizontal_m, cp.predicted_rmse_horizontal_m, cp.band_horizontal_m),
        ("RMSE_V (vertical)", cp.rmse_m[2], predicted[2], band(2)),
    ]


def _vector_rows(values, stds, names, fmt, std_fmt) -> list:
    stds = stds or (None,) * 3
    return [[name, num(v, fmt), num(sd, std_fmt)] for name, v, sd in zip(names, values, stds)]


def markdown_lines(section: BundleSection) -> list:
    """The bundle or georeferencing section as Markdown."""
    lines = []
    if section.applied_misalignment_deg:
        lines += ["## Calibration applied", ""]
        lines += table(
            ["component", "e [deg]", "σ [deg]"],
            _vector_rows(section.applied_misalignment_deg, section.applied_misalignment_std_deg, COMPONENTS, "{:+.6f}", "{:.6f}"),
        )
    if section.lever_arm_m:
        lines += [] if section.applied_misalignment_deg else ["## Lever arm", ""]
        lines += table(["component", "l [m]", "σ [m]"], _vector_rows(section.lever_arm_m, section.lever_arm_std_m, ("l_x", "l_y", "l_z"), "{:+.4f}", "{:.4f}"))
    if section.camera_estimated:
        lines += ["## Camera (self-calibrated)", ""]
        lines += table(
            ["intrinsic", "adjusted", "σ", "start"],
            [[escape(k), num(v, "{:.6g}"), num(sd, "{:.2g}"), num(s0, "{:.6g}")] for k, v, sd, s0 in section.camera_estimated],
        )
    if section.calibration_corr:
        names = [o.split(" ")[0] for o in section.calibration_order] or [""] * len(section.calibration_corr)
        lines += [f"Correlation of the calibration ({'e, l and the intrinsics' if section.camera_estimated else 'e, l'}):", ""]
        lines += table(["", *names], [[n, *(num(v, "{:+.3f}") for v in row)] for n, row in zip(names, section.calibration_corr)])
    lines += rig_markdown_lines(section) + gnss_markdown_lines(section)
    if section.calibration_applied:
        lines += [f"- {escape(k)}: {escape(v)}" for k, v in section.calibration_applied] + [""]
    if section.intersection:
        lines += ["## Intersection", ""] + [f"- {escape(k)}: {escape(v)}" for k, v in section.intersection] + [""]
    if section.observations or section.image_residuals is not None:
        lines += ["## Image observations", ""]
        lines.append(f"- reprojection RMS: {num(section.reprojection_rms_px, '{:.3f}')} px (image σ {num(section.image_sigma_px, '{:.3g}')} px)")
        lines += [f"- {escape(k)}: {escape(v)}" for k, v in section.observations]
        res = section.image_residuals
        if res is not None:
            lines.append(f"- residuals listed: {len(res.d)} of {res.n} ({escape(res.rule)}); {escape(res.definition)}")
        lines.append("")
    cp = section.check_points
    if cp is not None:
        body = [
            [label, num(t, "{:.3f}"), num(p, "{:.3f}"), "–" if b is None else f"{num(b[0], '{:.3f}')} – {num(b[1], '{:.3f}')}"]
            for label, t, p, b in asprs_rows(cp)
        ]
        few = cp.n < ASPRS_MIN_CHECK_POINTS
        lines += [
            "## Check points (ASPRS Edition 2)",
            "",
            f"n = {cp.n} check points" + (f" (**the standard asks for at least {ASPRS_MIN_CHECK_POINTS}**)" if few else "") + ":",
            "",
        ]
        lines += table(["statistic", "tested [m]", "predicted [m]", "99 % band [m]"], body)
    return lines
