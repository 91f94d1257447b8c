"""GNSS shift and drift per strip as parameters of the integrated bundle (issue 20): a
simulated block whose GNSS positions carry 0.3 m shifts per strip (and a drift) recovers them,
exactly without noise and within 3 σ with it; without the parameters the same block fails the
global test of the quality verdict."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from helpers import copy_project, ins_with_columns, problem_from_sim, run_failing, run_json

from dgeo_graph.datasets.aerial import simulate_aerial
from dgeo_graph.errors import DataError, EstimationError
from dgeo_graph.estimate.bundle import so3
from dgeo_graph.estimate.bundle.gnss_bias import BiasedPositionPrior, GnssBias, bias_design, strips_from_trajectory
from dgeo_graph.estimate.bundle.integrated import adjust_bundle
from dgeo_graph.estimate.quality import bundle_quality
from dgeo_graph.geometry.rotations import nav_from_body, roll_pitch_heading_from_nav_from_body

SHIFTS = np.array([[0.3, -0.3, 0.3], [-0.3, 0.3, 0.3], [0.3, 0.3, -0.3]])
NOISE_FREE = dict(image_sigma_px=0.0, ins_sigma=(0.0, 0.0, 0.0), position_sigma=(0.0, 0.0, 0.0), control_sigma=(0.0, 0.0, 0.0))
STATED = dict(ins_sigma=np.radians([0.003] * 3), position_sigma=0.05, pixel_sigma=0.5)


def _block(seed, noise=True):
    kw = dict(position_sigma=(0.05, 0.05, 0.05)) if noise else NOISE_FREE
    sim = simulate_aerial(np.random.default_rng(seed), photos_per_strip=(8, 8, 8), n_points=300, n_control=8, check_points=False, **kw)
    strip = strips_from_trajectory(None, np.asarray(sim.ins.heading))
    # the lever arm as surveyed: a common up-shift of the GNSS and l_z are nearly one direction for nadir photos
    p = problem_from_sim(sim, estimate=("misalignment",), lever_arm=sim.truth.lever_arm_body, **({} if noise else STATED))
    return sim, strip, p


def _times(strip):
    """Exposure times [s]: 4 s apart along a strip, 300 s between strips."""
    k = np.concatenate([np.arange(c) for c in np.bincount(strip)])
    return 300.0 * strip + 4.0 * k


def test_strips_from_headings_and_time_gaps():
    heading = np.radians([90, 91, 89, 90, -90, -91, -90, -89, -90, -90])
    assert list(strips_from_trajectory(None, heading)) == [0, 0, 0, 0, 1, 1, 1, 1, 1, 1]
    time = np.array([0, 4, 8, 12, 100, 104, 108, 112, 300, 304], float)  # a gap inside the second heading
    assert list(strips_from_trajectory(time, heading)) == [0, 0, 0, 0, 1, 1, 1, 1, 2, 2]
    order = np.array([3, 0, 9, 5, 1, 7, 2, 8, 4, 6])  # photos in any order: by time
    assert list(strips_from_trajectory(time[order], heading[order])) == [[0, 0, 0, 0, 1, 1, 1, 1, 2, 2][i] for i in order]


def test_noise_free_strip_shifts_recovered_exactly():
    sim, strip, p = _block(3, noise=False)
    p = dataclasses.replace(p, reference_object=p.reference_object + SHIFTS[strip], gnss_bias=GnssBias("strip", strip, ("1", "2", "3")))
    res = adjust_bundle(p)
    assert res.converged
    np.testing.assert_allclose([g["shift_m"] for g in res.gnss_bias], SHIFTS, atol=1e-6)
    assert [g["photos"] for g in res.gnss_bias] == [8, 8, 8]
    assert all(g["drift_m_per_s"] is None for g in res.gnss_bias)
    np.testing.assert_allclose(res.reference_object, sim.truth.reference_object, atol=1e-5)


def test_noise_free_shift_and_drift_recovered_exactly():
    sim, strip, p = _block(3, noise=False)
    t = _times(strip)
    drifts = np.array([[0.002, -0.001, 0.0], [-0.001, 0.002, 0.001], [0.0, 0.001, -0.002]])
    bias = GnssBias("strip-drift", strip, ("1", "2", "3"), time=t)
    dt = bias.centred_time()
    p = dataclasses.replace(p, reference_object=p.reference_object + SHIFTS[strip] + drifts[strip] * dt[:, None], gnss_bias=bias)
    res = adjust_bundle(p)
    np.testing.assert_allclose([g["shift_m"] for g in res.gnss_bias], SHIFTS, atol=1e-6)
    np.testing.assert_allclose([g["drift_m_per_s"] for g in res.gnss_bias], drifts, atol=1e-7)
    assert all(np.all(np.asarray(g["drift_std_m_per_s"]) > 0) for g in res.gnss_bias)


def test_noise_free_block_shift_recovered_exactly():
    _, strip, p = _block(3, noise=False)
    shift = np.array([0.3, -0.2, 0.4])
    p = dataclasses.replace(p, reference_object=p.reference_object + shift, gnss_bias=GnssBias("block", strip, ("1", "2", "3")))
    res = adjust_bundle(p)
    assert [g["strip"] for g in res.gnss_bias] == ["block"] and res.gnss_bias[0]["photos"] == 24
    np.testing.assert_allclose(res.gnss_bias[0]["shift_m"], shift, atol=1e-6)


@pytest.mark.parametrize("seed", [3, 7])
def test_noisy_strip_shifts_within_3_sigma_and_needed_by_the_global_test(seed):
    _, strip, p = _block(seed)
    p = dataclasses.replace(p, reference_object=p.reference_object + SHIFTS[strip])
    without = adjust_bundle(p)
    assert not without.global_test.passed and without.global_test.s0_squared > without.global_test.interval[1]
    assert bundle_quality(without, p.estimate).status == "suspect"
    res = adjust_bundle(dataclasses.replace(p, gnss_bias=GnssBias("strip", strip, ("1", "2", "3"))))
    assert res.global_test.passed and bundle_quality(res, p.estimate).status == "ok"
    for k, g in enumerate(res.gnss_bias):
        z = (np.asarray(g["shift_m"]) - SHIFTS[k]) / np.asarray(g["shift_std_m"])
        assert np.all(np.abs(z) < 3.0), (g, z)
        assert np.all(np.asarray(g["shift_std_m"]) < 0.7)


def test_biased_position_prior_jacobian_is_the_numerical_one():
    rng = np.random.default_rng(0)
    n = 6
    strip = np.array([0, 0, 0, 1, 1, 1])
    bias = GnssBias("strip-drift", strip, ("a", "b"), time=np.arange(n) * 3.0)
    cams = np.hstack([rng.normal(0, 0.3, (n, 3)), rng.normal(0, 100, (n, 3))])
    offset, dg = 2, 2 + bias.size
    design = bias_design(bias, np.arange(n), offset, dg)
    prior = BiasedPositionPrior(np.arange(n), rng.normal(0, 100, (n, 3)), np.tile(np.diag([2.0, 3.0, 4.0]), (n, 1, 1)), design)
    glob = rng.normal(0, 0.5, dg)
    _, r, jc, jg = prior.linearize(cams, glob)
    h = 1e-6
    for j in range(dg):
        d = np.zeros(dg)
        d[j] = h
        numeric = (prior.residuals(cams, glob + d) - prior.residuals(cams, glob - d)) / (2 * h)
        np.testing.assert_allclose(jg[:, :, j], numeric, atol=1e-6)
    for j in range(3, 6):  # the translation columns (the rotation's are PositionPrior's)
        d = np.zeros_like(cams)
        d[:, j] = h
        numeric = (prior.residuals(cams + d, glob) - prior.residuals(cams - d, glob)) / (2 * h)
        np.testing.assert_allclose(jc[:, :, j], numeric, atol=1e-6)


def test_strip_shift_without_control_is_an_error_naming_them():
    _, strip, p = _block(3)
    role = np.where(np.asarray(p.point_role) == "control", "tie", np.asarray(p.point_role))
    p = dataclasses.replace(p, point_role=role, gnss_bias=GnssBias("strip", strip, ("1", "2", "3")))
    with pytest.raises(EstimationError, match="the GNSS shifts of strips 1, 2, 3 cannot be determined without control points"):
        adjust_bundle(p)


def test_wrong_bias_inputs_are_one_line_errors():
    _, strip, p = _block(3)
    with pytest.raises(DataError, match="unknown GNSS bias model 'strips'"):
        GnssBias("strips", strip, ("1", "2", "3"))
    with pytest.raises(DataError, match="strip-drift needs the exposure time"):
        GnssBias("strip-drift", strip, ("1", "2", "3"))
    with pytest.raises(DataError, match="needs GNSS positions"):
        adjust_bundle(dataclasses.replace(p, position_cov=None, gnss_bias=GnssBias("block", strip, ("1", "2", "3"))))
    with pytest.raises(DataError, match="3 strip numbers for 24 photos"):
        adjust_bundle(dataclasses.replace(p, gnss_bias=GnssBias("strip", strip[:3], ("1",))))


def test_shift_sigma_is_a_prior_that_holds_a_block_without_control():
    _, strip, p = _block(3)
    role = np.where(np.asarray(p.point_role) == "control", "tie", np.asarray(p.point_role))
    p = dataclasses.replace(p, point_role=role, gnss_bias=GnssBias("block", strip, ("1", "2", "3"), sigma=0.02))
    res = adjust_bundle(p)
    std = np.asarray(res.gnss_bias[0]["shift_std_m"])
    # no control: nothing in the data sees a common shift of the GNSS, its posterior σ is the prior's
    np.testing.assert_allclose(std, 0.02, rtol=1e-6)
    free = adjust_bundle(dataclasses.replace(p, gnss_bias=None))
    assert res.redundancy == free.redundancy  # 3 unknowns and 3 prior observations


def _with_strip_column(folder, cell=lambda pid: f"L{pid[:2]}"):
    path = folder / "INS.csv"
    lines = path.read_text().splitlines()
    out = [lines[0] + ",strip"] + [f"{line},{cell(line.split(',')[0])}" for line in lines[1:]]
    path.write_text("\n".join(out) + "\n")


def test_cli_strips_from_the_ins_column_and_bundle_json(tmp_path, capsys):
    folder = copy_project("aerial_egm96", tmp_path)
    base = ["bundle", folder / "project.toml", "--estimate", "misalignment", "--lever-arm", "0.12,-0.05,-0.25"]
    plain = run_json([*base, "-o", tmp_path / "plain.json"])
    assert "gnss_bias" not in plain and "gnss_bias_strips" not in plain
    found = run_json([*base, "--gnss-bias", "strip", "-o", tmp_path / "found.json"])
    assert found["gnss_bias_strips"].startswith("4 strip(s) from the headings")
    _with_strip_column(folder)
    capsys.readouterr()
    res = run_json([*base, "--gnss-bias", "strip", "-o", tmp_path / "B.json"])
    printed = capsys.readouterr().out
    assert "GNSS bias: 4 strip(s) from the INS file's strip column" in printed and "strip L03 (18 photos)" in printed
    assert [g["strip"] for g in res["gnss_bias"]] == ["L01", "L02", "L03", "L04"]
    assert [g["photos"] for g in res["gnss_bias"]] == [18, 17, 18, 17]
    for g, h in zip(res["gnss_bias"], found["gnss_bias"]):  # the same strips, found or given
        np.testing.assert_allclose(g["shift_m"], h["shift_m"], atol=1e-9)
        assert len(g["shift_std_m"]) == 3 and g["drift_m_per_s"] is None and g["drift_std_m_per_s"] is None
    err = run_failing([*base, "--gnss-bias", "strip-drift", "-o", tmp_path / "D.json"], capsys, tmp_path / "D.json")
    assert "strip-drift needs the exposure times" in err
    with open(folder / "project.toml", "a") as fh:
        fh.write('gnss_bias = "strips"\n')  # in the [bundle] table
    err = run_failing([*base, "-o", tmp_path / "E.json"], capsys, tmp_path / "E.json")
    assert "gnss_bias" in err and "strip-drift" in err, err


def test_cli_empty_strip_cell_is_an_error_naming_the_line(tmp_path, capsys):
    folder = copy_project("aerial_egm96", tmp_path)
    _with_strip_column(folder, lambda pid: "" if pid == "02003" else "A")
    argv = ["bundle", folder / "project.toml", "--gnss-bias", "block", "-o", tmp_path / "B.json"]
    err = run_failing(argv, capsys, tmp_path / "B.json")
    assert "INS.csv" in err and "strip" in err and "line" in err, err


# ---- the time offset -------------------------------------------------------------------------


def _latency_block(seed, dt, speeds=(70.0, 70.0, 70.0), noise=True, estimate=("misalignment",), rates=True):
    """A block whose exposures are ``dt`` [s] late against the GNSS/INS time: the GNSS and INS
    observations are the trajectory's at the stamped time, to first order in dt (the model)."""
    sim, strip, p = _block(seed, noise)
    if estimate != ("misalignment",):
        p = dataclasses.replace(p, estimate=frozenset(estimate), lever_arm=np.zeros(3))
    rng = np.random.default_rng(seed + 100)
    h = np.asarray(sim.ins.heading)
    speed = np.asarray(speeds, float)[strip]
    velocity = speed[:, None] * np.column_stack([np.sin(h), np.cos(h), np.zeros(len(h))])  # east, north, up
    rate = rng.normal(0.0, 0.02, (len(h), 3)) if rates else None
    from dgeo_graph.estimate.bundle.latency import Latency

    body = np.swapaxes(np.asarray(p.object_from_nav) @ nav_from_body(p.roll, p.pitch, p.heading), 1, 2)
    if rates:
        body = so3.matrix_from_vector(-rate * dt) @ body  # R₀ = Exp(−ω·Δt)·R
    roll, pitch, heading = roll_pitch_heading_from_nav_from_body(np.swapaxes(np.asarray(p.object_from_nav), 1, 2) @ np.swapaxes(body, 1, 2))
    p = dataclasses.replace(p, reference_object=p.reference_object - velocity * dt, roll=roll, pitch=pitch, heading=heading)
    return dataclasses.replace(p, latency=Latency(velocity, rate, "simulated"))


