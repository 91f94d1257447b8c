"""Camera self-calibration in the integrated bundle: the intrinsics as global parameters.

The bundle has one camera, so its intrinsics are shared by every observation: they are
columns of the solver's global block, after the boresight b and the lever arm l:
``[b (3), l (3), focal, cx, cy, k1, k2, p1, p2]`` (:data:`FULL_GLOBALS` = 13; only the
estimated ones are variables, the rest held at the camera's values). ``--estimate`` names
groups: ``focal`` (f), ``principal-point`` (cx, cy), ``radial`` (k1, k2), ``tangential``
(p1, p2); a group the camera model lacks (:data:`MODEL_INTRINSICS`) is refused by name.

:class:`CalibratedRigModel` projects into *distorted* pixels with the intrinsics as variables
(the model of :mod:`dgeo_graph.georef.camera`, OpenCV's and GTSAM Cal3DS2's with fx = fy = f
and no skew): with (x, y) = (P.x/P.z, P.y/P.z) of P = R(b)·(R·X + t − l),

    r² = x² + y²,  g = 1 + k1 r² + k2 r⁴,
    x_d = x g + 2 p1 x y + p2 (r² + 2x²),  y_d = y g + p1 (r² + 2y²) + 2 p2 x y,
    u = f x_d + cx,  v = f y_d + cy  [px],

with analytic Jacobians vectorised over the observations (tested against central
differences). The observations are then the measured pixels whitened by diag(1/σ); without
an estimated intrinsic the bundle keeps its fast path (pixels undistorted once,
:mod:`.start`).

The solver stays our Schur-complement LM (:mod:`.schur`); GTSAM's calibrated projection
(``GeneralSFMFactor2Cal3DS2`` / ``Cal3_S2``, ``PinholeCameraCal3DS2.project`` with its
calibration Jacobian) is the independent check of this model's cost and Jacobians in the
tests, not the solver (GTSAM in the loop was 2.4-4.6× slower than Ceres, docs/design.md §4.4).

Determinacy of the intrinsics (:func:`check_intrinsics`): an intrinsic's variance inflation
VIF = Q_kk·(JᵀJ)_kk (Q the a-priori covariance after every other unknown is adjusted, JᵀJ
before any elimination; VIF = 1/(1 − R²), R its multiple correlation with all other unknowns)
of :data:`UNDETERMINED_VIF` or more, or a singular normal matrix whose calibration marginal
has a direction below :data:`UNDETERMINED_EIGENVALUE`, is an EstimationError naming it; an
intrinsic whose σ moves an image corner by more than :data:`WEAK_CORNER_RAD` of view angle
(σ·|∂pixel/∂θ| at the worst corner > f·WEAK_CORNER_RAD px; 1 mrad is 0.7 m on the ground from
700 m) is weakly determined: a warning naming it, with its σ, its VIF and its strongest
correlation (the σ alone decides: a VIF of 1e5 with σ_f = 1 px on 1 600 photos is no warning).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from dgeo_graph.errors import DataError, EstimationError

from . import so3
from .models import cross_rows, retract_pose_columns, row_times_rotation, world_to_camera

__all__ = [
    "INTRINSIC_GROUPS",
    "INTRINSIC_PARAMETERS",
    "MODEL_INTRINSICS",
    "FULL_GLOBALS",
    "CalibratedRigModel",
    "intrinsic_columns",
    "check_camera_model",
    "camera_vector",
    "adjusted_camera",
    "parameter_name",
    "CALIBRATION_LABELS",
    "check_intrinsics",
    "corner_sensitivity",
]

#: the intrinsic parameters in the global block's order, after [b, l]
INTRINSIC_PARAMETERS = ("focal", "cx", "cy", "k1", "k2", "p1", "p2")
#: --estimate groups -> indices into INTRINSIC_PARAMETERS
INTRINSIC_GROUPS = {"focal": (0,), "principal-point": (1, 2), "radial": (3, 4), "tangential": (5, 6)}
#: the groups each camera model has
MODEL_INTRINSICS = {
    "pinhole": ("focal", "principal-point"),
    "radial": ("focal", "principal-point", "radial"),
    "opencv": ("focal", "principal-point", "radial", "tangential"),
}
#: length of the full global block with intrinsics: [b, l] + INTRINSIC_PARAMETERS
FULL_GLOBALS = 6 + len(INTRINSIC_PARAMETERS)
#: units of the intrinsics (as BUNDLE.json labels them)
INTRINSIC_UNITS = {"focal": "px", "cx": "px", "cy": "px", "k1": "1", "k2": "1", "p1": "1", "p2": "1"}
_LONG_NAMES = {
    "focal": "the focal length",
    "cx": "the principal point cx",
    "cy": "the principal point cy",
    "k1": "the radial distortion k1",
    "k2": "the radial distortion k2",
    "p1": "the tangential distortion p1",
    "p2": "the tangential distortion p2",
}
#: variance inflation from which an intrinsic is undetermined (σ inflated ≥ 10⁴× by the
#: other unknowns; multiple correlation ≥ 1 − 5e-9)
UNDETERMINED_VIF = 1e8
#: a direction of the calibration marginal (correlation form) below this eigenvalue is
#: undetermined (the same bound as the VIF: 1/UNDETERMINED_VIF)
UNDETERMINED_EIGENVALUE = 1.0 / UNDETERMINED_VIF
#: an intrinsic is weakly determined when its σ moves an image corner by more than this view
#: angle [rad] (f·WEAK_CORNER_RAD pixels)
WEAK_CORNER_RAD = 1e-3
#: |correlation| from which a partner is named beside an undetermined intrinsic
PARTNER_CORRELATION = 0.99
#: labels of the full block's parameters as results carry them (e = the misalignment of paper eq. 4)
CALIBRATION_LABELS = ("e_x [rad]", "e_y [rad]", "e_z [rad]", "l_x [m]", "l_y [m]", "l_z [m]", "focal [px]", "cx [px]", "cy [px]", "k1", "k2", "p1", "p2")
_CALIBRATION_NAMES = ("the misalignment e_x", "the misalignment e_y", "the misalignment e_z", "the lever arm x", "the lever arm y", "the lever arm z")


def intrinsic_columns(estimate) -> tuple:
    """Indices into :data:`INTRINSIC_PARAMETERS` of the estimated groups (sorted)."""
    return tuple(sorted(i for g in estimate if g in INTRINSIC_GROUPS for i in INTRINSIC_GROUPS[g]))


def check_camera_model(estimate, camera) -> None:
    """DataError (key ``estimate``) naming an estimated intrinsic the camera model lacks."""
    lacking = [g for g in INTRINSIC_GROUPS if g in estimate and g not in MODEL_INTRINSICS[camera.model]]
    if lacking:
        has = ", ".join(MODEL_INTRINSICS[camera.model])
        better = "opencv" if "tangential" in lacking else "radial or opencv"
        raise DataError(
            f"cannot estimate {', '.join(lacking)}: the camera model is {camera.model!r}, which has {has} (use camera model {better})", key="estimate"
        )


def camera_vector(camera) -> np.ndarray:
    """[focal, cx, cy, k1, k2, p1, p2] (7,) of a :class:`~dgeo_graph.georef.camera.Camera`."""
    return np.array([camera.focal, camera.cx, camera.cy, *camera.distortion], dtype=np.float64)


def adjusted_camera(camera, vector):
    """The camera with the intrinsics of ``vector`` (7,) (distortion only where its model has it)."""
    v = [float(x) for x in vector]
    changes = dict(focal=v[0], cx=v[1], cy=v[2])
    if camera.model in ("radial", "opencv"):
        changes.update(k1=v[3], k2=v[4])
    if camera.model == "opencv":
        changes.update(p1=v[5], p2=v[6])
    return dataclasses.replace(camera, **changes)


def parameter_name(index: int) -> str:
    """The words of global parameter ``index`` of the full block [b, l, intrinsics]."""
    return _CALIBRATION_NAMES[index] if index < 6 else _LONG_NAMES[INTRINSIC_PARAMETERS[index - 6]]


class CalibratedRigModel:
    """Rig projection with the intrinsics as globals (module docstring); the solver's model
    interface (:mod:`.models`): camera block body_from_world [w, t] (6), global block
    [b, l, focal, cx, cy, k1, k2, p1, p2] (13), pixels (2, N) distorted, depth P.z."""

    camera_dim = 6
    global_dim = FULL_GLOBALS

    @staticmethod
    def _camera_frame(cameras, points, globals_, camera_index, point_index):
        rotation, rotated, p_body = world_to_camera(cameras, points, camera_index, point_index)
        boresight = so3.matrix_from_vector(globals_[:3])
        return rotation, rotated, boresight, boresight @ (p_body - np.asarray(globals_[3:6], float)[:, None])

    @staticmethod
    def _image(p_cam, globals_):
        """Normalised x, y, 1/z, r², g and the pixels (2, N)."""
        f, cx, cy, k1, k2, p1, p2 = (float(v) for v in globals_[6:13])
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_z = 1.0 / p_cam[2]
        x, y = p_cam[0] * inv_z, p_cam[1] * inv_z
        xy = x * y
        r2 = x * x + y * y
        g = 1.0 + r2 * (k1 + k2 * r2)
        xd = x * g + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x * x)
        yd = y * g + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * xy
        return x, y, inv_z, r2, g, xd, yd, np.stack([f * xd + cx, f * yd + cy])

    def project(self, cameras, points, globals_, camera_index, point_index):
        """Pixels (2, N) and depths (N,) of the observations."""
        p_cam = self._camera_frame(cameras, points, globals_, camera_index, point_index)[3]
        return self._image(p_cam, globals_)[-1], p_cam[2]

    def linearize(self, cameras, points, globals_, camera_index, point_index):
        """Pixels, depths and the Jacobians (2, 6, N), (2, 3, N), (2, 13, N).

        d pixel / d P = f·J_d·(1/z)·[I | −(x, y)] (J_d = d(x_d, y_d)/d(x, y)); the camera,
        point, boresight and lever-arm columns follow it as in the pinhole rig model."""
        rotation, rotated, boresight, p_cam = self._camera_frame(cameras, points, globals_, camera_index, point_index)
        x, y, inv_z, r2, g, xd, yd, pixels = self._image(p_cam, globals_)
        f, _, _, k1, k2, p1, p2 = (float(v) for v in globals_[6:13])
        n = len(camera_index)
        dg = 2.0 * (k1 + 2.0 * k2 * r2)
        xy = x * y
        jd = (
            (g + dg * x * x + 2.0 * p1 * y + 6.0 * p2 * x, dg * xy + 2.0 * p1 * x + 2.0 * p2 * y),
            (dg * xy + 2.0 * p1 * x + 2.0 * p2 * y, g + dg * y * y + 6.0 * p1 * y + 2.0 * p2 * x),
        )
        fz = f * inv_z
        j_camera = np.empty((2, 6, n))
        j_point = np.empty((2, 3, n))
        j_global = np.empty((2, FULL_GLOBALS, n))
        for row, (a, b) in enumerate(jd):
            h = np.stack([fz * a, fz * b, -fz * (a * x + b * y)])  # d pixel / d P (camera frame)
            gb = boresight.T @ h  # d pixel / d P_body
            cross_rows(rotated, gb, j_camera[row, 0:3])
            j_camera[row, 3:6] = gb
            row_times_rotation(gb, rotation, j_point[row])
            cross_rows(p_cam, h, j_global[row, 0:3])  # −hᵀ[P]× (b on the left)
            j_global[row, 3:6] = -gb
        fr2 = f * r2
        j_global[0, 6], j_global[1, 6] = xd, yd
        j_global[0, 7], j_global[1, 7] = 1.0, 0.0
        j_global[0, 8], j_global[1, 8] = 0.0, 1.0
        j_global[0, 9], j_global[1, 9] = fr2 * x, fr2 * y
        j_global[0, 10], j_global[1, 10] = fr2 * r2 * x, fr2 * r2 * y
        j_global[0, 11], j_global[1, 11] = 2.0 * f * xy, f * (r2 + 2.0 * y * y)
        j_global[0, 12], j_global[1, 12] = f * (r2 + 2.0 * x * x), 2.0 * f * xy
        return pixels, p_cam[2], j_camera, j_point, j_global

    def retract_cameras(self, cameras, delta):
        """Cameras moved by the tangent step delta (C, 6): rotation on the left, rest added."""
        return retract_pose_columns(cameras, delta)

    def retract_globals(self, globals_, delta):
        """The global block moved by delta (13,): b on the left, the rest added."""
        return retract_pose_columns(np.asarray(globals_)[None, :], np.asarray(delta)[None, :])[0]


# --------------------------------------------------------------------------------------
# Determinacy of the intrinsics
# --------------------------------------------------------------------------------------

_HINT = "estimate fewer intrinsics, or add what separates them (GNSS positions, height differences in the scene, strips flown in opposite directions)"


def information_diagonal(model, priors, cameras, points, globals_) -> np.ndarray:
    """diag(JᵀJ) (dg,) of the global columns before any elimination: the image rows of
    ``model`` and the prior blocks' global rows."""
    jg = model.linearize(cameras, points, globals_, model.camera_index, model.point_index)[4]
    out = np.zeros(model.global_dim) if jg is None else np.einsum("kgn,kgn->g", jg, jg)
    for prior in priors:
        j = prior.linearize(cameras, globals_)[3]
        if j is not None:
            out = out + np.einsum("mkg,mkg->g", j, j)
    return out


