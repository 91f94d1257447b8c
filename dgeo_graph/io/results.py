"""Result files: RESULT.json, COMPARE.json and DETECT.json from the estimators' typed results.

The estimators return radians (:mod:`dgeo_graph.estimate.result`,
:mod:`dgeo_graph.estimate.compare`, :mod:`dgeo_graph.estimate.detect`); these writers turn
them into the documented JSON, with degrees and gon and the unit in every key. NaN (e.g. no
redundancy) is written as null: the files are always valid JSON.

Residuals have one sign in every file (:data:`RESIDUAL_CONVENTION`, written as the key
``residual_convention``): observed minus adjusted; ``residual_gon`` the paper's Table 5 δ
(photo angle minus the angle from the INS with the adjusted misalignment); the normalised
residuals ``w_photo``, ``w_ins`` (:class:`~dgeo_graph.estimate.statistics.Snooping`'s) of
the same sign. DETECT.json has residual standard deviations and levels only (no sign).
"""

from __future__ import annotations

import math

import numpy as np

from dgeo_graph.estimate.detect import AMBIGUITY_FACTOR, FIT_MULTIPLE, TIE_FACTOR
from dgeo_graph.io.jsontext import dumps_indented, plain_records
from dgeo_graph.io.tables import atomic_writer
from dgeo_graph.units import from_rad

#: the sign of every residual in the result files (key ``residual_convention``; docs/files.md,
#: "Residual signs"): an observation's residual is observed minus adjusted, its normalised
#: residual that over its standard deviation; ``residual_gon`` is the paper's Table 5 δ
RESIDUAL_CONVENTION = (
    "observed minus adjusted (a normalised residual: that over its standard deviation); residual_gon: the photo's (camera's) angle "
    "minus the angle its INS attitude gives with the adjusted misalignment, as the paper's Table 5"
)

#: what the nonlinear RESULT.json says about its covariance
COVARIANCE_NOTE = "a priori (stated sigmas), from GTSAM's marginal of the misalignment variable; the *_scaled_* keys multiply it by s0^2"


