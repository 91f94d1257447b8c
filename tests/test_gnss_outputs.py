"""The outputs of issue 20's GNSS/INS parameters: the corrected trajectory of ``dgeo bundle
--eo`` and ``dgeo georef --calibration BUNDLE.json`` applying the time offset and (where asked)
the GNSS shifts, checked against the simulation's truth: a noise-free block whose GNSS
positions carry shifts and drifts per strip and whose exposures are 3 ms late."""

from __future__ import annotations

import csv
import dataclasses
import json

import numpy as np
import pytest
from helpers import problem_from_sim, run_failing, run_json

from dgeo_graph.datasets.aerial import simulate_aerial
from dgeo_graph.datasets.bundle_sim import positions_from_object, write_bundle_project
from dgeo_graph.estimate.bundle import so3
from dgeo_graph.estimate.bundle.gnss_bias import GnssBias, strips_from_trajectory
from dgeo_graph.estimate.bundle.integrated import adjust_bundle
from dgeo_graph.estimate.bundle.latency import Latency, motion_from_records
from dgeo_graph.project.gnss_corrections import angles_of, body_from_object_of, bundle_corrected_records, correct_records

SHIFTS = np.array([[0.3, -0.3, 0.3], [-0.3, 0.3, 0.3], [0.3, 0.3, -0.3]])
DRIFTS = np.array([[0.002, -0.001, 0.0], [-0.001, 0.002, 0.001], [0.0, 0.001, -0.002]])
SPEEDS = (55.0, 70.0, 85.0)
DT = 0.003
NOISE_FREE = dict(image_sigma_px=0.0, ins_sigma=(0.0, 0.0, 0.0), position_sigma=(0.0, 0.0, 0.0), control_sigma=(0.0, 0.0, 0.0))
STATED = dict(ins_sigma=np.radians([0.003] * 3), position_sigma=0.05, pixel_sigma=0.5)


def _sim(seed=3):
    return simulate_aerial(np.random.default_rng(seed), photos_per_strip=(8, 8, 8), n_points=300, n_control=8, check_points=False, **NOISE_FREE)


def _times(strip):
    """Exposure times [s]: 4 s apart along a strip, 300 s between strips."""
    k = np.concatenate([np.arange(c) for c in np.bincount(strip)])
    return 300.0 * strip + 4.0 * k


def _measured(sim, strip, time, shifts=SHIFTS, drifts=DRIFTS, dt=DT, rates=True):
    """(GNSS positions (N, 3) object frame, INS body_from_object (N, 3, 3), velocity NED (N, 3)):
    the trajectory's at the stamped time (exposed dt later), with the strips' bias; the rates as
    the bundle differences them from these records (a fixed point: they move with the records)."""
    ins, frame = sim.ins, sim.object_frame
    true_x = sim.truth.reference_object
    h = np.asarray(sim.truth.heading)
    speed = np.asarray(SPEEDS)[strip]
    ned = speed[:, None] * np.column_stack([np.cos(h), np.sin(h), np.zeros(len(h))])
    ofn = frame.object_from_nav(ins.lat, ins.lon)
    v = np.einsum("nij,nj->ni", ofn, ned)
    t_mean = np.array([time[strip == k].mean() for k in range(len(shifts))])
    bias = shifts[strip] + (0.0 if drifts is None else drifts[strip] * (time - t_mean[strip])[:, None])
    x = true_x + bias - v * dt
    true_r = body_from_object_of(ofn, sim.truth.roll, sim.truth.pitch, sim.truth.heading)
    r = true_r
    for _ in range(4 if rates else 0):
        _, omega = motion_from_records(time, x, r, strip)
        r = so3.matrix_from_vector(-omega * dt) @ true_r
    return x, r, ned, ofn


# ---- the model's algebra ----------------------------------------------------------------------


def test_correct_records_inverts_the_bundles_observation_model():
    """X_gnss = X − v·Δt + b and R₀ = Exp(−ω·Δt)·R (latency.py, gnss_bias.py): corrected, X and R."""
    rng = np.random.default_rng(0)
    n = 5
    x, v, w, b = rng.normal(0, 100, (n, 3)), rng.normal(0, 60, (n, 3)), rng.normal(0, 0.05, (n, 3)), rng.normal(0, 0.3, (n, 3))
    r = so3.matrix_from_vector(rng.normal(0, 0.5, (n, 3)))
    r0 = so3.matrix_from_vector(-w * DT) @ r
    cx, cr, corr = correct_records(x - v * DT + b, r0, b, v, w, DT)
    np.testing.assert_allclose(cx, x, atol=1e-9)
    np.testing.assert_allclose(cr, r, atol=1e-12)
    np.testing.assert_allclose(corr, v * DT - b, atol=1e-12)
    same_x, same_r, zero = correct_records(x, r)
    assert np.array_equal(same_x, x) and np.array_equal(same_r, r) and not zero.any()


