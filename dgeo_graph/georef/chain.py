"""The INS -> image chain (paper §4-5): INS angles + positions -> image_from_object -> angles.

Frames and names: the conventions spec in :mod:`dgeo_graph.geometry.rotations`; object
frames (one protocol, :class:`~dgeo_graph.geometry.frames.ObjectFrame`) in
:mod:`dgeo_graph.geometry.frames`. For photo (or epoch) i::

    D_i = body_from_object_i = body_from_nav_i @ nav_i_from_object_i
        = (C_b^ni)^T C_e^ni (T_n^E C_n0^n' C_e^n0)^T                     (paper eq. 3)
    B_i = (T_b^B)^T @ image_from_object_i        (from the photogrammetric angles)
    B_i = R(e) @ D_i                                                    (paper eq. 4)

so the INS-derived ``image_from_object = image_from_body @ R(e) @ body_from_object``.
``R(e)`` is the misalignment (boresight) rotation, camera body from INS body, with the
sign of paper eq. (4). A misalignment value carries its model:

``first-order``  R(e) = M(e) = [[1, e_z, -e_y], [-e_z, 1, e_x], [e_y, -e_x, 1]], the paper's
                 matrix (1) as printed (not orthonormal; Table 5 was computed with it and
                 the linear adjustment estimates under it);
``exact``        R(e) = exp(-[e]x), the rotation M(e) is the first-order form of (the
                 nonlinear estimators estimate this).
"""

from __future__ import annotations

import numpy as np

from dgeo_graph import conventions as _conventions
from dgeo_graph.errors import SingularAttitudeError
from dgeo_graph.geometry.rotations import nav_from_body, sincos
from dgeo_graph.georef.misalignment import MISALIGNMENT_MODELS, misalignment_matrix  # noqa: F401  (re-exported)

#: epochs per chunk of the element-wise chain: keeps the working set in cache and the
#: memory bounded whatever N is
CHUNK = 32768


def _convention(system):
    return system if isinstance(system, _conventions.PhotoConvention) else _conventions.get_any(system)


def body_from_object(roll, pitch, heading, object_from_nav):
    """D_i of paper eq. (3)-(4): ``nav_from_body(roll, pitch, heading).T @ object_from_nav.T``."""
    return np.swapaxes(nav_from_body(roll, pitch, heading), -1, -2) @ np.swapaxes(np.asarray(object_from_nav, float), -1, -2)


def camera_body_from_object_photogrammetric(phi, omega, kappa, system):
    """B_i of paper eq. (4): ``(T_b^B)^T @ image_from_object(phi, omega, kappa)``, the camera
    body (the INS-body-like axes of the camera) from object, so that B = R(e) @ D reads
    ``camera_body_from_object = camera_body_from_body @ body_from_object``."""
    conv = _convention(system)
    return conv.image_from_body.T @ conv.image_from_object(phi, omega, kappa)


def image_from_object_from_ins(roll, pitch, heading, object_from_nav, system, misalignment=None, model: str = "exact"):
    """C_E^B from INS angles [rad] and the per-photo ``object_from_nav`` (N, 3, 3), paper eq. (2)."""
    conv = _convention(system)
    d = body_from_object(roll, pitch, heading, object_from_nav)
    left = conv.image_from_body if misalignment is None else conv.image_from_body @ misalignment_matrix(misalignment, model)
    return left @ d


def nav_from_body_from_photo(phi, omega, kappa, object_from_nav, system, misalignment=None, model: str = "exact"):
    """The inverse chain: the INS attitude C_b^n that the photogrammetric angles imply.

    ``nav_from_body = (R(e)^-1 @ image_from_body^T @ image_from_object @ object_from_nav)^T``.
    Needs an invertible R(e) (for ``first-order`` the matrix inverse of M(e) is used).
    """
    conv = _convention(system)
    b = camera_body_from_object_photogrammetric(phi, omega, kappa, conv)
    if misalignment is not None:
        b = np.linalg.inv(misalignment_matrix(misalignment, model)) @ b
    return np.swapaxes(b @ np.asarray(object_from_nav, float), -1, -2)


# --------------------------------------------------------------------------------------
# The element-wise chain for many epochs
# --------------------------------------------------------------------------------------


