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
from helpers import copy_project, ins_with_columns, run_failing, run_json

from dgeo_graph.datasets.oblique import OBLIQUE_HEADS, oblique_problem, simulate_oblique, start_heads
from dgeo_graph.errors import DataError, EstimationError
from dgeo_graph.estimate.bundle import so3
from dgeo_graph.estimate.bundle.gnss_bias import GnssBias
from dgeo_graph.estimate.bundle.integrated import BundleOptions, adjust_bundle
from dgeo_graph.estimate.bundle.latency import Latency
from dgeo_graph.estimate.bundle.lens import LENS_PARAMETERS, lens_vector
from dgeo_graph.estimate.bundle.rig_checks import corner_effects
from dgeo_graph.estimate.quality import bundle_quality
from dgeo_graph.geometry.rotations import nav_from_body, roll_pitch_heading_from_nav_from_body

#: per strip (the simulator's 2 heights x 2 strips, flown east and west alternately)
SHIFTS = np.array([[0.3, -0.3, 0.3], [-0.3, 0.3, 0.3], [0.3, 0.3, -0.3], [-0.3, -0.3, -0.3]])
SPEEDS = (55.0, 70.0, 85.0, 62.0)
DT = 0.003
NO_SNOOPING = BundleOptions(snooping=False)


def _strips(sim):
    """The strip (0 … 3) of every photo: its exposure's (7 exposures a strip)."""
    return np.asarray(sim.photo_exposure) // 7


def _biased(sim, estimate=("misalignment", "lever-arm"), dt=DT, shifts=SHIFTS, seed=0, heads=None):
    """The problem of ``sim`` whose exposures are ``dt`` late and whose GNSS positions carry
    ``shifts`` per strip: per exposure (its photos share it) the GNSS observes X − v·Δt + s_k and
    the INS Exp(−ω·Δt)·R (the model, to first order in Δt)."""
    p = oblique_problem(sim, estimate, heads)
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
    # every camera's lever arm is nearly the strips' shifts (strips flown both ways): named per camera
    lines = [w for w in adj.warnings if w.startswith("the lever arm correlates with the GNSS bias")]
    assert len(lines) == 1 and " of camera " in lines[0] and "with the GNSS shift" in lines[0], adj.warnings
    # redundancy: the 12 bias entries and the offset are unknowns of the rig (against the block without them)
    plain = adjust_bundle(_biased(exact, dt=0.0, shifts=0 * SHIFTS), NO_SNOOPING)
    free = adjust_bundle(dataclasses.replace(_biased(exact, dt=0.0, shifts=0 * SHIFTS), gnss_bias=None, latency=None), NO_SNOOPING)
    assert free.redundancy - plain.redundancy == 13


def test_noise_free_brown_camera_block_recovers_shifts_offset_boresight_and_lever_arm():
    """A one-camera block of model brown runs through the rig path: its lens terms non-zero."""
    sim = simulate_oblique(np.random.default_rng(5), noise=False, rig_heads=OBLIQUE_HEADS[:1])
    assert sim.heads[0][1].model == "brown" and sim.heads[0][1].k1 != 0 and sim.heads[0][1].b1 != 0
    adj = adjust_bundle(_biased(sim), NO_SNOOPING)
    assert adj.converged and len(adj.cameras) == 1
    np.testing.assert_allclose([g["shift_m"] for g in adj.gnss_bias], SHIFTS, rtol=0, atol=1e-6)
    assert abs(adj.latency["latency_s"] - DT) < 1e-9
    _check_cameras(adj, sim)


