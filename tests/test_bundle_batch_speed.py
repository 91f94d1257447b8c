"""The fast paths of a bundle project's outputs and inputs against the plain ones: the result
files' JSON text (:mod:`dgeo_graph.io.jsontext`) against the standard library's encoder, the
record lists :func:`~dgeo_graph.io.results.jsonable` copies against the value-by-value walk,
the residual rows against row-by-row construction, the messages of the checks that no longer
loop per row; a bundle run that does not import scipy.stats, and a batch's bundle threads."""

import json
import math
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dgeo_graph import cli
from dgeo_graph.datasets import DATA_DIR
from dgeo_graph.io import jsontext
from dgeo_graph.io.bundle_results import RESIDUAL_DECIMALS, residuals_json
from dgeo_graph.io.results import json_bytes, jsonable


def walked(value):
    """jsonable as it was before the record fast path: every value visited (the reference)."""
    if isinstance(value, dict):
        return {str(k): walked(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [walked(v) for v in value]
    if isinstance(value, np.ndarray):
        return walked(value.tolist())
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def reference(payload) -> str:
    return json.dumps(walked(payload), indent=2, ensure_ascii=False)


TEXT = st.text(alphabet=st.characters(codec="utf-8"), max_size=6) | st.sampled_from(["", '"', "\\", "%s", "%", "\n\t\x00", "é∑😀", "a\u2028b"])
FLOATS = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([0.0, -0.0, 1e-320, 1e300, 0.1, 2.5e-7, float("nan"), float("-inf")])
SCALARS = (
    TEXT
    | FLOATS
    | st.integers(-(2**70), 2**70)
    | st.booleans()
    | st.none()
    | FLOATS.map(np.float64)
    | st.floats(width=32).map(np.float32)
    | st.integers(-(2**31), 2**31).map(np.int64)
    | st.booleans().map(np.bool_)
)
KEYS = TEXT | st.integers(-5, 5) | st.floats(allow_nan=False, width=16) | st.booleans() | st.none()


@st.composite
def records(draw):
    """A list of dicts with the same keys (long enough for the column path), the values of
    each key of one kind or mixed, sometimes one row that breaks the pattern."""
    keys = draw(st.lists(TEXT, min_size=1, max_size=5, unique=True))
    finite = st.floats(allow_nan=False, allow_infinity=False)
    lists = [st.lists(f, min_size=n, max_size=n) for f in (FLOATS, finite) for n in (1, 3)]  # a photo's centre, angles: one length per key
    kinds = {k: draw(st.sampled_from([FLOATS, TEXT, st.integers(-(10**6), 10**6), st.booleans(), SCALARS, *lists])) for k in keys}
    n = draw(st.integers(jsontext.COLUMNS_FROM - 1, 40))
    rows = [{k: draw(kinds[k]) for k in keys} for _ in range(n)]
    if rows and draw(st.booleans()):
        breaker = draw(st.sampled_from(["list", "array", "missing", "extra", "order", "dict", "subclass"]))
        row = rows[draw(st.integers(0, len(rows) - 1))]
        key = keys[0]
        if breaker == "list":
            row[key] = [1.0, float("nan")]
        elif breaker == "array":
            row[key] = np.array([1.5, 2.0])
        elif breaker == "missing":
            del row[key]
        elif breaker == "extra":
            row["zz extra"] = 1
        elif breaker == "order" and len(keys) > 1:
            row[keys[0]] = row.pop(keys[0])
        elif breaker == "dict":
            row[key] = {"a": 1.0}
        else:
            rows[0] = type("Sub", (dict,), {})(rows[0])
    return rows


PAYLOADS = st.recursive(
    SCALARS | records() | st.lists(FLOATS, min_size=15, max_size=40),
    lambda inner: (
        st.lists(inner, max_size=4)
        | st.lists(inner, max_size=4).map(tuple)
        | st.dictionaries(KEYS, inner, max_size=4)
        | st.lists(FLOATS, max_size=6).map(np.array)
        | st.lists(st.lists(FLOATS, min_size=2, max_size=2), max_size=20).map(lambda v: np.array(v).reshape(-1, 2))
    ),
    max_leaves=30,
)


@settings(max_examples=400, deadline=None)
@given(PAYLOADS)
def test_the_json_text_is_the_standard_encoders(payload):
    assert jsontext.dumps_indented(payload) == reference(payload)
    assert json_bytes({"x": payload}) == (reference({"x": payload}) + "\n").encode("utf-8")


@settings(max_examples=300, deadline=None)
@given(records())
def test_jsonable_copies_records_with_the_walks_values(rows):
    got, want = jsonable(rows), walked(rows)
    assert json.dumps(got) == json.dumps(want)
    assert [type(v) for r in got for v in (r.values() if isinstance(r, dict) else [r])] == [
        type(v) for r in want for v in (r.values() if isinstance(r, dict) else [r])
    ]
    assert all(a is not b for a, b in zip(got, rows))  # new dicts: the caller's rows stay its own


def test_records_with_non_finite_floats_become_null_both_ways():
    rows = [{"a": float(k), "b": "x"} for k in range(20)]
    rows[7]["a"] = float("nan")
    rows[11]["a"] = float("-inf")
    assert jsonable(rows)[7]["a"] is None and jsonable(rows)[11]["a"] is None
    text = jsontext.dumps_indented({"rows": rows})
    assert text == reference({"rows": rows}) and '"a": null' in text and "NaN" not in text


def test_what_json_cannot_write_is_the_same_type_error():
    for payload in ({"a": [object()]}, [{"a": k, "b": {1, 2}} for k in range(20)]):
        with pytest.raises(TypeError) as ours:
            jsontext.dumps_indented(payload)
        with pytest.raises(TypeError) as theirs:
            reference(payload)
        assert str(ours.value) == str(theirs.value)


def rows_one_by_one(ids, observed, residuals, normalised):
    """BUNDLE.json's residual rows built row by row, as they were."""
    take = np.arange(0, len(residuals), max(1, -(-len(residuals) // 20_000)))
    xy = np.asarray(observed, float)[take].tolist()
    d = np.round(np.asarray(residuals, float)[take], RESIDUAL_DECIMALS).tolist()
    rows = [{"image_id": str(ids[k][0]), "point_id": str(ids[k][1]), "x_px": x[0], "y_px": x[1], "dx_px": v[0], "dy_px": v[1]} for k, x, v in zip(take, xy, d)]
    if normalised is not None:
        for row, w in zip(rows, np.round(np.asarray(normalised, float)[take], RESIDUAL_DECIMALS).tolist()):
            row["wx"], row["wy"] = w
    return rows


@pytest.mark.parametrize("m", [0, 1, 7, 20_000, 45_001])
@pytest.mark.parametrize("snooped", [False, True])
def test_residual_rows_are_the_row_by_row_ones(m, snooped):
    rng = np.random.default_rng(m)
    ids = [(f"{k % 97:05d}", np.str_(f"P{k:06d}")) for k in range(m)]
    observed, residuals = rng.uniform(0, 3000, (m, 2)), rng.normal(0, 0.5, (m, 2))
    normalised = rng.normal(0, 1, (m, 2)) if snooped else None
    if m > 3:
        residuals[3] = np.nan
    out = residuals_json(ids, observed, residuals, "what", normalised)
    want = rows_one_by_one(ids, observed, residuals, normalised)
    assert json.dumps(out["residuals"]) == json.dumps(want)
    assert out["residuals_listed"]["rows"] == len(want) and out["residuals_listed"]["of"] == m
    assert jsontext.dumps_indented(out) == reference(out)


def test_an_observation_of_an_unknown_photo_is_named_by_its_line(tmp_path, capsys):
    folder = tmp_path / "lab"
    shutil.copytree(DATA_DIR / "lab_bundle", folder)
    obs = folder / "observations.csv"
    lines = obs.read_text().splitlines()
    cells = lines[3].split(",")
    cells[0] = "NO-SUCH-PHOTO"
    lines[3] = ",".join(cells)
    obs.write_text("\n".join(lines) + "\n")
    assert cli.main(["bundle", str(folder / "project.toml"), "-o", str(tmp_path / "B.json")]) == 1
    err = capsys.readouterr().err.strip()
    assert "line 4" in err and "'NO-SUCH-PHOTO'" in err and "do not have" in err and "\n" not in err
    assert not (tmp_path / "B.json").exists()


def test_a_bundle_run_does_not_import_scipy_stats(tmp_path):
    """scipy.stats takes 0.3-0.9 s to import; only the check points' predicted bands use it."""
    code = (
        "import sys\n"
        "from dgeo_graph import cli\n"
        f"assert cli.main(['bundle', {str(DATA_DIR / 'lab_bundle' / 'project.toml')!r}, '-o', {str(tmp_path / 'B.json')!r}]) == 0\n"
        "print('scipy.stats' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip().splitlines()[-1] == "False"


@pytest.mark.parametrize("given", [None, 2])
def test_a_batch_runs_a_bundle_on_one_thread_unless_the_project_sets_threads(tmp_path, monkeypatch, given):
    """A batch fills the cores with projects: a project file without setting 'threads' runs on
    batch.worker.BATCH_THREADS (1), one that sets it on that many; the single command's
    default stays the machine's cores."""
    from dgeo_graph import batch
    from dgeo_graph.batch.worker import BATCH_THREADS
    from dgeo_graph.estimate.bundle import integrated

    folder = tmp_path / "lab"
    shutil.copytree(DATA_DIR / "lab_bundle", folder)
    if given is not None:
        project = folder / "project.toml"
        text = project.read_text()
        project.write_text(text.replace("[bundle]\n", f"[bundle]\nthreads = {given}\n") if "[bundle]\n" in text else text + f"\n[bundle]\nthreads = {given}\n")
    seen = []
    adjust = integrated.adjust_bundle
    monkeypatch.setattr(integrated, "adjust_bundle", lambda problem, options, **kw: seen.append(options.threads) or adjust(problem, options, **kw))
    run = batch.run([folder / "project.toml"], "bundle", workers=1, out_dir=tmp_path / "OUT")
    assert [o.status for o in run] == ["ok"] and seen == [BATCH_THREADS if given is None else given]
    assert BATCH_THREADS == 1
    seen.clear()
    assert cli.main(["bundle", str(folder / "project.toml"), "-o", str(tmp_path / "B.json")]) == 0
    assert seen == [given or os.cpu_count()]


def test_a_batch_bundles_summary_values_are_its_files(tmp_path):
    """The summary's values and status of a bundle project come from the run's report, not from
    BUNDLE.json parsed again: they are the file's (parsed here) all the same."""
    from dgeo_graph import batch
    from dgeo_graph.batch.worker import quality_of, values_from_json

    run = batch.run([DATA_DIR / "lab_bundle" / "project.toml"], "bundle", workers=1, out_dir=tmp_path / "OUT")
    (outcome,) = run.outcomes
    payload = json.loads(open(outcome.result_file, encoding="utf-8").read())
    record = json.loads(open(os.path.join(outcome.folder, "BATCH.json"), encoding="utf-8").read())
    status, reasons = quality_of(payload)
    assert record["values"] == values_from_json("bundle", payload) and record["status"] == status == outcome.status
    assert outcome.error == ("; ".join(reasons) if reasons else None)
    assert outcome.misalignment_deg == tuple(payload["misalignment_deg"]) and outcome.s0 == payload["s0"]