def _matmul_soa(a, b):
    """Product of two 3x3 "structure of arrays" (nested lists of arrays or floats).

    Entries that are the float 0.0 are skipped, so constant and sparse factors cost
    nothing.
    """
    out = [[0.0] * 3 for _ in range(3)]
    for i in range(3):
        for j in range(3):
            acc = None
            for k in range(3):
                x, y = a[i][k], b[k][j]
                if (isinstance(x, float) and x == 0.0) or (isinstance(y, float) and y == 0.0):
                    continue
                term = x * y
                acc = term if acc is None else acc + term
            out[i][j] = 0.0 if acc is None else acc
    return out


def _body_from_nav_soa(roll, pitch, heading):
    """body_from_nav = nav_from_body^T (the paper's §2 product, transposed), as SoA."""
    sr, cr = sincos(roll)
    sp, cp = sincos(pitch)
    sh, ch = sincos(heading)
    spsr, spcr = sp * sr, sp * cr
    return [
        [ch * cp, sh * cp, -sp],
        [ch * spsr - sh * cr, sh * spsr + ch * cr, cp * sr],
        [ch * spcr + sh * sr, sh * spcr - ch * sr, cp * cr],
    ]


def _image_from_object_chunk(roll, pitch, heading, lat, lon, frame, left, needed, out):
    """Write the ``needed`` elements of image_from_object = left @ body_from_nav @ Y @ K
    into ``out`` (3, 3, n). The constants are folded together: element (i, j) is
    sum_kl left[i, k] K[l, j] G[k, l] with G = body_from_nav @ Y per epoch."""
    y, k = frame.nav_from_object_factors(lat, lon)
    g = _matmul_soa(_body_from_nav_soa(roll, pitch, heading), y)
    k = np.eye(3) if k is None else np.asarray(k)
    tmp = np.empty_like(out[0, 0])
    for i, j in needed:
        coef = np.outer(left[i], k[:, j])  # coef[k, l] multiplies G[k, l]
        target = out[i, j]
        first = True
        for kk in range(3):
            for ll in range(3):
                c = coef[kk, ll]
                if c == 0.0 or (isinstance(g[kk][ll], float) and g[kk][ll] == 0.0):
                    continue
                if first:
                    np.multiply(g[kk][ll], c, out=target)
                    first = False
                else:
                    np.multiply(g[kk][ll], c, out=tmp)
                    target += tmp
        if first:
            target[...] = 0.0


#: matrix elements each convention's extraction reads (the rest are not computed)
_ELEMENTS = {
    "bluh": {(2, 0), (2, 2), (2, 1), (0, 1), (1, 1)},
    "patb": {(0, 2), (1, 2), (2, 2), (0, 1), (0, 0)},
}


def photo_angles_from_ins(roll, pitch, heading, lat, lon, frame, system, misalignment=None, model: str = "exact", chunk: int = CHUNK):
    """The whole chain for N epochs: INS angles + geodetic position -> (phi, omega, kappa).

    roll, pitch, heading, lat, lon: (N,) [rad]; ``frame``: an
    :class:`~dgeo_graph.geometry.frames.ObjectFrame`; ``system``: a convention name or
    object. Evaluated element by element in chunks of ``chunk`` epochs (memory stays bounded; no (N, 3, 3) arrays).
    Returns three (N,) arrays [rad].
    """
    conv = _convention(system)
    arrays = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (roll, pitch, heading, lat, lon)))
    shape = arrays[0].shape
    flat = [a.reshape(-1) for a in arrays]
    n = flat[0].size
    left = conv.image_from_body if misalignment is None else conv.image_from_body @ misalignment_matrix(misalignment, model)
    needed = sorted(_ELEMENTS.get(conv.name, {(i, j) for i in range(3) for j in range(3)}))
    out = np.empty((3, n))
    buf = np.zeros((3, 3, min(chunk, max(n, 1))))
    singular = []  # every singular epoch is reported, not only those of the first bad chunk
    for start in range(0, n, chunk):
        stop = min(start + chunk, n)
        view = buf[:, :, : stop - start]
        _image_from_object_chunk(*(a[start:stop] for a in flat), frame, left, needed, view)
        try:
            angles = conv.angles(np.moveaxis(view, (0, 1), (-2, -1)))
        except SingularAttitudeError as exc:
            singular.append(exc.indices + start)
            continue
        for a in range(3):
            out[a, start:stop] = angles[a]
    if singular:
        bad = np.concatenate(singular)
        raise SingularAttitudeError(
            f"{conv.name} angles are singular (gimbal lock) at epoch index {', '.join(str(i) for i in bad[:5])}{' ...' if bad.size > 5 else ''}",
            bad,
        )
    return out[0].reshape(shape), out[1].reshape(shape), out[2].reshape(shape)