@pytest.mark.parametrize("heads", [1, 5])
def test_noise_free_self_calibration_with_shifts_and_offset_recovers_every_lens(heads):
    """Every lens parameter of the model (the brown nadir head alone, or all five heads) from
    a wrong start (focal 0.3 % off, principal point 3 px, no distortion) with the strip shifts
    and the time offset."""
    sim = simulate_oblique(np.random.default_rng(5 if heads == 1 else 19), noise=False, rig_heads=OBLIQUE_HEADS[:heads])
    wrong = start_heads(sim, focal_factor=1.003, principal_shift_px=(3.0, -2.0), zero_distortion=True)
    everything = ("misalignment", "lever-arm", "focal", "principal-point", "radial", "tangential", "affinity")
    adj = adjust_bundle(_biased(sim, everything, heads=wrong), NO_SNOOPING)
    assert adj.converged and len(adj.cameras) == heads
    np.testing.assert_allclose([g["shift_m"] for g in adj.gnss_bias], SHIFTS, rtol=0, atol=1e-6)
    assert abs(adj.latency["latency_s"] - DT) < 1e-9
    _check_cameras(adj, sim)
    for result, (hid, cam, *_) in zip(adj.cameras, sim.heads):
        error = np.abs(lens_vector(result.camera) - lens_vector(cam)) * corner_effects(lens_vector(cam), cam.width, cam.height)
        assert error.max() < 1e-6, (hid, dict(zip(LENS_PARAMETERS, error)))


def _surveyed_lever_arms(p, sim):
    """``p`` with every camera's lever arm held at its truth (surveyed): only the boresights estimated."""
    cams = tuple(dataclasses.replace(c, lever_arm=np.asarray(h[5], float), estimate=frozenset({"misalignment"})) for c, h in zip(p.rig.cameras, sim.heads))
    return dataclasses.replace(p, estimate=frozenset({"misalignment"}), rig=dataclasses.replace(p.rig, cameras=cams))


def test_noisy_rig_recovers_shifts_and_offset_within_3_sigma_and_needs_them_for_the_global_test():
    sim = simulate_oblique(np.random.default_rng(23))
    p = _surveyed_lever_arms(_biased(sim, estimate=("misalignment",), seed=23), sim)
    res = adjust_bundle(p)
    assert res.converged and res.global_test.passed and bundle_quality(res, p.estimate).status == "ok"
    shift = np.array([g["shift_m"] for g in res.gnss_bias])
    std = np.array([g["shift_std_m"] for g in res.gnss_bias])
    assert np.all(np.abs(shift - SHIFTS) < 3 * std), (shift - SHIFTS) / std
    # σ of a shift: at least that of the mean of a strip's 7 GNSS positions, at most 4x it (Δt shares the east)
    mean_sigma = np.asarray(sim.position_sigma_m) / np.sqrt(7)
    assert np.all(std > mean_sigma) and np.all(std < 4 * mean_sigma), std / mean_sigma
    lat = res.latency
    assert abs(lat["latency_s"] - DT) < 3 * lat["latency_std_s"] and 1e-4 < lat["latency_std_s"] < 1e-3, lat
    assert lat["correlation_lever_arm"] is None  # the lever arms held
    for result, (hid, _, _, _, e, _) in zip(res.cameras, sim.heads):
        assert np.all(np.abs(result.misalignment - e) < 3 * np.sqrt(np.diag(result.cov)[:3])), hid
    without = adjust_bundle(dataclasses.replace(p, gnss_bias=None, latency=None))
    assert not without.global_test.passed and without.global_test.s0_squared > without.global_test.interval[1]
    assert bundle_quality(without, p.estimate).status == "suspect"


