"""Progress of a calibration's iterations: a bar on a terminal (stderr), nothing without one,
one JSON event per accepted LM step with --log-json."""

import json
import os
import pty
import select
import subprocess
import sys

from dgeo_graph.cli import main as dgeo
from dgeo_graph.datasets import DATA_DIR

LAB = DATA_DIR / "lab_demo" / "project.toml"


def _under_pty(argv, cwd):
    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "dgeo_graph", *argv], stdout=subprocess.PIPE, stderr=slave, stdin=subprocess.DEVNULL, cwd=cwd)
    os.close(slave)
    shown = b""
    while True:
        ready, _, _ = select.select([master], [], [], 60)
        if not ready:
            break
        try:
            chunk = os.read(master, 4096)
        except OSError:
            break
        if not chunk:
            break
        shown += chunk
    os.close(master)
    out = proc.stdout.read().decode()
    proc.wait(timeout=60)
    return proc.returncode, out, shown.decode(errors="replace")


def test_calibrate_shows_its_iterations_on_a_terminal(tmp_path):
    rc, out, shown = _under_pty(["calibrate", str(LAB), "--method", "nonlinear", "-o", str(tmp_path / "R.json")], tmp_path)
    assert rc == 0 and "misalignment [deg]" in out
    assert "calibrate" in shown and "iteration" in shown and "cost" in shown


def test_quiet_and_no_terminal_show_nothing(tmp_path, capsys):
    rc, out, shown = _under_pty(["calibrate", str(LAB), "--method", "nonlinear", "--quiet", "-o", str(tmp_path / "R.json")], tmp_path)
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
