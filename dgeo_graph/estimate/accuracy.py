"""Accuracy of direct georeferencing (paper §7): check-point statistics and the error budget.

:func:`check_point_statistics` compares intersected points with check points as the ASPRS
Positional Accuracy Standards (Edition 2, 2023) report it: RMSE_x, RMSE_y, RMSE_z,
RMSE_H = sqrt(RMSE_x^2 + RMSE_y^2), and a warning below 30 check points.

:func:`predicted_rmse` propagates the stated uncertainties, linearly, to every intersected
point: for the point X of :mod:`dgeo_graph.estimate.intersection` (normal matrix
N = sum J^T W J) an error dp of the EO parameters of its photos moves it by
``dX = N^-1 sum J^T W (dm/dp) dp``. The EO parameters are, per photo, the reference
position (``position_sigma``, object axes) and the INS roll, pitch, heading
(``attitude_sigma``: errors of the angles, as the simulators draw them) and, shared by all
photos, the calibration (e [rad], l [m]) with ``calibration_covariance`` (6, 6). dm/dp is
taken by central differences of the vectorised chain (:class:`InsExteriorOrientation`:
one pass per parameter for all observations). The image noise adds N^-1, the reference
error of the check points ``reference_sigma``. Photos' errors are independent of each
other, the calibration's are common to all: the joint covariance of the check points'
errors per axis, Sigma = B B^T + D (B sparse), gives besides the expected MSE tr(Sigma)/n
the effective number of independent check points nu = tr(Sigma)^2 / tr(Sigma^2) (the
Welch-Satterthwaite degrees of freedom), from which :meth:`PredictedAccuracy.band` gives a
two-sided interval for the RMSE that one realisation should fall in.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse

from dgeo_graph.errors import DataError
from dgeo_graph.estimate.intersection import Intersection, point_jacobian
from dgeo_graph.georef.camera import InsExteriorOrientation, world_to_camera

#: fewer check points than this draw the ASPRS warning
ASPRS_MIN_CHECK_POINTS = 30
#: central-difference steps: angles [rad], positions [m]
STEP_RAD = 1e-6
STEP_M = 1e-4


@dataclass(frozen=True)
class CheckPointError:
    """One check point: its error (intersected − reference) and its reference position
    ``position_m``, both [m] in x, y, z of the object frame."""

    id: str
    error_m: tuple
    rays: int
    position_m: tuple | None = None


@dataclass(frozen=True)
class CheckPointStatistics:
    """``n``; ``rmse_m``, ``mean_m``, ``max_abs_m`` (3,) [m] in x, y, z of the object frame;
    ``rmse_horizontal_m``; ``points``: one :class:`CheckPointError` each; ``warning`` or None."""

    n: int
    rmse_m: np.ndarray
    rmse_horizontal_m: float
    mean_m: np.ndarray
    max_abs_m: np.ndarray
    points: tuple
    warning: str | None = None

    def as_dict(self) -> dict:
        """JSON-ready: lists of floats, ``points`` as [{id, error_m, rays, position_m}]."""
        out = {
            "n": self.n,
            "rmse_m": [float(v) for v in self.rmse_m],
            "rmse_horizontal_m": float(self.rmse_horizontal_m),
            "mean_m": [float(v) for v in self.mean_m],
            "max_abs_m": [float(v) for v in self.max_abs_m],
            "points": [
                {"id": p.id, "error_m": list(p.error_m), "rays": p.rays, "position_m": None if p.position_m is None else list(p.position_m)}
                for p in self.points
            ],
        }
        if self.warning:
            out["warning"] = self.warning
        return out


def check_point_statistics(estimated, truth, ids, rays) -> CheckPointStatistics:
    """Statistics of ``estimated - truth`` ((n, 3) [m]) at the check points ``ids`` (n,) seen
    in ``rays`` (n,) photos."""
    est = np.asarray(estimated, dtype=float).reshape(-1, 3)
    ref = np.asarray(truth, dtype=float).reshape(-1, 3)
    if est.shape != ref.shape or len(ids) != len(est) or len(rays) != len(est):
        raise DataError(f"check points: {len(est)} estimated, {len(ref)} reference points, {len(ids)} ids, {len(rays)} ray counts")
    n = len(est)
    if n == 0:
        raise DataError("no check point was intersected (each needs two rays)")
    err = est - ref
    rmse = np.sqrt(np.mean(err * err, axis=0))
    warning = None
    if n < ASPRS_MIN_CHECK_POINTS:
        warning = f"{n} check points; the ASPRS standards (Ed. 2) ask for at least {ASPRS_MIN_CHECK_POINTS}"
    points = tuple(CheckPointError(str(i), tuple(float(v) for v in e), int(r), tuple(float(v) for v in x)) for i, e, r, x in zip(ids, err, rays, ref))
    return CheckPointStatistics(
        n=n,
        rmse_m=rmse,
        rmse_horizontal_m=float(np.hypot(rmse[0], rmse[1])),
        mean_m=err.mean(axis=0),
        max_abs_m=np.abs(err).max(axis=0),
        points=points,
        warning=warning,
    )


@dataclass(frozen=True)
class PredictedAccuracy:
    """The error budget aggregated over the selected points.

    ``rmse_m`` (3,) and ``rmse_horizontal_m``: sqrt of the mean predicted variance;
    ``components``: the same per source (``image``, ``position``, ``attitude``,
    ``calibration``, ``reference``; they add in squares); ``covariance`` (P, 3, 3) [m^2] of
    each selected point; ``effective_n`` (3,) and ``effective_n_horizontal``: nu of the
    module docstring; ``point_ids`` the selected points.
    """

    rmse_m: np.ndarray
    rmse_horizontal_m: float
    components: dict
    covariance: np.ndarray
    effective_n: np.ndarray
    effective_n_horizontal: float
    point_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=object))

    def band(self, probability: float = 0.99):
        """(low, high) (3,) [m]: the two-sided interval of probability ``probability`` for the
        RMSE of one realisation in x, y, z (scaled chi-square with nu degrees of freedom)."""
        import scipy.stats  # here: 0.3-0.9 s to import, and a bundle without check points never needs it

        nu = np.asarray(self.effective_n, float)
        lo = scipy.stats.chi2.ppf((1 - probability) / 2, nu) / nu
        hi = scipy.stats.chi2.ppf((1 + probability) / 2, nu) / nu
        return self.rmse_m * np.sqrt(lo), self.rmse_m * np.sqrt(hi)

    def band_horizontal(self, probability: float = 0.99):
        """(low, high) [m] for RMSE_H."""
        import scipy.stats

        nu = float(self.effective_n_horizontal)
        q = scipy.stats.chi2.ppf([(1 - probability) / 2, (1 + probability) / 2], nu) / nu
        return self.rmse_horizontal_m * np.sqrt(q[0]), self.rmse_horizontal_m * np.sqrt(q[1])


def _observation_derivatives(eo: InsExteriorOrientation, points, image_index):
    """dm/dp (N, 2, 12) of every observation's normalised projection by central differences:
    per-photo reference position (3), roll, pitch, heading (3); shared e (3), l (3)."""
    n = len(eo)

    def m_of(e):
        rot, trans = e.cam_from_world()
        pc = world_to_camera(points, rot[image_index], trans[image_index])
        return pc[:, :2] / pc[:, 2:3]

    out = np.empty((len(image_index), 2, 12))
    for k in range(12):
        h = STEP_M if k in (0, 1, 2, 9, 10, 11) else STEP_RAD
        plus, minus = [], []
        for sign, store in ((1.0, plus), (-1.0, minus)):
            if k < 3:
                d = np.zeros((n, 3))
                d[:, k] = sign * h
                store.append(eo.replace(reference_object=eo.reference_object + d))
            elif k < 6:
                name = ("roll", "pitch", "heading")[k - 3]
                store.append(eo.replace(**{name: getattr(eo, name) + sign * h}))
            else:
                field_name = "misalignment" if k < 9 else "lever_arm_body"
                v = np.array(getattr(eo, field_name), float)
                v[(k - 6) % 3] += sign * h
                store.append(eo.replace(**{field_name: v}))
        out[:, :, k] = (m_of(plus[0]) - m_of(minus[0])) / (2 * h)
    return out


def _trace_square(b, diag):
    """tr((B B^T + diag(D))^2) for sparse B (P, K) and D (P,)."""
    btb = (b.T @ b).tocsr()
    row_norm2 = np.asarray(b.multiply(b).sum(axis=1)).ravel()
    return float(btb.multiply(btb).sum()) + 2.0 * float(np.dot(diag, row_norm2)) + float(np.dot(diag, diag))


def _selection(inter: Intersection, points):
    """Indices into ``inter`` of the point ids ``points`` (all when None)."""
    if points is None:
        return np.arange(len(inter))
    where = {str(i): k for k, i in enumerate(inter.point_ids)}
    missing = [str(i) for i in points if str(i) not in where]
    if missing:
        raise DataError(f"point(s) {', '.join(missing[:5])} were not intersected")
    return np.array([where[str(i)] for i in points], dtype=int)


def _sensitivities(inter: Intersection, eo: InsExteriorOrientation):
    """dX/dp (N, 3, 12) per observation: N^-1 J^T W dm/dp (the parameters of
    :func:`_observation_derivatives`)."""
    img, pidx = inter.image_index, inter.point_index
    rot, trans = eo.cam_from_world()
    pc = world_to_camera(inter.xyz[pidx], rot[img], trans[img])
    jw = np.einsum("nki,nkl->nil", point_jacobian(pc, rot[img]), inter.weight)  # (N, 3, 2)
    dm = _observation_derivatives(eo, inter.xyz[pidx], img)
    return np.einsum("nij,njk->nik", inter.covariance[pidx], np.einsum("nil,nlk->nik", jw, dm))


def _psd_factor(covariance):
    """L with L L^T = covariance (6, 6), also for a singular one (a fixed lever arm)."""
    if covariance is None:
        return np.zeros((6, 6))
    w, v = np.linalg.eigh(np.asarray(covariance, float))
    return v * np.sqrt(np.clip(w, 0.0, None))


def _effective_n(g_photo, cal_scaled, diag, pidx, img, sel, n_photos, n_points, var):
    """nu per axis and for the stacked (x, y) vector (module docstring). ``diag`` (P, 3):
    the independent variances (image, reference); the image part's x-y cross-covariance is
    left out of the horizontal nu (small for near-nadir photos)."""
    in_sel = np.full(n_points, -1)
    in_sel[sel] = np.arange(len(sel))
    obs = in_sel[pidx] >= 0
    rows, cols = in_sel[pidx][obs], img[obs]
    blocks = []
    for axis in range(3):
        vals = g_photo[obs, axis, :]  # entries at columns 6 photo + k
        b = scipy.sparse.csr_matrix((vals.ravel(), (np.repeat(rows, 6), (6 * cols[:, None] + np.arange(6)).ravel())), shape=(len(sel), 6 * n_photos))
        blocks.append(scipy.sparse.hstack([b, scipy.sparse.csr_matrix(cal_scaled[sel, axis, :])]).tocsr())
    eff = np.empty(3)
    for axis in range(3):
        tr = float(var[:, axis].sum())
        eff[axis] = tr * tr / _trace_square(blocks[axis], diag[:, axis]) if tr > 0 else np.inf
    tr_h = float(var[:, 0].sum() + var[:, 1].sum())
    b_h = scipy.sparse.vstack(blocks[:2]).tocsr()
    eff_h = tr_h * tr_h / _trace_square(b_h, np.concatenate([diag[:, 0], diag[:, 1]])) if tr_h > 0 else np.inf
    return eff, float(eff_h)


def predicted_rmse(
    intersection: Intersection, eo: InsExteriorOrientation, *, attitude_sigma, position_sigma, calibration_covariance=None, reference_sigma=None, points=None
) -> PredictedAccuracy:
    """The error budget of the module docstring over the points ``points`` (ids; default all
    of ``intersection``).

    ``attitude_sigma`` (3,) or (M, 3) [rad] roll, pitch, heading; ``position_sigma`` (3,) or
    (M, 3) [m] along the object axes; ``calibration_covariance`` (6, 6) of (e [rad], l [m])
    or None; ``reference_sigma`` (3,) or (P, 3) [m] of the check points' reference
    coordinates, or None. The image sigmas are those of the intersection's weights.
    """
    inter = intersection
    sel = _selection(inter, points)
    m, p = len(eo), len(inter)
    img, pidx = inter.image_index, inter.point_index
    s_photo = np.concatenate([np.broadcast_to(np.asarray(position_sigma, float), (m, 3)), np.broadcast_to(np.asarray(attitude_sigma, float), (m, 3))], axis=1)
    g = _sensitivities(inter, eo)
    g_photo = g[:, :, :6] * s_photo[img][:, None, :]  # per unit-variance photo parameter
    cal = np.zeros((p, 3, 6))
    np.add.at(cal, pidx, g[:, :, 6:])
    cal_scaled = cal @ _psd_factor(calibration_covariance)
    ref = np.zeros((p, 3))
    if reference_sigma is not None:
        ref[sel] = np.broadcast_to(np.asarray(reference_sigma, float), (len(sel), 3))

    var_parts = {}
    for name, gp in (("position", g_photo[:, :, :3]), ("attitude", g_photo[:, :, 3:])):
        v = np.zeros((p, 3))
        np.add.at(v, pidx, np.sum(gp * gp, axis=2))
        var_parts[name] = v[sel]
    var_parts["image"] = np.einsum("pii->pi", inter.covariance)[sel]
    var_parts["calibration"] = np.sum(cal_scaled * cal_scaled, axis=2)[sel]
    var_parts["reference"] = ref[sel] ** 2
    components = {k: np.sqrt(v.mean(axis=0)) for k, v in var_parts.items()}

    cov_photo = np.zeros((p, 3, 3))
    np.add.at(cov_photo, pidx, np.einsum("nik,njk->nij", g_photo, g_photo))
    cov = (cov_photo + np.einsum("pik,pjk->pij", cal_scaled, cal_scaled) + inter.covariance + ref[:, :, None] ** 2 * np.eye(3))[sel]
    var = np.einsum("pii->pi", cov)
    rmse = np.sqrt(var.mean(axis=0))
    eff, eff_h = _effective_n(g_photo, cal_scaled, var_parts["image"] + var_parts["reference"], pidx, img, sel, m, p, var)
    return PredictedAccuracy(
        rmse_m=rmse,
        rmse_horizontal_m=float(np.hypot(rmse[0], rmse[1])),
        components=components,
        covariance=cov,
        effective_n=eff,
        effective_n_horizontal=eff_h,
        point_ids=inter.point_ids[sel],
    )
