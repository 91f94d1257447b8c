"""Progress of a calibration's iterations: a bar on a terminal (stderr), nothing without one,
one JSON event per accepted LM step with --log-json."""

import json

from dgeo_graph.cli import main as dgeo
from dgeo_graph.datasets import DATA_DIR

LAB = DATA_DIR / "lab_demo" / "project.toml"


def test_calibrate_shows_its_iterations_on_a_terminal(tmp_path, under_pty):
    rc, out, shown = under_pty(["calibrate", str(LAB), "--method", "nonlinear", "-o", str(tmp_path / "R.json")], tmp_path)
    assert rc == 0 and "misalignment [deg]" in out
    assert "calibrate" in shown and "iteration" in shown and "cost" in shown


def test_quiet_and_no_terminal_show_nothing(tmp_path, capsys, under_pty):
    rc, out, shown = under_pty(["calibrate", str(LAB), "--method", "nonlinear", "--quiet", "-o", str(tmp_path / "R.json")], tmp_path)
    assert rc == 0 and "iteration" not in shown
    assert dgeo(["calibrate", str(LAB), "--method", "nonlinear", "-o", str(tmp_path / "R2.json")]) == 0
    assert capsys.readouterr().err == ""


def test_log_json_has_one_event_per_accepted_step(tmp_path):
    log = tmp_path / "events.jsonl"
    assert dgeo(["compare", str(LAB), "--log-json", str(log)]) == 0
    events = [json.loads(line) for line in log.read_text().splitlines()]
    kinds = [e["event"] for e in events]
    assert kinds[0] == "start" and kinds[-1] == "finish" and kinds.count("iteration") >= 1
    costs = [e["cost"] for e in events if e["event"] == "iteration"]
    assert all(b <= a * (1 + 1e-12) for a, b in zip(costs, costs[1:]))  # accepted steps never raise the cost
