"""Helpers shared by several test modules: simulated problems and blocks, project copies with
an injected blunder, the command line run for its JSON or its one-line error, COLMAP models of
simulated blocks, report pages read back (in headless Chromium where installed).

Imported as ``from helpers import ...``: tests/ has no __init__.py, so pytest's default
(prepend) import mode puts tests/ on sys.path, as for conftest.py.
"""

import base64
import csv
import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pyproj
import pytest
from scipy.spatial.transform import Rotation

from dgeo_graph import cli, conventions
from dgeo_graph.conventions import tools as tc
from dgeo_graph.datasets import DATA_DIR
from dgeo_graph.datasets.lab import simulate_lab, write_lab
from dgeo_graph.datasets.lab_images import write_lab_images_project
from dgeo_graph.estimate import statistics
from dgeo_graph.estimate.bundle import so3
from dgeo_graph.estimate.bundle.integrated import BundleProblem
from dgeo_graph.estimate.bundle.models import PinholePoseModel
from dgeo_graph.estimate.detect import AngleTable
from dgeo_graph.geometry.crs import PositionCRS
from dgeo_graph.geometry.frames import make_object_frame
from dgeo_graph.georef import chain
from dgeo_graph.georef.origin import block_centre
from dgeo_graph.io import colmap_model as cm
from dgeo_graph.io.observations import read_observations
from dgeo_graph.records import InsRecords
from dgeo_graph.units import from_rad

# ---- integrated bundle problems (tests/test_bundle.py and its neighbours) ------------------

INS_SIGMA = tuple(np.radians([0.005, 0.005, 0.025]))
NOISE_FREE = dict(image_sigma_px=0.0, ins_sigma=(0.0, 0.0, 0.0), position_sigma=(0.0, 0.0, 0.0))


def problem_from_sim(
    sim,
    estimate=("misalignment", "lever-arm"),
    misalignment=(0, 0, 0),
    lever_arm=(0, 0, 0),
    gnss=True,
    ins_sigma=None,
    position_sigma=None,
    pixel_sigma=None,
    control_sigma=None,
    **kw,
) -> BundleProblem:
    """A BundleProblem of a simulation; the stated sigmas default to the simulated ones (give
    them for noise-free data)."""
    frame, ins = sim.object_frame, sim.ins
    n = len(ins)
    s_ins = np.asarray(ins.sigma) if ins_sigma is None else np.broadcast_to(ins_sigma, (n, 3))
    s_pos = sim.position_sigma if position_sigma is None else np.broadcast_to(position_sigma, (n, 3))
    photo_ids = tuple(ins.ids)
    where = {p: k for k, p in enumerate(photo_ids)}
    obs = sim.observations
    ids = list(dict.fromkeys([str(p) for p in sim.points.ids] + [str(p) for p in obs.point_ids]))
    qidx = {p: k for k, p in enumerate(ids)}
    role = np.array(["tie"] * len(ids), dtype=object)
    xyz = np.full((len(ids), 3), np.nan)
    cov = np.zeros((len(ids), 3, 3))
    for k, p in enumerate(sim.points.ids):
        q = qidx[str(p)]
        role[q], xyz[q] = sim.points.role[k], sim.points.object[k]
        cov[q] = np.diag((sim.points.sigma[k] if control_sigma is None else np.asarray(control_sigma, float)) ** 2)
    return BundleProblem(
        photo_ids=photo_ids,
        convention=conventions.get(sim.system),
        mounting_deg=sim.mounting_deg,
        camera=sim.camera,
        frame=frame,
        reference_object=frame.object_coordinates(ins.lat, ins.lon, ins.height),
        roll=np.asarray(ins.roll),
        pitch=np.asarray(ins.pitch),
        heading=np.asarray(ins.heading),
        object_from_nav=frame.object_from_nav(ins.lat, ins.lon),
        ins_angle_cov=np.einsum("ni,ij->nij", s_ins**2, np.eye(3)),
        position_cov=np.einsum("ni,ij->nij", s_pos**2, np.eye(3)) if gnss else None,
        obs_image=np.array([where[str(i)] for i in obs.image_ids]),
        obs_point=np.array([qidx[str(p)] for p in obs.point_ids]),
        pixels=np.asarray(obs.pixels, float),
        pixel_sigma=np.asarray(obs.sigma, float) if pixel_sigma is None else np.full((len(obs), 2), float(pixel_sigma)),
        point_ids=tuple(ids),
        point_role=role,
        point_object=xyz,
        point_cov=cov,
        misalignment=np.asarray(misalignment, float),
        lever_arm=np.asarray(lever_arm, float),
        estimate=frozenset(estimate),
        **kw,
    )


