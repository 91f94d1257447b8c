"""The result object's JSON form: valid JSON always, units in every key."""

import json

import numpy as np

from dgeo_graph.estimate.problem import calibrate_linear, make_problem
from dgeo_graph.datasets.lab import simulate_lab
from dgeo_graph.io.results import calibration_json


def test_single_photo_has_no_redundancy_and_still_gives_valid_json():
    sim = simulate_lab(np.random.default_rng(3))
    problem = make_problem(sim.ins, sim.photo, sim.system, sim.frame, sim.origin).subset([0])
    result = calibrate_linear(problem)
    assert np.isnan(result.s0)
    payload = calibration_json(result)
    assert payload["s0"] is None
    json.dumps(payload, allow_nan=False)  # raises on NaN/inf


def test_json_units_agree():
    sim = simulate_lab(np.random.default_rng(4))
    result = calibration_json(calibrate_linear(make_problem(sim.ins, sim.photo, sim.system, sim.frame, sim.origin)))
    np.testing.assert_allclose(np.asarray(result["misalignment_gon"]), np.asarray(result["misalignment_deg"]) * 400 / 360, rtol=1e-15)
    np.testing.assert_allclose(np.degrees(result["misalignment_rad"]), result["misalignment_deg"], rtol=1e-15)
    cov = np.asarray(result["misalignment_cov_deg2"])
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), result["misalignment_std_deg"], rtol=1e-12)
    assert len(result["photos"]) == result["n_photos"] == 28
