"""Determinacy of a camera rig's parameters (:mod:`.rig`), named per camera.

As for one camera (:mod:`.selfcal`): with Q the a-priori covariance of the free globals
(every other unknown adjusted) and N = JᵀJ before any elimination, the variance inflation
of a parameter k is VIF_k = Q_kk·N_kk = 1/(1 − R_k²). Every free parameter of every camera
(boresight, lever arm, lens) with VIF ≥ :data:`~.selfcal.UNDETERMINED_VIF` is an
EstimationError naming it and its camera, with the parameters it is confounded with
(|ρ| > 0.99): a camera that sees flat ground from one direction only (its focal length and
lever arm z, its principal point and boresight), a lever arm without attitude variation and
without control (it and the GNSS positions). The global entries after the cameras' (a GNSS
bias per strip, the time offset: :mod:`.gnss_bias`, :mod:`.latency`) are checked alike and
named as in the one-camera bundle (``the GNSS shift E of strip 2``). A lens parameter whose σ moves an image corner
by more than 1 mrad of view angle is a warning naming it (as :func:`.selfcal.check_intrinsics`).
"""

from __future__ import annotations

import numpy as np

from dgeo_graph.errors import EstimationError

from .lens import LENS_PARAMETERS, lens_jacobians
from .rig import CAMERA_BLOCK
from .selfcal import PARTNER_CORRELATION, UNDETERMINED_VIF, WEAK_CORNER_RAD

__all__ = ["check_rig_determinacy", "corner_effects"]

_HINT = (
    "estimate less of that camera, or add what separates it (GNSS positions, control points, height differences in the scene, "
    "strips flown in opposite directions, turns of the INS)"
)


def corner_effects(lens, width: float, height: float) -> np.ndarray:
    """|∂pixel/∂θ| (10,) of each lens parameter at the worst image corner of a camera."""
    f, cx, cy = lens[0], lens[1], lens[2]
    corners = np.array([[(u - cx) / f, (v - cy) / f, 1.0] for u in (0.0, width) for v in (0.0, height)]).T
    d_lens = lens_jacobians(corners, np.asarray(lens, float))[2]
    return np.max(np.hypot(d_lens[0], d_lens[1]), axis=1)


def check_rig_determinacy(normal, graph, values, warnings) -> None:
    """EstimationError naming the undetermined parameters of the rig's cameras; a warning per
    weakly determined lens parameter (module docstring)."""
    sv = graph.sv
    rig = sv.rig.rig
    free = np.asarray(sv.free, dtype=np.int64)
    if not len(free) and not len(sv.rig.extra_names):
        return
    q = normal.global_covariance()  # the free entries, then a GNSS bias's and the time offset's
    information = np.asarray(normal.full)[-len(q) :]
    var = np.diag(q)
    with np.errstate(invalid="ignore", divide="ignore"):
        vif = var * information
        std = np.sqrt(np.clip(var, 0.0, None))
        corr = q / np.outer(std, std)

    def named(k):
        return rig.parameter_name(free[k]) if k < len(free) else sv.rig.extra_names[k - len(free)]

    bad = [k for k in range(len(q)) if not vif[k] < UNDETERMINED_VIF]
    if bad:
        partners = sorted({int(j) for k in bad for j in np.flatnonzero(np.abs(corr[k]) > PARTNER_CORRELATION) if j not in bad})
        also = f" (together with {', '.join(named(j) for j in partners)})" if partners else ""
        raise EstimationError(
            f"not determined by the block: {', '.join(named(k) for k in bad)}{also}; its variance is inflated "
            f"{np.nanmax(vif[bad]):.1e}x by its correlation with the other unknowns (bound {UNDETERMINED_VIF:.0e}): {_HINT}",
            key="estimate",
        )
    full = graph.model.full_globals(values[2]).reshape(len(rig.cameras), CAMERA_BLOCK)
    for k, f in enumerate(free):
        cam, j = divmod(int(f), CAMERA_BLOCK)
        if j < 6:
            continue
        camera = rig.cameras[cam].camera
        effect = std[k] * corner_effects(full[cam, 6:], camera.width, camera.height)[j - 6]
        bound = WEAK_CORNER_RAD * float(full[cam, 6])
        if effect > bound:
            name = LENS_PARAMETERS[j - 6]
            warnings.append(
                f"{rig.parameter_name(f)} is only weakly determined: sigma {std[k]:.3g} ({name}) moves an image corner by {effect:.3g} px "
                f"(more than {WEAK_CORNER_RAD * 1e3:g} mrad, {bound:.3g} px); variance inflation {vif[k]:.1e}"
            )
