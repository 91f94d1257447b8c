"""dgeo_graph.estimate.compare: the side-by-side report, and its claims about how large the
difference between the two methods and the linear method's true precision are, checked
against Monte-Carlo simulation."""

import dataclasses
import json

import numpy as np
import pytest

from dgeo_graph.datasets.lab import simulate_lab
from dgeo_graph.estimate.compare import compare as compare_methods
from dgeo_graph.estimate.options import NonlinearOptions
from dgeo_graph.estimate.problem import make_problem
from dgeo_graph.io.results import comparison_json
from dgeo_graph.io.results import comparison_table as format_table
from dgeo_graph.units import from_rad, to_rad


def compare(*args):
    """COMPARE.json's dict of the comparison (the estimator's result through its writer)."""
    return comparison_json(compare_methods(*args))


def problem_of(sim):
    return make_problem(sim.ins, sim.photo, sim.system, sim.frame, origin=sim.origin)


def truth_json(sim):
    return {"misalignment_deg": [float(v) for v in np.degrees(sim.truth["misalignment"])]}


def test_report_content():
    sim = simulate_lab(np.random.default_rng(30))
    report = compare(problem_of(sim), NonlinearOptions(), truth_json(sim))
    json.dumps(report)
    lin, nl = report["linear"], report["nonlinear"]
    assert lin["method"] == "linear" and nl["method"] == "nonlinear"
    np.testing.assert_allclose(report["difference_deg"], np.subtract(nl["misalignment_deg"], lin["misalignment_deg"]), atol=1e-15)
    np.testing.assert_allclose(report["difference_gon"], np.array(report["difference_deg"]) * 400 / 360, rtol=1e-12)
    for name in ("linear", "nonlinear"):
        r = report[name]
        np.testing.assert_allclose(r["error_deg"], np.subtract(r["misalignment_deg"], report["truth_deg"]), atol=1e-15)
        np.testing.assert_allclose(r["error_in_std"], np.divide(r["error_deg"], r["misalignment_std_deg"]), rtol=1e-12)
        assert len(r["residual_std_gon"]) == 3 and len(r["residual_max_abs_gon"]) == 3
    assert nl["converged"] is True and nl["blunders"] == []
    assert nl["sigmas"]["ins_sigma_source"] == "records"
    table = format_table(report)
    for text in ("linear e [deg]", "nonlinear e [deg]", "difference nl - lin", "truth [deg]", "nonlinear error / its std", "blunders", "0.025", "global test"):
        assert text in table
    assert f"{nl['misalignment_deg'][0]:+.6f}" in table


def test_truth_in_other_units_and_bad_truth():
    sim = simulate_lab(np.random.default_rng(31))
    problem = problem_of(sim)
    in_gon = compare(problem, NonlinearOptions(), {"misalignment_gon": list(from_rad(sim.truth["misalignment"], "gon"))})
    in_deg = compare(problem, NonlinearOptions(), truth_json(sim))
    np.testing.assert_allclose(in_gon["nonlinear"]["error_deg"], in_deg["nonlinear"]["error_deg"], atol=1e-12)
    with pytest.raises(ValueError, match="misalignment_deg"):
        compare(problem, NonlinearOptions(), {"roll": 1.0})
    assert "truth_deg" not in compare(problem, NonlinearOptions())


def test_excluded_photos_are_compared_on_the_same_set():
    rng = np.random.default_rng(0)
    sim = simulate_lab(rng)
    angles = sim.photo.angles.copy()
    angles[4, 0] += to_rad(0.1, "gon")
    photo = dataclasses.replace(sim.photo, phi=angles[:, 0], omega=angles[:, 1], kappa=angles[:, 2])
    problem = make_problem(sim.ins, photo, sim.system, sim.frame, origin=sim.origin)
    report = compare(problem, NonlinearOptions(exclude_blunders=True), truth_json(sim))
    assert problem.ids[4] in report["nonlinear"]["excluded"]
    same = report["linear_same_photos"]
    assert same["n_photos"] == report["nonlinear"]["n_photos"] == len(problem) - len(report["nonlinear"]["excluded"])
    np.testing.assert_allclose(report["difference_deg"], np.subtract(report["nonlinear"]["misalignment_deg"], same["misalignment_deg"]), atol=1e-15)
    assert "excluded:" in format_table(report)