def jsonable(value):
    """``value`` with numpy arrays and scalars as lists and Python numbers; NaN/inf -> None."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        rows = plain_records(value)  # a long list of flat records already JSON's: copied, not walked
        return [jsonable(v) for v in value] if rows is None else rows
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.bool_,)):
        return bool(value)
    return value


def json_bytes(payload: dict) -> bytes:
    """The JSON text of ``payload`` as UTF-8 bytes: ids and names as they are (no ``\\u``
    escapes, ``ensure_ascii=False``), whatever the locale's encoding; NaN/inf as null: the
    characters of ``json.dumps(jsonable(payload), indent=2, ensure_ascii=False)``, written
    faster (:mod:`dgeo_graph.io.jsontext`)."""
    return (dumps_indented(payload) + "\n").encode("utf-8")


def write_json_atomic(path, payload: dict) -> None:
    """Write JSON (UTF-8, :func:`json_bytes`) to ``path`` through a temporary file in the
    same folder: never half-written (:func:`dgeo_graph.io.tables.atomic_writer`: folder
    check, no device replaced, umask, cleanup)."""
    data = json_bytes(payload)  # before the temporary file exists: an error leaves nothing
    with atomic_writer(path, "wb") as fh:
        fh.write(data)


def float_list(a) -> list:
    """``a`` flattened to a list of Python floats (a JSON array)."""
    return [float(x) for x in np.asarray(a, dtype=float).ravel()]


def float_matrix(a) -> list:
    """A 2-D ``a`` as a list of rows of Python floats (a JSON array of arrays)."""
    return [float_list(row) for row in np.asarray(a, dtype=float)]


def rad2_to_deg2(cov):
    """A covariance of angles from rad^2 to deg^2."""
    return np.degrees(np.degrees(cov))


# --------------------------------------------------------------------------------------
# RESULT.json
# --------------------------------------------------------------------------------------


def sigmas_json(model) -> dict:
    """The sigmas of a :class:`~dgeo_graph.estimate.stochastic.StochasticModel`: INS in deg,
    photo in gon, with their sources; per-photo sigmas by their range."""

    def uniform(a):
        return bool(np.all(np.abs(a - a[0]) <= 1e-15 * np.abs(a[0]).max())) if len(a) else True

    out = {"ins_sigma_source": model.ins_source, "photo_sigma_source": model.photo_source}
    for name, sd, unit in (("ins_sigma", model.ins_sigma, "deg"), ("photo_sigma", model.photo_sigma, "gon")):
        values = from_rad(sd, unit)
        if uniform(sd):
            out[f"{name}_{unit}"] = values[0].tolist()
        else:  # per photo: the range (the values themselves are the user's input)
            out[f"{name}_{unit}"] = "per photo"
            out[f"{name}_{unit}_min"] = values.min(axis=0).tolist()
            out[f"{name}_{unit}_max"] = values.max(axis=0).tolist()
    if model.photo_correlated:
        out["photo_cov"] = "per photo, with correlations"
        out["photo_corr_max_abs"] = model.photo_corr_max_abs
    return out


def global_test_json(test) -> dict | None:
    """A :class:`~dgeo_graph.estimate.statistics.GlobalTest` (None stays None)."""
    if test is None:
        return None
    return {"s0_squared": test.s0_squared, "alpha": test.alpha, "interval": list(test.interval), "passed": test.passed, "verdict": test.verdict}


def snooping_level_json(level, flagged: int) -> dict | None:
    """The level data snooping tested at (a :class:`~dgeo_graph.estimate.statistics.SnoopingLevel`)
    beside the photos it flagged: ``expected_false_alarms`` = tests * alpha_test."""
    if level is None:
        return None
    return {
        "level": level.level,
        "alpha_block": level.alpha_block,
        "alpha_test": level.alpha_test,
        "tests": level.tests,
        "critical_w": level.critical,
        "expected_false_alarms": level.expected_false_alarms,
        "flagged_photos": int(flagged),
    }


def diagnostics_json(result) -> dict:
    """The nonlinear keys of RESULT.json from ``result.diagnostics``."""
    d = result.diagnostics
    snoop = d.snooping
    out = {
        "chi2": d.chi2,
        "global_test": global_test_json(d.global_test),
        "misalignment_cov_scaled_deg2": rad2_to_deg2(d.misalignment_cov_scaled),
        "misalignment_std_scaled_deg": np.degrees(d.misalignment_std_scaled),
        "covariance": COVARIANCE_NOTE,
        "sigmas": sigmas_json(d.stochastic),
        "robust": None if d.robust is None else {"kernel": d.robust, "threshold": d.robust_threshold, "applied_to": "norm of each prior's whitened 3-vector"},
        "blunder_threshold": d.blunder_threshold,
        "snooping": snooping_level_json(d.snooping_level, len(result.blunders)),
        "normalised_residuals": [
            {"id": pid, "w_photo": wp, "w_ins": wi, "redundancy_photo": rp, "redundancy_ins": ri}
            for pid, wp, wi, rp, ri in zip(result.photo_ids, snoop.w_a, snoop.w_b, snoop.redundancy_a, snoop.redundancy_b)
        ],
        "excluded": list(d.excluded),
        "rounds": d.rounds,
        "iterations_total": d.iterations_total,
        "optimizer": {
            "name": d.optimizer_name,
            "message": d.optimizer_message,
            "initial_error": d.optimizer_initial_error,
            "final_error": d.optimizer_final_error,
        },
    }
    if d.frame_orthonormality_error > 1e-13:
        out["object_from_nav_orthonormalised"] = {
            "max_orthonormality_error": d.frame_orthonormality_error,
            "note": f"the {result.settings.get('frame', 'object')} frame's object_from_nav is not a rotation (first-order C_n0^n'); the nearest rotation was used",
        }
    if d.excluded:
        out["excluded_residual_gon"] = [{"id": pid, "residual_gon": from_rad(r, "gon")} for pid, r in zip(d.excluded, d.excluded_residuals)]
    return out


def calibration_json(result) -> dict:
    """RESULT.json of a :class:`~dgeo_graph.estimate.result.CalibrationResult` (its
    ``quality`` first: :mod:`dgeo_graph.estimate.quality`)."""
    from dgeo_graph.estimate.quality import quality_json

    out = {
        "quality": quality_json(result.quality),
        "method": result.method,
        "misalignment_model": result.misalignment_model,
        "misalignment_deg": float_list(from_rad(result.misalignment, "deg")),
        "misalignment_gon": float_list(from_rad(result.misalignment, "gon")),
        "misalignment_rad": float_list(result.misalignment),
        "misalignment_std_deg": float_list(from_rad(result.misalignment_std, "deg")),
        "misalignment_std_gon": float_list(from_rad(result.misalignment_std, "gon")),
        "misalignment_cov_deg2": float_matrix(rad2_to_deg2(result.misalignment_cov)),
        "misalignment_corr": float_matrix(result.misalignment_corr),
        "s0": float(result.s0),
        "residual_std_gon": float_list(from_rad(result.residual_std, "gon")),
        "residual_convention": RESIDUAL_CONVENTION,
        "n_photos": len(result.photo_ids),
        "photos": [{"id": pid, "residual_gon": float_list(from_rad(r, "gon"))} for pid, r in zip(result.photo_ids, result.residuals)],
        "settings": jsonable(result.settings),
        "warnings": [str(w) for w in result.warnings],
    }
    if result.iterations is not None:
        out["iterations"] = int(result.iterations)
    if result.converged is not None:
        out["converged"] = bool(result.converged)
    if result.method != "linear" or result.blunders:
        out["blunders"] = list(result.blunders)
    if result.redundancy is not None:
        out["redundancy"] = int(result.redundancy)
    if result.diagnostics is not None:
        out.update(diagnostics_json(result))
    return jsonable(out)


# --------------------------------------------------------------------------------------
# COMPARE.json and its table
# --------------------------------------------------------------------------------------

COMPONENTS = ("e_x", "e_y", "e_z")

DIFFERENCE_EXPLAINED = (
    "e_nonlinear - e_linear = model_difference ((|e| - sin|e|) e/|e|, the first-order model's "
    "shortfall on exact data) + a random part with std difference_expected_std "
    "(sqrt of diag(Cov(e_lin) - Cov(e_nl)) under the nonlinear stochastic model; null where that "
    "variance is negative, see difference_expected_std_note)"
)


def _stats(result) -> dict:
    r_gon = from_rad(result.residuals, "gon")
    return {
        "method": result.method,
        "misalignment_model": result.misalignment_model,
        "n_photos": len(result.photo_ids),
        "misalignment_deg": np.degrees(result.misalignment),
        "misalignment_gon": from_rad(result.misalignment, "gon"),
        "misalignment_std_deg": np.degrees(result.misalignment_std),
        "misalignment_std_gon": from_rad(result.misalignment_std, "gon"),
        "misalignment_corr": result.misalignment_corr,
        "s0": result.s0,
        "residual_std_gon": from_rad(result.residual_std, "gon"),
        "photos": [{"id": pid, "residual_gon": float_list(from_rad(r, "gon"))} for pid, r in zip(result.photo_ids, result.residuals)],
        "residual_rms_gon": np.sqrt(np.mean(r_gon**2, axis=0)) if len(r_gon) else [None] * 3,
        "residual_max_abs_gon": np.max(np.abs(r_gon), axis=0) if len(r_gon) else [None] * 3,
    }


def _nonlinear_stats(nl) -> dict:
    d = nl.diagnostics
    return {
        **_stats(nl),
        "iterations": nl.iterations,
        "converged": nl.converged,
        "blunders": list(nl.blunders),
        "excluded": [] if d is None else list(d.excluded),
        "sigmas": None if d is None else sigmas_json(d.stochastic),
        "snooping": None if d is None else snooping_level_json(d.snooping_level, len(nl.blunders)),
        "global_test": None if d is None else global_test_json(d.global_test),
        "normalised_residuals": None
        if d is None or d.snooping is None
        else [{"id": pid, "w_photo": wp, "w_ins": wi} for pid, wp, wi in zip(nl.photo_ids, d.snooping.w_a, d.snooping.w_b)],
    }


def _variance_note(var_diff, var_lin) -> str | None:
    negative = [i for i, v in enumerate(var_diff) if v < 0]
    if not negative:
        return None
    parts = ", ".join(f"{COMPONENTS[i]} ({rad2_to_deg2(var_diff[i]):.2g} deg^2, {-var_diff[i] / var_lin[i]:.1g} of Var(e_lin))" for i in negative)
    return (
        f"Var(e_lin) - Var(e_nl) is negative for {parts}: the two covariances do not nest "
        f"(both are first-order, at different linearisation points and models), so no expected std "
        f"of the difference can be given there (null)"
    )


def nl_threshold(result, options) -> float | None:
    d = result.diagnostics
    return d.blunder_threshold if d is not None else options.blunder_threshold


def comparison_json(comparison) -> dict:
    """COMPARE.json of a :class:`~dgeo_graph.estimate.compare.Comparison`."""
    c = comparison
    options = c.options
    report = {
        "n_photos": c.n_photos,
        "angle_names": list(c.angle_names),
        "residual_convention": RESIDUAL_CONVENTION,
        "settings": c.settings,
        "options": {
            "ins_sigma_deg": None if options.ins_sigma is None else np.degrees(options.ins_sigma),
            "photo_sigma_gon": None if options.photo_sigma is None else from_rad(options.photo_sigma, "gon"),
            "robust": options.robust,
            "robust_threshold": options.kernel_threshold,
            "exclude_blunders": options.exclude_blunders,
            "snooping_level": options.snooping_level,
            # the critical |w| used (the level's, or the one given)
            "blunder_threshold": nl_threshold(c.nonlinear, options),
        },
        "linear": _stats(c.linear),
        "nonlinear": _nonlinear_stats(c.nonlinear),
    }
    from dgeo_graph.estimate.quality import comparison_quality_json

    report = {"quality": comparison_quality_json(c), **report}
    if c.linear_same_photos is not None:
        report["linear_same_photos"] = _stats(c.linear_same_photos)
    var_diff = np.asarray(c.difference_expected_variance, dtype=float)
    report["difference_deg"] = np.degrees(c.difference)
    report["difference_gon"] = from_rad(c.difference, "gon")
    report["linear_std_under_nonlinear_model_deg"] = np.degrees(np.sqrt(np.diag(c.linear_cov_under_model)))
    report["difference_expected_variance_deg2"] = rad2_to_deg2(var_diff)
    # a negative variance has no std: null, and the note says why (not 0)
    report["difference_expected_std_deg"] = [None if v < 0 else float(np.degrees(np.sqrt(v))) for v in var_diff]
    note = _variance_note(var_diff, np.diag(c.linear_cov_under_model))
    if note:
        report["difference_expected_std_note"] = note
    report["model_difference_deg"] = np.degrees(c.model_difference)
    report["difference_explained"] = DIFFERENCE_EXPLAINED
    report["warnings"] = [str(w) for w in c.warnings]
    if c.truth is not None:
        report["truth_deg"] = np.degrees(c.truth)
        for name, res in (("linear", c.linear_compared), ("nonlinear", c.nonlinear)):
            err = res.misalignment - c.truth
            report[name]["error_deg"] = np.degrees(err)
            report[name]["error_gon"] = from_rad(err, "gon")
            with np.errstate(all="ignore"):  # no redundancy: std NaN -> null
                report[name]["error_in_std"] = err / res.misalignment_std
    return jsonable(report)


def _row(label, values, fmt="{:+.6f}"):
    if values is None:
        return f"  {label:<34}" + "".join(f"{'-':>14}" for _ in range(3))
    return f"  {label:<34}" + "".join(f"{fmt.format(v) if v is not None else '-':>14}" for v in values)


def comparison_table(report: dict) -> str:
    """A readable terminal table of a COMPARE.json dict (:func:`comparison_json`)."""
    names = report.get("angle_names") or ["phi", "omega", "kappa"]
    lin, nl = report["linear"], report["nonlinear"]
    lines = [
        f"Misalignment calibration: linear (paper eq. 5, {lin['misalignment_model']}) vs nonlinear (factor graph, {nl['misalignment_model']})",
        f"photos: {report['n_photos']} (nonlinear adjusted {nl['n_photos']})",
        "",
        f"  {'':<34}" + "".join(f"{c:>14}" for c in COMPONENTS),
        _row("linear e [deg]", lin["misalignment_deg"]),
        _row("  std, as reported [deg]", lin["misalignment_std_deg"]),
        _row("  std, under the sigma model [deg]", report["linear_std_under_nonlinear_model_deg"]),
        _row("nonlinear e [deg]", nl["misalignment_deg"]),
        _row("  std (marginal) [deg]", nl["misalignment_std_deg"]),
        _row("difference nl - lin [deg]", report["difference_deg"], "{:+.2e}"),
        _row("  expected from the models [deg]", report["model_difference_deg"], "{:+.2e}"),
        "  "
        + f"{'  expected std of difference [deg]':<34}"
        + "".join(f"{'n/a (var < 0)' if v is None else f'{v:.2e}':>14}" for v in report["difference_expected_std_deg"]),
    ]
    if report.get("difference_expected_std_note"):
        lines.append(f"    note: {report['difference_expected_std_note']}")
    if "truth_deg" in report:
        lines += [
            _row("truth [deg]", report["truth_deg"]),
            _row("linear error [deg]", lin["error_deg"]),
            _row("nonlinear error [deg]", nl["error_deg"]),
            _row("linear error / its std", lin["error_in_std"], "{:+.2f}"),
            _row("nonlinear error / its std", nl["error_in_std"], "{:+.2f}"),
        ]
    lines += [
        "",
        f"  {'residuals [gon]':<34}" + "".join(f"{'d' + c:>14}" for c in names),
        _row("linear std", lin["residual_std_gon"], "{:.5f}"),
        _row("linear max |.|", lin["residual_max_abs_gon"], "{:.5f}"),
        _row("nonlinear std", nl["residual_std_gon"], "{:.5f}"),
        _row("nonlinear max |.|", nl["residual_max_abs_gon"], "{:.5f}"),
        "",
        f"  s0: linear {lin['s0']:.4g} (matrix-element units), nonlinear {nl['s0']:.4g} (a posteriori standard deviation of unit weight; s0^2 is the variance factor)"
        if lin["s0"] is not None and nl["s0"] is not None
        else "  s0: -",
        f"  nonlinear: {nl['iterations']} iterations, converged: {nl['converged']}",
    ]
    test = nl.get("global_test")
    if test:
        lo, hi = test["interval"]
        lines.append(f"  global test: s0^2 = {test['s0_squared']:.3g}, {100 * (1 - test['alpha']):.0f} % interval [{lo:.3g}, {hi:.3g}]: {test['verdict']}")
    sig = nl.get("sigmas") or {}
    if sig:

        def triple(v, unit):
            if isinstance(v, str):
                return v
            return "(" + ", ".join(f"{x:g}" for x in v) + f") {unit}"

        lines.append(f"  INS sigma roll, pitch, heading: {triple(sig.get('ins_sigma_deg'), 'deg')} [{sig.get('ins_sigma_source')}]")
        lines.append(f"  photo sigma {', '.join(names)}: {triple(sig.get('photo_sigma_gon'), 'gon')} [{sig.get('photo_sigma_source')}]")
    blunders = ", ".join(str(b) for b in nl["blunders"]) or "none"
    excluded = ", ".join(str(b) for b in nl["excluded"])
    snoop = nl.get("snooping") or {}
    level = f", {snoop['level']} level: {snoop['expected_false_alarms']:.2g} false alarm(s) expected on {snoop['tests']} tests" if snoop else ""
    lines.append(f"  blunders (max |w| > {report['options']['blunder_threshold']:.3g}{level}): {blunders}" + (f"; excluded: {excluded}" if excluded else ""))
    return "\n".join(lines)


# --------------------------------------------------------------------------------------
# DETECT.json
# --------------------------------------------------------------------------------------


def _candidate_json(c, with_tools: bool = False) -> dict:
    level = float(from_rad(c.residual_level, "gon"))
    out = {
        "system": c.system,
        "frame": c.frame,
        "ins_angle_unit": c.ins_angle_unit,
        "photo_angle_unit": c.photo_angle_unit,
        "residual_std_gon": None if c.residual_std is None else [float(v) for v in from_rad(c.residual_std, "gon")],
        "misalignment_deg": None if c.misalignment is None else [float(v) for v in from_rad(c.misalignment, "deg")],
        "ins_variant": c.ins_variant,
        "mount_deg": c.mount_deg,
        "residual_level_gon": level if math.isfinite(level) else None,
        # what the candidates are ranked by: the level in the raw numbers' units (a unit
        # mix-up cannot win by shrinking its residuals); see dgeo_graph.estimate.detect
        "score": float(c.score) if math.isfinite(c.score) else None,
    }
    if with_tools:
        out["tools"] = list(c.tools or ())
    return out


def _describe_candidate(c) -> str:
    extra = []
    if c.ins_variant != "as-given":
        extra.append(c.ins_variant)
    if c.mount_deg:  # the value of setting 'mounting' (convert, calibrate, compare, bundle take it)
        extra.append(f"camera turned {c.mount_deg} deg: setting 'mounting' = {c.mount_deg}")
    tail = f" ({', '.join(extra)})" if extra else ""
    return f"{c.system.upper()}, {c.frame} frame, INS {c.ins_angle_unit}, photo {c.photo_angle_unit}{tail}"


def detection_verdict(detection) -> str:
    """The one-sentence verdict of a :class:`~dgeo_graph.estimate.detect.Detection`."""
    best, runner = detection.best, detection.runner_up
    level = float(from_rad(best.residual_level, "gon"))
    runner_level = None if runner is None else float(from_rad(runner.residual_level, "gon"))
    if not detection.fits:
        verdict = (
            f"nothing fits: the best candidate leaves residuals of {level:.4g} gon, more than "
            f"{FIT_MULTIPLE:g} x the plausible noise {float(from_rad(detection.noise, 'gon')):g} gon"
        )
    elif detection.ambiguous:
        verdict = (
            f"ambiguous: {_describe_candidate(best)} and {_describe_candidate(runner)} fit equally well on this data ({level:.4g} vs {runner_level:.4g} gon)"
        )
        if detection.n_tied > 1:
            verdict += "; the plainest reading with the smallest misalignment is reported first"
    elif runner is not None:
        margin = detection.margin
        compared = f", {margin:.3g} x worse in the files' own numbers" if margin is not None else ""
        verdict = f"{_describe_candidate(best)} ({level:.4g} gon; runner-up {runner_level:.4g} gon{compared})"
    else:
        verdict = _describe_candidate(best)
    return verdict + (f" (grid frame not tried: {detection.skipped_grid})" if detection.skipped_grid else "")


def detection_settings(candidate) -> dict:
    """The settings (project-file keys) that read the files as ``candidate`` does: system,
    frame, the two angle units and the mounting. An INS variant other than as-given has no
    setting: the INS file must be corrected."""
    return {
        "system": candidate.system,
        "frame": candidate.frame,
        "ins_angle_unit": candidate.ins_angle_unit,
        "photo_angle_unit": candidate.photo_angle_unit,
        "mounting": int(candidate.mount_deg),
    }


def detection_json(detection) -> dict:
    """DETECT.json of a :class:`~dgeo_graph.estimate.detect.Detection` (without the file
    names, which :func:`dgeo_graph.project.detection.detect_files` adds)."""
    runner = detection.runner_up
    return {
        "best": _candidate_json(detection.best, True),
        # what to give convert / calibrate / compare / bundle for the winner's reading
        "settings": detection_settings(detection.best),
        "runner_up": None if runner is None else _candidate_json(runner, True),
        "margin": detection.margin,
        "ambiguous": detection.ambiguous,
        "fits": detection.fits,
        "verdict": detection_verdict(detection),
        "n_photos": detection.n_photos,
        "thresholds": {
            "noise_gon": float(from_rad(detection.noise, "gon")),
            "fit_multiple": FIT_MULTIPLE,
            "ambiguity_factor": AMBIGUITY_FACTOR,
            "tie_factor": TIE_FACTOR,
        },
        "candidates": [_candidate_json(c) | ({"note": c.note} if c.note is not None else {}) for c in detection.candidates],
    }
