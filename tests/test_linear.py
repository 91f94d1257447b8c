"""dgeo_graph.estimate.linear: the paper's closed-form adjustment (eq. 5).

References: the paper's printed A_i and l_i, simulation truth (datasets.lab), the closed-form
behaviour of the first-order model on exact-rotation data (estimate = sin|e| e/|e|), and the
linear propagation of the injected angle noise (numerical Jacobians, independent of the
estimator's own statistics), with two-sided chi-square bands.
"""

import numpy as np
import pytest
from scipy import stats

from dgeo_graph.datasets import lab
from dgeo_graph.estimate import linear
from dgeo_graph.estimate import problem as calibration
from dgeo_graph.geometry.rotations import exp_so3, log_so3, nav_from_body
from dgeo_graph.georef import chain

ATOL_RAD = 1e-12  # [rad]
DEG = np.pi / 180.0
INS_SIGMA = tuple(np.radians(lab.INS_SIGMA_DEG))  # roll, pitch, heading [rad]
PHOTO_SIGMA = tuple(np.pi / 200.0 * np.array(lab.PHOTO_SIGMA_GON))  # phi, omega, kappa [rad]
N_SEEDS = 50
P_TAIL = 0.0005  # each side of every two-sided band


def random_rotations(n, seed):
    rng = np.random.default_rng(seed)
    return nav_from_body(rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.2, 1.2, n), rng.uniform(-np.pi, np.pi, n))


# -- the printed A_i and l_i -------------------------------------------------------------------


def test_design_matrix_is_the_papers_printed_a_i_row_by_row():
    d = random_rotations(4, seed=0) + 0.01 * np.arange(9).reshape(3, 3)  # any D, not only rotations
    a = linear.design_matrices(d)
    assert a.shape == (4, 9, 3)
    for k in range(4):
        (d11, d12, d13), (d21, d22, d23), (d31, d32, d33) = d[k]
        printed = np.array(
            [
                [0, -d31, d21],
                [0, -d32, d22],
                [0, -d33, d23],
                [d31, 0, -d11],
                [d32, 0, -d12],
                [d33, 0, -d13],
                [-d21, d11, 0],
                [-d22, d12, 0],
                [-d23, d13, 0],
            ]
        )
        np.testing.assert_array_equal(a[k], printed)


def test_observations_are_the_papers_l_i_in_printed_order():
    b = random_rotations(3, seed=1)
    d = random_rotations(3, seed=2)
    l = linear.observations(b, d)
    for k in range(3):
        printed = [b[k][i, j] - d[k][i, j] for i in range(3) for j in range(3)]  # b11-d11, b12-d12, ...
        np.testing.assert_array_equal(l[k], printed)


def test_each_printed_equation_is_b_equals_m_e_d():
    """A_i x = vec(M(x) D - D): the nine equations of the paper, element for element."""
    d = random_rotations(5, seed=3)
    x = np.array([0.01, -0.02, 0.005])
    lhs = np.einsum("nkj,j->nk", linear.design_matrices(d), x)
    rhs = (chain.misalignment_matrix(x, "first-order") @ d - d).reshape(5, 9)
    np.testing.assert_allclose(lhs, rhs, atol=1e-16)


def test_normal_matrix_of_rotations_is_2n_identity():
    d = random_rotations(7, seed=4)
    a = linear.design_matrices(d)
    np.testing.assert_allclose(np.einsum("nki,nkj->ij", a, a), 14.0 * np.eye(3), atol=1e-12)
    sol = linear.adjust(d, d)
    np.testing.assert_allclose(sol.cofactor, np.eye(3) / 14.0, atol=1e-14)


# -- recovery of a misalignment -------------------------------------------------------------------


@pytest.mark.parametrize("e_deg", [(0.2126, 0.3138, 0.0989), (-3.0, 1.0, 2.0), (0.0, 0.0, 0.1)])
def test_recovers_e_exactly_from_its_own_model(e_deg):
    d = random_rotations(28, seed=5)
    e = np.radians(e_deg)
    b = chain.misalignment_matrix(e, "first-order") @ d  # B_i = M(e) D_i, the model it assumes
    sol = linear.adjust(b, d)
    np.testing.assert_allclose(sol.misalignment, e, atol=ATOL_RAD, rtol=0)
    assert sol.s0 < 1e-14
    assert sol.redundancy == 3 * 28 - 3


def noise_free_problem(e, system, frame, seed=11):
    sim = lab.simulate_lab(np.random.default_rng(seed), e, system=system, frame=frame, ins_sigma=(0, 0, 0), photo_sigma=(0, 0, 0))
    return calibration.make_problem(sim.ins, sim.photo, system, frame, sim.origin)


