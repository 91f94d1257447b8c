"""Several cameras on one INS (a rig: oblique heads, twin nadir heads, multispectral heads).

Every camera c has its own boresight b_c = Log(cam_from_body_c), lever arm l_c (INS body
frame, from the reference point to its projection centre) and lens (:mod:`.lens`); the INS
body pose is one per *exposure* (the photos the rig took at one instant share it):

    P = R(b_c)·(R·X + t − l_c),  pixel = lens_c(P)     (R, t: body_from_object of the exposure)

**The parameter blocks.** The solver's global block is the concatenation of one block per
camera, :data:`CAMERA_BLOCK` = 16 entries ``[b (3), l (3), focal, cx, cy, k1, k2, k3, p1,
p2, b1, b2]`` (:data:`BLOCK_PARAMETERS`); of it only the estimated entries are variables
(``free``, indices into the concatenation), the rest held at their values. A new parameter
block (e.g. a GNSS antenna bias or a time latency, per camera or per block) is added by
(1) appending its entries to :data:`BLOCK_PARAMETERS` (per camera) or after the cameras'
blocks (global: give :class:`Rig` a count of extra entries), (2) giving :class:`RigModel`
their Jacobian columns (d pixel / d entry; zero where an observation does not depend on
it) and :meth:`RigModel.retract_globals` their retraction (Euclidean: nothing to do),
(3) naming them in :meth:`Rig.parameter_name` and choosing them in :meth:`Rig.free_columns`
from setting 'estimate'; the solver, the covariances and the determinacy checks take every
free column alike. A block that enters through the body pose and not the image (a position
bias seen by the GNSS prior) is a prior block's global columns instead
(:class:`ParameterPrior` shows the interface): the GNSS shift and drift per strip
(:mod:`.gnss_bias`) and the time offset (:mod:`.latency`) are such entries after the free
ones, acting on the exposures' GNSS and INS rows (one record per exposure).

``--estimate`` names apply to every camera (``focal``) or to one (``focal@oblique_left``);
a camera's lens entries are only those of its model (:data:`.lens.MODEL_PARAMETERS`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dgeo_graph.errors import DataError

from . import so3
from .lens import LENS_GROUPS, LENS_NAMES, LENS_PARAMETERS, MODEL_PARAMETERS, lens_jacobians, lens_pixels
from .models import cross_rows, gather_rows, left_jacobian_inverse, retract_pose_columns, row_times_rotation, world_to_camera

__all__ = ["RigCamera", "Rig", "RigModel", "ParameterPrior", "CAMERA_BLOCK", "BLOCK_PARAMETERS", "split_estimate", "RIG_ESTIMABLE"]

#: the entries of one camera's block of the global parameters
BLOCK_PARAMETERS = ("b_x", "b_y", "b_z", "l_x", "l_y", "l_z", *LENS_PARAMETERS)
CAMERA_BLOCK = len(BLOCK_PARAMETERS)
#: setting 'estimate' names a rig takes (each alone or as name@camera)
RIG_ESTIMABLE = ("misalignment", "lever-arm", *LENS_GROUPS)
_LONG = ("the misalignment e_x", "the misalignment e_y", "the misalignment e_z", "the lever arm x", "the lever arm y", "the lever arm z")


@dataclass(frozen=True)
class RigCamera:
    """One camera of a rig: ``id``, ``camera`` (:class:`~dgeo_graph.georef.camera.Camera`),
    ``mounting_deg`` (the turn about the camera axis), ``tilt``, start ``misalignment`` [rad] (paper eq. 4, exact) and ``lever_arm`` [m],
    ``estimate`` (names of :data:`RIG_ESTIMABLE`) and the a-priori σ of the start values, if
    known (``misalignment_sigma`` [rad], ``lever_arm_sigma`` [m]: then a prior on them)."""

    id: str
    camera: object
    mounting_deg: int = 0
    misalignment: np.ndarray = field(default_factory=lambda: np.zeros(3))
    lever_arm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    estimate: frozenset = frozenset({"misalignment", "lever-arm"})
    misalignment_sigma: np.ndarray | None = None
    lever_arm_sigma: np.ndarray | None = None
    #: body_from_head (3, 3): the head's nominal attitude in the body frame (an oblique head's
    #: 45°); cam_from_body = diag(1, −1, −1)·image_from_body(mounting)·R(e)·tiltᵀ, so that e is
    #: the boresight in the head's own frame (the one-camera e where tilt = I)
    tilt: np.ndarray = field(default_factory=lambda: np.eye(3))


def split_estimate(names, camera_ids, models=None) -> dict:
    """{camera id: frozenset of names} from setting 'estimate' (a bare name for every camera,
    ``name@camera`` for one); DataError (key ``estimate``) naming an unknown name or camera.
    With ``models`` ({camera id: camera model}) a bare lens group goes to the cameras whose
    model has it (an error where none has it); ``name@camera`` always to its camera (and
    :meth:`Rig.check_models` refuses it where the model lacks it)."""
    out = {c: set() for c in camera_ids}
    for entry in names:
        name, _, cam = str(entry).partition("@")
        if name not in RIG_ESTIMABLE:
            raise DataError(f"cannot estimate {name}; choose from {', '.join(RIG_ESTIMABLE)} (each alone or as name@camera)", key="estimate")
        if cam and cam not in out:
            raise DataError(f"'{entry}': no camera {cam!r} in the block (cameras: {', '.join(camera_ids)})", key="estimate")
        targets = [cam] if cam else list(camera_ids)
        if not cam and models is not None and name in LENS_GROUPS:
            targets = [c for c in camera_ids if any(p in MODEL_PARAMETERS[models[c]] for p in LENS_GROUPS[name])]
            if not targets:
                raise DataError(
                    f"cannot estimate {name}: no camera's model has it (models: {', '.join(sorted(set(models.values())))}; use camera model brown)",
                    key="estimate",
                )
        for c in targets:
            out[c].add(name)
    return {c: frozenset(v) for c, v in out.items()}


@dataclass(frozen=True)
class Rig:
    """The cameras of a block and which photo is which: ``photo_camera`` (N,) index into
    ``cameras``, ``photo_exposure`` (N,) index into ``exposure_ids`` (photos of one exposure
    share the INS pose)."""

    cameras: tuple
    photo_camera: np.ndarray
    photo_exposure: np.ndarray
    exposure_ids: tuple

    @property
    def ids(self) -> tuple:
        return tuple(c.id for c in self.cameras)

    def free_columns(self) -> np.ndarray:
        """Indices into the concatenated blocks of the estimated entries (ascending)."""
        free = []
        for k, cam in enumerate(self.cameras):
            has = MODEL_PARAMETERS[cam.camera.model]
            cols = set()
            if "misalignment" in cam.estimate:
                cols |= {0, 1, 2}
            if "lever-arm" in cam.estimate:
                cols |= {3, 4, 5}
            for group, params in LENS_GROUPS.items():
                if group in cam.estimate:
                    cols |= {6 + LENS_PARAMETERS.index(p) for p in params if p in has}
            free += [k * CAMERA_BLOCK + c for c in sorted(cols)]
        return np.asarray(free, dtype=np.int64)

    def check_models(self) -> None:
        """DataError naming a camera whose model has none of an estimated lens group."""
        for cam in self.cameras:
            has = MODEL_PARAMETERS[cam.camera.model]
            for group, params in LENS_GROUPS.items():
                if group in cam.estimate and not any(p in has for p in params):
                    raise DataError(
                        f"cannot estimate {group} of camera {cam.id}: its model {cam.camera.model!r} has {', '.join(has)} (use camera model brown)",
                        key="estimate",
                    )

    def parameter_name(self, index: int) -> str:
        """The words of entry ``index`` of the concatenated blocks."""
        cam, j = divmod(int(index), CAMERA_BLOCK)
        what = _LONG[j] if j < 6 else LENS_NAMES[LENS_PARAMETERS[j - 6]]
        return f"{what} of camera {self.cameras[cam].id}"

    def variable_name(self, col: int, n_blocks: int, free, extra_names=()) -> str:
        """The words of reduced column ``col`` (poses of ``n_blocks`` exposures, then ``free``,
        then the global entries after them, named ``extra_names``: a GNSS bias, a time offset)."""
        if col < 6 * n_blocks:
            return f"the pose of exposure {self.exposure_ids[col // 6]}"
        k = col - 6 * n_blocks
        if k >= len(free):
            return extra_names[k - len(free)]
        return self.parameter_name(int(np.asarray(free)[k]))


class RigModel:
    """The rig's projection (module docstring) for observation rows whose cameras are
    ``heads`` (M,): the solver's model interface (:mod:`.models`) with camera blocks
    body_from_object [w, t] (6) and the global block of :data:`CAMERA_BLOCK` entries per
    camera; pixels (2, M) as measured (distorted), depth P.z. Every call must pass exactly
    ``len(heads)`` observations, in the order of ``heads``."""

    camera_dim = 6

    def __init__(self, heads, n_cameras: int):
        self.heads = np.asarray(heads, dtype=np.int64)
        self.n_cameras = int(n_cameras)
        self.global_dim = CAMERA_BLOCK * self.n_cameras

    def _camera_frame(self, cameras, points, globals_, camera_index, point_index):
        if len(camera_index) != len(self.heads):
            raise ValueError("RigModel: the observations must be those of its heads")
        rotation, rotated, p_body = world_to_camera(cameras, points, camera_index, point_index)
        g = np.asarray(globals_, dtype=np.float64).reshape(self.n_cameras, CAMERA_BLOCK)
        bore = gather_rows(so3.matrix_from_vector(g[:, :3]).reshape(-1, 9), self.heads)  # (9, M) row-major R(b_c)
        q = p_body - gather_rows(g[:, 3:6], self.heads)
        p_cam = np.empty_like(q)
        for i in range(3):
            p_cam[i] = bore[3 * i] * q[0] + bore[3 * i + 1] * q[1] + bore[3 * i + 2] * q[2]
        return rotation, rotated, bore, p_cam, gather_rows(g[:, 6:], self.heads)

    def project(self, cameras, points, globals_, camera_index, point_index):
        """Pixels (2, M) and depths (M,)."""
        _, _, _, p_cam, lens = self._camera_frame(cameras, points, globals_, camera_index, point_index)
        return lens_pixels(p_cam, lens), p_cam[2]

    def linearize(self, cameras, points, globals_, camera_index, point_index):
        """Pixels, depths and the Jacobians (2, 6, M), (2, 3, M), (2, 16·K, M): the global
        columns of an observation are its camera's block (zero elsewhere)."""
        rotation, rotated, bore, p_cam, lens = self._camera_frame(cameras, points, globals_, camera_index, point_index)
        pixels, d_point, d_lens = lens_jacobians(p_cam, lens)
        m = len(self.heads)
        j_camera = np.empty((2, 6, m))
        j_point = np.empty((2, 3, m))
        block = np.empty((2, CAMERA_BLOCK, m))
        gb = np.empty((3, m))
        for row in range(2):
            h = d_point[row]  # d pixel / d P (camera frame)
            for j in range(3):  # d pixel / d P_body = hᵀ·R(b)
                gb[j] = h[0] * bore[j] + h[1] * bore[3 + j] + h[2] * bore[6 + j]
            cross_rows(rotated, gb, j_camera[row, 0:3])
            j_camera[row, 3:6] = gb
            row_times_rotation(gb, rotation, j_point[row])
            cross_rows(p_cam, h, block[row, 0:3])  # −hᵀ[P]× (b on the left)
            block[row, 3:6] = -gb
            block[row, 6:] = d_lens[row]
        j_global = np.zeros((2, self.global_dim, m))
        cols = self.heads[None, :] * CAMERA_BLOCK + np.arange(CAMERA_BLOCK)[:, None]  # (16, M)
        obs = np.broadcast_to(np.arange(m), cols.shape)
        for row in range(2):
            j_global[row][cols, obs] = block[row]
        return pixels, p_cam[2], j_camera, j_point, j_global

    def retract_cameras(self, cameras, delta):
        """Cameras moved by delta (C, 6): rotation on the left, translation added."""
        return retract_pose_columns(cameras, delta)

    def retract_globals(self, globals_, delta):
        """Every camera's b on the left, the rest of its block added."""
        g = np.asarray(globals_, dtype=np.float64).reshape(self.n_cameras, CAMERA_BLOCK)
        d = np.asarray(delta, dtype=np.float64).reshape(self.n_cameras, CAMERA_BLOCK)
        return retract_pose_columns(g, d).ravel()


