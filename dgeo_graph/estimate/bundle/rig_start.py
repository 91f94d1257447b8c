"""Start values of a camera rig's bundle (:mod:`.rig`), as :mod:`.start` makes them for one
camera: the solver's pose blocks are the exposures (the INS record of an exposure's first
photo: the photos of one exposure share it), each photo's camera pose is its camera's
boresight and lever arm applied to it, the tie points are intersected from every camera's
undistorted rays (:func:`.start.point_values`), and the observations are the measured pixels
whitened by diag(1/σ) (the lens is in the model: :class:`.rig.RigModel`). A rig starts from
the INS/GNSS chain; every photo of a rig needs GNSS/INS terms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dgeo_graph.errors import DataError
from dgeo_graph.estimate.bundle import so3
from dgeo_graph.estimate.bundle.lens import lens_vector
from dgeo_graph.estimate.bundle.rig import CAMERA_BLOCK, ParameterPrior, Rig, RigModel
from dgeo_graph.estimate.bundle.start import StartValues, ins_photos, point_values, prior_information, roles
from dgeo_graph.geometry.rotations import nav_from_body
from dgeo_graph.georef.camera import IMAGE_FROM_CAMERA, Camera, image_from_body, normalised_from_pixels
from dgeo_graph.georef.misalignment import misalignment_matrix

__all__ = ["RigStart", "rig_start_values", "rig_priors", "extra_names", "UNIT_CAMERA"]

#: the camera of normalised coordinates (focal 1, principal point 0): the intersection of rays
#: of several cameras, each undistorted with its own lens first
UNIT_CAMERA = Camera(1.0, 1.0, 1.0, 0.0, 0.0)


@dataclass(frozen=True)
class RigStart:
    """A rig's bookkeeping in :class:`~.start.StartValues` (``rig``): the rig, ``obs_head``
    (M,) the camera of each observation of the problem, ``m`` (K, 3, 3) every camera's
    diag(1, −1, −1)·image_from_body, ``exposure_photo`` (E,) the first photo of each exposure
    (whose record the exposure's GNSS/INS rows, strip and motion are), ``extra_names`` the
    words of the global entries after the free ones (a GNSS bias's, the time offset)."""

    rig: Rig
    obs_head: np.ndarray
    m: np.ndarray
    exposure_photo: np.ndarray
    extra_names: tuple = ()

    def model(self, heads) -> RigModel:
        """The projection of observation rows of cameras ``heads``."""
        return RigModel(heads, len(self.rig.cameras))

    def variable_name(self, col, n_blocks, free) -> str:
        return self.rig.variable_name(col, n_blocks, free, self.extra_names)


def _camera_matrices(problem, rig):
    """(m (K, 3, 3), cam_from_body at the start (K, 3, 3))."""
    m = np.stack([IMAGE_FROM_CAMERA @ image_from_body(problem.convention.image_from_body, c.mounting_deg) for c in rig.cameras])
    start = np.stack([m[k] @ misalignment_matrix(np.asarray(c.misalignment, float), "exact") @ np.asarray(c.tilt, float).T for k, c in enumerate(rig.cameras)])
    return m, start


def _normalised(problem, rig):
    """Undistorted normalised coordinates (M, 2) of every observation (its camera's lens) and their σ (M, 2)."""
    head = rig.photo_camera[problem.obs_image]
    xy = np.empty((len(head), 2))
    sigma = np.asarray(problem.pixel_sigma, float).copy()
    for k, cam in enumerate(rig.cameras):
        rows = np.flatnonzero(head == k)
        if rows.size:
            xy[rows] = normalised_from_pixels(problem.pixels[rows], cam.camera)
            sigma[rows] /= float(cam.camera.focal)
    return xy, sigma


def rig_start_values(problem) -> StartValues:
    """The start values of ``problem`` (its ``rig`` set): see the module docstring."""
    rig = problem.rig
    warnings = []
    if problem.ins_photos is not None and not np.all(np.asarray(problem.ins_photos, bool)):
        raise DataError("every photo of a camera rig needs GNSS/INS terms (a rig starts from the INS chain)", key="start")
    rig.check_models()
    role, observed_role = roles(problem)
    sigma = np.asarray(problem.pixel_sigma, float)
    if not np.all(sigma > 0) or not np.all(np.isfinite(problem.pixels)):
        raise DataError("image observations need finite pixels and positive sigmas", key="image_sigma")
    n_exp = len(rig.exposure_ids)
    first = np.full(n_exp, -1, dtype=np.int64)
    for photo in range(len(problem.photo_ids) - 1, -1, -1):
        first[rig.photo_exposure[photo]] = photo
    if np.any(first < 0):
        raise DataError(f"exposure {rig.exposure_ids[int(np.flatnonzero(first < 0)[0])]} has no photo", key="exposure")
    m, cam_from_body = _camera_matrices(problem, rig)
    object_from_body = np.asarray(problem.object_from_nav, float)[first] @ nav_from_body(problem.roll[first], problem.pitch[first], problem.heading[first])
    r_bw = np.swapaxes(object_from_body, 1, 2)
    reference = np.asarray(problem.reference_object, float)[first]
    cameras = np.hstack([so3.vector_from_matrix(r_bw), -np.einsum("nij,nj->ni", r_bw, reference)])
    head, exposure = rig.photo_camera, rig.photo_exposure
    levers = np.stack([np.asarray(c.lever_arm, float) for c in rig.cameras])
    cam_rot = cam_from_body[head] @ r_bw[exposure]
    centres = reference[exposure] + np.einsum("nji,nj->ni", r_bw[exposure], levers[head])
    cam_t = -np.einsum("nij,nj->ni", cam_rot, centres)
    xy, xy_sigma = _normalised(problem, rig)
    pts = point_values(problem, cam_rot, cam_t, UNIT_CAMERA, xy, xy_sigma, role, observed_role, warnings)
    ins = ins_photos(problem)
    att, pos = prior_information(problem, ins)
    whitening = np.zeros((len(sigma), 2, 2))
    whitening[:, 0, 0], whitening[:, 1, 1] = 1.0 / sigma[:, 0], 1.0 / sigma[:, 1]
    with np.errstate(divide="ignore"):  # so3's unselected small-angle branch divides by w = 0 at 180 deg
        blocks = [np.concatenate([so3.vector_from_matrix(cam_from_body[k]), levers[k], lens_vector(c.camera)]) for k, c in enumerate(rig.cameras)]
    obs_block = exposure[problem.obs_image]
    return StartValues(
        cameras=cameras,
        ins_body_from_object=r_bw,
        attitude_sqrt_info=att[first],
        position_sqrt_info=None if pos is None else pos[first],
        intrinsics=np.zeros(4),
        m=m,
        globals_full=np.concatenate(blocks),
        free=rig.free_columns(),
        **{k: v for k, v in pts.items() if k not in ("first_camera", "w_points")},
        weighted_camera=np.array([exposure[pts["first_camera"][int(i)]] for i in pts["w_points"]], dtype=np.int64),
        ideal=np.array(problem.pixels, dtype=float),
        whitening=whitening,
        warnings=warnings,
        ins_photos=np.arange(n_exp),
        obs_block=obs_block,
        reference=reference,
        rig=RigStart(rig, head[problem.obs_image], m, first, extra_names(problem)),
    )


def extra_names(problem) -> tuple:
    """The words of the global entries after a rig's free ones: a GNSS bias's, the time offset."""
    bias = problem.gnss_bias
    names = () if bias is None else tuple(bias.parameter_name(j) for j in range(bias.size))
    return names + (("the time offset (latency)",) if problem.latency is not None else ())


def rig_priors(sv) -> list:
    """:class:`~.rig.ParameterPrior` blocks of the cameras with a-priori σ of their start
    boresight (about the image axes of eq. 4: L = diag(1/σ)·Mᵀ on the left tangent of b) or
    lever arm, for the estimated ones."""
    rig, free = sv.rig.rig, list(sv.free)
    out = []
    for k, cam in enumerate(rig.cameras):
        base = k * CAMERA_BLOCK
        for first, sigma, rotation in ((0, cam.misalignment_sigma, True), (3, cam.lever_arm_sigma, False)):
            cols = [base + first + i for i in range(3)]
            if sigma is None or not all(c in free for c in cols):
                continue
            s = np.asarray(sigma, float)
            if not np.all(s > 0):
                raise DataError(f"camera {cam.id}: the a-priori sigmas must be > 0", key="cameras")
            info = np.diag(1.0 / s) @ (sv.rig.m[k].T if rotation else np.eye(3))
            out.append(ParameterPrior([free.index(c) for c in cols], sv.globals_full[cols], info, len(free), rotation))
    return out