def test_rig_bias_drift_and_offset_columns_are_the_numerical_derivatives(exact):
    """The rig's GNSS rows (one per exposure) and INS rows: d r / d (shift, drift, Δt)."""
    from dgeo_graph.estimate.bundle import integrated
    from dgeo_graph.estimate.bundle.rig_start import rig_start_values

    p = _biased(exact, seed=1)
    strip = _strips(exact)
    time = 300.0 * strip + 4.0 * (np.asarray(exact.photo_exposure) % 7)
    p = dataclasses.replace(p, gnss_bias=GnssBias("strip-drift", strip, ("1", "2", "3", "4"), time=time))
    sv = rig_start_values(p)
    graph = integrated._Graph(p, sv)
    rng = np.random.default_rng(2)
    cams = sv.cameras + np.hstack([rng.normal(0, 1e-3, (len(sv.cameras), 3)), rng.normal(0, 0.5, (len(sv.cameras), 3))])
    glob = graph.start_globals()
    nf, dg = len(sv.free), len(glob)
    assert dg - nf == 4 * 6 + 1
    glob[nf:] = np.r_[rng.normal(0, 0.3, 24), 0.004]
    h = 1e-6
    moved = set()
    for prior in graph.priors:
        index, r, _, jg = prior.linearize(cams, glob)
        if jg is None:
            continue
        if index is not None:
            assert np.max(index) < len(exact.exposure_ids)  # one row block per exposure
        for j in range(nf, dg):
            d = np.zeros(dg)
            d[j] = h
            numeric = (prior.residuals(cams, glob + d) - prior.residuals(cams, glob - d)) / (2 * h)
            scale = max(1.0, float(np.max(np.abs(numeric))))
            np.testing.assert_allclose(jg[:, :, j], numeric.reshape(jg[:, :, j].shape), rtol=0, atol=1e-6 * scale)
            moved |= {j} if np.any(numeric) else set()
    assert moved == set(range(nf, dg))  # every extra entry moves some rows: 12 shifts, 12 drifts, the offset


def test_photos_of_one_exposure_must_agree_on_strip_and_motion(exact):
    p = _biased(exact)
    strip = _strips(exact).copy()
    strip[1] = 1  # the forward photo of the first exposure in another strip
    with pytest.raises(DataError, match=r"gnss_bias: the photos 'E1101_nadir' and 'E1101_forward' of exposure E1101 differ in their strip"):
        adjust_bundle(dataclasses.replace(p, gnss_bias=GnssBias("strip", strip, ("1", "2", "3", "4"))))
    velocity = np.array(p.latency.velocity)
    velocity[7, 0] += 0.5  # a photo of the second exposure
    with pytest.raises(DataError, match=r"latency: the photos 'E1102_nadir' and 'E1102_backward' of exposure E1102 differ in their velocity"):
        adjust_bundle(dataclasses.replace(p, latency=Latency(velocity, p.latency.rate, "x")))


def test_rig_strip_shifts_without_control_are_an_error_naming_them(exact):
    p = _biased(exact)
    role = np.where(np.asarray(p.point_role) == "control", "tie", np.asarray(p.point_role))
    with pytest.raises(EstimationError, match="the GNSS shifts of strips 1, 2, 3, 4 cannot be determined without control points"):
        adjust_bundle(dataclasses.replace(p, point_role=role))


# ---- the command ---------------------------------------------------------------------------


def _strip_of(cells):
    """0 … 3 from the exposure id E<height><strip><k>."""
    e = cells["exposure"]
    return 2 * (int(e[1]) - 1) + int(e[2]) - 1


def _time(cells):
    return [f"{300.0 * _strip_of(cells) + 4.0 * int(cells['exposure'][3:]):.3f}"]


def _velocity(cells):
    h = np.radians(float(cells["heading"]))
    s = SPEEDS[_strip_of(cells)]
    return [f"{s * np.cos(h):.4f}", f"{s * np.sin(h):.4f}", "0.0"]