def test_angles_keep_the_records_heading_range():
    ofn = np.tile(np.eye(3), (2, 1, 1))
    heading = np.radians([350.0, 10.0])
    r = body_from_object_of(ofn, np.zeros(2), np.zeros(2), heading)
    np.testing.assert_allclose(np.degrees(angles_of(ofn, r, heading)[2]), [350.0, 10.0], atol=1e-9)


# ---- the bundle's corrected trajectory, in memory ---------------------------------------------


def test_noise_free_corrected_records_are_the_truth():
    sim = _sim()
    strip = strips_from_trajectory(None, np.asarray(sim.ins.heading))
    time = _times(strip)
    x, r, ned, ofn = _measured(sim, strip, time)
    p = problem_from_sim(sim, estimate=("misalignment",), lever_arm=sim.truth.lever_arm_body, **STATED)
    from dgeo_graph.geometry.rotations import roll_pitch_heading_from_nav_from_body

    roll, pitch, heading = roll_pitch_heading_from_nav_from_body(np.swapaxes(ofn, 1, 2) @ np.swapaxes(r, 1, 2))
    _, omega = motion_from_records(time, x, r, strip)
    velocity = np.einsum("nij,nj->ni", ofn, ned)
    bias = GnssBias("strip-drift", strip, ("1", "2", "3"), time=time)
    p = dataclasses.replace(p, reference_object=x, roll=roll, pitch=pitch, heading=heading, gnss_bias=bias, latency=Latency(velocity, omega, "simulated"))
    res = adjust_bundle(p)
    assert res.converged and abs(res.latency["latency_s"] - DT) < 1e-8
    cx, cr, corr = bundle_corrected_records(p, res)
    np.testing.assert_allclose(cx, sim.truth.reference_object, atol=1e-6)
    true_r = body_from_object_of(ofn, sim.truth.roll, sim.truth.pitch, sim.truth.heading)
    assert np.max(np.abs(so3.vector_from_matrix(cr @ np.swapaxes(true_r, 1, 2)))) < 1e-9
    assert np.max(np.abs(so3.vector_from_matrix(r @ np.swapaxes(true_r, 1, 2)))) > 1e-5  # the rates did move the records
    np.testing.assert_allclose(corr, sim.truth.reference_object - x, atol=1e-6)


# ---- dgeo bundle --eo -------------------------------------------------------------------------


