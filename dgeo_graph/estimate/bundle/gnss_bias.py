"""GNSS shift and drift as parameters of the integrated bundle (issue 20): the classical
integrated sensor orientation's model of biased GNSS positions (ambiguities, base-station
offsets), as BINGO, MATCH-AT and ORIMA estimate it.

The GNSS position of photo i in strip k observes X_ref,i + s_k + d_k·(t_i − t̄_k): ``block``
one shift s for every photo, ``strip`` one s_k per strip, ``strip-drift`` s_k and a drift
d_k [m/s] per strip (t̄_k the mean exposure time of the strip, so that s_k is the shift at the
strip's middle and s_k, d_k are uncorrelated for evenly spaced photos). The object frame's
axes (east, north, up for a tangent plane) are the components.

The shifts are a global parameter block after the calibration's free globals (``n_extra``
entries of :class:`~.priors.IntegratedModel`): the image rows do not depend on them, only
the GNSS rows (:class:`BiasedPositionPrior`). Start value 0.

**Strips** are the INS file's ``strip`` column, else found by :func:`strips_from_trajectory`:
a new strip begins where the time to the previous photo exceeds :data:`GAP_FACTOR` times the
median interval, or the heading turns by more than :data:`TURN_DEG` against the previous photo.

**A camera rig** (:mod:`.rig`; also one camera of model brown) has one body pose and one GNSS/INS
record per exposure: the GNSS rows are the exposures', each taking the strip and time of its
record (its first photo); the photos of one exposure must agree on them
(:func:`check_exposures`), and the strips of a rig's block are found over the exposures
(:func:`dgeo_graph.project.gnss_ins.strips_of`). ``photos`` of a strip count every camera's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dgeo_graph.errors import DataError, EstimationError

from . import so3
from .priors import PositionPrior
from .rig import ParameterPrior

__all__ = [
    "GNSS_BIAS_MODES",
    "GnssBias",
    "BiasedPositionPrior",
    "strips_from_trajectory",
    "bias_design",
    "bias_priors",
    "check_problem",
    "check_extras_allowed",
    "GAP_FACTOR",
    "TURN_DEG",
    "CORRELATION_WARNING",
    "correlation_warnings",
    "rig_levers",
    "check_exposures",
]

GNSS_BIAS_MODES = ("none", "block", "strip", "strip-drift")
#: a time gap longer than this times the median photo interval starts a new strip
GAP_FACTOR = 3.0
#: a heading change against the previous photo of more than this [deg] starts a new strip
TURN_DEG = 30.0


def strips_from_trajectory(time, heading) -> np.ndarray:
    """Strip numbers 0, 1, … (N,) of photos in the order of ``time`` [s] (N,) (None: only the
    headings count) and ``heading`` [rad] (N,): the module docstring's rule."""
    heading = np.asarray(heading, dtype=np.float64)
    n = len(heading)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.arange(n) if time is None else np.argsort(np.asarray(time, float), kind="stable")
    turn = np.abs(np.angle(np.exp(1j * np.diff(heading[order])))) > np.radians(TURN_DEG)
    new = turn
    if time is not None and n > 2:
        dt = np.diff(np.asarray(time, float)[order])
        median = float(np.median(dt))
        new = turn | (dt > GAP_FACTOR * median)
    strip_sorted = np.concatenate([[0], np.cumsum(new)])
    out = np.empty(n, dtype=np.int64)
    out[order] = strip_sorted
    return out