def test_cli_rig_strips_from_the_exposures_times_and_the_time_offset(tmp_path, capsys):
    """The shipped oblique rig with times: the strips are found from the exposures (the photos
    of one exposure share a time: counted per photo every exposure would start a strip); the
    block has no bias and no offset: the estimates within 4 σ of 0."""
    folder = copy_project("oblique_rig", tmp_path)
    ins_with_columns(folder, ["time"], _time)
    capsys.readouterr()
    res = run_json(["bundle", folder / "project.toml", "--gnss-bias", "strip", "-o", tmp_path / "B.json"])
    printed = capsys.readouterr().out
    assert res["gnss_bias_strips"].startswith("4 strip(s) from the times and headings") and "GNSS bias: 4 strip(s)" in printed
    assert [g["photos"] for g in res["gnss_bias"]] == [35] * 4 and all(len(g["photo_ids"]) == 35 for g in res["gnss_bias"])
    assert res["gnss_bias"][0]["photo_ids"][:2] == ["E1101_nadir", "E1101_forward"]
    for g in res["gnss_bias"]:
        assert all(abs(v) < 4 * s for v, s in zip(g["shift_m"], g["shift_std_m"])), g
    assert res["quality"]["status"] in ("ok", "suspect") and len(res["cameras"]) == 5
    folder = copy_project("oblique_rig", tmp_path / "v")
    ins_with_columns(folder, ["v_north", "v_east", "v_down"], _velocity)
    res = run_json(["bundle", folder / "project.toml", "--estimate", "misalignment,lever-arm,latency", "-o", tmp_path / "L.json"])
    assert abs(res["latency_s"]) < 4 * res["latency_std_s"] and res["latency_std_s"] < 0.01, res["latency_s"]
    assert len(res["latency_correlation_lever_arm"]) == 3 and res["latency_motion"].startswith("velocities from the INS file's v_north")


def test_cli_rig_photos_of_one_exposure_in_different_strips_or_speeds_are_one_line_errors(tmp_path, capsys):
    folder = copy_project("oblique_rig", tmp_path)
    ins_with_columns(folder, ["strip"], lambda c: ["X" if c["id"] == "E1203_left" else f"S{_strip_of(c)}"])
    err = run_failing(["bundle", folder / "project.toml", "--gnss-bias", "strip", "-o", tmp_path / "B.json"], capsys, tmp_path / "B.json")
    assert "INS.csv" in err and "column 'strip'" in err and "'E1203_nadir' and 'E1203_left' of exposure E1203" in err and "'S1' and 'X'" in err, err
    folder = copy_project("oblique_rig", tmp_path / "v")
    ins_with_columns(folder, ["v_north", "v_east", "v_down"], lambda c: ["1.0", "70.0", "0.0"] if c["id"] == "E2101_right" else _velocity(c))
    err = run_failing(["bundle", folder / "project.toml", "--estimate", "misalignment,latency", "-o", tmp_path / "L.json"], capsys, tmp_path / "L.json")
    assert "of exposure E2101 differ in their velocity" in err, err


def test_rig_undetermined_shift_or_time_offset_is_named_as_for_one_camera(exact):
    p = _surveyed_lever_arms(_biased(exact, estimate=("misalignment",)), exact)
    empty = GnssBias("strip", _strips(exact), ("1", "2", "3", "4", "5"))  # strip 5 has no photo
    with pytest.raises(EstimationError, match=r"^the GNSS shift E of strip 5 is not determined"):
        adjust_bundle(dataclasses.replace(p, gnss_bias=empty), NO_SNOOPING)
    still = Latency(np.zeros_like(p.latency.velocity), None, "hovering")  # no motion: nothing sees Δt
    with pytest.raises(EstimationError, match=r"^the time offset \(latency\) is not determined"):
        adjust_bundle(dataclasses.replace(p, latency=still), NO_SNOOPING)