def test_expected_difference_and_linear_precision_by_monte_carlo():
    """Over simulated calibrations with a varied geometry (so that weighting matters), the
    spread of e_nl - e_lin matches the reported expected std and the linear estimates'
    spread matches the sandwich std (within 3 standard errors of a sample std); the
    linear method's own reported std does not (it ignores that heading is 5x worse)."""
    runs = 80
    rng = np.random.default_rng(32)
    diff, diff_std, lin_err, lin_std_model, lin_std_reported = [], [], [], [], []
    for _ in range(runs):
        sim = simulate_lab(rng, attitude_spread_deg=5.0, heading_spread_deg=20.0)
        report = compare(problem_of(sim), NonlinearOptions(), truth_json(sim))
        diff.append(np.subtract(report["difference_deg"], report["model_difference_deg"]))
        diff_std.append(report["difference_expected_std_deg"])
        lin_err.append(report["linear"]["error_deg"])
        lin_std_model.append(report["linear_std_under_nonlinear_model_deg"])
        lin_std_reported.append(report["linear"]["misalignment_std_deg"])
    band = 3.0 / np.sqrt(2.0 * (runs - 1))
    diff, lin_err = np.array(diff), np.array(lin_err)
    ratio = diff.std(axis=0, ddof=1) / np.mean(diff_std, axis=0)
    assert np.all(np.abs(ratio - 1.0) < band), ratio
    ratio = lin_err.std(axis=0, ddof=1) / np.mean(lin_std_model, axis=0)
    assert np.all(np.abs(ratio - 1.0) < band), ratio
    reported = lin_err.std(axis=0, ddof=1) / np.mean(lin_std_reported, axis=0)
    assert np.abs(reported[2] - 1.0) > band


def test_negative_expected_variance_of_the_difference_is_reported_not_clipped(tmp_path, capsys):
    """The paper's 9 photos: for e_y the sandwich variance of the linear estimate (under the
    nonlinear sigmas) is slightly below GTSAM's marginal variance of the nonlinear one, so
    Var(e_lin) - Var(e_nl) < 0. That is reported as such (null std, the signed variance,
    a note), in the JSON and the table, never as a std of 0."""
    from dgeo_graph.cli import main as dgeo
    from dgeo_graph.datasets import DATA_DIR

    out = tmp_path / "COMPARE.json"
    assert dgeo(["compare", str(DATA_DIR / "paper" / "project.toml"), "-o", str(out)]) == 0
    table = capsys.readouterr().out
    report = json.loads(out.read_text())
    # the two variances, each from its own computation (sandwich form; GTSAM marginal)
    var_lin = np.square(report["linear_std_under_nonlinear_model_deg"])
    var_nl = np.square(report["nonlinear"]["misalignment_std_deg"])
    np.testing.assert_allclose(report["difference_expected_variance_deg2"], var_lin - var_nl, rtol=1e-6, atol=1e-16)
    assert var_lin[1] < var_nl[1]  # e_y does not nest
    std = report["difference_expected_std_deg"]
    assert std[1] is None
    for i in (0, 2):
        assert var_lin[i] > var_nl[i]
        assert std[i] == pytest.approx(np.sqrt(var_lin[i] - var_nl[i]), rel=1e-6)
    assert "negative for e_y" in report["difference_expected_std_note"]
    assert "0.00e+00" not in table
    row = next(line for line in table.splitlines() if "expected std of difference" in line)
    assert "n/a (var < 0)" in row and f"{std[0]:.2e}" in row
    assert "note: Var(e_lin) - Var(e_nl) is negative for e_y" in table


def test_compare_json_has_each_methods_per_photo_residuals(tmp_path):
    """COMPARE.json: linear.photos and nonlinear.photos ({id, residual_gon}) and the
    nonlinear normalised residuals, equal to what RESULT.json of each method holds."""
    import json

    from dgeo_graph.cli import main as dgeo
    from dgeo_graph.datasets import PAPER_DIR

    out, lin, nl = tmp_path / "C.json", tmp_path / "L.json", tmp_path / "N.json"
    assert dgeo(["compare", str(PAPER_DIR / "project.toml"), "-o", str(out)]) == 0
    assert dgeo(["calibrate", str(PAPER_DIR / "project.toml"), "-o", str(lin)]) == 0
    assert dgeo(["calibrate", str(PAPER_DIR / "project.toml"), "--method", "nonlinear", "-o", str(nl)]) == 0
    c = json.loads(out.read_text())
    for key, path in (("linear", lin), ("nonlinear", nl)):
        r = json.loads(path.read_text())
        assert [p["id"] for p in c[key]["photos"]] == [p["id"] for p in r["photos"]]
        np.testing.assert_allclose([p["residual_gon"] for p in c[key]["photos"]], [p["residual_gon"] for p in r["photos"]], atol=1e-12)
    w = {e["id"]: e["w_photo"] for e in c["nonlinear"]["normalised_residuals"]}
    w_ref = {e["id"]: e["w_photo"] for e in json.loads(nl.read_text())["normalised_residuals"]}
    assert w.keys() == w_ref.keys()
    for k in w:
        np.testing.assert_allclose(w[k], w_ref[k], atol=1e-9)
