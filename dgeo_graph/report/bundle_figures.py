"""Plots of a bundle or georeferencing report: image residuals as vectors on the image
format and as histograms against the expected normal curve, check-point errors (horizontal
scatter with the RMSE circles, vertical histogram) and, where the file gives check-point
positions, their error vectors on a plan view."""

from __future__ import annotations

import numpy as np

from dgeo_graph.report.plot import BLUNDER, Plot, figure, plan_offset, style, to_plot

#: above this many listed residuals the image format shows the mean vector per grid cell
DENSE_VECTORS = 3000
#: grid cells along the image's longer side (for the mean vectors)
GRID_CELLS = 16
#: fewest residuals a grid cell needs for its mean vector to be drawn
MIN_PER_CELL = 3


def _round_length(value: float) -> float:
    """1, 2 or 5 times a power of ten, at or below ``value`` (the key arrow's length)."""
    if not value > 0:
        return 1.0
    p = 10.0 ** np.floor(np.log10(value))
    return float(max(m for m in (1.0, 2.0, 5.0) if m * p <= value * (1 + 1e-12)) * p)


def _cell_means(xy, d, width, height):
    """(centres (k, 2), mean residuals (k, 2), counts (k,)) of the grid cells with at least
    :data:`MIN_PER_CELL` residuals; square cells, :data:`GRID_CELLS` along the longer side."""
    size = max(width, height) / GRID_CELLS
    nx, ny = int(np.ceil(width / size)), int(np.ceil(height / size))
    ix = np.clip((xy[:, 0] // size).astype(int), 0, nx - 1)
    iy = np.clip((xy[:, 1] // size).astype(int), 0, ny - 1)
    cell = iy * nx + ix
    counts = np.bincount(cell, minlength=nx * ny)
    sums = np.stack([np.bincount(cell, weights=d[:, k], minlength=nx * ny) for k in range(2)], axis=1)
    keep = np.flatnonzero(counts >= MIN_PER_CELL)
    centres = np.stack([(keep % nx + 0.5) * size, (keep // nx + 0.5) * size], axis=1)
    return centres, sums[keep] / counts[keep, None], counts[keep]


def reprojection_vectors(section) -> Plot | None:
    """The image residuals as vectors on the image format (the image rectangle; pixel axes
    x right, y down), exaggerated by a stated factor, with a key arrow; above
    :data:`DENSE_VECTORS` residuals the mean vector of each grid cell instead (a systematic
    pattern, such as an unmodelled distortion, then shows).

    Long because the two modes (every vector, cell means) share the figure, its key and its
    caption; split, the scale and the texts would be passed between the parts."""
    res = section.image_residuals
    if res is None or not len(res.d):
        return None
    camera = section.camera or {}
    width = float(camera.get("width") or np.max(res.xy[:, 0]) * 1.05)
    height = float(camera.get("height") or np.max(res.xy[:, 1]) * 1.05)
    from matplotlib.patches import Rectangle

    dense = len(res.d) > DENSE_VECTORS
    if dense:
        at, vec, _ = _cell_means(res.xy, res.d, width, height)
        what = f"mean residual of each grid cell ({len(at)} cells with at least {MIN_PER_CELL} of the {len(res.d)} residuals listed)"
    else:
        at, vec = res.xy, res.d
        what = f"every residual listed ({len(res.d)})"
    length = np.hypot(vec[:, 0], vec[:, 1])
    typical = max(float(np.percentile(length, 95)) if len(length) else 0.0, 1e-12)
    scale = (0.06 if dense else 0.04) * max(width, height) / typical
    key = _round_length(typical)
    margin = 0.04 * max(width, height)
    with style():
        fig = figure(8.0, 6.0 * (height + 2 * margin) / (width + 2 * margin) + 1.3)
        ax = fig.subplots()
        ax.add_patch(Rectangle((0, 0), width, height, fill=False, color="0.25", lw=1.2, label="image format"))
        if len(at):
            q = ax.quiver(
                at[:, 0], at[:, 1], vec[:, 0] * scale, vec[:, 1] * scale, length, angles="xy", scale_units="xy", scale=1, cmap="viridis", width=0.0025
            )
            fig.colorbar(q, ax=ax, label="mean |residual| of the cell [px]" if dense else "|residual| [px]", shrink=0.8)
            ax.quiverkey(q, 0.82, 1.02, key * scale, f"{key:g} px", labelpos="E", coordinates="axes", color="0.1")
        ax.set_xlim(-margin, width + margin)
        ax.set_ylim(height + margin, -margin)  # pixel y down
        ax.set_aspect("equal")
        ax.set_xlabel("x [px]")
        ax.set_ylabel("y [px]")
        fig.suptitle(f"Image residuals on the image format ({width:g} × {height:g} px), vectors × {scale:.3g}")
    caption = (
        f"{res.definition[:1].upper()}{res.definition[1:]}: {what}, from {res.n} observations ({res.rule}). "
        f"Vectors drawn {scale:.3g} times their length; the key arrow is {key:g} px."
    )
    return to_plot(fig, "reprojection_vectors", "Image residuals on the image format", caption)


def _normal(ax, half, sd, label):
    t = np.linspace(-half, half, 200)
    ax.plot(t, np.exp(-0.5 * (t / sd) ** 2) / (sd * np.sqrt(2 * np.pi)), color="0.15", lw=1.3, label=label)
    ax.legend(loc="upper right", fontsize=7)


def reprojection_histogram(section) -> Plot | None:
    """The image residuals' x and y components [px] against a normal curve with their RMS
    and, where the file lists normalised residuals, those against N(0, 1), the curve the
    stochastic model expects."""
    res = section.image_residuals
    if res is None or len(res.d) < 2:
        return None
    panels = [("dx, dy [px]", res.d.ravel(), res.rms_px, f"N(0, RMS {res.rms_px:.3g} px)")]
    if res.w is not None:
        panels.append(("normalised residual w (x and y)", res.w.ravel(), 1.0, "N(0, 1)"))
    with style():
        fig = figure(9.0, 3.2)
        axes = fig.subplots(1, len(panels))
        axes = np.atleast_1d(axes)
        for ax, (label, v, sd, curve) in zip(axes, panels):
            half = max(4.0 * sd, float(np.max(np.abs(v)))) if sd > 0 else 1.0
            ax.hist(v, bins=min(60, max(8, int(np.sqrt(len(v))) + 2)), range=(-half, half), density=True, color="#1f77b4", alpha=0.6, edgecolor="white")
            if sd > 0:
                _normal(ax, half, sd, curve)
            ax.set_xlabel(label)
        axes[0].set_ylabel("density")
        fig.suptitle(f"Image residuals: {len(res.d)} observations, x and y pooled")
    if res.w is not None:
        caption = (
            "Right: the normalised residuals against N(0, 1), what the stochastic model expects; left: the pixel residuals against a normal with their RMS."
        )
    else:
        caption = "No normalised residuals in the file: the curve is a normal with the residuals' own RMS."
    return to_plot(fig, "reprojection_histogram", "Image residual histograms", caption)


def check_point_errors(cp) -> Plot | None:
    """Horizontal errors (dx, dy) with the tested and predicted RMSE_H circles; vertical
    errors against a normal curve with the predicted RMSE_V (else the tested one)."""
    if cp is None or not len(cp.errors):
        return None
    e = cp.errors
    with style():
        fig = figure(9.0, 4.0)
        left, right = fig.subplots(1, 2, width_ratios=(1, 1.3))
        left.scatter(e[:, 0], e[:, 1], s=10, alpha=0.6, color="#1f77b4")
        t = np.linspace(0, 2 * np.pi, 200)
        for radius, line, label in ((cp.rmse_horizontal_m, "-", "tested RMSE_H"), (cp.predicted_rmse_horizontal_m, "--", "predicted RMSE_H")):
            if radius:
                left.plot(radius * np.cos(t), radius * np.sin(t), line, color=BLUNDER if line == "-" else "0.3", label=f"{label} {radius:.3f} m")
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
    """Each check point's horizontal error vector at its reference position, coloured by its
    vertical error, exaggerated by a stated factor with a key arrow."""
    if cp is None or cp.position is None or not len(cp.errors):
        return None
    xy, e = cp.position, cp.errors
    xy, axes = plan_offset(xy, ("x east [m]", "y north [m]"))
    span = float(np.ptp(xy, axis=0).max()) or 1.0
    typical = max(float(np.percentile(np.hypot(e[:, 0], e[:, 1]), 95)), 1e-12)
    scale = 0.05 * span / typical
    key = _round_length(typical)
    with style():
        fig = figure(7.5, 6.5)
        ax = fig.subplots()
        q = ax.quiver(xy[:, 0], xy[:, 1], e[:, 0] * scale, e[:, 1] * scale, e[:, 2], angles="xy", scale_units="xy", scale=1, cmap="coolwarm", width=0.003)
        ax.quiverkey(q, 0.05, 0.96, key * scale, f"{key:g} m", labelpos="E", coordinates="axes", color="0.1")
        fig.colorbar(q, ax=ax, label="error z [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.ticklabel_format(useOffset=False, style="plain")
        ax.set_xlabel(axes[0])
        ax.set_ylabel(axes[1])
        fig.suptitle(f"Check-point errors on a plan view, n = {cp.n} (vectors × {scale:.3g})")
    frame = f" Positions: the reference points, {cp.position_frame}." if cp.position_frame else ""
    caption = (
        f"Horizontal error vectors (intersected − reference) drawn {scale:.3g} times their length; the key arrow is {key:g} m; colour: vertical error.{frame}"
    )
    return to_plot(fig, "check_point_plan", "Check-point error vectors", caption)


def bundle_plots(section) -> list:
    from dgeo_graph.report.bundle_gnss import gnss_bias_plot

    return [
        reprojection_vectors(section),
        reprojection_histogram(section),
        check_point_errors(section.check_points),
        check_point_plan(section.check_points),
        gnss_bias_plot(section),
    ]