def _rewrite(path, columns):
    """Replace ``columns`` {name: cells} of the CSV at ``path`` (added where missing)."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    head = rows[0]
    for name in columns:
        if name not in head:
            head.append(name)
            for row in rows[1:]:
                row.append("")
    for name, cells in columns.items():
        j = head.index(name)
        for row, cell in zip(rows[1:], cells):
            row[j] = cell
    with open(path, "w", newline="") as fh:
        csv.writer(fh, lineterminator="\n").writerows(rows)


def _project(folder, shifts=SHIFTS, drifts=DRIFTS, dt=DT, strip_column=False):
    """A noise-free project on disk (every number to 1e-9) whose INS file holds the biased,
    3 ms early records, their velocities and times; returns (sim, strip, folder)."""
    sim = _sim()
    strip = strips_from_trajectory(None, np.asarray(sim.ins.heading))
    time = _times(strip)
    write_bundle_project(sim, folder, outputs=False, write_sigmas=False)
    x, r, ned, ofn = _measured(sim, strip, time, shifts, drifts, dt)
    from dgeo_graph.geometry.rotations import roll_pitch_heading_from_nav_from_body

    pcrs = sim.ins.position_crs
    pos = positions_from_object(sim.object_frame, pcrs, x)
    angles = np.degrees(np.stack(roll_pitch_heading_from_nav_from_body(np.swapaxes(ofn, 1, 2) @ np.swapaxes(r, 1, 2)), axis=-1))
    cells = {c: [f"{v:.9f}" for v in pos[:, j]] for j, c in enumerate(pcrs.position_columns)}
    cells.update({a: [f"{v:.12f}" for v in angles[:, j]] for j, a in enumerate(("roll", "pitch", "heading"))})
    cells.update({c: [f"{v:.9f}" for v in ned[:, j]] for j, c in enumerate(("v_north", "v_east", "v_down"))})
    cells["time"] = [f"{t:.3f}" for t in time]
    if strip_column:
        cells["strip"] = [f"S{k + 1}" for k in strip]
    _rewrite(folder / "INS.csv", cells)
    _rewrite(folder / "observations.csv", {c: [f"{v:.9f}" for v in sim.observations.pixels[:, j]] for j, c in enumerate(("x", "y"))})
    _rewrite(folder / "points.csv", {c: [f"{v:.9f}" for v in sim.points.positions[:, j]] for j, c in enumerate(sim.points.position_crs.position_columns)})
    return sim, strip, folder


BUNDLE_FLAGS = ["--estimate", "misalignment,latency", "--gnss-bias", "strip-drift", "--position-sigma", "0.05,0.05,0.05", "--ins-sigma", "0.003,0.003,0.003"]


def _read_eo(path):
    with open(path) as fh:
        first = fh.readline()
        rows = list(csv.DictReader(fh))
    return first, rows


def _bundle(tmp_path, folder, sim, *more, name="B"):
    lever = ",".join(f"{v:.12g}" for v in sim.truth.lever_arm_body)
    out, eo = tmp_path / f"{name}.json", tmp_path / f"{name}_EO.csv"
    res = run_json(["bundle", folder / "project.toml", "--lever-arm", lever, *more, "-o", out, "--eo", eo])
    return res, out, eo


@pytest.fixture(scope="module")
def bundled(tmp_path_factory):
    """The noise-free block adjusted with strip shifts and drifts and the time offset."""
    tmp = tmp_path_factory.mktemp("gnss_out")
    sim, strip, folder = _project(tmp / "block")
    res, out, eo = _bundle(tmp, folder, sim, *BUNDLE_FLAGS)
    return sim, strip, folder, res, out, eo, tmp


def test_bundle_eo_has_the_corrected_trajectory_equal_to_the_truth(bundled):
    sim, strip, folder, res, out, eo, _ = bundled
    # constant speed along a strip: its shift takes most of v·Δt (σ of ms), the rates tell Δt
    assert abs(res["latency_s"] - DT) < 1e-5 < res["latency_std_s"]
    np.testing.assert_allclose([g["shift_m"] for g in res["gnss_bias"]], SHIFTS, atol=1e-3)
    first, rows = _read_eo(eo)
    cols = sim.ins.position_crs.position_columns
    head = list(rows[0])
    assert head[:4] == ["id", *cols] and head[7:10] == ["sigma_e", "sigma_n", "sigma_u"] and len(head) == 13 + 10
    extra = [
        *(f"corrected_{c}" for c in cols),
        "corrected_roll",
        "corrected_pitch",
        "corrected_heading",
        "correction_e",
        "correction_n",
        "correction_u",
        "strip",
    ]
    assert head[-len(extra) :] == extra
    assert "corrected_*: the GNSS/INS record" in first and "time offset" in first and "s (BUNDLE.json latency_s;" in first and "shift and drift" in first
    truth = positions_from_object(sim.object_frame, sim.ins.position_crs, sim.truth.reference_object)
    got = np.array([[float(r[f"corrected_{c}"]) for c in cols] for r in rows])
    np.testing.assert_allclose(got, truth, atol=2e-6)  # metres (UTM); the adjustment's to ~1e-7 m
    angles = np.array([[float(r[f"corrected_{a}"]) for a in ("roll", "pitch", "heading")] for r in rows])
    true_angles = np.degrees(np.stack([sim.truth.roll, sim.truth.pitch, sim.truth.heading], axis=-1))
    # the rates × the recovered Δt (2e-7 s off): 1e-9 rad
    np.testing.assert_allclose(angles[:, :2], true_angles[:, :2], atol=2e-7)
    np.testing.assert_allclose(np.angle(np.exp(1j * np.radians(angles[:, 2] - true_angles[:, 2]))), 0.0, atol=4e-9)
    assert [r["strip"] for r in rows] == [str(k + 1) for k in strip]
    assert [g["photo_ids"] for g in res["gnss_bias"]] == [[r["id"] for r, k in zip(rows, strip) if k == s] for s in range(3)]
    for g, s in zip(res["gnss_bias"], range(3)):
        assert g["time_reference_s"] == pytest.approx(_times(strip)[strip == s].mean())


def test_bundle_eo_without_the_parameters_has_its_old_columns(bundled, tmp_path):
    sim, _, folder, _, _, _, _ = bundled
    _, _, eo = _bundle(tmp_path, folder, sim, "--position-sigma", "0.05,0.05,0.05", "--ins-sigma", "0.003,0.003,0.003")
    first, rows = _read_eo(eo)
    plain_head = list(rows[0])
    assert "corrected" not in first and plain_head[-1].startswith("sigma_") and len(plain_head) == 13
    _, _, eo_bias = _bundle(tmp_path, folder, sim, "--gnss-bias", "strip", "--position-sigma", "0.05,0.05,0.05", "--ins-sigma", "0.003,0.003,0.003", name="S")
    first, rows = _read_eo(eo_bias)
    assert list(rows[0])[:13] == plain_head
    assert list(rows[0])[13:] == [
        *(f"corrected_{c}" for c in sim.ins.position_crs.position_columns),
        "corrected_roll",
        "corrected_pitch",
        "corrected_heading",
        "correction_e",
        "correction_n",
        "correction_u",
        "strip",
    ]
    assert "time offset" not in first and "GNSS shift of its strip" in first
    # without a time offset the corrected attitudes are the records' own
    with open(folder / "INS.csv") as fh:
        ins = {r["id"]: r for r in csv.DictReader(fh)}
    for r in rows:
        for a in ("roll", "pitch", "heading"):
            assert float(r[f"corrected_{a}"]) == pytest.approx(float(ins[r["id"]][a]), abs=1e-9)


# ---- dgeo georef --calibration BUNDLE.json --------------------------------------------------------


def _georef(folder, calibration, output, **kw):
    from dgeo_graph.commands.georef import run
    from dgeo_graph.project.toml import settings_for

    sig = dict(position_sigma=(0.05, 0.05, 0.05), ins_sigma=(0.003, 0.003, 0.003))
    return run(settings_for(folder / "project.toml", "georef", calibration=str(calibration), output=str(output), **sig, **kw))


def _corrected_of_eo(run):
    """The georef EO's reference points in the CRS and its roll, pitch, heading [deg]."""
    from dgeo_graph.project.block import crs_positions

    b = run.block
    pos = crs_positions(b.frame, b.ins.position_crs, run.eo.reference_object)
    return pos, np.degrees(np.stack([run.eo.roll, run.eo.pitch, run.eo.heading], axis=-1))