def stated_lab(**kw):
    return dict(ins_sigma=INS_SIGMA, position_sigma=0.002, pixel_sigma=0.22, **kw)


def assert_recovered(res, sim, rad=1e-8, m=1e-6):
    t = sim.truth
    np.testing.assert_allclose(res.misalignment, t.misalignment, rtol=0, atol=rad)
    np.testing.assert_allclose(res.lever_arm, t.lever_arm_body, rtol=0, atol=m)
    np.testing.assert_allclose(res.projection_centres, t.centres, rtol=0, atol=m)
    np.testing.assert_allclose(res.image_from_object, t.image_from_object, rtol=0, atol=rad)
    np.testing.assert_allclose(res.reference_object, t.reference_object, rtol=0, atol=m)


def chi2_band(dof, alpha=1e-3):
    return statistics.chi2_quantile(alpha / 2, dof), statistics.chi2_quantile(1 - alpha / 2, dof)


# ---- bundle solver: Jacobian checks and synthetic pinhole blocks ---------------------------


def check_jacobians(model, cameras, points, globals_, camera_index, point_index, h=1e-6):
    """Central differences of model.project through the model's own retractions, rel 1e-6."""
    _, _, jc, jp, jg = model.linearize(cameras, points, globals_, camera_index, point_index)
    for k in range(model.camera_dim):
        delta = np.zeros((len(cameras), model.camera_dim))
        delta[:, k] = h
        plus = model.project(model.retract_cameras(cameras, delta), points, globals_, camera_index, point_index)[0]
        minus = model.project(model.retract_cameras(cameras, -delta), points, globals_, camera_index, point_index)[0]
        _assert_close((plus - minus) / (2 * h), jc[:, k])
    for k in range(3):
        step = np.zeros_like(points)
        step[:, k] = h
        plus = model.project(cameras, points + step, globals_, camera_index, point_index)[0]
        minus = model.project(cameras, points - step, globals_, camera_index, point_index)[0]
        _assert_close((plus - minus) / (2 * h), jp[:, k])
    for k in range(model.global_dim):
        delta = np.zeros(model.global_dim)
        delta[k] = h
        plus = model.project(cameras, points, model.retract_globals(globals_, delta), camera_index, point_index)[0]
        minus = model.project(cameras, points, model.retract_globals(globals_, -delta), camera_index, point_index)[0]
        _assert_close((plus - minus) / (2 * h), jg[:, k])


def _assert_close(numeric, analytic):
    """Relative error of one Jacobian column (both pixel rows, all observations) below 1e-6."""
    assert np.linalg.norm(numeric - analytic) <= 1e-6 * np.linalg.norm(analytic)