@dataclass(frozen=True)
class GnssBias:
    """The bias model of a block: ``mode`` (:data:`GNSS_BIAS_MODES`, not ``none``), ``strip``
    (N,) the strip index of every photo (into ``strip_ids``), ``time`` (N,) [s] the exposure
    times (needed for ``strip-drift``), ``sigma`` the a-priori σ [m] of the shifts (None: free)
    and ``drift_sigma`` [m/s] of the drifts (None: free)."""

    mode: str
    strip: np.ndarray
    strip_ids: tuple
    time: np.ndarray | None = None
    sigma: float | None = None
    drift_sigma: float | None = None

    def __post_init__(self):
        if self.mode not in GNSS_BIAS_MODES or self.mode == "none":
            raise DataError(f"unknown GNSS bias model {self.mode!r}; expected one of {', '.join(GNSS_BIAS_MODES)}", key="gnss_bias")
        if self.mode == "strip-drift" and (self.time is None or not np.all(np.isfinite(np.asarray(self.time, float)))):
            raise DataError("gnss_bias: strip-drift needs the exposure time of every photo (a time column in the INS file)", key="gnss_bias")

    @property
    def groups(self) -> tuple:
        """The strip ids the shifts belong to (one 'block' for ``block``)."""
        return ("block",) if self.mode == "block" else tuple(self.strip_ids)

    @property
    def per_group(self) -> int:
        return 6 if self.mode == "strip-drift" else 3

    @property
    def size(self) -> int:
        return self.per_group * len(self.groups)

    def group_of(self) -> np.ndarray:
        return np.zeros(len(self.strip), dtype=np.int64) if self.mode == "block" else np.asarray(self.strip, dtype=np.int64)

    def centred_time(self) -> np.ndarray:
        """t_i − t̄_k (N,) (zeros without drift)."""
        if self.mode != "strip-drift":
            return np.zeros(len(self.strip))
        t = np.asarray(self.time, float)
        g = self.group_of()
        mean = np.bincount(g, t, len(self.groups)) / np.maximum(np.bincount(g, minlength=len(self.groups)), 1)
        return t - mean[g]

    def parameter_name(self, j: int) -> str:
        """The words of entry ``j`` of the bias block."""
        group, k = divmod(int(j), self.per_group)
        where = "of the block" if self.mode == "block" else f"of strip {self.groups[group]}"
        what = "GNSS shift" if k < 3 else "GNSS drift"
        return f"the {what} {'ENU'[k % 3]} {where}"

    def values(self, bias) -> tuple:
        """(shifts (G, 3), drifts (G, 3) | None) from the block's entries."""
        b = np.asarray(bias, float).reshape(len(self.groups), self.per_group)
        return b[:, :3].copy(), (b[:, 3:6].copy() if self.per_group == 6 else None)

    def corrections(self, bias, photos) -> np.ndarray:
        """s_k + d_k·(t_i − t̄_k) (M, 3) of photos ``photos``: what the GNSS rows add."""
        shifts, drifts = self.values(bias)
        g = self.group_of()[photos]
        out = shifts[g]
        if drifts is not None:
            out = out + drifts[g] * self.centred_time()[photos][:, None]
        return out

    def prior_sigmas(self) -> np.ndarray | None:
        """The a-priori σ of each entry (size,), or None when the bias has no prior."""
        if self.sigma is None and self.drift_sigma is None:
            return None
        one = [self.sigma] * 3 + ([self.drift_sigma] * 3 if self.per_group == 6 else [])
        return np.tile(np.array([np.inf if s is None else float(s) for s in one]), len(self.groups))


class BiasedPositionPrior(PositionPrior):
    """GNSS position with terms linear in the globals: r = L·(−Rᵀ·t + D_i·g − X_gnss), D_i
    (M, 3, dg) the ``design`` (the bias: s_k + d_k·(t_i − t̄_k), :func:`bias_design`; a time
    offset: −v_i·Δt, :mod:`.latency`)."""

    def __init__(self, camera_index, reference_world, sqrt_information, design):
        super().__init__(camera_index, reference_world, sqrt_information)
        self.design = np.asarray(design, dtype=np.float64)
        self.dg = self.design.shape[2]

    def _bias_error(self, cameras, globals_):
        cams = cameras[self.camera_index]
        rt = np.swapaxes(so3.matrix_from_vector(cams[:, :3]), 1, 2)
        shift = np.einsum("mig,g->mi", self.design, np.asarray(globals_, dtype=np.float64))
        return rt, cams[:, 3:6], -np.einsum("mij,mj->mi", rt, cams[:, 3:6]) + shift - self.reference

    def residuals(self, cameras, globals_):
        """Whitened residuals (M, 3)."""
        return np.einsum("mij,mj->mi", self.sqrt_information, self._bias_error(cameras, globals_)[2])

    def linearize(self, cameras, globals_):
        """(camera_index, r (M, 3), J_camera (M, 3, dc), J_global (M, 3, dg))."""
        rt, t, error = self._bias_error(cameras, globals_)
        jac = np.zeros((len(error), 3, cameras.shape[1]))
        jac[:, :, :3] = -rt @ so3.skew(t)
        jac[:, :, 3:6] = -rt
        w = self.sqrt_information
        return self.camera_index, np.einsum("mij,mj->mi", w, error), w @ jac, w @ self.design


def bias_design(bias: GnssBias, photos, offset: int, dg: int) -> np.ndarray:
    """D (M, 3, dg) of the bias for photos ``photos``: its entries at ``offset`` … of ``dg``."""
    photos = np.asarray(photos, dtype=np.int64)
    n = len(photos)
    g = bias.group_of()[photos]
    dt = bias.centred_time()[photos]
    design = np.zeros((n, 3, dg))
    rows = np.arange(n)
    for axis in range(3):
        design[rows, axis, offset + bias.per_group * g + axis] = 1.0
        if bias.per_group == 6:
            design[rows, axis, offset + bias.per_group * g + 3 + axis] = dt
    return design