def _eo_columns(eo, sim):
    _, rows = _read_eo(eo)
    cols = sim.ins.position_crs.position_columns
    pos = np.array([[float(r[f"corrected_{c}"]) for c in cols] for r in rows])
    ang = np.array([[float(r[f"corrected_{a}"]) for a in ("roll", "pitch", "heading")] for r in rows])
    return pos, ang


def test_georef_applies_the_bundles_time_offset_and_bias_as_the_bundles_corrected_trajectory(bundled, tmp_path):
    sim, strip, folder, res, out, eo, _ = bundled
    run = _georef(folder, out, tmp_path / "G.json", apply_gnss_bias=True)
    pos, ang = _corrected_of_eo(run)
    want_pos, want_ang = _eo_columns(eo, sim)
    np.testing.assert_allclose(pos, want_pos, atol=1e-8)  # the same correction: to the EO file's digits
    np.testing.assert_allclose(ang[:, :2], want_ang[:, :2], atol=1e-9)
    np.testing.assert_allclose(np.angle(np.exp(1j * np.radians(ang[:, 2] - want_ang[:, 2]))), 0.0, atol=1e-10)
    truth = positions_from_object(sim.object_frame, sim.ins.position_crs, sim.truth.reference_object)
    np.testing.assert_allclose(pos, truth, atol=2e-6)
    cal = run.report["calibration"]
    assert cal["time_offset"]["applied"] and cal["time_offset"]["latency_s"] == res["latency_s"]
    assert cal["time_offset"]["how"].startswith("first order: positions + v·Δt, attitudes turned by the angular rate·Δt")
    assert cal["gnss_bias"]["applied"] and cal["gnss_bias"]["matched"] == "24 photo(s) by id"
    assert [g["photos"] for g in cal["gnss_bias"]["strips"]] == [8, 8, 8]
    assert "time offset +3.000 ms" in run.summary and "GNSS bias of" in run.summary
    with open(tmp_path / "G.json") as fh:
        assert json.load(fh)["calibration"]["gnss_bias"]["strips"][1]["shift_m"] == res["gnss_bias"][1]["shift_m"]


