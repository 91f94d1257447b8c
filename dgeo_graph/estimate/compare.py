"""Linear (paper eq. 5) and nonlinear (factor graph) calibrations side by side.

:func:`compare` runs both estimators on the same problem and returns one JSON-able report:
both estimates with their standard deviations, their difference, residual statistics,
and, given a truth (a simulated project's ``truth.json``), the error of each.

It also states how large the difference *should* be. Both estimators are linear functions
of the same observation errors to first order. Under the nonlinear method's stochastic
model (the INS and photo sigmas it used) the linear estimate's true covariance is the
sandwich ``C_lin = Q (sum A_i^T C_l,i A_i) Q`` with ``Q = (sum A_i^T A_i)^-1`` and C_l,i the
covariance of l_i = vec(B_i - D_i) propagated from the angle errors (its own reported
covariance assumes nine independent, equally accurate matrix elements, which they are not).
The nonlinear estimate is the best linear unbiased one under that model, so
``Cov(e_lin - e_nl) = C_lin - C_nl`` (a standard property of the BLUE); its square-rooted
diagonal is ``difference_expected_std``. The models' own difference adds a systematic
part: the linear solution of exact-rotation data is sin|e| e/|e|, short by
(|e| - sin|e|) e/|e| ~ |e|^3/6 (``model_difference``).

Frames and names: :mod:`dgeo_graph.rotations`; radians inside, deg and gon in the report.
"""

from __future__ import annotations

import numpy as np

from dgeo_graph import factors
from dgeo_graph.estimate import linear
from dgeo_graph.estimate.problem import CalibrationProblem, calibrate_linear
from dgeo_graph.estimate.angle_graph import calibrate_nonlinear
from dgeo_graph.estimate.options import NonlinearOptions
from dgeo_graph.estimate.stochastic import stochastic_model
from dgeo_graph.estimate.result import CalibrationResult, _jsonable
from dgeo_graph.geometry.rotations import exp_so3, skew
from dgeo_graph.units import from_rad, to_rad

COMPONENTS = ("e_x", "e_y", "e_z")


def linear_covariance_under_model(problem: CalibrationProblem, ins_angle_cov, photo_angle_cov, misalignment=None) -> np.ndarray:
    """True covariance [rad^2] (3, 3) of the linear estimate when the angles have these errors.

    ``ins_angle_cov`` (N, 3, 3) roll/pitch/heading and ``photo_angle_cov`` (N, 3, 3)
    phi/omega/kappa [rad^2]; ``misalignment`` e [rad] (default 0). With the observed
    B = R(e) D_true exp([xi_B]x) (photo errors, right perturbation of image_from_object) and
    D = exp(-[xi_N]x) D_true (right perturbation of nav_from_body),
    l = B - D = (R(e) - I) D + R(e) [xi_N]x D + B [xi_B]x + O(xi^2), and the linear
    solution of error-free data is sin|e| e/|e| whatever the D_i, so to first order in the
    errors the estimate moves by Q sum A_i^T dl_i with dl = vec(B [xi_B]x) + vec(R(e) [xi_N]x D).
    """
    b = problem.camera_body_from_object_photo
    d = problem.body_from_object
    ins = problem.ins
    j_ins = factors.nav_from_body_tangent_from_angles(ins.roll, ins.pitch, ins.heading)
    a = problem.photo_angles
    j_photo = factors.image_from_object_tangent_from_angles(problem.convention, a[:, 0], a[:, 1], a[:, 2])
    basis = skew(np.eye(3))  # (3, 3, 3): skew of each unit vector
    # L_B[:, :, j] = vec(B skew(e_j)); L_N[:, :, j] = vec(skew(e_j) D)
    l_b = np.einsum("nrk,jkc->nrcj", b, basis).reshape(-1, 9, 3)
    r = np.eye(3) if misalignment is None else exp_so3(-np.asarray(misalignment, float))
    l_n = np.einsum("jrk,nkc->nrcj", r @ basis, d).reshape(-1, 9, 3)
    cov_b = factors.tangent_covariance(j_photo, photo_angle_cov)
    cov_n = factors.tangent_covariance(j_ins, ins_angle_cov)
    c_l = l_b @ cov_b @ np.swapaxes(l_b, -1, -2) + l_n @ cov_n @ np.swapaxes(l_n, -1, -2)
    design = linear.design_matrices(d)
    dt = np.swapaxes(design, -1, -2)
    q = np.linalg.inv(np.einsum("nki,nkj->ij", design, design))
    middle = np.einsum("nik,nkl,nlj->ij", dt, c_l, design)
    return q @ middle @ q


def _stats(result: CalibrationResult) -> dict:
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
        "residual_rms_gon": np.sqrt(np.mean(r_gon**2, axis=0)) if len(r_gon) else [None] * 3,
        "residual_max_abs_gon": np.max(np.abs(r_gon), axis=0) if len(r_gon) else [None] * 3,
    }


def _truth_rad(truth: dict):
    for key, unit in (("misalignment_rad", "rad"), ("misalignment_deg", "deg"), ("misalignment_gon", "gon")):
        if key in truth:
            return to_rad(np.asarray(truth[key], dtype=float).reshape(3), unit)
    raise ValueError("truth needs one of misalignment_deg, misalignment_gon, misalignment_rad")