class ParameterPrior:
    """A prior on some free globals (the a-priori σ of a camera's start boresight or lever
    arm): r = L·(θ ⊖ θ₀) over ``where`` (k,) positions in the free globals; with
    ``rotation`` the three are a boresight b compared by Log(R(b)·R(b₀)ᵀ)."""

    def __init__(self, where, target, sqrt_information, dg: int, rotation: bool = False):
        self.where = np.asarray(where, dtype=np.int64)
        self.target = np.asarray(target, dtype=np.float64)
        self.sqrt_information = np.asarray(sqrt_information, dtype=np.float64)
        self.dg, self.rotation = int(dg), bool(rotation)

    def _error(self, globals_):
        value = np.asarray(globals_, dtype=np.float64)[self.where]
        if not self.rotation:
            return value - self.target, np.eye(len(self.where))
        q = so3.quaternion_multiply(so3.quaternion_from_vector(value), so3.quaternion_from_vector(-self.target))
        error = so3.vector_from_quaternion(q)
        return error, left_jacobian_inverse(error)

    def residuals(self, cameras, globals_):
        """Whitened residuals (1, k)."""
        return (self.sqrt_information @ self._error(globals_)[0])[None, :]

    def linearize(self, cameras, globals_):
        """(None, r (1, k), None, J_global (1, k, dg))."""
        error, d_error = self._error(globals_)
        jac = np.zeros((len(self.where), self.dg))
        jac[:, self.where] = self.sqrt_information @ d_error
        return None, (self.sqrt_information @ error)[None, :], None, jac[None, :, :]