def test_noise_free_latency_recovered_exactly():
    p = _latency_block(3, 0.003, noise=False)
    res = adjust_bundle(p)
    assert res.converged
    assert abs(res.latency["latency_s"] - 0.003) < 1e-9
    assert res.latency["latency_std_s"] > 0 and res.latency["correlation_lever_arm"] is None


@pytest.mark.parametrize("seed", [3, 7])
def test_noisy_latency_within_3_sigma(seed):
    p = _latency_block(seed, 0.003, speeds=(55.0, 70.0, 85.0), estimate=("misalignment", "lever-arm"))
    res = adjust_bundle(p)
    lat = res.latency
    assert abs(lat["latency_s"] - 0.003) < 3 * lat["latency_std_s"], lat
    assert lat["latency_std_s"] < 0.003  # the speeds and the turbulence's rates separate it
    assert len(lat["correlation_lever_arm"]) == 3 and all(abs(c) <= 1 for c in lat["correlation_lever_arm"])


def test_latency_at_constant_speed_without_turns_is_not_separable_from_the_lever_arm():
    p = _latency_block(3, 0.003, estimate=("misalignment", "lever-arm"), rates=False)
    with pytest.raises(DataError, match="not separable from the lever arm.*different speeds or in turns"):
        adjust_bundle(p)


