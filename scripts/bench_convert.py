"""Benchmark of the INS -> phi/omega/kappa chain, next to the same chain written with scipy.

    python scripts/bench_convert.py [--n 1000000]

Prints one JSON line: ``n``; ``epochs_per_s`` (the chain: INS angles + geodetic
coordinates -> BLUH phi/omega/kappa in a tangent frame, with a misalignment applied,
no file I/O); ``epochs_per_s_no_misalignment``; ``end_to_end_epochs_per_s`` (from
Gauss-Krüger easting/northing/height, pyproj's inverse projection included);
``peer_epochs_per_s`` (the same chain written with ``scipy.spatial.transform.Rotation``,
what a user would otherwise write; scipy is a benchmark-only peer, not a dependency);
``ratio`` = epochs_per_s / peer_epochs_per_s; ``max_diff_vs_peer_rad`` (the two agree);
``peak_mib`` (traced peak memory of the chain above its input arrays, its three output
arrays included, for N) and ``peak_mib_10m`` (the same for 10 M epochs; the outputs alone
are 229 MiB there, the chunked working set is the rest). All measured in this one process; each
figure is the best of ``--repeat`` runs.
"""

from __future__ import annotations

import argparse
import json
import time
import tracemalloc

import numpy as np

from dgeo_graph.geometry.crs import PositionCRS
from dgeo_graph.geometry.frames import TangentFrame
from dgeo_graph.georef import chain

CRS = "EPSG:31466"
ORIGIN_EN = (2580116.0, 5700085.0)


def make_inputs(n: int, rng: np.random.Generator):
    east = ORIGIN_EN[0] + rng.uniform(-20000, 20000, n)
    north = ORIGIN_EN[1] + rng.uniform(-20000, 20000, n)
    height = rng.uniform(500, 1500, n)
    roll = np.radians(rng.normal(0, 2, n))
    pitch = np.radians(rng.normal(0, 2, n))
    heading = np.radians(rng.uniform(-180, 180, n))
    return east, north, height, roll, pitch, heading


def peer_chain(roll, pitch, heading, lat, lon, lat0, lon0, misalignment):
    """The chain with scipy Rotations, as a user would write it (BLUH, tangent frame)."""
    from scipy.spatial.transform import Rotation

    nav_from_body = Rotation.from_euler("ZYX", np.stack([heading, pitch, roll], -1))
    ecef_from_nav = Rotation.from_euler("ZY", np.stack([lon, -(lat + np.pi / 2)], -1))
    ecef_from_nav0 = Rotation.from_euler("ZY", [lon0, -(lat0 + np.pi / 2)])
    nav_from_object = Rotation.from_matrix([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # (T_n^E)^T
    image_from_body = Rotation.from_matrix(np.diag([1.0, -1.0, -1.0]))
    cam_from_body = Rotation.from_rotvec(-np.asarray(misalignment))
    image_from_object = image_from_body * cam_from_body * nav_from_body.inv() * ecef_from_nav.inv() * ecef_from_nav0 * nav_from_object
    # BLUH: C_E^B = Rz(-kappa) Rx(-omega) Ry(-phi) = intrinsic ZXY with (-kappa, -omega, -phi)
    zxy = image_from_object.as_euler("ZXY")
    return -zxy[:, 2], -zxy[:, 1], -zxy[:, 0]


def best_rate(fn, n: int, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return n / best


def traced_peak_mib(fn) -> float:
    tracemalloc.start()
    tracemalloc.reset_peak()
    base = tracemalloc.get_traced_memory()[0]
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return (peak - base) / 2**20


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1_000_000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--skip-10m", action="store_true", help="skip the 10 M memory measurement")
    parser.add_argument("--peer-n", type=int, default=None, help="epochs for the scipy peer (default: --n, as the issue asks)")
    args = parser.parse_args()
    n = args.n
    rng = np.random.default_rng(42)
    east, north, height, roll, pitch, heading = make_inputs(n, rng)
    pcrs = PositionCRS.from_user(CRS)
    lat, lon, h = pcrs.geodetic_from_positions(east, north, height)
    lat0, lon0, h0 = (float(v) for v in pcrs.geodetic_from_positions(ORIGIN_EN[0], ORIGIN_EN[1], 100.0))
    frame = TangentFrame(lat0, lon0, h0, pcrs.ellipsoid)
    e = np.radians([0.2126, 0.3138, 0.0989])

    def ours():
        return chain.photo_angles_from_ins(roll, pitch, heading, lat, lon, frame, "bluh", e, "exact")

    def ours_plain():
        return chain.photo_angles_from_ins(roll, pitch, heading, lat, lon, frame, "bluh")

    def end_to_end():
        la, lo, _ = pcrs.geodetic_from_positions(east, north, height)
        return chain.photo_angles_from_ins(roll, pitch, heading, la, lo, frame, "bluh", e, "exact")

    n_peer = n if args.peer_n is None else min(n, args.peer_n)

    def peer():
        return peer_chain(roll[:n_peer], pitch[:n_peer], heading[:n_peer], lat[:n_peer], lon[:n_peer], lat0, lon0, e)

    rate = best_rate(ours, n, args.repeat)
    rate_plain = best_rate(ours_plain, n, args.repeat)
    rate_e2e = best_rate(end_to_end, n, args.repeat)
    rate_peer = best_rate(peer, n_peer, args.repeat)
    a = np.array(ours())[:, :n_peer]
    b = np.array(peer())
    diff = np.max(np.abs(np.angle(np.exp(1j * (a - b)))))
    peak = traced_peak_mib(ours)
    out = {
        "n": n,
        "epochs_per_s": round(rate),
        "epochs_per_s_no_misalignment": round(rate_plain),
        "end_to_end_epochs_per_s": round(rate_e2e),
        "peer_epochs_per_s": round(rate_peer),
        "peer_n": n_peer,
        "ratio": round(rate / rate_peer, 2),
        "max_diff_vs_peer_rad": float(diff),
        "peak_mib": round(peak, 1),
    }
    if not args.skip_10m:
        big = 10_000_000
        rng = np.random.default_rng(7)
        _, _, _, r10, p10, h10 = make_inputs(big, rng)
        la10 = lat0 + rng.uniform(-0.003, 0.003, big)
        lo10 = lon0 + rng.uniform(-0.005, 0.005, big)
        out["peak_mib_10m"] = round(traced_peak_mib(lambda: chain.photo_angles_from_ins(r10, p10, h10, la10, lo10, frame, "bluh", e, "exact")), 1)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