def _with_units(value: float, name: str) -> str:
    unit = INTRINSIC_UNITS[name]
    return f"{value:.3g} px" if unit == "px" else f"{value:.3g}"


def _undetermined(names_first, others, detail):
    also = f" (together with {', '.join(others)})" if others else ""
    return EstimationError(f"not determined by the block: {', '.join(names_first)}{also}; {detail}: {_HINT}", key="estimate")


def corner_sensitivity(full_globals, width: float, height: float) -> np.ndarray:
    """|∂pixel/∂θ| (13,) of each parameter of the full block at the worst image corner (the
    intrinsics' entries; zeros for b and l), from :class:`CalibratedRigModel` at the corners'
    normal rays (distortion ignored in placing them: a bound, not a measurement)."""
    g = np.array(full_globals, dtype=float)
    g[:6] = 0.0
    f, cx, cy = g[6:9]
    corners = np.array([[(u - cx) / f, (v - cy) / f, 1.0] for u in (0.0, width) for v in (0.0, height)])
    idx = np.zeros(4, dtype=np.int64)
    jg = CalibratedRigModel().linearize(np.zeros((1, 6)), corners, g, idx, np.arange(4))[4]
    out = np.max(np.hypot(jg[0], jg[1]), axis=1)
    out[:6] = 0.0
    return out


