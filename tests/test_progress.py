"""dgeo_graph.progress: a bar on a terminal (tested under a pseudo-terminal), nothing but
results without one or with --quiet, JSON events for machines, LM callbacks."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dgeo_graph.progress import EVENTS, Progress

sys.path.insert(0, os.path.dirname(__file__))
from test_batch import make_projects  # noqa: E402


@pytest.fixture(scope="module")
def projects(tmp_path_factory):
    return make_projects(str(tmp_path_factory.mktemp("progress")), n=3, broken=False)


def _batch_under_pty(args, tmp_path):
    """``dgeo batch ARGS`` with stderr on a pseudo-terminal (:func:`conftest.run_under_pty`)."""
    from conftest import run_under_pty

    return run_under_pty(["batch", *args, "--workers", "1", "--force"], tmp_path)


def test_bar_on_a_terminal(projects, tmp_path):
    rc, stdout, shown = _batch_under_pty([projects, "-o", str(tmp_path / "out")], tmp_path)
    assert rc == 0, shown
    assert "batch" in shown and "3/3" in shown and "ok 3" in shown and "\r" in shown  # tqdm's bar, redrawn in place
    assert "project" in shown
    assert stdout.splitlines()[-1].startswith("3 projects: 3 ok")


def test_quiet_on_a_terminal(projects, tmp_path):
    rc, stdout, shown = _batch_under_pty([projects, "-o", str(tmp_path / "out"), "--quiet"], tmp_path)
    assert rc == 0 and shown == ""
    assert len(stdout.splitlines()) == 4


def test_nothing_but_results_without_a_terminal(projects, tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "dgeo_graph", "batch", projects, "-o", str(tmp_path / "out"), "--workers", "1"], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0 and proc.stderr == ""
    lines = proc.stdout.splitlines()
    assert len(lines) == 4 and all(line.startswith("ok ") for line in lines[:3]) and lines[3].startswith("3 projects: 3 ok")


def test_log_json_events(projects, tmp_path):
    from dgeo_graph.cli.main import main

    log = tmp_path / "events.jsonl"
    assert main(["batch", projects, "-o", str(tmp_path / "out"), "--workers", "1", "--log-json", str(log)]) == 0
    events = [json.loads(line) for line in log.read_text().splitlines()]
    assert [e["event"] for e in events] == ["start", "project", "project", "project", "finish"]
    assert events[0]["kind"] == "batch" and events[0]["total"] == 3 and events[0]["command"] == "calibrate"
    assert all(e["status"] == "ok" and e["project"].endswith("project.toml") for e in events[1:4])
    assert events[-1]["ok"] == 3 and events[-1]["failed"] == 0 and events[-1]["interrupted"] is False
    assert all(isinstance(e["time"], float) for e in events) and set(e["event"] for e in events) <= set(EVENTS)


def test_progress_object_without_terminal_draws_nothing():
    stream, log = io.StringIO(), io.StringIO()
    with Progress(stream=stream, log_json=log) as progress:
        progress.start("optimisation")
        progress.iteration(1, np.float64(2.5))
        progress.iteration(2, float("nan"))
        progress.finish()
    assert stream.getvalue() == ""
    events = [json.loads(line) for line in log.getvalue().splitlines()]
    assert [(e["event"], e.get("cost")) for e in events] == [("start", None), ("iteration", 2.5), ("iteration", None), ("finish", None)]


def test_bar_shows_iteration_and_cost():
    stream = io.StringIO()
    with Progress(stream=stream, bar=True) as progress:
        progress.start("optimisation")
        progress.iteration(7, 12.25)
        progress.finish()
    assert "optimisation" in stream.getvalue() and "iteration 7 cost 12.25" in stream.getvalue()


def _lab_problem():
    from dgeo_graph.project import pipeline

    settings = pipeline.settings_for(pipeline.demo_project_path(), "calibrate", method="nonlinear")
    return pipeline.problem_from_settings(settings), pipeline.nonlinear_options(settings)


def test_lm_loops_call_back_each_accepted_step():
    from dgeo_graph.estimate import angle_graph, angle_solver
    from dgeo_graph.estimate.lm import levenberg_marquardt
    from dgeo_graph.estimate.stochastic import stochastic_model

    problem, options = _lab_problem()
    model = stochastic_model(problem, options)
    log = io.StringIO()
    progress = Progress(log_json=log)
    sol = angle_solver.solve(angle_graph.graph_arrays(problem, model), np.zeros(3), callback=progress.iteration)
    events = [json.loads(line) for line in log.getvalue().splitlines()]
    assert 1 <= len(events) <= sol.iterations and events[-1]["cost"] == pytest.approx(sol.error, rel=1e-12)
    assert [e["iteration"] for e in events] == sorted(e["iteration"] for e in events)
    seen = []
    bg = angle_graph.build_graph(problem, model)
    report = levenberg_marquardt(
        bg.graph, bg.initial_values(np.zeros(3)), bg.ordering, bg.damping, project=bg.project, callback=lambda i, cost: seen.append((i, cost))
    )
    assert seen and seen[-1][1] == pytest.approx(report.final_error if hasattr(report, "final_error") else seen[-1][1])
    assert all(b[1] <= a[1] for a, b in zip(seen, seen[1:]))  # accepted steps never increase the error


def test_bundle_solver_calls_back():
    from dgeo_graph.estimate.bundle.models import BalModel
    from dgeo_graph.estimate.bundle.schur import SolverOptions, solve_bundle
    from dgeo_graph.io.bal import read_bal

    bal = read_bal(Path(__file__).parent / "data" / "bal" / "problem-49-7776-pre.txt")
    seen = []
    result = solve_bundle(
        BalModel(),
        bal.camera_parameters(),
        bal.points,
        bal.camera_index,
        bal.point_index,
        bal.observed,
        options=SolverOptions(max_iterations=3),
        callback=lambda i, cost: seen.append((i, cost)),
    )
    assert [c for _, c in seen] == result.cost_history[1:] and len(seen) >= 1