def test_latency_attitude_prior_jacobian_is_the_numerical_one():
    from dgeo_graph.estimate.bundle.latency import LatencyAttitudePrior

    rng = np.random.default_rng(1)
    n, dg = 5, 4
    cams = np.hstack([rng.normal(0, 0.3, (n, 3)), rng.normal(0, 100, (n, 3))])
    r0 = so3.matrix_from_vector(rng.normal(0, 0.3, (n, 3)))
    prior = LatencyAttitudePrior(np.arange(n), r0, np.tile(np.diag([5.0, 6.0, 7.0]), (n, 1, 1)), rng.normal(0, 0.5, (n, 3)), 3, dg)
    glob = np.array([0.1, 0.2, 0.3, 0.04])
    _, r, jc, jg = prior.linearize(cams, glob)
    h = 1e-6
    d = np.zeros(dg)
    d[3] = h
    numeric = (prior.residuals(cams, glob + d) - prior.residuals(cams, glob - d)) / (2 * h)
    np.testing.assert_allclose(jg[:, :, 3], numeric, atol=1e-6)
    np.testing.assert_allclose(jg[:, :, :3], 0.0)


def _velocity(pid, cells, speeds=(55.0, 70.0, 85.0, 62.0)):
    h = np.radians(float(cells["heading"]))
    s = speeds[int(pid[:2]) - 1]
    return [s * np.cos(h), s * np.sin(h), 0.0]


