"""A calibration flight whose GNSS/INS data carry the errors of real ones (issue 20): a GNSS
shift per strip, a time offset between the exposures and the GNSS/INS time, and control
heights in EGM96 while the GNSS heights are ellipsoidal.

The flight (all numbers are module constants):

* A 100-megapixel medium-format camera (:data:`CAMERA`: 11 664 x 8 750 px of 3.76 µm, f =
  50 mm, 5.3 cm ground pixel) 700 m above a terrain of 60 m relief at the paper's aerial site
  (:mod:`dgeo_graph.datasets.aerial`: near Bochum, ETRS89 / UTM 32N, N about 46 m), 60 % forward
  and 40 % side overlap. Five strips east-west (E1, W2, E3, W4, E5, serpentine) and two cross
  strips (N6 flown north, S7 south), 16 + 12 photos: 104 photos, about 47 tie points each.
  Its image attitudes (0.5 px of 13 300 px) are some ten times better than the INS's, so the
  INS rows show the attitude's ω·Δt rather than absorbing it into the photo's pose.
* Wind :data:`WIND_SPEED_M_S` from the west, true airspeed :data:`AIRSPEED_M_S`: ground speed
  80 m/s flown east (tailwind), 55 m/s west (headwind), 66.3 m/s north and south with a crab
  (heading against track) of 10.7 deg. The camera is triggered by an intervalometer set for
  the base at each strip's ground speed (2.3 s east, 3.35 s west).
* Turbulence: gusts along, across and up the track of :data:`GUST_RMS_M_S` (rms; periods
  3-15 s), so the speed changes within a strip too; attitude motion with angular rates of
  :data:`TURBULENCE_RATE_RMS_DEG_S` (roll, pitch, yaw rate rms; periods 1-4 s, about 2 deg
  of roll rms, 6 deg at most); a trim pitch of 1.5 deg. Each component is a sum of sinusoids of random
  periods and phases (``rng``), so velocities and angular rates are analytic.
* GNSS/INS time stamps ``t_i``; the exposures are :data:`LATENCY_S` later. The exposure's
  pose is the trajectory's at ``t_i`` moved to first order over Δt, the model of
  :mod:`dgeo_graph.estimate.bundle.latency`: X(t_i) + v(t_i)·Δt and Exp(−ω_b(t_i)·Δt)
  applied to body_from_object (ω_b the body-frame angular rate relative to the local level);
  the trajectory's own pose at t_i + Δt differs by ½·a·Δt² < 1e-5 m and ½·α·Δt² < 1e-6 rad,
  1/5000 of the noise.
* The INS file holds the trajectory at ``t_i``: positions with the strip's GNSS shift
  (:data:`STRIP_SHIFTS_M`, 0.3 m per component) and white noise :data:`GNSS_SIGMA_M`; roll,
  pitch, heading of the physical attitude in the local level of the recorded position, with
  noise :data:`INS_SIGMA_DEG`; ``v_north, v_east, v_down`` [m/s] and the body-frame angular
  rates ``rate_x, rate_y, rate_z`` [deg/s] at ``t_i`` (exact: an INS's rates are far better
  than its angles over 3 ms); ``time`` [s] and ``strip``.
* Lever arm :data:`LEVER_ARM_M` (the antenna above the camera), known from a survey: the
  project holds it fixed. Misalignment: the paper's. Image noise :data:`PIXEL_SIGMA_PX`.
  1 500 terrain points, of them 12 control points (σ 3 cm, 3 cm, 5 cm) on a grid over the
  east-west strips and 8 check points (exact reference) inside, both with EGM96 heights
  (``EPSG:25832+5773``; N about 46 m); the rest tie points (those seen twice are kept).

:func:`simulate_gnss_flight` returns the simulation and its :class:`GnssFlight` (times,
strips, motion, truth of shifts and offset); :func:`write_aerial_gnss_project` writes the
project: the shipped ``datasets/aerial_gnss`` is ``write_aerial_gnss_project(folder)``.

What it shows (seed 2020, ``dgeo bundle``): with the strip shifts and the time offset, Δt =
3.03 ± 0.09 ms and the global test passes (s0 0.99); without the time offset the strip shifts
take the along-track part v̄_k·Δt (0.24 m east, 0.17 m west) but the attitudes' ω·Δt (0.015° at
5°/s, five INS σ) stays: s0 1.08 against the upper bound 1.02; without the shifts s0 1.28.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import numpy as np

from dgeo_graph import conventions as _conventions
from dgeo_graph.datasets.aerial import EGM96_POINTS_CRS, MISALIGNMENT_RAD, ORIGIN_GEODETIC_DEG, footprint_m, terrain_height
from dgeo_graph.datasets.bundle_sim import (
    BundleSimulation,
    BundleTruth,
    geodetic_from_object,
    image_points,
    object_frame_at,
    positions_from_object,
    with_points_in,
    write_bundle_project,
)
from dgeo_graph.estimate.bundle import so3
from dgeo_graph.geometry.crs import PositionCRS
from dgeo_graph.geometry.rotations import nav_from_body, roll_pitch_heading_from_nav_from_body
from dgeo_graph.georef.camera import Camera, cam_from_world, image_from_body
from dgeo_graph.georef.misalignment import misalignment_matrix
from dgeo_graph.io.observations import ObservationRecords, PointRecords
from dgeo_graph.records import InsRecords

CRS = "EPSG:25832"
#: a 100-megapixel medium-format aerial camera: 11 664 x 8 750 px of 3.76 µm, f = 50 mm
PIXEL_SIZE_MM = 0.00376
CAMERA = Camera(width=11664, height=8750, focal=50.0 / PIXEL_SIZE_MM)
FLYING_HEIGHT_M = 700.0
FORWARD_OVERLAP, SIDE_OVERLAP = 0.60, 0.40
RELIEF_M = 60.0
#: the strips in flight order: name, track azimuth [deg], photos
STRIPS = (("E1", 90.0, 16), ("W2", 270.0, 16), ("E3", 90.0, 16), ("W4", 270.0, 16), ("E5", 90.0, 16), ("N6", 0.0, 12), ("S7", 180.0, 12))
#: the wind blows from the west (towards east) [m/s]; true airspeed [m/s]
WIND_SPEED_M_S, AIRSPEED_M_S = 12.5, 67.5
#: gusts along, across, up the track, rms [m/s]
GUST_RMS_M_S = (1.5, 0.7, 0.7)
#: roll, pitch, yaw rate rms [deg/s] of the turbulence
TURBULENCE_RATE_RMS_DEG_S = (5.0, 2.5, 1.0)
TRIM_PITCH_DEG = 1.5
#: the turn between strips [s] (a gap in the photo times)
TURN_S = 150.0
START_TIME_S = 388800.0
#: exposure time = GNSS/INS time stamp + LATENCY_S
LATENCY_S = 0.003
#: the GNSS shift of each strip, east, north, up [m]
STRIP_SHIFTS_M = (
    (0.3, -0.3, 0.3),
    (-0.3, 0.3, 0.3),
    (0.3, 0.3, -0.3),
    (-0.3, -0.3, -0.3),
    (0.3, -0.3, -0.3),
    (-0.3, 0.3, -0.3),
    (0.3, 0.3, 0.3),
)
GNSS_SIGMA_M = (0.05, 0.05, 0.08)
#: roll, pitch, heading σ [deg] of the INS
INS_SIGMA_DEG = (0.003, 0.003, 0.005)
PIXEL_SIGMA_PX = 0.5
CONTROL_SIGMA_M = (0.03, 0.03, 0.05)
LEVER_ARM_M = (0.45, -0.10, 1.55)
N_POINTS, N_CONTROL, N_CHECK = 1500, 12, 8
SEED = 2020


@dataclass(frozen=True)
class GnssFlight:
    """The GNSS/INS side of a simulated flight, per photo: ``time`` [s] (the stamps),
    ``strip`` (index into ``strip_names``), ``velocity_ned`` (N, 3) [m/s] and ``rate_body``
    (N, 3) [rad/s] (x forward, y right, z down) at the stamps, in the local level of the
    recorded positions; the truth ``latency_s`` and ``shifts_m`` (strips, 3) east, north, up."""

    time: np.ndarray
    strip: np.ndarray
    strip_names: tuple
    velocity_ned: np.ndarray
    rate_body: np.ndarray
    latency_s: float
    shifts_m: np.ndarray


def _waves(rng, rms, periods, k=6):
    """(amplitudes of the rate, angular frequencies, phases) of a sum of ``k`` sinusoids whose
    derivative has the rms ``rms``."""
    w = 2 * np.pi / rng.uniform(periods[0], periods[1], k)
    return np.full(k, rms * np.sqrt(2.0 / k)), w, rng.uniform(0, 2 * np.pi, k)


def _signal(waves, tau):
    """(value, rate) at times ``tau`` of a sum of sinusoids whose rate has amplitudes ``c``."""
    c, w, ph = waves
    arg = np.outer(tau, w) + ph
    return (np.sin(arg) * (c / w)).sum(1), (np.cos(arg) * c).sum(1)


def _euler_body_rates(roll, pitch, droll, dpitch, dheading):
    """Body-frame angular rate (p, q, r) (N, 3) of roll, pitch, heading rates (ZYX angles)."""
    p = droll - dheading * np.sin(pitch)
    q = dpitch * np.cos(roll) + dheading * np.sin(roll) * np.cos(pitch)
    r = -dpitch * np.sin(roll) + dheading * np.cos(roll) * np.cos(pitch)
    return np.stack([p, q, r], -1)


def _strip_layout(camera):
    """Per strip: (start point (2,) ENU, track unit vector (2,), ground speed, heading of the
    air velocity [rad], photo interval [s], photos)."""
    across, along = footprint_m(camera, FLYING_HEIGHT_M)
    base, spacing = (1 - FORWARD_OVERLAP) * along, (1 - SIDE_OVERLAP) * across
    wind = np.array([WIND_SPEED_M_S, 0.0])
    out, ew = [], 0
    for name, azimuth, count in STRIPS:
        d = np.array([np.sin(np.radians(azimuth)), np.cos(np.radians(azimuth))])
        dw = float(d @ wind)
        gs = dw + np.sqrt(AIRSPEED_M_S**2 - wind @ wind + dw**2)
        air = gs * d - wind
        heading = float(np.arctan2(air[0], air[1]))
        length = (count - 1) * base
        if name[0] in "EW":
            y = (ew - 2) * spacing
            ew += 1
            start = np.array([-d[0] * length / 2, y])
        else:
            x = (-0.35 if name[0] == "N" else 0.35) * (max(c for _, _, c in STRIPS) - 1) * base
            start = np.array([x, -d[1] * length / 2])
        out.append((start, d, gs, heading, base / gs, count))
    return out


def _flight(rng, camera):
    """The trajectory at the photos' stamps: (time, strip, position (N, 3) ENU, velocity (N, 3)
    ENU, roll, pitch, heading (N,), body rates (N, 3)). Long enough to draw each strip's gusts
    and turbulence in a fixed order (the seeded data must stay the same)."""
    times, strips, pos, vel, ang, rates = [], [], [], [], [], []
    t0 = START_TIME_S
    for k, (start, d, gs, heading, interval, count) in enumerate(_strip_layout(camera)):
        tau = np.arange(count) * interval
        gusts = [_signal(_waves(rng, s, (3.0, 15.0)), tau) for s in GUST_RMS_M_S]
        turb = [_signal(_waves(rng, np.radians(s), (1.0, 4.0)), tau) for s in TURBULENCE_RATE_RMS_DEG_S]
        side = np.array([d[1], -d[0]])  # right of the track
        xy = start + np.outer(gs * tau + gusts[0][0], d) + np.outer(gusts[1][0], side)
        pos.append(np.column_stack([xy, FLYING_HEIGHT_M + gusts[2][0]]))
        vxy = np.outer(gs + gusts[0][1], d) + np.outer(gusts[1][1], side)
        vel.append(np.column_stack([vxy, gusts[2][1]]))
        roll, pitch, yaw = turb[0][0], np.radians(TRIM_PITCH_DEG) + turb[1][0], heading + turb[2][0]
        ang.append(np.stack([roll, pitch, yaw], -1))
        rates.append(_euler_body_rates(roll, pitch, turb[0][1], turb[1][1], turb[2][1]))
        times.append(t0 + tau)
        strips.append(np.full(count, k))
        t0 += tau[-1] + TURN_S
    cat = np.concatenate
    a = cat(ang)
    return cat(times), cat(strips), cat(pos), cat(vel), a[:, 0], a[:, 1], a[:, 2], cat(rates)


def _points(rng, photo_xy, ew_xy, camera):
    """(points (Q, 3), roles (Q,)) over the block (``photo_xy`` the photos' positions): control
    and check on grids over the east-west strips' ground (``ew_xy`` their photos)."""
    across, along = footprint_m(camera, FLYING_HEIGHT_M)
    half = np.array([along, across]) / 2
    xy = rng.uniform(photo_xy.min(0) - half, photo_xy.max(0) + half, (N_POINTS, 2))
    waves = (rng.uniform(0, 2 * np.pi, 3), rng.uniform(0, np.pi, 3), rng.uniform(1000.0, 4000.0, 3))
    roles = np.full(N_POINTS, "tie", dtype=object)
    lo, hi = ew_xy.min(0) - 0.3 * half, ew_xy.max(0) + 0.3 * half
    for role, (nx, ny), inset in (("control", (4, 3), 0.0), ("check", (4, 2), 0.25)):
        gx, gy = np.meshgrid(np.linspace(inset, 1 - inset, nx), np.linspace(inset, 1 - inset, ny))
        for target in lo + np.stack([gx.ravel(), gy.ravel()], -1) * (hi - lo):
            dist = np.linalg.norm(xy - target, axis=1)
            dist[roles != "tie"] = np.inf
            roles[int(np.argmin(dist))] = role
    return np.column_stack([xy, terrain_height(xy, RELIEF_M, waves)]), roles


def simulate_gnss_flight(rng: np.random.Generator, *, noise: bool = True, latency_s: float = LATENCY_S, shifts=STRIP_SHIFTS_M, camera=CAMERA) -> tuple:
    """(:class:`~dgeo_graph.datasets.bundle_sim.BundleSimulation`, :class:`GnssFlight`) of the
    module docstring's flight; ``noise=False``: no GNSS, INS, pixel or control noise (the
    stated σ stay the module's), so that the truth is recovered exactly.

    Long because the flight, the exposures, the imaging, the points and the records are drawn in one pass in a fixed order: the seeded shipped project must stay the same.
    """
    conv = _conventions.get("bluh")
    pcrs = PositionCRS.from_user(CRS)
    lat0, lon0, h0 = ORIGIN_GEODETIC_DEG
    origin = tuple(float(v) for v in pcrs.positions_from_geodetic(np.radians(lat0), np.radians(lon0), h0))
    frame = object_frame_at(pcrs, origin)
    time, strip, position, velocity, roll, pitch, heading, rate_body = _flight(rng, camera)
    n = len(time)
    names = tuple(s[0] for s in STRIPS)
    ids = tuple(f"{names[s]}_{k:03d}" for s, k in zip(strip, np.concatenate([np.arange(c) for _, _, c in STRIPS])))
    # the physical attitude: the angles in the local level of the true position at the stamp
    lat, lon, _ = geodetic_from_object(frame, position)
    object_from_body = frame.object_from_nav(lat, lon) @ nav_from_body(roll, pitch, heading)
    # the exposure, Δt later (first order: the module docstring)
    reference = position + velocity * latency_s
    exposed = object_from_body @ so3.matrix_from_vector(rate_body * latency_s)
    centres = reference + exposed @ np.asarray(LEVER_ARM_M, float)
    left = image_from_body(conv.image_from_body, 90) @ misalignment_matrix(MISALIGNMENT_RAD, "exact")
    image_from_object = left @ np.swapaxes(exposed, 1, 2)
    rot, trans = cam_from_world(image_from_object, centres)

    ew = np.isin(strip, [k for k, (name, _, _) in enumerate(STRIPS) if name[0] in "EW"])
    points, roles = _points(rng, position[:, :2], position[ew, :2], camera)
    radius = float(np.hypot(*footprint_m(camera, FLYING_HEIGHT_M)) / 2 * 1.2 + 40.0)
    img, pts, uv = image_points(rot, trans, points, camera, radius, margin_px=3.0)
    rays = np.bincount(pts, minlength=len(points))
    keep_point = (rays >= 2) | ((roles == "control") & (rays >= 1))
    keep = keep_point[pts]
    img, pts, uv = img[keep], pts[keep], uv[keep]
    scale = 1.0 if noise else 0.0
    point_ids = np.array([f"P{k + 1:05d}" for k in range(len(points))], dtype=object)
    observations = ObservationRecords(
        image_ids=np.asarray(ids, dtype=object)[img],
        point_ids=point_ids[pts],
        pixels=uv + scale * rng.standard_normal(uv.shape) * PIXEL_SIGMA_PX,
        sigma=np.full(uv.shape, PIXEL_SIGMA_PX),
    )
    rows = np.flatnonzero(keep_point & (roles != "tie"))
    point_sigma = np.where((roles[rows] == "control")[:, None], np.asarray(CONTROL_SIGMA_M), 0.0)
    measured = points[rows] + scale * rng.standard_normal((rows.size, 3)) * point_sigma
    point_records = PointRecords(
        ids=point_ids[rows],
        positions=positions_from_object(frame, pcrs, measured),
        object=measured,
        sigma=point_sigma,
        role=roles[rows],
        position_crs=pcrs,
    )

    # the GNSS/INS records at the stamps: shifted and noisy positions, the attitude in the
    # local level of the recorded position, the motion there
    s_pos = np.broadcast_to(np.asarray(GNSS_SIGMA_M, float), (n, 3))
    s_att = np.broadcast_to(np.radians(INS_SIGMA_DEG), (n, 3))
    recorded = position + np.asarray(shifts, float)[strip] + scale * rng.standard_normal((n, 3)) * s_pos
    r_lat, r_lon, r_h = geodetic_from_object(frame, recorded)
    nav_from_object = np.swapaxes(frame.object_from_nav(r_lat, r_lon), 1, 2)
    angles = np.stack(roll_pitch_heading_from_nav_from_body(nav_from_object @ object_from_body), -1)
    angles = angles + scale * rng.standard_normal((n, 3)) * s_att
    velocity_ned = np.einsum("nij,nj->ni", nav_from_object, velocity)
    ins = InsRecords(
        ids=ids,
        roll=angles[:, 0],
        pitch=angles[:, 1],
        heading=angles[:, 2],
        lat=np.asarray(r_lat),
        lon=np.asarray(r_lon),
        height=np.asarray(r_h),
        positions=np.stack(pcrs.positions_from_geodetic(r_lat, r_lon, r_h), axis=-1),
        position_crs=pcrs,
        source="<simulated INS: aerial_gnss>",
        sigma=np.array(s_att),
        time=time,
    )
    e_lat, e_lon, _ = geodetic_from_object(frame, reference)
    e_angles = roll_pitch_heading_from_nav_from_body(np.swapaxes(frame.object_from_nav(e_lat, e_lon), 1, 2) @ exposed)
    used = np.flatnonzero(keep_point)
    truth = BundleTruth(
        reference_object=reference,
        centres=centres,
        roll=e_angles[0],
        pitch=e_angles[1],
        heading=e_angles[2],
        image_from_object=image_from_object,
        cam_from_world=(rot, trans),
        misalignment=np.asarray(MISALIGNMENT_RAD, float),
        lever_arm_body=np.asarray(LEVER_ARM_M, float),
        point_ids=point_ids[used],
        points_object=points[used],
        pixels=uv,
    )
    sim = BundleSimulation(
        name="aerial_gnss",
        ins=ins,
        position_sigma=np.array(s_pos),
        observations=observations,
        points=point_records,
        camera=camera,
        system="bluh",
        mounting_deg=90,
        image_sigma_px=PIXEL_SIGMA_PX,
        object_frame=frame,
        origin=origin,
        truth=truth,
    )
    flight = GnssFlight(time, strip, names, velocity_ned, rate_body, float(latency_s), np.array(shifts, float))
    return with_points_in(sim, EGM96_POINTS_CRS), flight


def _write_ins(sim, flight, path) -> None:
    """INS.csv: id, time [s], strip, the CRS's position columns, roll, pitch, heading [deg],
    v_north, v_east, v_down [m/s], rate_x, rate_y, rate_z [deg/s], and the σ columns."""
    ins, cols = sim.ins, sim.ins.position_crs.position_columns
    ang = np.degrees(np.stack([ins.roll, ins.pitch, ins.heading], -1))
    rate = np.degrees(flight.rate_body)
    header = ["id", "time", "strip", *cols, "roll", "pitch", "heading", "v_north", "v_east", "v_down", "rate_x", "rate_y", "rate_z"]
    header += ["sigma_roll", "sigma_pitch", "sigma_heading", *(f"sigma_{c}" for c in cols)]
    s_ang = np.degrees(ins.sigma)
    with open(path, "w") as fh:
        fh.write(",".join(header) + "\n")
        for k, pid in enumerate(ins.ids):
            row = [pid, f"{flight.time[k]:.6f}", flight.strip_names[flight.strip[k]], *(f"{v:.4f}" for v in ins.positions[k])]
            row += [*(f"{v:.9f}" for v in ang[k]), *(f"{v:.4f}" for v in flight.velocity_ned[k]), *(f"{v:.6f}" for v in rate[k])]
            row += [*(f"{v:.6f}" for v in s_ang[k]), *(f"{v:.4f}" for v in sim.position_sigma[k])]
            fh.write(",".join(row) + "\n")


def write_aerial_gnss_project(folder, seed: int = SEED, *, noise: bool = True) -> tuple:
    """Simulate the flight (seed ``seed``) and write it as a project into ``folder``:
    ``INS.csv`` (:func:`_write_ins`), ``observations.csv``, ``points.csv`` (EGM96 heights),
    ``truth.json`` (the bundle simulator's truth plus ``latency_s``, ``gnss_shifts_m`` per strip
    and the flight's numbers) and ``project.toml`` (its ``[bundle]`` table: the surveyed lever arm
    held fixed, ``estimate = ["misalignment", "latency"]``, ``gnss_bias = "strip"``); no outputs.
    Returns (simulation, flight). The shipped ``datasets/aerial_gnss`` is
    ``write_aerial_gnss_project(folder)``."""
    sim, flight = simulate_gnss_flight(np.random.default_rng(seed), noise=noise)
    write_bundle_project(sim, folder, outputs=False)
    _write_ins(sim, flight, os.path.join(folder, "INS.csv"))
    path = os.path.join(folder, "truth.json")
    with open(path) as fh:
        truth = json.load(fh)
    truth.update(
        latency_s=flight.latency_s,
        gnss_shifts_m={name: [float(v) for v in flight.shifts_m[k]] for k, name in enumerate(flight.strip_names)},
        flight=dict(
            wind_from_deg=270.0,
            wind_speed_m_s=WIND_SPEED_M_S,
            airspeed_m_s=AIRSPEED_M_S,
            ground_speed_m_s={
                name: float(np.mean(np.linalg.norm(flight.velocity_ned[flight.strip == k], axis=1))) for k, name in enumerate(flight.strip_names)
            },
            gust_rms_m_s=list(GUST_RMS_M_S),
            turbulence_rate_rms_deg_s=list(TURBULENCE_RATE_RMS_DEG_S),
            noise=bool(noise),
        ),
    )
    with open(path, "w") as fh:
        json.dump(truth, fh, indent=1)
        fh.write("\n")
    path = os.path.join(folder, "project.toml")
    with open(path) as fh:
        text = fh.read()
    bundle = (
        f'lever_arm = [{", ".join(repr(float(v)) for v in LEVER_ARM_M)}]  # surveyed: held fixed\nestimate = ["misalignment", "latency"]\ngnss_bias = "strip"\n'
    )
    with open(path, "w") as fh:
        fh.write(text.replace("lever_arm = [0.0, 0.0, 0.0]\n", bundle))
    return sim, flight
