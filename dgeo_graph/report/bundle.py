"""The report of an integrated bundle (BUNDLE.json) and of direct georeferencing (GEOREF.json).

BUNDLE.json holds every key of RESULT.json (:mod:`dgeo_graph.io.bundle_results`), so its
estimate, global test and per-photo residuals are read as a calibration's; this module adds
the bundle's own section: the lever arm with its σ, the joint correlation of (e, l), the
image observations (reprojection RMS, tie points, blunders) and, in both files, the check
points as the ASPRS Positional Accuracy Standards (Edition 2, 2023) report them (RMSE_x,
RMSE_y, RMSE_H, RMSE_V) beside the error budget's prediction. The photo centres of the plan
view are BUNDLE.json's adjusted projection centres.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from dgeo_graph.report.calibration import angle_names_of, calibration_report
from dgeo_graph.report.data import Report, _floats, _number, missing_provenance, provenance_of, text_of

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
    residual_vectors: np.ndarray | None = None  # (m, 4): x, y, dx, dy [px]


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
    errors = np.array([_floats(p.get("error_m"), 3) or (np.nan,) * 3 for p in points], dtype=float).reshape(-1, 3)
    positions = [_floats(p.get("position_m")) for p in points]
    band = cp.get("predicted_band_99_m") if isinstance(cp.get("predicted_band_99_m"), dict) else {}
    components = cp.get("predicted_components_m") if isinstance(cp.get("predicted_components_m"), dict) else {}
    return CheckPoints(
        n=cp["n"],
        rmse_m=_floats(cp.get("rmse_m"), 3) or (np.nan,) * 3,
        rmse_horizontal_m=_number(cp.get("rmse_horizontal_m")),
        mean_m=_floats(cp.get("mean_m"), 3),
        max_abs_m=_floats(cp.get("max_abs_m"), 3),
        predicted_rmse_m=_floats(cp.get("predicted_rmse_m"), 3),
        predicted_rmse_horizontal_m=_number(cp.get("predicted_rmse_horizontal_m")),
        band_low_m=_floats(band.get("low"), 3),
        band_high_m=_floats(band.get("high"), 3),
        band_horizontal_m=_floats(band.get("horizontal"), 2),
        components=tuple((str(k), _floats(v, 3)) for k, v in components.items() if _floats(v, 3)),
        ids=tuple(str(p.get("id")) for p in points),
        errors=errors,
        position=np.array([v[:2] for v in positions], dtype=float) if points and all(v is not None and len(v) >= 2 for v in positions) else None,
    )


def _check_point_missing(cp: CheckPoints | None) -> list:
    if cp is None or cp.position is not None or not len(cp.ids):
        return []
    return ["check-point positions: check_points.points[].position_m [x, y, z, m] for the error vectors on a plan view"]


def _bundle_section(payload: dict) -> BundleSection:
    obs = payload.get("observations") if isinstance(payload.get("observations"), dict) else {}
    cal = payload.get("calibration_covariance") if isinstance(payload.get("calibration_covariance"), dict) else {}
    settings = payload.get("settings") if isinstance(payload.get("settings"), dict) else {}
    blunders = tuple((str(b.get("image_id")), str(b.get("point_id")), _number(b.get("w"))) for b in obs.get("blunders") or () if isinstance(b, dict))
    rows = [("image observations", text_of(obs.get("n"))), ("tie points", text_of(obs.get("tie_points")))]
    if obs.get("dropped_single_ray") is not None:
        rows.append(("tie points seen once (dropped)", str(len(obs["dropped_single_ray"]))))
    rows.append(("blunder observations", str(len(blunders))))
    if payload.get("termination"):
        rows.append(("termination", str(payload["termination"])))
    vectors = [[_number(r.get(k)) for k in ("x_px", "y_px", "dx_px", "dy_px")] for r in obs.get("residuals") or () if isinstance(r, dict)]
    vectors = np.array([v for v in vectors if None not in v], dtype=float).reshape(-1, 4)
    return BundleSection(
        kind="bundle",
        lever_arm_m=_floats(payload.get("lever_arm_m"), 3),
        lever_arm_std_m=_floats(payload.get("lever_arm_std_m"), 3),
        calibration_order=tuple(str(o) for o in cal.get("order") or ()),
        calibration_corr=_corr(cal.get("matrix")),
        reprojection_rms_px=_number(payload.get("reprojection_rms_px")),
        image_sigma_px=_number(settings.get("image_sigma_px")),
        observations=tuple(rows),
        observation_blunders=blunders,
        check_points=check_points_of(payload.get("check_points")),
        camera=settings.get("camera") if isinstance(settings.get("camera"), dict) else None,
        residual_vectors=vectors if len(vectors) else None,
    )


def _photo_positions(payload: dict) -> dict:
    """BUNDLE.json's adjusted projection centres as the plan view's photo positions
    (axes named by the CRS's position columns)."""
    eo = payload.get("eo") if isinstance(payload.get("eo"), dict) else {}
    columns = eo.get("position_columns") or ["x", "y"]
    photos = [dict(p, position=p.get("projection_centre")) if "position" not in p else p for p in payload.get("photos") or () if isinstance(p, dict)]
    return dict(payload, photos=photos), (str(columns[0]), str(columns[1]))


def bundle_report(payload: dict, source: str, kind: str) -> Report:
    """The :class:`Report` of a BUNDLE.json (``kind`` bundle) or GEOREF.json (georef) dict."""
    if kind == "georef":
        return georef_report(payload, source)
    with_positions, axes = _photo_positions(payload)
    base = calibration_report(with_positions, source)
    residuals = base.residuals
    if residuals is not None and residuals.position is not None:
        residuals = replace(residuals, position_axes=axes)
    section = _bundle_section(payload)
    missing = [m for m in base.missing if not m.startswith("photo positions")]
    if section.residual_vectors is None:
        missing.append(
            "reprojection residuals: observations.residuals [{image_id, point_id, x_px, y_px, dx_px, dy_px}] for the residual vectors on the image format"
        )
    missing += _check_point_missing(section.check_points)
    n = base.estimates[0].n_photos
    title = f"Integrated bundle: {n} photos, misalignment and lever arm"
    return replace(base, kind="bundle", title=title, bundle=section, residuals=residuals, missing=tuple(missing))


def georef_report(payload: dict, source: str) -> Report:
    """The :class:`Report` of a GEOREF.json dict: the calibration applied, the intersection
    and the check points against the error budget."""
    cal = payload.get("calibration") if isinstance(payload.get("calibration"), dict) else {}
    applied = [
        ("calibration file", text_of(cal.get("file"))),
        ("misalignment [deg]", text_of(cal.get("misalignment_deg"))),
        ("misalignment model", text_of(cal.get("misalignment_model"))),
        ("lever arm [m]", text_of(cal.get("lever_arm_m"))),
        ("its covariance in the error budget", text_of(cal.get("covariance_used"))),
    ]
    inter = payload.get("intersection") if isinstance(payload.get("intersection"), dict) else {}
    counts = [
        ("photos", text_of(inter.get("n_photos"))),
        ("image observations", text_of(inter.get("n_observations"))),
        ("points intersected", text_of(inter.get("points"))),
        ("points with fewer than 2 usable rays", text_of(inter.get("dropped"))),
    ]
    section = BundleSection(
        kind="georef",
        calibration_applied=tuple(applied),
        intersection=tuple(counts),
        check_points=check_points_of(payload.get("check_points")),
        camera=(payload.get("settings") or {}).get("camera") if isinstance(payload.get("settings"), dict) else None,
    )
    provenance = provenance_of(payload)
    missing = missing_provenance(payload, provenance) + _check_point_missing(section.check_points)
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


def markdown_lines(section: BundleSection) -> list:
    """The bundle or georeferencing section as Markdown."""
    from dgeo_graph.report.html import num
    from dgeo_graph.report.markdown import escape, table

    lines = []
    if section.lever_arm_m:
        std = section.lever_arm_std_m or (None,) * 3
        lines += ["## Lever arm", ""] + table(
            ["component", "l [m]", "σ [m]"], [[f"l_{a}", num(v, "{:+.4f}"), num(s, "{:.4f}")] for a, v, s in zip("xyz", section.lever_arm_m, std)]
        )
    if section.observations:
        lines += [
            "## Image observations",
            "",
            f"- reprojection RMS: {num(section.reprojection_rms_px, '{:.3f}')} px (image σ {num(section.image_sigma_px, '{:.3g}')} px)",
        ]
        lines += [f"- {escape(k)}: {escape(v)}" for k, v in section.observations] + [""]
    for title, rows in (("Calibration applied", section.calibration_applied), ("Intersection", section.intersection)):
        if rows:
            lines += [f"## {title}", ""] + [f"- {escape(k)}: {escape(v)}" for k, v in rows] + [""]
    cp = section.check_points
    if cp is not None:
        body = [
            [label, num(t, "{:.3f}"), num(p, "{:.3f}"), "–" if b is None else f"{num(b[0], '{:.3f}')} – {num(b[1], '{:.3f}')}"]
            for label, t, p, b in asprs_rows(cp)
        ]
        lines += [
            "## Check points (ASPRS Edition 2)",
            "",
            f"{cp.n} check points" + (f" (the standard asks for at least {ASPRS_MIN_CHECK_POINTS})" if cp.n < ASPRS_MIN_CHECK_POINTS else "") + ":",
            "",
        ]
        lines += table(["statistic", "tested [m]", "predicted [m]", "99 % band [m]"], body)
    return lines