def test_georef_without_the_flag_applies_the_time_offset_only(bundled, tmp_path):
    sim, strip, folder, res, out, eo, _ = bundled
    run = _georef(folder, out, tmp_path / "G.json")
    pos, _ = _corrected_of_eo(run)
    want, _ = _eo_columns(eo, sim)
    assert run.report["calibration"]["gnss_bias"] == {"applied": False, "how": "not asked for (setting 'apply_gnss_bias')"}
    assert "(3 strip(s)) not applied (setting 'apply_gnss_bias' not given)" in run.summary and np.max(np.abs(pos - want)) > 0.1
    # the time offset alone: the truth plus the estimated bias of each photo (the object frame is the simulation's)
    time = _times(strip)
    t_ref = np.array([g["time_reference_s"] for g in res["gnss_bias"]])[strip]
    bias = np.array([g["shift_m"] for g in res["gnss_bias"]])[strip] + np.array([g["drift_m_per_s"] for g in res["gnss_bias"]])[strip] * (time - t_ref)[:, None]
    assert run.block.frame.lat0 == pytest.approx(sim.object_frame.lat0, abs=1e-12)
    b = run.block
    _, _, ned, ofn = _measured(sim, strip, time)
    measured = b.frame.object_coordinates(b.ins.lat, b.ins.lon, b.ins.height)
    np.testing.assert_allclose(run.eo.reference_object, measured + np.einsum("nij,nj->ni", ofn, ned) * res["latency_s"], atol=1e-9)
    # Δt is 2e-7 s off (the strips' shifts take the rest of v·Δt): 70 m/s × 2e-7 s ≈ 2e-5 m
    np.testing.assert_allclose(run.eo.reference_object - bias, sim.truth.reference_object, atol=1e-4)


def _edited(out, tmp_path, edit, name="E.json"):
    with open(out) as fh:
        data = json.load(fh)
    edit(data)
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return path


def test_georef_matches_photos_the_bundle_did_not_list_by_the_found_strips(bundled, tmp_path):
    sim, strip, folder, res, out, eo, _ = bundled

    def fewer(data):
        for g in data["gnss_bias"]:
            g["photo_ids"] = g["photo_ids"][::3]

    run = _georef(folder, _edited(out, tmp_path, fewer), tmp_path / "G.json", apply_gnss_bias=True)
    assert run.report["calibration"]["gnss_bias"]["matched"].startswith("9 photo(s) by id, 15 by the strips found (3 strip(s) from the times")
    np.testing.assert_allclose(_corrected_of_eo(run)[0], _eo_columns(eo, sim)[0], atol=1e-8)

    def none_of_strip_2(data):
        data["gnss_bias"][1]["photo_ids"] = []

    with pytest.raises(Exception, match=r"key 'gnss_bias': photo '02000' cannot be matched to a strip \(none of the photos of its strip"):
        _georef(folder, _edited(out, tmp_path, none_of_strip_2), tmp_path / "G.json", apply_gnss_bias=True)


def test_georef_matches_by_the_strip_column_by_name(tmp_path, bundled):
    sim, strip, folder, res, out, eo, _ = bundled
    other = tmp_path / "col"
    _project(other, strip_column=True)

    def unlisted(data):
        for g in data["gnss_bias"]:
            g["photo_ids"] = []

    cal = _edited(out, tmp_path, unlisted)
    with pytest.raises(Exception, match=r"INS.csv: photo '01000' is in strip 'S1', which .*E.json's key 'gnss_bias' does not have \(strips 1, 2, 3\)"):
        _georef(other, cal, tmp_path / "G.json", apply_gnss_bias=True)

    def renamed(data):
        unlisted(data)
        for g in data["gnss_bias"]:
            g["strip"] = "S" + g["strip"]

    run = _georef(other, _edited(out, tmp_path, renamed, "R.json"), tmp_path / "G.json", apply_gnss_bias=True)
    assert run.report["calibration"]["gnss_bias"]["matched"] == "0 photo(s) by id, 24 by the INS file's strip column"
    np.testing.assert_allclose(_corrected_of_eo(run)[0], _eo_columns(eo, sim)[0], atol=1e-8)


