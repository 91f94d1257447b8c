"""The convention detective on files: read an INS CSV and a bundle's angle CSV as raw
numbers and run :func:`dgeo_graph.estimate.detect.detect` on them."""

from __future__ import annotations

import numpy as np

from dgeo_graph.estimate.detect import PLAUSIBLE_NOISE_GON, AngleTable, detect
from dgeo_graph.io.files import read_ins_csv, read_photo_csv
from dgeo_graph.io.results import detection_json
from dgeo_graph.io.tables import read_table
from dgeo_graph.units import from_rad, to_rad


def detect_files(ins_path, photo_path, crs, origin=None, noise_gon: float = PLAUSIBLE_NOISE_GON) -> dict:
    """Read an INS CSV and a photo CSV by their header names (angles as raw numbers), detect,
    and return DETECT.json's dict (with the files and the CRS). ``noise_gon``: the
    plausible angle noise [gon]."""
    # 'gon' is the widest unit the readers accept (heading up to 400, phi/omega/kappa up to
    # 400): reading in it and converting back returns the raw numbers
    ins = read_ins_csv(ins_path, crs, "gon")
    header = read_table(photo_path).header
    columns = ("phi", "omega", "kappa")
    if not set(columns) <= set(header) and {"yaw", "pitch", "roll"} <= set(header):
        columns = ("yaw", "pitch", "roll")  # a tool's yaw/pitch/roll export, in that order
    photo = read_photo_csv(photo_path, "gon", columns)
    raw_ins = from_rad(np.stack([ins.roll, ins.pitch, ins.heading], -1), "gon")
    raw_photo = from_rad(photo.angles, "gon")
    detection = detect(ins, AngleTable(photo.ids, raw_photo, photo.source), raw_ins, origin=origin, noise=float(to_rad(noise_gon, "gon")))
    report = detection_json(detection)
    report["ins_file"] = ins.source
    report["photo_file"] = photo.source
    report["crs"] = ins.position_crs.crs.to_string()
    return report