def bias_priors(bias: GnssBias, offset: int, dg: int) -> list:
    """The prior on the bias's entries (at ``offset`` … of ``dg``) where it has a σ, else none."""
    out = []
    sigma = bias.prior_sigmas()
    if sigma is not None:
        has = np.flatnonzero(np.isfinite(sigma))
        if has.size:
            out.append(ParameterPrior(offset + has, np.zeros(has.size), np.diag(1.0 / sigma[has]), dg))
    return out


def check_extras_allowed(problem, key: str) -> None:
    """DataError (key ``key``: 'gnss_bias' or 'latency') where the problem lacks what the
    GNSS/INS parameters need: GNSS positions; in a camera rig (:mod:`.rig`, also a camera of
    model brown) the photos of one exposure agreeing on what the exposure's record gives
    (:func:`check_exposures`)."""
    setting = "estimate" if key == "latency" else key
    if problem.position_cov is None:
        raise DataError(f"{key} needs GNSS positions with their sigmas (setting 'position_sigma' or sigma_ columns)", key=setting)
    if problem.rig is not None:
        check_exposures(problem, key)


#: photos of one exposure must agree on their exposure time [s], velocity [m/s] and angular rate
#: [rad/s] to this (the exposure's record is its first photo's: 1e-5 s is 1 mm at 100 m/s, as
#: the records' own agreement, project/rig_block.EXPOSURE_TOLERANCE; 1 mm/s and 1e-6 rad/s move
#: a 10 ms offset's correction by 10 µm and 1e-8 rad)
EXPOSURE_MOTION_TOLERANCE = (1e-5, 1e-3, 1e-6)


def check_exposures(problem, key: str) -> None:
    """DataError naming the first exposure of a rig whose photos differ in what the bias
    (``key`` 'gnss_bias': the strip, the exposure time) or the time offset ('latency': the
    velocity, the angular rate) takes from the exposure's GNSS/INS record: the photos of one
    exposure share its body pose, so these act once per exposure."""
    rig = problem.rig
    exposure = np.asarray(rig.photo_exposure, dtype=np.int64)
    first = np.full(len(rig.exposure_ids), -1, dtype=np.int64)
    first[exposure[::-1]] = np.arange(len(exposure))[::-1]
    setting = "estimate" if key == "latency" else key
    if key == "gnss_bias":
        bias = problem.gnss_bias
        if len(bias.strip) != len(exposure):
            return  # check_problem names the count
        fields = [("strip", np.asarray(bias.strip)[:, None].astype(float), 0.0)]
        if bias.time is not None:
            fields.append(("exposure time", np.asarray(bias.time, float)[:, None], EXPOSURE_MOTION_TOLERANCE[0]))
    else:
        lat = problem.latency
        fields = [("velocity", np.asarray(lat.velocity, float), EXPOSURE_MOTION_TOLERANCE[1])]
        if lat.rate is not None:
            fields.append(("angular rate", np.asarray(lat.rate, float), EXPOSURE_MOTION_TOLERANCE[2]))
    for what, value, tol in fields:
        if len(value) != len(exposure):
            continue
        bad = np.flatnonzero(np.max(np.abs(value - value[first[exposure]]), axis=1) > tol)
        if bad.size:
            k = int(bad[0])
            raise DataError(
                f"{key}: the photos {problem.photo_ids[first[exposure[k]]]!r} and {problem.photo_ids[k]!r} of exposure "
                f"{rig.exposure_ids[exposure[k]]} differ in their {what}; the photos of one exposure share its GNSS/INS record",
                key=setting,
            )


def check_problem(problem) -> None:
    """DataError / EstimationError naming what the bias needs and the problem lacks: GNSS
    positions, a strip per photo (in a rig the same for the photos of one exposure), and control points (weighted or fixed: without
    them a shift of the block's GNSS is a shift of the whole block, not determinable)."""
    bias = problem.gnss_bias
    check_extras_allowed(problem, "gnss_bias")
    if len(bias.strip) != len(problem.photo_ids):
        raise DataError(f"gnss_bias: {len(bias.strip)} strip numbers for {len(problem.photo_ids)} photos", key="gnss_bias")
    if bias.prior_sigmas() is not None and np.all(np.isfinite(bias.prior_sigmas())):
        return
    role = np.asarray(problem.point_role).astype(str)[np.asarray(problem.obs_point, dtype=np.int64)]
    if not np.any(role == "control"):
        what = "the GNSS shift of the block" if bias.mode == "block" else f"the GNSS shifts of strips {', '.join(map(str, bias.groups))}"
        raise EstimationError(
            f"gnss_bias {bias.mode}: {what} cannot be determined without control points (a shift of the GNSS moves the whole block "
            "with it); give control points (role control in setting 'points')"
        )