def test_georef_wrong_calibrations_are_one_line_errors(bundled, tmp_path, capsys):
    sim, strip, folder, res, out, eo, _ = bundled
    argv = ["georef", folder / "project.toml", "--position-sigma", "0.05,0.05,0.05", "--ins-sigma", "0.003,0.003,0.003", "-o", tmp_path / "G.json"]
    plain = _edited(out, tmp_path, lambda d: [d.pop(k) for k in ("gnss_bias", "gnss_bias_strips", "latency_s", "latency_std_s")], "P.json")
    err = run_failing([*argv, "--calibration", plain, "--apply-gnss-bias"], capsys, tmp_path / "G.json")
    assert "P.json: no key 'gnss_bias'" in err and "--apply-gnss-bias" in err, err
    run_json([*argv[:-2], "-o", tmp_path / "NB.json", "--calibration", out])
    assert "(3 strip(s)) not applied (--apply-gnss-bias not given)" in capsys.readouterr().out
    report = run_json([*argv[:-2], "-o", tmp_path / "OK.json", "--calibration", plain])
    assert report["calibration"]["time_offset"] == {
        "applied": False,
        "latency_s": None,
        "how": f"none: {plain} has no latency_s (no time offset was estimated)",
    }
    assert "time offset: none in" in capsys.readouterr().out
    bad = _edited(out, tmp_path, lambda d: d.update(latency_s="3 ms"), "L.json")
    err = run_failing([*argv, "--calibration", bad], capsys, tmp_path / "G.json")
    assert "L.json: key 'latency_s' must be a finite number (seconds), got '3 ms'" in err, err
    bad = _edited(out, tmp_path, lambda d: d["gnss_bias"][0].update(shift_m=[0.3, None, 0.1]), "S.json")
    err = run_failing([*argv, "--calibration", bad, "--apply-gnss-bias"], capsys, tmp_path / "G.json")
    assert "S.json: key 'gnss_bias[0].shift_m'" in err, err
    bad = _edited(out, tmp_path, lambda d: d["gnss_bias"][1].update(strip=d["gnss_bias"][0]["strip"]), "T.json")
    err = run_failing([*argv, "--calibration", bad], capsys, tmp_path / "G.json")
    assert "T.json: key 'gnss_bias' names a strip twice" in err, err
    rig = _edited(out, tmp_path, lambda d: d.update(cameras=[{"id": "a"}, {"id": "b"}]), "RIG.json")
    err = run_failing([*argv, "--calibration", rig], capsys, tmp_path / "G.json")
    assert "RIG.json: the calibration of 2 cameras (a, b)" in err, err


def test_georef_interpolates_a_trajectory_at_the_calibrations_time_offset(bundled, tmp_path):
    """Records from a trajectory: interpolated at event time + latency + Δt (rigorous, no first
    order): a trajectory moving linearly (and turning at a constant rate) through each true
    exposure at t_i + 3 ms, stamped t_i."""
    from dgeo_graph.geometry.rotations import roll_pitch_heading_from_nav_from_body

    sim, strip, folder, res, out, eo, _ = bundled
    ins, frame, pcrs = sim.ins, sim.object_frame, sim.ins.position_crs
    time = _times(strip)
    _, _, ned, ofn = _measured(sim, strip, time)
    v = np.einsum("nij,nj->ni", ofn, ned)
    omega = np.random.default_rng(5).normal(0.0, 0.02, (len(time), 3))
    true_r = body_from_object_of(ofn, sim.truth.roll, sim.truth.pitch, sim.truth.heading)
    rows = []
    for i in range(len(time)):
        for tau in (-0.1, -0.05, 0.0, 0.05, 0.1):
            x = sim.truth.reference_object[i] + v[i] * tau
            r = so3.matrix_from_vector(omega[i] * tau) @ true_r[i]
            angles = np.degrees(roll_pitch_heading_from_nav_from_body(ofn[i].T @ r.T))
            rows.append([f"{time[i] + DT + tau:.4f}", *(f"{c:.9f}" for c in positions_from_object(frame, pcrs, x)), *(f"{a:.12f}" for a in angles)])
    traj = tmp_path / "traj.csv"
    with open(traj, "w", newline="") as fh:
        csv.writer(fh, lineterminator="\n").writerows([["time", *pcrs.position_columns, "roll", "pitch", "heading"], *rows])
    events = tmp_path / "events.csv"
    events.write_text("id,time\n" + "".join(f"{pid},{t:.4f}\n" for pid, t in zip(ins.ids, time)))
    text = (folder / "project.toml").read_text().replace('ins = "INS.csv"\n', f'trajectory = "{traj}"\nevents = "{events}"\n')
    project = tmp_path / "project.toml"
    project.write_text(text.replace('observations = "', f'observations = "{folder}/').replace('points = "', f'points = "{folder}/'))
    from dgeo_graph.commands.georef import run
    from dgeo_graph.project.toml import settings_for

    sig = dict(position_sigma=(0.05, 0.05, 0.05), ins_sigma=(0.003, 0.003, 0.003), format="csv")
    got = run(settings_for(project, "georef", calibration=str(out), output=str(tmp_path / "G.json"), **sig))
    moved = sim.truth.reference_object + v * (res["latency_s"] - DT)  # the trajectory at t_i + the estimated Δt
    np.testing.assert_allclose(got.eo.reference_object, moved, atol=1e-6)
    assert np.max(np.abs(got.eo.reference_object - sim.truth.reference_object)) < 1e-4
    r = body_from_object_of(got.eo.object_from_nav, got.eo.roll, got.eo.pitch, got.eo.heading)
    assert np.max(np.abs(so3.vector_from_matrix(r @ np.swapaxes(true_r, 1, 2)))) < 5e-8  # |ω| 0.05 rad/s × 2e-7 s
    offset = got.report["calibration"]["time_offset"]
    assert offset["applied"] and offset["how"] == "the trajectory interpolated at event time + latency (0 s) + the time offset"
    assert got.settings.latency is None and got.block.settings.latency is None  # the user's settings, as given
    plain = _edited(out, tmp_path, lambda d: d.pop("latency_s"), "P.json")
    before = run(settings_for(project, "georef", calibration=str(plain), output=str(tmp_path / "P_G.json"), **sig))
    np.testing.assert_allclose(before.eo.reference_object, sim.truth.reference_object - v * DT, atol=1e-6)


