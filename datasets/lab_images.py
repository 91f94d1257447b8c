"""The paper's laboratory calibration (§6) with image observations.

A 3-D test field of 10 m x 6 m (a floor with stands, boxes and a wall strip: points from
0 to about 1.6 m above the floor) with 40 control points (tachymeter, < 1 mm) and signalled
tie points; 28 photos (4 strips of 7, the crane's serpentine of
:func:`dgeo_graph.datasets.lab.strip_layout`) 3.5-7 m above the floor; camera f = 28 mm,
3060 x 2036 pixels of 9 µm (f = 28 / 0.009 px), image noise 2 µm (0.22 px); INS attitude
and its noise as the angle-level lab simulator (:mod:`dgeo_graph.datasets.lab`: roll
-1.45 deg, pitch -0.45 deg, heading -28.8 deg, each spread by +-0.5 deg; sigma 0.005,
0.005, 0.025 deg); a lever arm of a few cm and the paper's misalignment (Table 5).

The field's origin is the paper's point 0 (EPSG:31466), the object frame the tangent
plane there. Records and conventions: :mod:`dgeo_graph.datasets.bundle_sim`.
"""

from __future__ import annotations

import numpy as np

from dgeo_graph import conventions as _conventions
from dgeo_graph.datasets.bundle_sim import (
    BundleSimulation,
    assemble,
    object_frame_at,
    write_bundle_project,
)
from dgeo_graph.datasets.lab import INS_SIGMA_DEG, PAPER_ORIGIN, strip_layout
from dgeo_graph.geometry.crs import PositionCRS
from dgeo_graph.georef.camera import Camera

#: the lab camera: 3060 x 2036 pixels of 9 µm, f = 28 mm
PIXEL_SIZE_MM = 0.009
LAB_CAMERA = Camera(width=3060, height=2036, focal=28.0 / PIXEL_SIZE_MM)
#: image noise: 2 µm
IMAGE_SIGMA_PX = 0.002 / PIXEL_SIZE_MM
#: the paper's Table 5 misalignment [deg]
MISALIGNMENT_DEG = (0.2126, 0.3138, 0.0989)
MISALIGNMENT_RAD = tuple(float(v) for v in np.radians(MISALIGNMENT_DEG))
INS_SIGMA_RAD = tuple(float(v) for v in np.radians(INS_SIGMA_DEG))
#: a lever arm of a few cm [m], INS body frame
LEVER_ARM_M = (0.045, -0.062, 0.085)
#: the mounting of the shipped lab project: the camera as the aircraft carries it
PROJECT_MOUNTING_DEG = 90


def lab_points(rng: np.random.Generator, n_control: int = 40, n_tie: int = 20, field_size=(10.0, 6.0)):
    """Point coordinates (Q, 3) [m] in the field (origin at its centre, z up from the floor):
    a jittered grid, so that every part of the field has points; about 60 % on the floor,
    the rest on stands and boxes (0.3-1.2 m) and on a wall strip along one long side
    (1.0-1.6 m). Control first, then tie points."""
    n = n_control + n_tie
    cols = int(np.ceil(np.sqrt(n * field_size[0] / field_size[1])))
    rows = int(np.ceil(n / cols))
    gx, gy = np.meshgrid((np.arange(cols) + 0.5) / cols, (np.arange(rows) + 0.5) / rows)
    cells = np.stack([gx.ravel(), gy.ravel()], -1)[rng.permutation(rows * cols)[:n]]
    jitter = rng.uniform(-0.35, 0.35, (n, 2)) / np.array([cols, rows])
    xy = (cells + jitter - 0.5) * np.asarray(field_size)
    z = np.where(rng.uniform(size=n) < 0.6, rng.normal(0.0, 0.01, n), rng.uniform(0.3, 1.2, n))
    wall = xy[:, 1] > 0.4 * field_size[1]
    z[wall] = rng.uniform(1.0, 1.6, int(wall.sum()))
    return np.column_stack([xy, z])


