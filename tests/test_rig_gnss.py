"""The GNSS shift per strip and the time offset in a camera rig's bundle (issue 20): the photos of
one exposure share its GNSS/INS record, so the bias and the offset act once per exposure.

Truths from the oblique simulator (datasets/oblique.py): with 0.3 m strip shifts and a 3 ms
offset, noise-free blocks (the five-head rig, a one-camera block of model brown) recover the
shifts, the offset and every camera's boresight and lever arm exactly; a noisy rig block
recovers them within 3 σ; the rig's bias and offset Jacobian columns are the numerical ones;
photos of one exposure that disagree are one-line errors naming the exposure."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dgeo_graph.datasets.oblique import OBLIQUE_HEADS, oblique_problem, simulate_oblique
from dgeo_graph.estimate.bundle import so3
from dgeo_graph.estimate.bundle.gnss_bias import GnssBias
from dgeo_graph.estimate.bundle.integrated import BundleOptions, adjust_bundle
from dgeo_graph.estimate.bundle.latency import Latency
from dgeo_graph.geometry.rotations import nav_from_body, roll_pitch_heading_from_nav_from_body

#: per strip (the simulator's 2 heights x 2 strips, flown east and west alternately)
SHIFTS = np.array([[0.3, -0.3, 0.3], [-0.3, 0.3, 0.3], [0.3, 0.3, -0.3], [-0.3, -0.3, -0.3]])
SPEEDS = (55.0, 70.0, 85.0, 62.0)
DT = 0.003
NO_SNOOPING = BundleOptions(snooping=False)


def _strips(sim):
    """The strip (0 … 3) of every photo: its exposure's (7 exposures a strip)."""
    return np.asarray(sim.photo_exposure) // 7


def _biased(sim, estimate=("misalignment", "lever-arm"), dt=DT, shifts=SHIFTS, seed=0):
    """The problem of ``sim`` whose exposures are ``dt`` late and whose GNSS positions carry
    ``shifts`` per strip: per exposure (its photos share it) the GNSS observes X − v·Δt + s_k and
    the INS Exp(−ω·Δt)·R (the model, to first order in Δt)."""
    p = oblique_problem(sim, estimate)
    ex, strip = np.asarray(sim.photo_exposure), _strips(sim)
    rng = np.random.default_rng(seed)
    h = np.asarray(sim.heading)  # per exposure
    speed = np.asarray(SPEEDS)[np.arange(len(h)) // 7]
    v_exp = speed[:, None] * np.column_stack([np.sin(h), np.cos(h), np.zeros(len(h))])
    rate_exp = rng.normal(0.0, 0.02, (len(h), 3))
    velocity, rate = v_exp[ex], rate_exp[ex]
    body = np.swapaxes(np.asarray(p.object_from_nav) @ nav_from_body(p.roll, p.pitch, p.heading), 1, 2)
    body = so3.matrix_from_vector(-rate * dt) @ body
    roll, pitch, heading = roll_pitch_heading_from_nav_from_body(np.swapaxes(np.asarray(p.object_from_nav), 1, 2) @ np.swapaxes(body, 1, 2))
    p = dataclasses.replace(p, reference_object=p.reference_object - velocity * dt + shifts[strip], roll=roll, pitch=pitch, heading=heading)
    bias = GnssBias("strip", strip, ("1", "2", "3", "4"))
    return dataclasses.replace(p, gnss_bias=bias, latency=Latency(velocity, rate, "simulated"))


@pytest.fixture(scope="module")
def exact():
    return simulate_oblique(np.random.default_rng(19), noise=False)


def _check_cameras(adj, sim, atol_e=1e-8, atol_l=1e-6):
    for result, (hid, _, _, _, e, lever) in zip(adj.cameras, sim.heads):
        assert result.id == hid
        np.testing.assert_allclose(result.misalignment, e, rtol=0, atol=atol_e)
        np.testing.assert_allclose(result.lever_arm, lever, rtol=0, atol=atol_l)


def test_noise_free_rig_recovers_strip_shifts_time_offset_and_every_camera(exact):
    adj = adjust_bundle(_biased(exact), NO_SNOOPING)
    assert adj.converged and len(adj.cameras) == 5
    assert [g["strip"] for g in adj.gnss_bias] == ["1", "2", "3", "4"]
    assert [g["photos"] for g in adj.gnss_bias] == [35] * 4  # 7 exposures of 5 photos
    np.testing.assert_allclose([g["shift_m"] for g in adj.gnss_bias], SHIFTS, rtol=0, atol=1e-6)
    assert abs(adj.latency["latency_s"] - DT) < 1e-9
    assert adj.latency["latency_std_s"] > 0 and len(adj.latency["correlation_lever_arm"]) == 3
    _check_cameras(adj, exact)
    assert adj.reprojection_rms_px < 1e-6
    # redundancy: the 12 bias entries and the offset are unknowns of the rig (against the block without them)
    plain = adjust_bundle(_biased(exact, dt=0.0, shifts=0 * SHIFTS), NO_SNOOPING)
    free = adjust_bundle(dataclasses.replace(_biased(exact, dt=0.0, shifts=0 * SHIFTS), gnss_bias=None, latency=None), NO_SNOOPING)
    assert free.redundancy - plain.redundancy == 13


def test_noise_free_brown_camera_block_recovers_shifts_offset_and_lens_calibration():
    """A one-camera block of model brown runs through the rig path: its lens terms non-zero."""
    sim = simulate_oblique(np.random.default_rng(5), noise=False, rig_heads=OBLIQUE_HEADS[:1])
    assert sim.heads[0][1].model == "brown" and sim.heads[0][1].k1 != 0 and sim.heads[0][1].b1 != 0
    adj = adjust_bundle(_biased(sim), NO_SNOOPING)
    assert adj.converged and len(adj.cameras) == 1
    np.testing.assert_allclose([g["shift_m"] for g in adj.gnss_bias], SHIFTS, rtol=0, atol=1e-6)
    assert abs(adj.latency["latency_s"] - DT) < 1e-9
    _check_cameras(adj, sim)