U = np.array([0.3, -0.5, 0.81]) / np.linalg.norm([0.3, -0.5, 0.81])


@pytest.mark.parametrize("system, frame", [("bluh", "tangent"), ("bluh", "grid"), ("patb", "tangent"), ("patb", "grid")])
@pytest.mark.parametrize("size_deg", [0.1, 1.0, 3.0])
def test_exact_rotation_data_give_sin_of_the_angle(system, frame, size_deg):
    """Measured here: the estimate is exactly sin(|e|) u, an error of -|e|^3/6 u (third order),
    while the angles recomputed with the first-order model err by order |e|^2 / 2."""
    theta = size_deg * DEG
    e = theta * U
    problem = noise_free_problem(e, system, frame)
    x = linear.adjust(problem.camera_body_from_object_photo, problem.body_from_object).misalignment
    np.testing.assert_allclose(x, np.sin(theta) * U, atol=1e-15, rtol=0)
    ratio = (x - e) / (-(theta**3) / 6.0 * U)
    assert np.all((0.9995 - theta**2 / 20 < ratio) & (ratio < 1.0 + 1e-5))  # sin x - x = -x^3/6 (1 - x^2/20 ...)
    # first-order angles: second order in |e|, two-sided
    r_first = np.abs(problem.residuals(x, "first-order")).max()
    assert 0.2 * theta**2 / 2 < r_first < 1.0 * theta**2 / 2
    # the exact rotation with the (short) linear estimate: third order
    r_exact = np.abs(problem.residuals(x, "exact")).max()
    assert 0.3 * theta**3 / 6 < r_exact < 1.5 * theta**3 / 6


# -- with noise: bands tied to the injected noise -----------------------------------------------------


def theoretical_variance(problem, sim, ins_sigma, photo_sigma):
    """Variance [rad^2] of each component of the linear estimate, by linear propagation of the
    injected angle noise: the body-frame rotation error of each photo from numerical Jacobians
    of B_i (photo angles) and D_i (INS angles), averaged over the photos (OLS with A^T A = 2 I
    gives e + mean(eps_i); checked against the sandwich form N^-1 (sum A^T C_l A) N^-1)."""
    conv, t, onav = problem.convention, sim.truth, problem.object_from_nav
    angles_p = np.stack([t["phi"], t["omega"], t["kappa"]], -1)
    angles_i = np.stack([t["roll"], t["pitch"], t["heading"]], -1)

    def b_of(a):
        return conv.image_from_body.T @ conv.image_from_object(a[:, 0], a[:, 1], a[:, 2])

    def d_of(a):
        return chain.body_from_object(a[:, 0], a[:, 1], a[:, 2], onav)

    h = 1e-7
    cov = np.zeros((len(problem), 3, 3))
    a = linear.design_matrices(d_of(angles_i))
    cov_l = np.zeros((len(problem), 9, 9))
    for fn, angles, sigma in ((b_of, angles_p, photo_sigma), (d_of, angles_i, ins_sigma)):
        m0 = fn(angles)
        for k in range(3):
            step = np.zeros(3)
            step[k] = h
            dm = fn(angles + step)
            j = log_so3(dm @ np.swapaxes(m0, -1, -2)) / h  # (N, 3) body-frame rotation per unit angle
            cov += sigma[k] ** 2 * np.einsum("ni,nj->nij", j, j)
            jl = ((dm - m0) / h).reshape(-1, 9)  # d l_i / d angle (sign irrelevant for a covariance)
            cov_l += sigma[k] ** 2 * np.einsum("ni,nj->nij", jl, jl)
    n = len(problem)
    mean_form = np.diagonal(cov.sum(axis=0)) / n**2
    normal_inv = np.linalg.inv(np.einsum("nki,nkj->ij", a, a))
    sandwich = normal_inv @ np.einsum("nki,nkl,nlj->ij", a, cov_l, a) @ normal_inv
    np.testing.assert_allclose(np.diagonal(sandwich), mean_form, rtol=1e-3)
    return mean_form


def noisy_runs(system, frame, ins_sigma, photo_sigma, seeds=N_SEEDS):
    errors, reported_var, theory_var = [], [], []
    for seed in range(seeds):
        sim = lab.simulate_lab(np.random.default_rng(1000 + seed), system=system, frame=frame, ins_sigma=ins_sigma, photo_sigma=photo_sigma)
        problem = calibration.make_problem(sim.ins, sim.photo, system, frame, sim.origin)
        sol = linear.adjust(problem.camera_body_from_object_photo, problem.body_from_object)
        errors.append(sol.misalignment - sim.truth["misalignment"])
        reported_var.append(sol.std**2)
        theory_var.append(theoretical_variance(problem, sim, ins_sigma, photo_sigma))
    return np.array(errors), np.array(reported_var), np.array(theory_var)