def synthetic_block(rng, num_cameras=10, num_points=500, width=1000, height=800):
    """Cameras on a strip looking along +z at points 8–14 m away; every in-image point observed,
    points seen by fewer than two cameras left out.

    Returns cameras (C, 6) cam_from_world [w, t], points (P, 3), intrinsics (4,) and the
    noise-free observations (camera_index, point_index, observed (N, 2))."""
    intrinsics = np.array([800.0, 820.0, width / 2, height / 2])
    centres = np.column_stack([np.linspace(-6, 6, num_cameras), rng.uniform(-1, 1, num_cameras), np.zeros(num_cameras)])
    rotations = rng.normal(0, 0.05, (num_cameras, 3))
    translations = -np.einsum("nij,nj->ni", so3.matrix_from_vector(rotations), centres)
    cameras = np.hstack([rotations, translations])
    points = rng.uniform([-9, -5, 8], [9, 5, 14], (num_points, 3))
    ci, pi = np.meshgrid(np.arange(num_cameras), np.arange(num_points), indexing="ij")
    ci, pi = ci.ravel(), pi.ravel()
    pixels, depth = PinholePoseModel(intrinsics).project(cameras, points, None, ci, pi)
    inside = (depth > 0) & (pixels[0] > 0) & (pixels[0] < width) & (pixels[1] > 0) & (pixels[1] < height)
    keep = np.bincount(pi[inside], minlength=num_points) >= 2  # points seen at least twice
    inside &= keep[pi]
    new_index = np.cumsum(keep) - 1
    return dict(
        cameras=cameras, points=points[keep], intrinsics=intrinsics, camera_index=ci[inside], point_index=new_index[pi[inside]], observed=pixels[:, inside].T
    )


# ---- the command line ----------------------------------------------------------------------


def run_failing(argv, capsys, *outputs):
    assert cli.main([str(a) for a in argv]) == 1
    err = capsys.readouterr().err
    assert err.startswith("dgeo: error: ") and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    for out in outputs:
        assert not out.exists()
    return err


def run_json(argv):
    assert cli.main([str(a) for a in argv]) == 0
    out = argv[argv.index("-o") + 1]
    with open(out) as fh:
        return json.load(fh)


# ---- COLMAP models of simulated blocks -----------------------------------------------------


#: the SfM frame: object = SCALE * SFM_FROM... applied as X_o = s R X_s + t
SCALE, SHIFT = 3.7, np.array([125.0, -48.0, 9.5])


ROTATION = Rotation.from_rotvec([0.4, -1.1, 2.3]).as_matrix()


def numeric(point_id) -> int:
    """A COLMAP point id (an integer) of a simulation's point id: '1001' -> 1001, 'P000119' -> 119."""
    return int(str(point_id).lstrip("P"))


def sfm_model(folder, sim, names=None, camera=None, camera_model=None) -> cm.ColmapModel:
    """The simulated block as a COLMAP model (poses and points in the SfM frame X_s with
    X_o = SCALE R X_s + SHIFT; the observations of the project's observations.csv)."""
    obs = read_observations(os.path.join(folder, "observations.csv"))
    photo_ids = list(sim.ins.ids)
    rc, tc = sim.truth.cam_from_world
    rot = rc @ ROTATION
    trans = (np.einsum("nij,j->ni", rc, SHIFT) + tc) / SCALE
    pids = sorted(set(map(str, obs.point_ids)), key=numeric)
    where = {p: j for j, p in enumerate(sim.truth.point_ids)}
    pts_o = np.array([sim.truth.points_object[where[p]] for p in pids])
    pts_s = (pts_o - SHIFT) @ ROTATION / SCALE
    obs_image = np.array([photo_ids.index(str(i)) for i in obs.image_ids])
    obs_point = np.array([pids.index(str(p)) for p in obs.point_ids])
    names = names or tuple(f"images/{p}.jpg" for p in photo_ids)
    cam = camera or sim.camera
    return cm.ColmapModel(
        "<sim>",
        np.arange(1, len(photo_ids) + 1),
        tuple(names),
        rot,
        trans,
        1,
        cam,
        camera_model or {"pinhole": "PINHOLE", "radial": "RADIAL", "opencv": "OPENCV"}[cam.model],
        np.array([numeric(p) for p in pids]),
        pts_s,
        obs_image,
        obs_point,
        obs.pixels,
    )


def write_sfm(folder, sim, out="sparse", text=False, **kwargs):
    path = os.path.join(folder, out)
    cm.write_colmap_model(path, sfm_model(folder, sim, **kwargs), *_poses(folder, sim, **kwargs), {"world": "sfm"}, text=text)
    return path


def _poses(folder, sim, **kwargs):
    m = sfm_model(folder, sim, **kwargs)
    return m.rotation, m.translation, m.points