#: a correlation of a GNSS shift or the time offset with the lever arm above this (in
#: magnitude) is a warning: the data hardly tell them apart
CORRELATION_WARNING = 0.9
#: the strongest pairs a warning names
CORRELATION_PAIRS_SHOWN = 4


def correlation_warnings(bias, has_latency: bool, free, q, levers=None) -> list:
    """Warning lines where the lever arm (free entries 3, 4, 5 of ``free``, the calibration's
    free globals) correlates with a GNSS shift or drift of ``bias`` (entries after the free
    ones) or with the time offset (the last entry), or the time offset with a shift, beyond
    :data:`CORRELATION_WARNING`: opposite strips make a strip shift look like l_x, l_y, a common
    up-shift like l_z; constant speed makes v·Δt an along-track lever arm, or within a strip that
    strip's shift. ``q`` the covariance of all the globals. ``levers``: [(position in ``free``,
    name)] of the lever arm entries where they are not entries 3, 4, 5 (a camera rig: every
    camera's own lever arm, ``l_x of camera left``; :func:`rig_levers`)."""
    free = [int(f) for f in free]
    lever = [(free.index(c), f"l_{'xyz'[c - 3]}") for c in (3, 4, 5) if c in free] if levers is None else list(levers)
    q = np.asarray(q, float)
    std = np.sqrt(np.maximum(np.diag(q), 0.0))
    nf, last = len(free), len(q) - 1

    def rho(i, j):
        return float(q[i, j] / (std[i] * std[j])) if std[i] > 0 and std[j] > 0 else 0.0

    def strongest(pairs):
        strong = sorted((p for p in pairs if abs(p[0]) > CORRELATION_WARNING), key=lambda p: -abs(p[0]))
        shown = "; ".join(f"{a} with {b} (rho = {r:+.3f})" for r, a, b in strong[:CORRELATION_PAIRS_SHOWN])
        more = f" and {len(strong) - CORRELATION_PAIRS_SHOWN} more" if len(strong) > CORRELATION_PAIRS_SHOWN else ""
        return len(strong), shown + more

    out = []
    if bias is not None and lever:
        n, shown = strongest((rho(i, nf + j), name, bias.parameter_name(j)) for i, name in lever for j in range(bias.size))
        if n:
            out.append(
                f"the lever arm correlates with the GNSS bias beyond |rho| {CORRELATION_WARNING:g} in {n} pair(s): {shown}; "
                "the strips' shifts take up the lever arm (cross strips, attitude changes or a surveyed lever arm held fixed separate them)"
            )
    if has_latency and lever:
        strong = [(rho(i, last), name) for i, name in lever if abs(rho(i, last)) > CORRELATION_WARNING]
        if strong:
            shown = "; ".join(f"{name} (rho = {r:+.3f})" for r, name in strong)
            out.append(
                f"the time offset correlates with the lever arm beyond |rho| {CORRELATION_WARNING:g}: {shown}; "
                "v*dt is an along-track lever arm where the speed hardly changes (speed changes, turns or a fixed lever arm separate them)"
            )
    if has_latency and bias is not None:
        n, shown = strongest((rho(last, nf + j), "the time offset", bias.parameter_name(j)) for j in range(bias.size))
        if n:
            out.append(
                f"the time offset correlates with the GNSS bias beyond |rho| {CORRELATION_WARNING:g} in {n} pair(s): {shown}; "
                "within a strip at one speed v*dt is the strip's shift (speed changes within the strips or the angular rates, "
                "rate_x, rate_y, rate_z columns, separate them)"
            )
    return out


def rig_levers(rig, free, block: int) -> list:
    """[(position in ``free``, ``l_x of camera <id>``)] of every camera's free lever arm entries
    (entries 3, 4, 5 of each camera's ``block`` entries of a rig's globals), for
    :func:`correlation_warnings`."""
    out = []
    for i, f in enumerate(int(f) for f in free):
        cam, j = divmod(f, block)
        if 3 <= j < 6:
            out.append((i, f"l_{'xyz'[j - 3]} of camera {rig.cameras[cam].id}"))
    return out