def test_cli_latency_from_velocity_columns_and_from_times(tmp_path, capsys):
    folder = copy_project("aerial_egm96", tmp_path)
    argv = ["bundle", folder / "project.toml", "--estimate", "misalignment,lever-arm,latency"]
    err = run_failing([*argv, "-o", tmp_path / "A.json"], capsys, tmp_path / "A.json")
    assert "latency needs the trajectory's velocity" in err, err
    ins_with_columns(folder, ["v_north", "v_east", "v_down"], lambda c: _velocity(c["id"], c, (70.0,) * 4))
    err = run_failing([*argv, "-o", tmp_path / "A.json"], capsys, tmp_path / "A.json")  # constant speed, no times: no rates
    assert "not separable from the lever arm" in err and "different speeds or in turns" in err, err
    folder = copy_project("aerial_egm96", tmp_path / "b")
    ins_with_columns(folder, ["v_north", "v_east", "v_down"], lambda c: _velocity(c["id"], c))
    argv[1] = folder / "project.toml"
    res = run_json([*argv, "-o", tmp_path / "B.json"])
    printed = capsys.readouterr().out
    assert "time offset" in printed and "v_north, v_east, v_down columns, no angular rates (no times)" in printed
    assert abs(res["latency_s"]) < 3 * res["latency_std_s"]  # the shipped block has no offset
    assert len(res["latency_correlation_lever_arm"]) == 3 and "latency" in res["settings"]["estimate"]
    folder = copy_project("aerial_egm96", tmp_path / "c")
    ins_with_columns(folder, ["time"], lambda c: [300.0 * int(c["id"][:2]) + 4.0 * int(c["id"][2:])])
    res = run_json(["bundle", folder / "project.toml", "--estimate", "misalignment,latency", "-o", tmp_path / "C.json"])
    assert (
        res["latency_motion"] == "velocities differenced from the neighbouring records in time, angular rates differenced from the neighbouring records in time"
        and res["latency_correlation_lever_arm"] is None
    )
    plain = run_json(["bundle", folder / "project.toml", "-o", tmp_path / "D.json"])
    assert "latency_s" not in plain