def check_intrinsics(q_gg, information, free, warnings=None, corner=None, focal=None) -> None:
    """EstimationError naming an undetermined intrinsic; with a ``warnings`` list, a line for
    each weakly determined one (module docstring). ``q_gg`` (dg, dg) the a-priori covariance
    of the free globals, ``information`` (dg,) diag(JᵀJ) of them, ``free`` (dg,) their
    indices into the full block [b, l, intrinsics]; ``corner`` (13,) the
    :func:`corner_sensitivity` and ``focal`` [px] for the warnings."""
    free = np.asarray(free, dtype=np.int64)
    q = np.asarray(q_gg, float)
    var = np.diag(q)
    with np.errstate(invalid="ignore", divide="ignore"):
        vif = var * np.asarray(information, float)
        std = np.sqrt(np.clip(var, 0.0, None))
        corr = q / np.outer(std, std)
    intrinsic = np.flatnonzero(free >= 6)
    bad = [k for k in intrinsic if not vif[k] < UNDETERMINED_VIF]
    if bad:
        partners = {int(j) for k in bad for j in np.flatnonzero(np.abs(corr[k]) > PARTNER_CORRELATION) if j not in bad}
        raise _undetermined(
            [parameter_name(int(free[k])) for k in bad],
            [parameter_name(int(free[j])) for j in sorted(partners)],
            f"its variance is inflated {np.nanmax(vif[bad]):.1e}x by its correlation with the other unknowns (bound {UNDETERMINED_VIF:.0e})",
        )
    if warnings is None or corner is None:
        return
    bound = WEAK_CORNER_RAD * float(focal)
    for k in intrinsic:
        effect = std[k] * float(corner[free[k]])
        if not effect > bound:
            continue
        others = np.abs(np.where(np.arange(len(free)) == k, 0.0, corr[k]))
        j = int(np.nanargmax(others)) if len(free) > 1 else k
        name = INTRINSIC_PARAMETERS[int(free[k]) - 6]
        tail = f", correlation {corr[k, j]:+.3f} with {parameter_name(int(free[j]))}" if j != k and others[j] > 0.5 else ""
        warnings.append(
            f"{parameter_name(int(free[k]))} is only weakly determined: sigma {_with_units(std[k], name)} moves an image corner by {effect:.3g} px "
            f"(more than {WEAK_CORNER_RAD * 1e3:g} mrad, {bound:.3g} px); variance inflation {vif[k]:.1e}{tail}"
        )


