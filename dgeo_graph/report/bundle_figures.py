"""Plots of a bundle or georeferencing report: reprojection-residual vectors on the image
format, check-point errors (horizontal scatter with the RMSE circles, vertical histogram)
and, where the file gives check-point positions, their error vectors on a plan view."""

from __future__ import annotations

import numpy as np

from dgeo_graph.report.figures import BLUNDER, Plot, _figure, _style, plan_offset, to_plot


def reprojection_vectors(section) -> Plot | None:
    """Every observation's reprojection residual as a vector at its pixel, on the image
    format (pixel axes: x right, y down), exaggerated to be seen."""
    v = section.residual_vectors
    camera = section.camera or {}
    if v is None or not len(v):
        return None
    width = float(camera.get("width") or np.max(v[:, 0]) * 1.05)
    height = float(camera.get("height") or np.max(v[:, 1]) * 1.05)
    from matplotlib.patches import Rectangle

    length = np.hypot(v[:, 2], v[:, 3])
    scale = 0.04 * max(width, height) / max(float(np.percentile(length, 95)), 1e-12)
    with _style():
        fig = _figure(8.0, 8.0 * height / width + 0.8)
        ax = fig.subplots()
        ax.add_patch(Rectangle((0, 0), width, height, fill=False, color="0.3"))
        q = ax.quiver(v[:, 0], v[:, 1], v[:, 2] * scale, v[:, 3] * scale, length, angles="xy", scale_units="xy", scale=1, cmap="viridis", width=0.002)
        fig.colorbar(q, ax=ax, label="|residual| [px]", shrink=0.8)
        ax.set_xlim(0, width)
        ax.set_ylim(height, 0)  # pixel y down
        ax.set_aspect("equal")
        ax.set_xlabel("x [px]")
        ax.set_ylabel("y [px]")
        fig.suptitle(f"Reprojection residuals on the image format (vectors × {scale:.3g})")
    return to_plot(fig, "reprojection_vectors", "Reprojection residuals", f"All images' observations; vectors exaggerated {scale:.3g} times.")


def check_point_errors(cp) -> Plot | None:
    """Horizontal errors (dx, dy) with the tested and predicted RMSE_H circles; vertical
    errors against a normal curve with the predicted RMSE_V (else the tested one)."""
    if cp is None or not len(cp.errors):
        return None
    e = cp.errors
    with _style():
        fig = _figure(9.0, 4.0)
        left, right = fig.subplots(1, 2, width_ratios=(1, 1.3))
        left.scatter(e[:, 0], e[:, 1], s=10, alpha=0.6, color="#1f77b4")
        t = np.linspace(0, 2 * np.pi, 200)
        for radius, style, label in ((cp.rmse_horizontal_m, "-", "tested RMSE_H"), (cp.predicted_rmse_horizontal_m, "--", "predicted RMSE_H")):
            if radius:
                left.plot(radius * np.cos(t), radius * np.sin(t), style, color=BLUNDER if style == "-" else "0.3", label=f"{label} {radius:.3f} m")
        left.set_aspect("equal", adjustable="datalim")
        left.set_xlabel("error x [m]")
        left.set_ylabel("error y [m]")
        left.legend(loc="upper right", fontsize=7)
        dz = e[:, 2][np.isfinite(e[:, 2])]
        sd = (cp.predicted_rmse_m or cp.rmse_m)[2]
        half = max(4 * sd, float(np.max(np.abs(dz)))) if len(dz) and sd else 1.0
        right.hist(dz, bins=min(40, max(6, int(np.sqrt(len(dz))) + 2)), range=(-half, half), density=True, color="#2ca02c", alpha=0.6, edgecolor="white")
        if sd:
            z = np.linspace(-half, half, 200)
            right.plot(z, np.exp(-0.5 * (z / sd) ** 2) / (sd * np.sqrt(2 * np.pi)), color="0.15", label=f"N(0, {sd:.3f} m)")
            right.legend(loc="upper right", fontsize=7)
        right.set_xlabel("error z [m]")
        right.set_ylabel("density")
        fig.suptitle(f"Check-point errors (intersected − reference), n = {cp.n}")
    return to_plot(fig, "check_point_errors", "Check-point errors", "Horizontal errors with the RMSE_H circles; vertical errors against the predicted normal.")


def check_point_plan(cp) -> Plot | None:
    """Each check point's horizontal error vector at its position, coloured by its vertical error."""
    if cp is None or cp.position is None or not len(cp.errors):
        return None
    xy, e = cp.position, cp.errors
    xy, axes = plan_offset(xy, ("x [m]", "y [m]"))
    span = float(np.ptp(xy, axis=0).max()) or 1.0
    scale = 0.05 * span / max(float(np.percentile(np.hypot(e[:, 0], e[:, 1]), 95)), 1e-12)
    with _style():
        fig = _figure(7.5, 6.5)
        ax = fig.subplots()
        q = ax.quiver(xy[:, 0], xy[:, 1], e[:, 0] * scale, e[:, 1] * scale, e[:, 2], angles="xy", scale_units="xy", scale=1, cmap="coolwarm", width=0.003)
        fig.colorbar(q, ax=ax, label="error z [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.ticklabel_format(useOffset=False, style="plain")
        ax.set_xlabel(axes[0])
        ax.set_ylabel(axes[1])
        fig.suptitle(f"Check-point errors on a plan view (horizontal vectors × {scale:.3g})")
    return to_plot(fig, "check_point_plan", "Check-point error vectors", "Horizontal error vectors, exaggerated; colour: vertical error.")


def bundle_plots(section) -> list:
    return [reprojection_vectors(section), check_point_errors(section.check_points), check_point_plan(section.check_points)]
