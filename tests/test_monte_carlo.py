"""dgeo_graph.datasets.monte_carlo: the Monte-Carlo runs of the calibration (what
scripts/monte_carlo.py shows a bar of) and their summary."""

import numpy as np
import pytest

from dgeo_graph.datasets.lab import simulate_lab
from dgeo_graph.datasets.monte_carlo import MonteCarloRuns, calibration_runs, summary
from dgeo_graph.estimate.angle_graph import calibrate_nonlinear
from dgeo_graph.estimate.problem import make_problem


def test_runs_are_the_seeded_simulations_calibrated_and_call_back_per_run():
    done = []
    runs = calibration_runs(4, 11, callback=done.append)
    assert done == [1, 2, 3, 4] and len(runs) == 4
    rng = np.random.default_rng(11)  # the same simulations, calibrated here
    for k in range(4):
        sim = simulate_lab(rng)
        result = calibrate_nonlinear(make_problem(sim.ins, sim.photo, sim.system, sim.frame, origin=sim.origin))
        assert np.array_equal(runs.errors[k], result.misalignment - sim.truth["misalignment"])
        assert np.array_equal(runs.stds[k], result.misalignment_std) and runs.s0[k] == result.s0
    assert runs.redundancy == result.redundancy
    with pytest.raises(ValueError, match="at least 2"):
        calibration_runs(1, 11)


def test_summary_tells_honest_from_optimistic_sigmas():
    """Errors drawn with a known std: reported sigmas equal to it are honest, half of it not."""
    rng = np.random.default_rng(4)
    sigma = np.array([1e-4, 2e-4, 3e-4])
    errors = rng.normal(0.0, sigma, (400, 3))
    honest = summary(MonteCarloRuns(errors, np.tile(sigma, (400, 1)), np.ones(400), 81, 4))
    optimistic = summary(MonteCarloRuns(errors, np.tile(sigma / 2, (400, 1)), np.ones(400), 81, 4))
    assert honest["honest"] and all(abs(r - 1) < honest["std_ratio_band"] for r in honest["std_ratio"])
    assert honest["std_ratio_band"] == pytest.approx(3 / np.sqrt(2 * 399), abs=1e-4)
    assert not optimistic["honest"] and all(abs(r - 2) < 0.2 for r in optimistic["std_ratio"])
    assert all(abs(m) < 3.5 for m in honest["mean_error_in_standard_errors"])  # no bias was drawn
