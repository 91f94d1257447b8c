"""Simulator of the paper's laboratory calibration (§6), and the shipped demo project.

28 photos (4 strips of 7) over a 10 m x 6 m test field, taken from a crane 3.5-7 m above
the ground with 60 % forward and 40 % side overlap; INS attitude noise 0.005 deg (roll,
pitch) and 0.025 deg (heading), photogrammetric angle noise 0.003 gon (phi, omega) and
0.011 gon (kappa), all Gaussian; a chosen misalignment (model ``exact`` by default: the
camera attitude is ``image_from_body @ exp(-[e]x) @ body_from_object``).

Positions are Gauss-Krüger zone 2 (EPSG:31466) around the paper's point 0 unless another
projected CRS and origin are given. Randomness only from the ``np.random.Generator``
passed in; the truth is returned with the data so that a test can compare.

Frames and names: :mod:`dgeo_graph.geometry.rotations`.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from dgeo_graph import conventions as _conventions
from dgeo_graph.datasets import PAPER_ORIGIN  # noqa: F401  (the paper's point 0; re-exported)
from dgeo_graph.geometry.crs import PositionCRS
from dgeo_graph.geometry.frames import make_object_frame
from dgeo_graph.geometry.rotations import nav_from_body, roll_pitch_heading_from_nav_from_body
from dgeo_graph.georef import chain
from dgeo_graph.records import InsRecords, PhotoRecords
from dgeo_graph.units import from_rad, to_rad

#: the paper's §6 sensor accuracies
INS_SIGMA_DEG = (0.005, 0.005, 0.025)  # roll, pitch, heading
PHOTO_SIGMA_GON = (0.003, 0.003, 0.011)  # phi, omega, kappa


@dataclass(frozen=True)
class LabSimulation:
    """Simulated INS and photo records with their truth.

    ``truth`` holds ``misalignment`` [rad] and its ``misalignment_model``, the true INS
    attitude (``roll``, ``pitch``, ``heading`` [rad]) and the true photo angles [rad].
    """

    ins: InsRecords
    photo: PhotoRecords
    system: str
    frame: str
    origin: tuple
    truth: dict = field(default_factory=dict)


def perturb_nav_from_body(nav_from_body_matrix, sigma_rph, rng):
    """Add Gaussian roll/pitch/heading errors (sigma [rad]) as errors of the Euler angles.

    The INS reports angles; its errors are errors of those angles (nav-frame errors: a
    heading error is a rotation about the nav z axis, not the body z axis).
    """
    roll, pitch, heading = roll_pitch_heading_from_nav_from_body(nav_from_body_matrix)
    n = np.size(roll)
    noise = rng.standard_normal((n, 3)) * np.asarray(sigma_rph, float)
    return roll + noise[:, 0], pitch + noise[:, 1], heading + noise[:, 2]


def strip_layout(n_strips: int = 4, per_strip: int = 7, field_size=(10.0, 6.0)):
    """Exposure positions (east, north) [m] of a regular block over the test field."""
    east = np.linspace(0.1, 0.9, per_strip) * field_size[0] - field_size[0] / 2
    north = np.linspace(0.15, 0.85, n_strips) * field_size[1] - field_size[1] / 2
    e, n = np.meshgrid(east, north)
    # serpentine order, as a crane flies it
    e[1::2] = e[1::2, ::-1]
    return e.ravel(), n.ravel()


def lab_attitudes(rng: np.random.Generator, n: int, heading_deg: float = -28.8, attitude_spread_deg: float = 0.5, heading_spread_deg: float = 0.5):
    """The true INS attitudes (roll, pitch, heading) [rad], (n,) each, of the lab flight: the
    paper's crane attitude (roll -1.45 deg, pitch -0.45 deg) varied uniformly by
    ``attitude_spread_deg``, heading ``heading_deg`` varied by ``heading_spread_deg``."""
    spread = np.radians(attitude_spread_deg)
    roll = np.radians(-1.45) + rng.uniform(-spread, spread, n)
    pitch = np.radians(-0.45) + rng.uniform(-spread, spread, n)
    heading = np.radians(heading_deg) + rng.uniform(-1, 1, n) * np.radians(heading_spread_deg)
    return roll, pitch, heading


def simulate_lab(
    rng: np.random.Generator,
    misalignment=(np.radians(0.2126), np.radians(0.3138), np.radians(0.0989)),
    *,
    system: str = "bluh",
    frame: str = "tangent",
    misalignment_model: str = "exact",
    n_strips: int = 4,
    per_strip: int = 7,
    crs: str = "EPSG:31466",
    origin=PAPER_ORIGIN,
    ins_sigma=tuple(np.radians(INS_SIGMA_DEG)),
    photo_sigma=tuple(to_rad(PHOTO_SIGMA_GON, "gon")),
    heading_deg: float = -28.8,
    attitude_spread_deg: float = 0.5,
    heading_spread_deg: float = 0.5,
    heights=(3.5, 7.0),
) -> LabSimulation:
    """Simulate the lab calibration flight; see the module docstring.

    ``misalignment`` [rad]; ``ins_sigma`` (roll, pitch, heading) and ``photo_sigma`` (phi,
    omega, kappa) [rad] (zeros give noise-free data). ``attitude_spread_deg`` and
    ``heading_spread_deg`` set how much the true attitude varies between photos (the
    paper's crane held roll/pitch within about 1.5 deg and heading within 1 deg; more
    spread is allowed so that tests can vary the geometry).

    Long because the scene, the attitudes and the noise are drawn in one pass in a fixed order: the seeded data (and the shipped demo project) must stay the same.
    """
    pcrs = PositionCRS.from_user(crs)
    east, north = strip_layout(n_strips, per_strip)
    n = east.size
    height_above = rng.uniform(heights[0], heights[1], n)
    positions = np.stack([origin[0] + east, origin[1] + north, origin[2] + height_above], axis=-1)
    lat, lon, h = pcrs.geodetic_from_positions(positions[:, 0], positions[:, 1], positions[:, 2])
    origin_geodetic = pcrs.geodetic_from_positions(*origin)
    object_frame = make_object_frame(frame, pcrs, tuple(float(v) for v in origin_geodetic))

    roll_t, pitch_t, heading_t = lab_attitudes(rng, n, heading_deg, attitude_spread_deg, heading_spread_deg)
    c_bn = nav_from_body(roll_t, pitch_t, heading_t)

    conv = _conventions.get(system)
    e = np.asarray(misalignment, dtype=float)
    image_from_object = (
        conv.image_from_body
        @ chain.misalignment_matrix(e, misalignment_model)
        @ chain.body_from_object(roll_t, pitch_t, heading_t, object_frame.object_from_nav(lat, lon))
    )
    if misalignment_model == "first-order":
        # the first-order matrix is not a rotation; a camera attitude must be one
        u, _, vt = np.linalg.svd(image_from_object)
        image_from_object = u @ vt
    phi_t, omega_t, kappa_t = conv.angles(image_from_object)

    roll, pitch, heading = perturb_nav_from_body(c_bn, ins_sigma, rng)
    noise = rng.standard_normal((n, 3)) * np.asarray(photo_sigma, float)
    ids = tuple(f"{100 * (k // per_strip + 1) + k % per_strip + 1}" for k in range(n))
    ins = InsRecords(
        ids=ids,
        roll=roll,
        pitch=pitch,
        heading=heading,
        lat=lat,
        lon=lon,
        height=h,
        positions=positions,
        position_crs=pcrs,
        source="<simulated INS>",
        sigma=np.tile(np.asarray(ins_sigma, float), (n, 1)),
    )
    photo = PhotoRecords(
        ids=ids,
        phi=phi_t + noise[:, 0],
        omega=omega_t + noise[:, 1],
        kappa=kappa_t + noise[:, 2],
        source="<simulated photos>",
        sigma=np.tile(np.asarray(photo_sigma, float), (n, 1)),
    )
    truth = dict(
        misalignment=e,
        misalignment_model=misalignment_model,
        roll=roll_t,
        pitch=pitch_t,
        heading=heading_t,
        phi=phi_t,
        omega=omega_t,
        kappa=kappa_t,
        ins_sigma=np.asarray(ins_sigma, float),
        photo_sigma=np.asarray(photo_sigma, float),
    )
    return LabSimulation(ins=ins, photo=photo, system=conv.name, frame=frame, origin=tuple(origin), truth=truth)


def write_lab(sim: LabSimulation, folder, *, ins_angle_unit: str = "deg", photo_angle_unit: str = "gon") -> dict:
    """Write ``INS.csv``, ``PHOTO.csv``, ``truth.json`` and ``project.toml`` into ``folder``."""
    os.makedirs(folder, exist_ok=True)
    cols = sim.ins.position_crs.position_columns
    with open(os.path.join(folder, "INS.csv"), "w") as fh:
        fh.write(",".join(("id", *cols, "roll", "pitch", "heading")) + "\n")
        ang = from_rad(np.stack([sim.ins.roll, sim.ins.pitch, sim.ins.heading], -1), ins_angle_unit)
        for pid, p, a in zip(sim.ins.ids, sim.ins.positions, ang):
            fh.write(",".join((pid, *(f"{v:.4f}" for v in p), *(f"{v:.9f}" for v in a))) + "\n")
    with open(os.path.join(folder, "PHOTO.csv"), "w") as fh:
        fh.write("id,phi,omega,kappa\n")
        ang = from_rad(sim.photo.angles, photo_angle_unit)
        for pid, a in zip(sim.photo.ids, ang):
            fh.write(",".join((pid, *(f"{v:.9f}" for v in a))) + "\n")
    truth = {
        "misalignment_deg": [float(v) for v in np.degrees(sim.truth["misalignment"])],
        "misalignment_gon": [float(v) for v in from_rad(sim.truth["misalignment"], "gon")],
        "misalignment_model": sim.truth["misalignment_model"],
        "ins_sigma_deg": [float(v) for v in np.degrees(sim.truth["ins_sigma"])],
        "photo_sigma_gon": [float(v) for v in from_rad(sim.truth["photo_sigma"], "gon")],
        "system": sim.system,
        "frame": sim.frame,
        "crs": sim.ins.position_crs.crs.to_string(),
        "origin": list(sim.origin),
    }
    with open(os.path.join(folder, "truth.json"), "w") as fh:
        json.dump(truth, fh, indent=2)
        fh.write("\n")
    with open(os.path.join(folder, "project.toml"), "w") as fh:
        fh.write(
            "# Simulated lab calibration (dgeo_graph.datasets.lab); truth in truth.json\n"
            'ins = "INS.csv"\nphoto = "PHOTO.csv"\n'
            f'crs = "{truth["crs"]}"\nsystem = "{sim.system}"\nframe = "{sim.frame}"\n'
            f"origin = [{', '.join(repr(float(v)) for v in sim.origin)}]\n"
            f'ins_angle_unit = "{ins_angle_unit}"\nphoto_angle_unit = "{photo_angle_unit}"\n'
            'method = "linear"\ntruth = "truth.json"\n'
        )
    return truth