# ---- the report ---------------------------------------------------------------------------------


def test_report_plots_and_tables_the_shifts_per_strip(bundled, tmp_path):
    from helpers import decoded_images, parse

    from dgeo_graph.report.build import build

    _, _, _, res, out, _, _ = bundled
    page_path = tmp_path / "report.html"
    build(out, page_path)
    html = page_path.read_text()
    page = parse(html)
    assert 'id="plot-gnss_bias"' in html
    k = html.index('id="plot-gnss_bias"')
    image = decoded_images(parse(html[k : html.index("</figure>", k)]))
    assert len(image) == 1 and image[0].shape[0] > 300 and image[0].std() > 0.01  # a figure, not a blank
    shifts = [c for c in page.values if "gnss-shift" in c["class"].split()]
    drifts = [c for c in page.values if "gnss-drift" in c["class"].split()]
    assert [json.loads(c["value"]) for c in shifts] == [v for g in res["gnss_bias"] for v in g["shift_m"]]
    assert [json.loads(c["value"]) for c in drifts] == [v for g in res["gnss_bias"] for v in g["drift_m_per_s"]]
    for c, (v, s) in zip(shifts, [(v, s) for g in res["gnss_bias"] for v, s in zip(g["shift_m"], g["shift_std_m"])]):
        assert c["text"] == f"{v:+.4f} ± {s:.4f}"
    latency = [c for c in page.values if "latency" in c["class"].split()]
    assert len(latency) == 1 and json.loads(latency[0]["value"]) == res["latency_s"]
    md = build(out).text
    assert "## GNSS shift per strip" in md and "## Time offset" in md
    rows = [line for line in md.splitlines() if line.startswith("| 1 |") or line.startswith("| 2 |") or line.startswith("| 3 |")]
    assert len(rows) == 3
    for line, g in zip(rows, res["gnss_bias"]):
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert cells[1] == str(g["photos"])
        assert cells[2:5] == [f"{v:+.4f} ± {s:.4f}" for v, s in zip(g["shift_m"], g["shift_std_m"])]
        assert cells[5:8] == [f"{1e3 * v:+.3f} ± {1e3 * s:.3f}" for v, s in zip(g["drift_m_per_s"], g["drift_std_m_per_s"])]


def test_report_without_gnss_parameters_has_no_such_section(bundled, tmp_path):
    from dgeo_graph.report.build import build

    _, _, _, _, out, _, _ = bundled

    def strip_gnss(d):
        for k in ("gnss_bias", "gnss_bias_strips", "latency_s", "latency_std_s", "latency_motion"):
            d.pop(k)
        d["warnings"] = [w for w in d.get("warnings", []) if "GNSS" not in str(w)]  # the correlation warning names the shifts

    plain = _edited(out, tmp_path, strip_gnss, "P.json")
    build(plain, tmp_path / "p.html")
    html = (tmp_path / "p.html").read_text()
    assert "gnss-" not in html and "plot-gnss_bias" not in html and "GNSS shift" not in html and "Time offset" not in html
    assert "GNSS shift" not in build(plain).text


def test_report_escapes_the_strip_names(bundled, tmp_path):
    from helpers import XSS, parse

    from dgeo_graph.report.build import build

    _, _, _, _, out, _, _ = bundled

    def hostile(d):
        d["gnss_bias"][0]["strip"] = XSS
        d["gnss_bias_strips"] = XSS
        d["latency_motion"] = XSS

    bad = _edited(out, tmp_path, hostile, "X.json")
    build(bad, tmp_path / "x.html")
    html = (tmp_path / "x.html").read_text()
    assert XSS not in html and parse(html).scripts == 0 and "&lt;script&gt;" in html
    assert XSS not in build(bad).text


