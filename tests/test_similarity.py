"""The closed-form 7-parameter similarity (dgeo_graph.estimate.similarity): a known
similarity recovered (noise-free to 1e-9; with noise the residual RMS in the band the noise
predicts), the rotation equal to scipy's Rotation.align_vectors, reflections refused, and
the degenerate point sets as one-line errors."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dgeo_graph.errors import DataError
from dgeo_graph.estimate.similarity import similarity_from_points

ATOL_M = 1e-9  # 1 nm


def _known(rng, n=12):
    rotation = Rotation.random(random_state=rng).as_matrix()
    scale, shift = 37.5, np.array([412.0, -250.0, 312.0])  # tangent-plane sizes
    source = rng.normal(size=(n, 3)) * [50.0, 30.0, 5.0]
    return source, scale, rotation, shift, scale * source @ rotation.T + shift


def test_noise_free_similarity_is_recovered():
    rng = np.random.default_rng(1)
    source, scale, rotation, shift, target = _known(rng)
    sim = similarity_from_points(source, target)
    assert abs(sim.scale - scale) < 1e-12 * scale
    np.testing.assert_allclose(sim.rotation, rotation, atol=1e-12)
    np.testing.assert_allclose(sim.translation, shift, atol=ATOL_M)
    np.testing.assert_allclose(sim.apply(source), target, atol=ATOL_M)
    assert sim.rms < ATOL_M and sim.max_residual < ATOL_M


def test_three_points_suffice_and_the_inverse_composes():
    rng = np.random.default_rng(2)
    source, scale, rotation, shift, target = _known(rng, n=3)
    sim = similarity_from_points(source, target)
    back = similarity_from_points(target, source)
    assert abs(sim.scale * back.scale - 1) < 1e-12
    np.testing.assert_allclose(back.rotation @ sim.rotation, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(back.apply(sim.apply(source)), source, atol=1e-9)


def test_with_noise_the_residual_rms_is_in_its_band():
    """Gaussian noise sigma on the target: E[rms^2] = 3 sigma^2 (n - 7/3) / n (7 parameters
    from 3n coordinates); over 200 points the rms lies within 10 % of it."""
    rng = np.random.default_rng(3)
    n, sigma = 200, 0.05
    source, scale, rotation, shift, target = _known(rng, n=n)
    sim = similarity_from_points(source, target + rng.normal(scale=sigma, size=target.shape))
    expected = sigma * np.sqrt(3 * (n - 7 / 3) / n)
    assert 0.9 * expected < sim.rms < 1.1 * expected, (sim.rms, expected)
    assert sim.max_residual >= sim.rms and sim.residuals.shape == (n, 3)
    angle = np.linalg.norm(Rotation.from_matrix(sim.rotation.T @ rotation).as_rotvec())
    assert angle < 1e-3 and abs(sim.scale / scale - 1) < 1e-3


def test_rotation_equals_scipy_align_vectors():
    """With the scale known to be 1 and the centroids removed, Umeyama's rotation is Kabsch's:
    scipy's align_vectors (a, b) gives the rotation that takes b onto a."""
    rng = np.random.default_rng(4)
    source, _, rotation, _, _ = _known(rng, n=30)
    target = source @ rotation.T + rng.normal(scale=0.3, size=source.shape)
    sim = similarity_from_points(source, target)
    ref, _ = Rotation.align_vectors(target - target.mean(0), source - source.mean(0))
    np.testing.assert_allclose(sim.rotation, ref.as_matrix(), atol=1e-10)


def test_a_mirrored_target_gives_a_rotation_not_a_reflection():
    rng = np.random.default_rng(5)
    source = rng.normal(size=(10, 3)) * [10.0, 8.0, 6.0]
    sim = similarity_from_points(source, source * [1.0, 1.0, -1.0])
    assert abs(np.linalg.det(sim.rotation) - 1) < 1e-12
    np.testing.assert_allclose(sim.rotation @ sim.rotation.T, np.eye(3), atol=1e-12)
    assert sim.rms > 1.0  # a mirror image cannot be fitted by a rotation


@pytest.mark.parametrize(
    "source, match",
    [
        (np.array([[0.0, 0, 0], [1, 1, 1]]), "at least 3"),
        (np.array([[0.0, 0, 0], [1, 2, 3], [2, 4, 6], [3, 6, 9]]), "lie on a line"),
        (np.ones((4, 3)), "coincide"),
        (np.array([[0.0, 0, 0], [1, 0, 0], [np.nan, 1, 0]]), "non-finite"),
    ],
)
def test_degenerate_point_sets_are_one_line_errors(source, match):
    target = np.nan_to_num(source) * 2.0 + np.array([0.0, 1.0, 2.0])
    with pytest.raises(DataError, match=match) as info:
        similarity_from_points(source, target)
    assert "\n" not in str(info.value)


def test_collinear_target_is_refused_too():
    source = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.5]])
    target = np.array([[0.0, 0, 0], [1, 1, 1], [2, 2, 2], [3, 3, 3]])
    with pytest.raises(DataError, match="target positions lie on a line"):
        similarity_from_points(source, target)
    with pytest.raises(DataError, match="one shape"):
        similarity_from_points(source, target[:3])