def test_cli_brown_camera_block_is_the_pinhole_block_with_shifts_and_time_offset(tmp_path):
    """The shipped GNSS flight (strip shifts and a 3 ms offset) with its camera as model brown
    (all lens terms 0) runs through the rig path: the same shifts, offset and boresight as the
    pinhole camera's one-camera path."""
    folder = copy_project("aerial_gnss", tmp_path)
    pinhole = run_json(["bundle", folder / "project.toml", "-o", tmp_path / "P.json"])
    toml = folder / "project.toml"
    toml.write_text(toml.read_text().replace('model = "pinhole"', 'model = "brown"'))
    brown = run_json(["bundle", folder / "project.toml", "-o", tmp_path / "B.json"])
    assert brown["camera"]["model"] == "brown" and pinhole["camera"]["model"] == "pinhole"
    assert [g["strip"] for g in brown["gnss_bias"]] == [g["strip"] for g in pinhole["gnss_bias"]]
    for b, a in zip(brown["gnss_bias"], pinhole["gnss_bias"]):
        np.testing.assert_allclose(b["shift_m"], a["shift_m"], rtol=0, atol=1e-6)
        np.testing.assert_allclose(b["shift_std_m"], a["shift_std_m"], rtol=1e-5)
        assert b["photo_ids"] == a["photo_ids"]
    assert abs(brown["latency_s"] - pinhole["latency_s"]) < 1e-9 and abs(brown["latency_std_s"] / pinhole["latency_std_s"] - 1) < 1e-5
    assert brown["latency_motion"] == pinhole["latency_motion"] and brown["gnss_bias_strips"] == pinhole["gnss_bias_strips"]
    assert brown["redundancy"] == pinhole["redundancy"]


def test_noise_free_rig_recovers_strip_shift_and_drift(exact):
    strip = _strips(exact)
    time = 300.0 * strip + 4.0 * (np.asarray(exact.photo_exposure) % 7)  # the exposure's time, shared by its photos
    bias = GnssBias("strip-drift", strip, ("1", "2", "3", "4"), time=time)
    drifts = np.array([[0.002, -0.001, 0.0], [-0.001, 0.002, 0.001], [0.0, 0.001, -0.002], [0.001, 0.0, 0.001]])
    p = _biased(exact, estimate=("misalignment",))
    p = dataclasses.replace(p, reference_object=p.reference_object + drifts[strip] * bias.centred_time()[:, None], gnss_bias=bias)
    adj = adjust_bundle(_surveyed_lever_arms(p, exact), NO_SNOOPING)
    np.testing.assert_allclose([g["shift_m"] for g in adj.gnss_bias], SHIFTS, rtol=0, atol=1e-6)
    np.testing.assert_allclose([g["drift_m_per_s"] for g in adj.gnss_bias], drifts, rtol=0, atol=1e-7)
    assert abs(adj.latency["latency_s"] - DT) < 1e-9


def test_rig_shift_sigma_is_a_prior_that_holds_a_block_without_control(exact):
    p = _surveyed_lever_arms(_biased(exact, estimate=("misalignment",), dt=0.0, shifts=0 * SHIFTS), exact)
    role = np.where(np.asarray(p.point_role) == "control", "tie", np.asarray(p.point_role))
    p = dataclasses.replace(p, point_role=role, latency=None, gnss_bias=GnssBias("block", _strips(exact), ("1", "2", "3", "4"), sigma=0.02))
    res = adjust_bundle(p, NO_SNOOPING)
    assert res.gnss_bias[0]["strip"] == "block" and res.gnss_bias[0]["photos"] == 140
    # no control: nothing in the data sees a common shift of the GNSS, its posterior σ is the prior's
    np.testing.assert_allclose(res.gnss_bias[0]["shift_std_m"], 0.02, rtol=1e-6)
    free = adjust_bundle(dataclasses.replace(p, gnss_bias=None), NO_SNOOPING)
    assert res.redundancy == free.redundancy  # 3 unknowns and 3 prior observations


def test_cli_rig_time_offset_from_the_exposures_differenced_records(tmp_path):
    """With times and no velocity columns the motion is differenced between the exposures
    (one record each: the photos of one exposure share a time)."""
    folder = copy_project("oblique_rig", tmp_path)
    ins_with_columns(folder, ["time"], _time)
    res = run_json(["bundle", folder / "project.toml", "--estimate", "misalignment,lever-arm,latency", "-o", tmp_path / "L.json"])
    assert (
        res["latency_motion"] == "velocities differenced from the neighbouring records in time, angular rates differenced from the neighbouring records in time"
    )
    assert abs(res["latency_s"]) < 4 * res["latency_std_s"] and len(res["latency_correlation_lever_arm"]) == 3
