"""Monte-Carlo runs of the angle-level calibration on the lab simulator: does the precision
it reports match the scatter of its estimates around the truth?

:func:`calibration_runs` simulates ``runs`` lab flights (:func:`dgeo_graph.datasets.lab.simulate_lab`,
seeded), calibrates each one nonlinearly (:func:`dgeo_graph.estimate.angle_graph.calibrate_nonlinear`)
and returns the errors (estimate - truth) with the reported standard deviations;
:func:`summary` compares them: per component the empirical std over the mean reported std
(1 within 3 / sqrt(2 (runs - 1)) for an honest estimator, three standard errors of a sample
std), the mean error in its standard errors, and the mean s0. This is the check of
docs/validation.md (the reduced and long forms run in ``tests/test_nonlinear.py``);
``scripts/monte_carlo.py`` runs it with a progress bar of the runs done.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dgeo_graph.datasets.lab import simulate_lab

__all__ = ["MonteCarloRuns", "calibration_runs", "summary"]


@dataclass(frozen=True)
class MonteCarloRuns:
    """Per run: ``errors`` (runs, 3) estimate - truth [rad], ``stds`` (runs, 3) the reported
    standard deviations [rad], ``s0`` (runs,); ``redundancy`` of one run; ``seed``."""

    errors: np.ndarray
    stds: np.ndarray
    s0: np.ndarray
    redundancy: int
    seed: int

    def __len__(self) -> int:
        return len(self.s0)


def calibration_runs(runs: int, seed: int, *, callback=None, **simulate) -> MonteCarloRuns:
    """``runs`` seeded lab simulations (``simulate``: keywords of simulate_lab), each
    calibrated nonlinearly with the default options; ``callback(runs done)`` after each run
    (a progress display). Raises if a run does not converge (the lab geometry always does)."""
    from dgeo_graph.estimate.angle_graph import calibrate_nonlinear
    from dgeo_graph.estimate.problem import make_problem

    if runs < 2:
        raise ValueError(f"runs: at least 2 (a sample std), got {runs}")
    rng = np.random.default_rng(seed)
    errors, stds, s0, redundancy = [], [], [], 0
    for k in range(runs):
        sim = simulate_lab(rng, **simulate)
        result = calibrate_nonlinear(make_problem(sim.ins, sim.photo, sim.system, sim.frame, origin=sim.origin))
        if not result.converged:
            raise RuntimeError(f"Monte-Carlo run {k + 1} (seed {seed}) did not converge")
        errors.append(result.misalignment - sim.truth["misalignment"])
        stds.append(result.misalignment_std)
        s0.append(result.s0)
        redundancy = result.redundancy
        if callback is not None:
            callback(k + 1)
    return MonteCarloRuns(np.array(errors), np.array(stds), np.array(s0), int(redundancy), int(seed))


def summary(runs: MonteCarloRuns) -> dict:
    """The comparison of the module docstring as JSON-ready numbers (x, y, z per list)."""
    n = len(runs)
    empirical = runs.errors.std(axis=0, ddof=1)
    ratio = empirical / runs.stds.mean(axis=0)
    band = 3.0 / np.sqrt(2.0 * (n - 1))
    mean_in_se = runs.errors.mean(axis=0) / (empirical / np.sqrt(n))
    return {
        "runs": n,
        "seed": runs.seed,
        "std_ratio": [round(float(v), 4) for v in ratio],
        "std_ratio_band": round(float(band), 4),
        "honest": bool(np.all(np.abs(ratio - 1.0) < band)),
        "mean_error_in_standard_errors": [round(float(v), 3) for v in mean_in_se],
        "s0_mean": round(float(runs.s0.mean()), 4),
        "redundancy": runs.redundancy,
    }