def compare(problem: CalibrationProblem, options: NonlinearOptions = NonlinearOptions(), truth: dict | None = None) -> dict:
    """Run the linear and the nonlinear calibration on ``problem`` and report both (JSON-able).

    ``truth``: e.g. a simulated project's truth.json, with ``misalignment_deg`` (or _gon,
    _rad). The nonlinear method's photo set is the one compared; when it excluded
    blunders, the linear estimate is also given on the same remaining photos
    (``linear_same_photos``) and the difference is taken against that one.
    """
    lin = calibrate_linear(problem)
    nl = calibrate_nonlinear(problem, options)
    report = {
        "n_photos": len(problem),
        "angle_names": list(problem.convention.angle_names),  # the residuals' and photo sigmas' order
        "settings": problem.settings,
        "options": {
            "ins_sigma_deg": None if options.ins_sigma is None else np.degrees(options.ins_sigma),
            "photo_sigma_gon": None if options.photo_sigma is None else from_rad(options.photo_sigma, "gon"),
            "robust": options.robust,
            "robust_threshold": options.kernel_threshold,
            "exclude_blunders": options.exclude_blunders,
            "blunder_threshold": options.blunder_threshold,
        },
        "linear": _stats(lin),
        "nonlinear": {
            **_stats(nl),
            "iterations": nl.iterations,
            "converged": nl.converged,
            "blunders": list(nl.blunders),
            "excluded": nl.extra.get("excluded", []),
            "sigmas": nl.extra.get("sigmas"),
            "global_test": nl.extra.get("global_test"),
        },
    }
    same = problem
    lin_same = lin
    if len(nl.photo_ids) != len(problem):
        where = {pid: i for i, pid in enumerate(problem.ids)}
        same = problem.subset([where[pid] for pid in nl.photo_ids])
        lin_same = calibrate_linear(same)
        report["linear_same_photos"] = _stats(lin_same)
    model = stochastic_model(same, options)
    c_lin = linear_covariance_under_model(same, model.ins_angle_cov, model.photo_angle_cov, nl.misalignment)
    c_diff = c_lin - nl.misalignment_cov
    diff = nl.misalignment - lin_same.misalignment
    norm_e = float(np.linalg.norm(nl.misalignment))
    # error-free exact-rotation data give the linear solution sin|e| e/|e|
    model_diff = (norm_e - np.sin(norm_e)) * nl.misalignment / norm_e if norm_e > 0 else np.zeros(3)
    report["difference_deg"] = np.degrees(diff)
    report["difference_gon"] = from_rad(diff, "gon")
    report["linear_std_under_nonlinear_model_deg"] = np.degrees(np.sqrt(np.diag(c_lin)))
    # Var(e_lin) - Var(e_nl) >= 0 holds for the BLUE to first order; both are linearised (the
    # linear one for the first-order model at the observations, the marginal at the
    # estimate), so where the two nearly coincide it can come out negative: then no
    # expected std can be given, and the report says so instead of printing 0
    var_diff = np.diag(c_diff)
    var_lin = np.diag(c_lin)
    report["difference_expected_variance_deg2"] = np.degrees(np.degrees(var_diff))
    report["difference_expected_std_deg"] = [None if v < 0 else float(np.degrees(np.sqrt(v))) for v in var_diff]
    negative = [i for i, v in enumerate(var_diff) if v < 0]
    if negative:
        parts = ", ".join(f"{COMPONENTS[i]} ({np.degrees(np.degrees(var_diff[i])):.2g} deg^2, {-var_diff[i] / var_lin[i]:.1g} of Var(e_lin))" for i in negative)
        report["difference_expected_std_note"] = (
            f"Var(e_lin) - Var(e_nl) is negative for {parts}: the two covariances do not nest "
            f"(both are first-order, at different linearisation points and models), so no expected std "
            f"of the difference can be given there (null)"
        )
    report["model_difference_deg"] = np.degrees(model_diff)
    report["difference_explained"] = (
        "e_nonlinear - e_linear = model_difference ((|e| - sin|e|) e/|e|, the first-order model's "
        "shortfall on exact data) + a random part with std difference_expected_std "
        "(sqrt of diag(Cov(e_lin) - Cov(e_nl)) under the nonlinear stochastic model; null where that "
        "variance is negative, see difference_expected_std_note)"
    )
    if truth is not None:
        e_true = _truth_rad(truth)
        report["truth_deg"] = np.degrees(e_true)
        for name, res in (("linear", lin_same), ("nonlinear", nl)):
            err = res.misalignment - e_true
            report[name]["error_deg"] = np.degrees(err)
            report[name]["error_gon"] = from_rad(err, "gon")
            with np.errstate(all="ignore"):  # no redundancy: std NaN -> null
                report[name]["error_in_std"] = err / res.misalignment_std
    return _jsonable(report)


def _row(label, values, fmt="{:+.6f}"):
    if values is None:
        return f"  {label:<34}" + "".join(f"{'-':>14}" for _ in range(3))
    return f"  {label:<34}" + "".join(f"{fmt.format(v) if v is not None else '-':>14}" for v in values)


def format_table(report: dict) -> str:
    """A readable terminal table of a :func:`compare` report."""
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
    lines.append(f"  blunders (max |w| > {report['options']['blunder_threshold']:g}): {blunders}" + (f"; excluded: {excluded}" if excluded else ""))
    return "\n".join(lines)