def chi2_band(dof):
    return stats.chi2.ppf(P_TAIL, dof) / dof, stats.chi2.ppf(1 - P_TAIL, dof) / dof


@pytest.mark.parametrize("system, frame", [("bluh", "tangent"), ("bluh", "grid"), ("patb", "tangent"), ("patb", "grid")])
def test_error_spread_over_seeds_matches_the_injected_noise(system, frame):
    """The paper's §6 noise (INS heading 0.025 deg dominates e_z): the empirical variance of
    each component over 50 seeds lies in the chi-square band of the propagated variance, the
    mean error in the normal band around zero, and the reported variance (the same for the
    three axes, see LinearAdjustment) is the mean of the three true variances."""
    errors, reported_var, theory_var = noisy_runs(system, frame, INS_SIGMA, PHOTO_SIGMA)
    sigma2 = theory_var.mean(axis=0)
    lo, hi = chi2_band(N_SEEDS)
    ratio = np.mean(errors**2, axis=0) / sigma2  # truth known: N dof
    assert np.all((lo < ratio) & (ratio < hi)), ratio
    z = stats.norm.ppf(1 - P_TAIL)
    assert np.all(np.abs(errors.mean(axis=0)) < z * np.sqrt(sigma2 / N_SEEDS))
    # reported: s0^2 Q with redundancy 3N - 3; its mean over seeds is tight (~2 %)
    np.testing.assert_allclose(reported_var.mean(axis=0) / sigma2.mean(), 1.0, atol=0.12)
    assert np.ptp(reported_var, axis=1).max() < 1e-6 * reported_var.max()


@pytest.mark.parametrize("system, frame", [("bluh", "grid"), ("patb", "tangent")])
def test_reported_std_is_honest_for_isotropic_noise(system, frame):
    """With equal sigmas on every angle the body-frame error is isotropic, and the reported
    std must describe each component: the z-scores (x - e) / std have unit spread (two-sided)."""
    iso = (1e-4, 1e-4, 1e-4)  # rad
    errors, reported_var, theory_var = noisy_runs(system, frame, iso, iso)
    np.testing.assert_allclose(theory_var.mean(axis=0) / theory_var.mean(), 1.0, atol=0.02)  # isotropic indeed
    z = errors / np.sqrt(reported_var)
    lo, hi = chi2_band(z.size)
    assert lo < np.mean(z**2) < hi
    np.testing.assert_allclose(reported_var.mean() / theory_var.mean(), 1.0, atol=0.1)


def test_s0_is_the_rms_rotation_error_per_independent_equation():
    """Known per-photo rotation errors eps_i: sum |v|^2 = 2 sum |eps_i - mean|^2 exactly (first
    order), so s0^2 = 2 sum |eps_i - mean|^2 / (3N - 3)."""
    n = 28
    rng = np.random.default_rng(12)
    d = random_rotations(n, seed=13)
    eps = rng.standard_normal((n, 3)) * 1e-5
    # a small e: the symmetric second-order part of exp(-[e]x), |e|^4/2 per photo, stays negligible
    e = np.radians([0.02, -0.01, 0.03])
    b = exp_so3(-(e + eps)) @ d
    sol = linear.adjust(b, d)
    expected = 2.0 * np.sum((eps - eps.mean(axis=0)) ** 2) / (3 * n - 3)
    assert sol.s0**2 == pytest.approx(expected, rel=1e-2)
    np.testing.assert_allclose(sol.misalignment, e + eps.mean(axis=0), atol=1e-10)


def test_needs_a_photo():
    with pytest.raises(ValueError, match="at least one photo"):
        linear.adjust(np.zeros((0, 3, 3)), np.zeros((0, 3, 3)))


def test_calibrate_linear_wraps_the_adjustment():
    sim = lab.simulate_lab(np.random.default_rng(21))
    problem = calibration.make_problem(sim.ins, sim.photo, "bluh", "tangent", sim.origin)
    result = calibration.calibrate_linear(problem)
    sol = linear.adjust(problem.camera_body_from_object_photo, problem.body_from_object)
    np.testing.assert_array_equal(result.misalignment, sol.misalignment)
    np.testing.assert_array_equal(result.misalignment_cov, sol.covariance)
    assert result.misalignment_model == "first-order" and result.redundancy == 3 * 28 - 3
    np.testing.assert_allclose(result.residuals, problem.residuals(sol.misalignment, "first-order"), atol=0)