def colmap_project(folder):
    """The project file without observations and camera (the model has them)."""
    text = open(os.path.join(folder, "project.toml")).read()
    head, rest = text.split("[camera]", 1)
    rest = rest[rest.index("[bundle]") :]
    head = "\n".join(line for line in head.splitlines() if not line.startswith("observations"))
    path = os.path.join(folder, "colmap.toml")
    with open(path, "w") as fh:
        fh.write(head + "\n" + rest)
    return path


def noise_free_block(tmp_path_factory):
    """(folder, simulation, model folder) of the noise-free lab block and its SfM model."""
    folder = str(tmp_path_factory.mktemp("lab0"))
    sim = write_lab_images_project(folder, seed=7, image_sigma_px=0.0, ins_sigma=(0.0, 0.0, 0.0), position_sigma=(0, 0, 0), control_sigma=(0, 0, 0))
    project = os.path.join(folder, "project.toml")
    with open(project) as fh:
        text = fh.read()
    with open(project, "w") as fh:  # the GNSS weight that fixes the lever arm (noise-free files have no sigma columns)
        fh.write("position_sigma = [0.002, 0.002, 0.002]\n" + text)
    return folder, sim, write_sfm(folder, sim)


# ---- shipped projects with an injected blunder ---------------------------------------------


def copy_project(name, tmp_path) -> Path:
    folder = tmp_path / name
    shutil.copytree(DATA_DIR / name, folder)
    return folder