def test_georef_report_shows_what_was_applied(bundled, tmp_path):
    from dgeo_graph.report.build import build

    _, _, folder, res, out, _, _ = bundled
    run = _georef(folder, out, tmp_path / "G.json", apply_gnss_bias=True)
    md = build(tmp_path / "G.json").text
    assert f"time offset applied: {1e3 * res['latency_s']:+.3f} ms: first order" in md
    shown = "; ".join(f"{g['strip']}: " + ", ".join(f"{v:+.3f}" for v in g["shift_m"]) for g in res["gnss_bias"])
    assert f"GNSS shifts applied \\[m] E, N, U: 3 strip(s), matched 24 photo(s) by id; {shown}" in md, md
    assert run.report["calibration"]["gnss_bias"]["applied"]


def test_georef_time_offset_on_records_without_motion_is_a_one_line_error(bundled, tmp_path, capsys):
    sim, _, folder, _, out, _, _ = bundled
    other = tmp_path / "bare"
    _project(other)
    with open(other / "INS.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    keep = [j for j, name in enumerate(rows[0]) if name not in ("time", "v_north", "v_east", "v_down")]
    with open(other / "INS.csv", "w", newline="") as fh:
        csv.writer(fh, lineterminator="\n").writerows([[r[j] for j in keep] for r in rows])
    argv = ["georef", other / "project.toml", "--position-sigma", "0.05,0.05,0.05", "--ins-sigma", "0.003,0.003,0.003", "-o", tmp_path / "G.json"]
    err = run_failing([*argv, "--calibration", out], capsys, tmp_path / "G.json")
    assert "B.json: key 'latency_s' = 0.0029" in err and "needs their velocity: v_north, v_east, v_down columns or a time column in" in err, err


def _enu(lat_deg, lon_deg):
    """Rows east, north, up at a geodetic latitude and longitude, in ECEF (the textbook's)."""
    p, lam = np.radians(lat_deg), np.radians(lon_deg)
    return np.array(
        [
            [-np.sin(lam), np.cos(lam), 0.0],
            [-np.sin(p) * np.cos(lam), -np.sin(p) * np.sin(lam), np.cos(p)],
            [np.cos(p) * np.cos(lam), np.cos(p) * np.sin(lam), np.sin(p)],
        ]
    )


def test_georef_turns_the_shifts_from_the_bundles_axes_into_its_own(bundled, tmp_path):
    sim, strip, folder, res, out, _, _ = bundled
    lat0, lon0 = res["settings"]["origin_geodetic_deg"][:2]
    far = _edited(out, tmp_path, lambda d: d["settings"].update(origin_geodetic_deg=[lat0 + 1.0, lon0 + 1.5, 0.0]), "F.json")
    with_bias = _georef(folder, far, tmp_path / "G1.json", apply_gnss_bias=True)
    without = _georef(folder, far, tmp_path / "G2.json")
    time = _times(strip)
    g = res["gnss_bias"]
    bias_b = (
        np.array([x["shift_m"] for x in g])[strip]
        + np.array([x["drift_m_per_s"] for x in g])[strip] * (time - np.array([x["time_reference_s"] for x in g])[strip])[:, None]
    )
    turn = _enu(lat0, lon0) @ _enu(lat0 + 1.0, lon0 + 1.5).T  # georef_from_bundle
    np.testing.assert_allclose(without.eo.reference_object - with_bias.eo.reference_object, bias_b @ turn.T, atol=1e-9)
    assert np.max(np.abs(bias_b @ turn.T - bias_b)) > 5e-3  # 1.5° of longitude turn the axes visibly
    angle = np.degrees(np.arccos((np.trace(turn) - 1.0) / 2.0))
    assert f"turned by {angle:.3g} deg into this block's" in with_bias.report["calibration"]["gnss_bias"]["axes"]


def test_georef_of_the_shipped_flight_moves_the_attitudes_by_the_rate_columns_the_bundle_used(tmp_path):
    """Georef applies the time offset with the motion the bundle estimated it with: the shipped
    flight's INS file has rate_x, rate_y, rate_z columns (turbulence of 5 deg/s the records 2-3 s
    apart cannot resolve). With the rates differenced instead, its check points fell outside the
    predicted band (y 0.118 m, z 0.252 m: suspect); with the columns they are within it."""
    from pathlib import Path

    project = Path(__file__).resolve().parents[1] / "datasets" / "aerial_gnss" / "project.toml"
    bundle = tmp_path / "B.json"
    run_json(["bundle", project, "-o", bundle])
    res = run_json(["georef", project, "--calibration", bundle, "--apply-gnss-bias", "-o", tmp_path / "G.json"])
    assert "rate_x, rate_y, rate_z columns" in res["calibration"]["time_offset"]["how"]
    assert res["quality"]["status"] == "ok", res["quality"]["reasons"]