def test_noise_free_strip_shifts_and_latency_together_recovered_exactly():
    p = _latency_block(3, 0.003, noise=False)
    _, strip, _ = _block(3, noise=False)
    p = dataclasses.replace(p, reference_object=p.reference_object + SHIFTS[strip], gnss_bias=GnssBias("strip", strip, ("1", "2", "3")))
    res = adjust_bundle(p)
    assert abs(res.latency["latency_s"] - 0.003) < 1e-9
    np.testing.assert_allclose([g["shift_m"] for g in res.gnss_bias], SHIFTS, atol=1e-6)


def test_cli_strip_drift_with_times(tmp_path):
    folder = copy_project("aerial_egm96", tmp_path)
    ins_with_columns(folder, ["time"], lambda c: [300.0 * int(c["id"][:2]) + 4.0 * int(c["id"][2:])])
    argv = ["bundle", folder / "project.toml", "--estimate", "misalignment", "--lever-arm", "0.12,-0.05,-0.25", "--gnss-bias", "strip-drift"]
    res = run_json([*argv, "-o", tmp_path / "B.json"])
    assert res["gnss_bias_strips"].startswith("4 strip(s) from the times and headings")
    for g in res["gnss_bias"]:
        assert len(g["drift_m_per_s"]) == 3 and all(s > 0 for s in g["drift_std_m_per_s"])
        # the shipped block has no bias: within 4 σ (a 4-strip, 24-component check at the 1e-4 level)
        assert all(abs(v) < 4 * s for v, s in zip(g["shift_m"] + g["drift_m_per_s"], g["shift_std_m"] + g["drift_std_m_per_s"])), g


# ---- correlations with the lever arm -----------------------------------------------------------