def diagnose_singular(s, n_camera_columns: int, information, free) -> EstimationError | None:
    """For a singular reduced normal matrix ``s`` (sparse, [cameras, free globals]): the error
    naming the calibration parameters of an undetermined direction of their marginal
    M = S_gg − S_gc·S_cc⁻¹·S_cg (correlation form: scaled by ``information``, diag(JᵀJ)), or
    None when the cameras alone are singular or the marginal is regular (the caller's own
    message stands then)."""
    import scipy.sparse

    from .reduced import factor_symmetric

    s = scipy.sparse.csc_matrix(s)
    c = int(n_camera_columns)
    s_cc, s_cg, s_gg = s[:c, :c], s[:c, c:].toarray(), s[c:, c:].toarray()
    dc = 1.0 / np.sqrt(np.maximum(s_cc.diagonal(), 1e-300))
    lu = factor_symmetric(scipy.sparse.diags(dc) @ s_cc @ scipy.sparse.diags(dc))
    if lu is None:
        return None
    marginal = s_gg - s_cg.T @ (dc[:, None] * lu.solve(dc[:, None] * s_cg))
    d = 1.0 / np.sqrt(np.maximum(np.asarray(information, float), 1e-300))
    w, vec = np.linalg.eigh(0.5 * (marginal + marginal.T) * d[:, None] * d[None, :])
    null = vec[:, w < UNDETERMINED_EIGENVALUE]
    if not null.shape[1]:
        return None
    weight = np.linalg.norm(null, axis=1)
    big = [int(k) for k in np.flatnonzero(weight > 0.3 * weight.max())]
    free = np.asarray(free, dtype=np.int64)
    first = [parameter_name(int(free[k])) for k in big if free[k] >= 6]
    others = [parameter_name(int(free[k])) for k in big if free[k] < 6]
    if not first:
        return None
    return _undetermined(
        first,
        others,
        f"{null.shape[1]} direction(s) of their normal matrix with eigenvalue {w[0]:.1e} (bound {UNDETERMINED_EIGENVALUE:.0e}, correlation form) once the poses and points are eliminated",
    )