def add_to_cell(path, row_key, column, delta) -> None:
    """Add ``delta`` to the number in ``column`` of the row whose first cells are ``row_key``."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    head = rows[0]
    col = head.index(column)
    hits = [r for r in rows[1:] if tuple(r[: len(row_key)]) == tuple(row_key)]
    assert len(hits) == 1, (path, row_key)
    hits[0][col] = repr(float(hits[0][col]) + delta)
    with open(path, "w", newline="") as fh:
        csv.writer(fh, lineterminator="\n").writerows(rows)


def tie_observation(folder, min_rays=6) -> tuple:
    """(image_id, point_id) of an observation of a tie point (no row in points.csv) seen in at
    least ``min_rays`` images (of a check point for an all-check project)."""
    with open(folder / "points.csv", newline="") as fh:
        roles = {r["point_id"]: r["role"] for r in csv.DictReader(fh)}
    with open(folder / "observations.csv", newline="") as fh:
        obs = [(r["image_id"], r["point_id"]) for r in csv.DictReader(fh)]
    rays = {}
    for _, p in obs:
        rays[p] = rays.get(p, 0) + 1
    wanted = "tie" if any(p not in roles for _, p in obs) else "check"
    return next(o for o in obs if roles.get(o[1], "tie") == wanted and rays[o[1]] >= min_rays)


# ---- simulated angle tables (the convention detective) -------------------------------------

TRUE_E = np.radians([0.25, -0.35, 0.6])


def simulate_block(
    rng,
    system,
    frame,
    crs,
    lat0_deg,
    lon0_deg,
    extent_m,
    *,
    ins_unit="deg",
    photo_unit="gon",
    pitch_deg=0.0,
    spread_deg=3.0,
    n_strips=4,
    per_strip=8,
    height=800.0,
    headings=(30.0, 210.0),
    heading_jitter_deg=3.0,
    wrap_heading=False,
):
    """An aerial block: strips flown at ``headings`` (alternating; default 30 and 210 deg, each
    photo within +-heading_jitter_deg of its strip's), roll
    and pitch varying by +-spread_deg, INS noise 0.005/0.005/0.02 deg, photo noise 0.003 gon;
    truth misalignment TRUE_E. The photo angles are wrapped to a half turn either way; the
    INS heading too with ``wrap_heading`` (else 0 .. 360 deg)."""
    pcrs = PositionCRS.from_user(crs)
    n = n_strips * per_strip
    geod = pyproj.Geod(ellps="WGS84")
    # flown as the headings say: the strips at headings[1] run the other way (before, every strip's
    # exposures ran along 30 deg, so those at 210 deg flew backwards: the direction-of-travel check finds that)
    line = np.linspace(-extent_m / 2, extent_m / 2, per_strip)
    along = np.concatenate([line if k % 2 == 0 else line[::-1] for k in range(n_strips)])
    across = np.repeat(np.linspace(-extent_m / 3, extent_m / 3, n_strips), per_strip)
    lon1, lat1, _ = geod.fwd(np.full(n, lon0_deg), np.full(n, lat0_deg), np.full(n, 30.0), along)
    lon2, lat2, _ = geod.fwd(lon1, lat1, np.full(n, 120.0), across)
    lat, lon, h = np.radians(lat2), np.radians(lon2), height + rng.uniform(-20, 20, n)
    positions = np.stack(pcrs.positions_from_geodetic(lat, lon, h), axis=-1)
    heading = np.radians(
        np.where(np.repeat(np.arange(n_strips) % 2, per_strip) == 0, headings[0], headings[1]) + rng.uniform(-heading_jitter_deg, heading_jitter_deg, n)
    )
    roll = np.radians(rng.uniform(-spread_deg, spread_deg, n))
    pitch = np.radians(pitch_deg + rng.uniform(-spread_deg, spread_deg, n))
    ids = tuple(f"P{k:03d}" for k in range(n))
    ins_true = InsRecords(ids=ids, roll=roll, pitch=pitch, heading=heading, lat=lat, lon=lon, height=h, positions=positions, position_crs=pcrs)
    conv = tc.get_any(system)
    if frame == "local-level":
        object_frame = tc.LocalLevelFrame()
    else:
        object_frame = make_object_frame(frame, pcrs, block_centre(ins_true))
    m = conv.image_from_body @ chain.misalignment_matrix(TRUE_E, "exact") @ chain.body_from_object(roll, pitch, heading, object_frame.object_from_nav(lat, lon))
    photo = np.stack(conv.angles(m), -1) + rng.standard_normal((n, 3)) * np.radians(0.0027)
    ins_obs = np.stack([roll, pitch, heading], -1) + rng.standard_normal((n, 3)) * np.radians([0.005, 0.005, 0.02])
    if wrap_heading:
        ins_obs[:, 2] = np.angle(np.exp(1j * ins_obs[:, 2]))
    raw_ins = from_rad(ins_obs, ins_unit)
    raw_photo = from_rad(np.angle(np.exp(1j * photo)), photo_unit)
    return ins_true, AngleTable(ids, raw_photo, "<simulated>"), raw_ins


# ---- report pages and headless Chromium ----------------------------------------------------

CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None)


XSS = "<script>alert(1)</script>"


class Page(HTMLParser):
    """What a test reads off a page (or a browser's DOM dump): images, estimate cells, scripts, links."""

    def __init__(self):
        super().__init__()
        self.images, self.values, self.scripts, self.external, self.text = [], [], 0, [], []
        self._cell = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.images.append(a.get("src", ""))
        if tag == "script":
            self.scripts += 1
        for key in ("src", "href"):
            if a.get(key, "").startswith(("http:", "https:", "//")):
                self.external.append(a[key])
        if "data-value" in a and tag in ("td", "span"):
            self._cell = {
                "class": a.get("class", ""),
                "method": a.get("data-method"),
                "component": a.get("data-component"),
                "value": a["data-value"],
                "text": "",
            }

    def handle_endtag(self, tag):
        if self._cell is not None and tag in ("td", "span"):
            self.values.append(self._cell)
            self._cell = None

    def handle_data(self, data):
        self.text.append(data)
        if self._cell is not None:
            self._cell["text"] += data


def parse(text) -> Page:
    page = Page()
    page.feed(text)
    return page


def decoded_images(page: Page) -> list:
    """Every embedded image decoded (matplotlib reads PNG) as an array."""
    import matplotlib.image

    out = []
    for src in page.images:
        assert src.startswith("data:image/png;base64,"), src[:40]
        out.append(matplotlib.image.imread(io.BytesIO(base64.b64decode(src.split(",", 1)[1])), format="png"))
    return out


def assert_estimate_shown(page: Page, payload: dict, method: str):
    """The page's estimate cells carry the file's numbers: the exact value and its rounding."""
    cells = {c["component"]: c for c in page.values if "value" in c["class"].split() and c["method"] == method}
    stds = {c["component"]: c for c in page.values if "std" in c["class"].split() and c["method"] == method}
    assert sorted(cells) == ["e_x", "e_y", "e_z"]
    for k, comp in enumerate(("e_x", "e_y", "e_z")):
        assert json.loads(cells[comp]["value"]) == payload["misalignment_deg"][k]
        assert cells[comp]["text"].strip() == f"{payload['misalignment_deg'][k]:+.6f}"
        assert json.loads(stds[comp]["value"]) == payload["misalignment_std_deg"][k]
        assert stds[comp]["text"].strip() == f"{payload['misalignment_std_deg'][k]:.6f}"
    s0 = [c for c in page.values if "s0" in c["class"].split() and c["method"] == method]
    assert s0 and json.loads(s0[0]["value"]) == payload["s0"]


CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--hide-scrollbars", "--enable-logging=stderr", "--v=0",
)  # fmt: skip


CONSOLE = re.compile(r":CONSOLE[^\]]*\]\s*(.*)")


needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (CI installs Debian's chromium: .ci/run)")


def chromium(page: Path, *args) -> tuple:
    """Run headless Chromium on ``page`` with a fresh profile: (stdout, console messages)."""
    with tempfile.TemporaryDirectory() as profile:
        proc = subprocess.run(
            [CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *args, page.resolve().as_uri()],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout, [m.group(1) for m in CONSOLE.finditer(proc.stderr)]


def assert_browser_decodes_every_image(out: Path, probe: Path, n: int) -> None:
    """The browser itself decodes the ``n`` images of the page ``out``: a copy of the page
    (``probe``) with a probe script (the page's own policy allows no script) writes what it
    found into the DOM."""
    text = re.sub(r'<meta http-equiv="Content-Security-Policy"[^>]*>', "", out.read_text())
    script = (
        "<script>window.addEventListener('load', () => { const im = [...document.images];"
        " document.body.setAttribute('data-probe', im.length + ':' + im.filter(i => i.complete && i.naturalWidth > 100).length); });</script>"
    )
    probe.write_text(text.replace("</body>", script + "</body>"))
    dom, console = chromium(probe, "--dump-dom", "--virtual-time-budget=5000")
    assert console == []
    found = re.search(r'data-probe="(\d+):(\d+)"', dom)
    assert found and found.group(1) == found.group(2) == str(n), found and found.group(0)


# -- batch projects ---------------------------------------------------------------

#: the misalignment [deg] of the batch tests' simulated lab projects
BATCH_E_DEG = (0.5, -0.3, 1.2)


def make_projects(root, n=4, *, broken=True, seed=0, method="linear"):
    """n lab projects root/f<k>/project.toml (+ root/bad/project.toml with an empty INS file)."""
    for k in range(n):
        sim = simulate_lab(np.random.default_rng(seed + k), np.radians(BATCH_E_DEG))
        write_lab(sim, os.path.join(root, f"f{k}"))
        if method != "linear":
            append_text(os.path.join(root, f"f{k}", "project.toml"), f'[calibrate]\nmethod = "{method}"\n')
    if broken:
        sim = simulate_lab(np.random.default_rng(99), np.radians(BATCH_E_DEG))
        write_lab(sim, os.path.join(root, "bad"))
        with open(os.path.join(root, "bad", "INS.csv"), "w") as fh:
            fh.write("id,easting,northing,height,roll,pitch,heading\n")
    return root


def append_text(path, text):
    """Append ``text`` to the file ``path``."""
    with open(path, "a") as fh:
        fh.write(text)


def interrupted_batch(root, out, log):
    """``dgeo batch root -o out --workers 2`` Ctrl-C'd once its log shows the first finished
    project: the running process (for communicate())."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "dgeo_graph", "batch", root, "-o", out, "--workers", "2", "--log-json", log],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 60
    while time.time() < deadline:  # wait for the first finished project, then Ctrl-C
        if os.path.exists(log) and '"event": "project"' in open(log).read():
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    return proc


# ---- OPF documents against the published schemas (tests/test_opf_read.py) ------------------------------------------


def opf_schema_errors(doc: dict, schema_name: str) -> list:
    """The complaints of the OPF schema ``schema_name`` (tests/data/opf_schema, every ``$ref``
    resolved from that folder only) about ``doc``, as text."""
    import referencing.exceptions
    from jsonschema import Draft202012Validator
    from referencing import Registry, Resource

    def no_network(uri):
        raise referencing.exceptions.NoSuchResource(ref=uri)

    folder = Path(__file__).parent / "data" / "opf_schema"
    resources = [(s["$id"], Resource.from_contents(s)) for s in (json.loads(p.read_text(encoding="utf-8")) for p in sorted(folder.glob("*.schema.json")))]
    registry = Registry(retrieve=no_network).with_resources(resources)
    validator = Draft202012Validator(registry.contents(schema_name), registry=registry)
    return [f"{'/'.join(map(str, e.absolute_path))}: {e.message}" for e in validator.iter_errors(doc)]


def strip_block(rng, num_cameras, spacing=3.0):
    """A strip of cameras 3 m apart, each point seen by ~4 of them, pixels with 0.5 px noise."""
    intrinsics = np.array([800.0, 800.0, 500.0, 400.0])
    centres = np.column_stack([np.arange(num_cameras) * spacing, rng.uniform(-1, 1, num_cameras), np.zeros(num_cameras)])
    rotations = rng.normal(0, 0.05, (num_cameras, 3))
    cameras = np.hstack([rotations, -np.einsum("nij,nj->ni", so3.matrix_from_vector(rotations), centres)])
    k = 10 * num_cameras
    points = np.column_stack([rng.uniform(-6, spacing * num_cameras + 6, k), rng.uniform(-5, 5, k), rng.uniform(8, 14, k)])
    near = np.clip(np.round(points[:, 0] / spacing).astype(int)[:, None] + np.arange(-4, 5), 0, num_cameras - 1)
    key = np.unique(near.ravel() * len(points) + np.repeat(np.arange(len(points)), 9))
    ci, pi = key // len(points), key % len(points)
    pixels, depth = PinholePoseModel(intrinsics).project(cameras, points, None, ci, pi)
    inside = (depth > 0) & (pixels[0] > 0) & (pixels[0] < 1000) & (pixels[1] > 0) & (pixels[1] < 800)
    keep = np.bincount(pi[inside], minlength=len(points)) >= 2
    inside &= keep[pi]
    observed = pixels[:, inside].T + rng.normal(0, 0.5, (int(inside.sum()), 2))
    return cameras, points[keep], intrinsics, ci[inside], (np.cumsum(keep) - 1)[pi[inside]], observed


def dense_jacobian(cam, pt, fc, fg, e, num_cameras, num_points):
    """The full Jacobian [J_r | J_p] (2N, C·dc + dg + 3P)."""
    n, dc, dg = len(cam), fc.shape[2], fg.shape[2]
    size = num_cameras * dc + dg
    j = np.zeros((2 * n, size + 3 * num_points))
    for k in range(n):
        rows = slice(2 * k, 2 * k + 2)
        j[rows, cam[k] * dc : (cam[k] + 1) * dc] = fc[k]
        j[rows, num_cameras * dc : size] = fg[k]
        j[rows, size + 3 * pt[k] : size + 3 * pt[k] + 3] = e[:, :, k]
    return j, size


def ins_with_columns(folder, names, values):
    """The project's INS.csv with columns ``names`` appended: ``values(row cells) -> list``, a
    string as it is, a number as ``{:.6f}``."""
    path = Path(folder) / "INS.csv"
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    out = [lines[0] + "," + ",".join(names)]
    for line in lines[1:]:
        cells = values(dict(zip(header, line.split(","))))
        out.append(line + "," + ",".join(v if isinstance(v, str) else f"{v:.6f}" for v in cells))
    path.write_text("\n".join(out) + "\n")