def test_correlation_warnings_name_the_pair_and_rho():
    from dgeo_graph.estimate.bundle.gnss_bias import CORRELATION_WARNING, correlation_warnings

    bias = GnssBias("strip", np.array([0, 0, 1, 1]), ("A", "B"))
    free = [0, 1, 2, 3, 4, 5]
    n = len(free) + bias.size + 1
    corr = np.eye(n)
    pairs = {(3, 6 + 3): 0.95, (4, 6 + 4): -0.92, (5, 6 + 2): 0.89, (3, n - 1): -0.97, (5, n - 1): 0.5}  # l_x~E of B, l_y~N of B, l_z~U of A
    for (i, j), r in pairs.items():
        corr[i, j] = corr[j, i] = r
    std = np.linspace(0.5, 2.0, n)
    q = corr * np.outer(std, std)
    out = correlation_warnings(bias, True, free, q)
    assert len(out) == 2 and CORRELATION_WARNING == 0.9
    assert "in 2 pair(s): l_x with the GNSS shift E of strip B (rho = +0.950); l_y with the GNSS shift N of strip B (rho = -0.920);" in out[0]
    assert "U of strip A" not in out[0]  # 0.89: below the threshold
    assert "the time offset correlates with the lever arm beyond |rho| 0.9: l_x (rho = -0.970);" in out[1] and "l_z" not in out[1]
    assert correlation_warnings(bias, True, [0, 1, 2], q[3:, 3:]) == []  # the lever arm fixed: nothing to warn of


def test_lever_arm_estimated_with_strip_shifts_warns_of_their_correlation():
    """On the calibration flight (strips flown both ways) strip shifts and an estimated lever arm
    are nearly one parameter: the warning names l_x with the east shifts (|rho| 0.999); with the
    lever arm held fixed, none. Nearly constant speed without rates: Δt with l_x."""
    from dgeo_graph.datasets.aerial_gnss import simulate_gnss_flight

    sim, flight = simulate_gnss_flight(np.random.default_rng(11))
    p = problem_from_sim(sim, estimate=("misalignment", "lever-arm"), gnss_bias=GnssBias("strip", flight.strip, flight.strip_names))
    res = adjust_bundle(p)
    lines = [w for w in res.warnings if w.startswith("the lever arm correlates with the GNSS bias")]
    assert len(lines) == 1 and "l_x with the GNSS shift E of strip" in lines[0] and "(rho = " in lines[0], res.warnings
    fixed = adjust_bundle(dataclasses.replace(p, estimate=frozenset({"misalignment"})))
    assert not any("correlates" in w for w in fixed.warnings)
    p = _latency_block(3, 0.003, speeds=(68.0, 70.0, 72.0), estimate=("misalignment", "lever-arm"), rates=False)
    res = adjust_bundle(p)
    rho = res.latency["correlation_lever_arm"][0]
    assert abs(rho) > 0.9
    assert f"the time offset correlates with the lever arm beyond |rho| 0.9: l_x (rho = {rho:+.3f})" in " ".join(res.warnings), res.warnings
    wide = adjust_bundle(_latency_block(3, 0.003, speeds=(55.0, 70.0, 85.0), estimate=("misalignment", "lever-arm"), rates=False))
    assert abs(wide.latency["correlation_lever_arm"][0]) < 0.9 and not any("time offset correlates" in w for w in wide.warnings)


def test_cli_correlation_warning_in_bundle_json_and_printed(tmp_path, capsys):
    from dgeo_graph.datasets import DATA_DIR

    out = tmp_path / "B.json"
    capsys.readouterr()
    res = run_json(["bundle", DATA_DIR / "aerial_gnss" / "project.toml", "--estimate", "misalignment,lever-arm,latency", "-o", out])
    printed = capsys.readouterr()
    lines = [w for w in res["warnings"] if w.startswith("the lever arm correlates with the GNSS bias")]
    assert len(lines) == 1 and lines[0] in printed.err + printed.out


def test_latency_with_strip_shifts_at_constant_speeds_warns_of_their_correlation():
    """Within a strip at one speed v·Δt is the strip's shift: without angular rates Δt is
    nearly undetermined (σ of centimetres' worth) and the warning names Δt with the east shifts;
    the turbulence's rates separate them (no warning)."""
    _, strip, _ = _block(3)
    bias = GnssBias("strip", strip, ("1", "2", "3"))
    for rates in (False, True):
        p = _latency_block(3, 0.003, speeds=(55.0, 70.0, 85.0), rates=rates)
        res = adjust_bundle(dataclasses.replace(p, reference_object=p.reference_object + SHIFTS[strip], gnss_bias=bias))
        lines = [w for w in res.warnings if w.startswith("the time offset correlates with the GNSS bias")]
        if rates:
            assert not lines and res.latency["latency_std_s"] < 1e-3, res.warnings
            assert abs(res.latency["latency_s"] - 0.003) < 3 * res.latency["latency_std_s"]
        else:
            assert len(lines) == 1 and "the time offset with the GNSS shift E of strip" in lines[0] and res.latency["latency_std_s"] > 5e-3, res.warnings