def check_determinacy(normal, model, priors, values, free, variable_name, warnings=None, camera=None) -> None:
    """``normal.check_determinacy(variable_name)`` (:class:`.covariance.NormalSystem`) and, with
    an estimated intrinsic, :func:`check_intrinsics` at ``values`` (cameras, points, free
    globals; ``camera`` gives the image size of the warnings); a singular normal matrix is named
    by :func:`diagnose_singular` where the intrinsics are in its undetermined direction."""
    free = np.asarray(free, dtype=np.int64)
    if not np.any(free >= 6):
        normal.check_determinacy(variable_name)
        return
    full = getattr(normal, "full", None)  # diag(J_rᵀJ_r) of the reduced columns, where the normal system keeps it
    n_glob, nf = len(values[2]), len(free)  # the globals: the free calibration, then a GNSS bias's and a time offset's
    information = np.asarray(full)[-n_glob:] if full is not None and len(full) == normal.size else information_diagonal(model, priors, *values)
    information = np.asarray(information)[:nf]
    try:
        normal.check_determinacy(variable_name)
    except EstimationError:
        import scipy.sparse

        k = 6 * len(values[0]) + nf  # the cameras and the calibration (a GNSS bias or time offset after them held)
        better = diagnose_singular(scipy.sparse.csc_matrix(normal.reduced())[:k, :k], 6 * len(values[0]), information, free)
        if better is not None:
            raise better from None
        raise
    corner = focal = None
    if camera is not None:
        g = model.full_globals(values[2])
        corner, focal = corner_sensitivity(g, camera.width, camera.height), g[6]
    check_intrinsics(normal.global_covariance()[:nf, :nf], information, free, warnings, corner, focal)