def simulate_lab_images(
    rng: np.random.Generator,
    *,
    misalignment=MISALIGNMENT_RAD,
    lever_arm_body=LEVER_ARM_M,
    system: str = "bluh",
    mounting_deg: int = 0,
    camera: Camera = LAB_CAMERA,
    image_sigma_px: float = IMAGE_SIGMA_PX,
    ins_sigma=INS_SIGMA_RAD,
    position_sigma=(0.002, 0.002, 0.002),
    control_sigma=(0.0005, 0.0005, 0.0005),
    n_control: int = 40,
    n_check: int = 0,
    n_tie: int = 20,
    n_strips: int = 4,
    per_strip: int = 7,
    heights=(3.5, 7.0),
    heading_deg: float = -28.8,
    attitude_spread_deg: float = 0.5,
    crs: str = "EPSG:31466",
    origin=PAPER_ORIGIN,
) -> BundleSimulation:
    """Simulate the lab flight with image observations; see the module docstring.

    ``misalignment`` [rad] (model exact), ``lever_arm_body`` [m]; ``ins_sigma`` (roll,
    pitch, heading) [rad]; ``position_sigma`` [m] of the reference-point positions (the lab
    has no GNSS: the crane's surveyed stops); ``control_sigma`` [m]. The last ``n_check``
    of the ``n_control`` surveyed points get role ``check``. Zeros give noise-free data.
    """
    conv = _conventions.get(system)
    pcrs = PositionCRS.from_user(crs)
    frame = object_frame_at(pcrs, origin)
    east, north = strip_layout(n_strips, per_strip)
    n = east.size
    height = rng.uniform(heights[0], heights[1], n)
    reference = np.column_stack([east, north, height])
    spread = np.radians(attitude_spread_deg)
    roll = np.radians(-1.45) + rng.uniform(-spread, spread, n)
    pitch = np.radians(-0.45) + rng.uniform(-spread, spread, n)
    heading = np.radians(heading_deg) + rng.uniform(-spread, spread, n)
    ids = tuple(f"{100 * (k // per_strip + 1) + k % per_strip + 1}" for k in range(n))

    points = lab_points(rng, n_control, n_tie)
    q = len(points)
    point_ids = np.array([f"{1001 + k}" if k < n_control else f"{2001 + k - n_control}" for k in range(q)], dtype=object)
    roles = np.array(["control"] * (n_control - n_check) + ["check"] * n_check + ["tie"] * n_tie, dtype=object)
    point_sigma = np.tile(np.asarray(control_sigma, float), (q, 1))
    # a generous radius: the widest footprint (7 m up, low points) plus the tilt
    radius = float(np.hypot(camera.width, camera.height) / camera.focal * heights[1] / 2 + 1.0)
    return assemble(
        "lab",
        frame=frame,
        pcrs=pcrs,
        origin=origin,
        photo_ids=ids,
        reference_object=reference,
        roll=roll,
        pitch=pitch,
        heading=heading,
        convention=conv,
        mounting_deg=mounting_deg,
        misalignment=misalignment,
        lever_arm_body=lever_arm_body,
        point_ids=point_ids,
        points_object=points,
        roles=roles,
        point_sigma=point_sigma,
        camera=camera,
        image_sigma_px=image_sigma_px,
        attitude_sigma=ins_sigma,
        position_sigma=position_sigma,
        search_radius=radius,
        rng=rng,
    )


def write_lab_images_project(folder, seed: int = 2001, *, outputs: bool = True, **kwargs) -> BundleSimulation:
    """Simulate the lab block (``simulate_lab_images(np.random.default_rng(seed), **kwargs)``;
    the camera mounted turned by :data:`PROJECT_MOUNTING_DEG` unless ``mounting_deg`` is
    given, as in the aircraft of :func:`dgeo_graph.datasets.aerial.write_aerial_project`) and
    write it as a project into ``folder``
    (:func:`dgeo_graph.datasets.bundle_sim.write_bundle_project`, with its ``outputs``); returns
    the simulation. The shipped ``datasets/lab_bundle`` is ``write_lab_images_project(folder,
    outputs=False)``."""
    kwargs.setdefault("mounting_deg", PROJECT_MOUNTING_DEG)
    sim = simulate_lab_images(np.random.default_rng(seed), **kwargs)
    write_bundle_project(sim, folder, outputs=outputs)
    return sim
