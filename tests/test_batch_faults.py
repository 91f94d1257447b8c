"""A batch that survives its workers (issue 18): a worker that dies costs only its project
(run again ``retries`` times), a project over its time or memory limit fails alone, an input
that would block (a FIFO) is refused, runs into one OUT folder take turns, an interrupt
never leaves a project folder without its summary row, project folders that are links are
found, a project's EO named like the result file is kept."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from helpers import interrupted_batch, make_projects

from dgeo_graph import batch
from dgeo_graph.batch import backends, store, worker
from dgeo_graph.commands import calibrate

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="forked workers inherit the test's patches (Linux)")


@pytest.fixture
def fork(monkeypatch):
    """Pool workers forked from this process (they inherit the test's monkeypatches)."""
    monkeypatch.setattr(backends, "START_METHOD", "fork")


def read_rows(out):
    with open(os.path.join(out, "summary.csv"), newline="") as fh:
        return list(csv.DictReader(fh))


def _by_project(run) -> dict:
    return {os.path.abspath(o.project): o for o in run}


def _kill_when_running(monkeypatch, victim: str, times: int | None, marks: str, signum=signal.SIGKILL):
    """Each run of project ``victim`` kills its worker with ``signum`` (the first ``times``
    runs; None: every run); every run of it is noted in the file ``marks``."""
    real = worker.run_task

    def run_task(task):
        if task.project == victim:
            with open(marks, "a") as fh:
                fh.write(f"{os.getpid()}\n")
            with open(marks) as fh:
                runs = len(fh.read().split())
            if times is None or runs <= times:
                os.kill(os.getpid(), signum)
                time.sleep(60)
        return real(task)

    monkeypatch.setattr(worker, "run_task", run_task)


def test_a_worker_killed_costs_only_its_project(tmp_path, monkeypatch, fork):
    """Defect: one pool worker killed (SIGKILL, the OOM killer) failed every unfinished
    project ("BrokenProcessPool": 110 of 150). Now the killed worker's project is run again
    once on a new worker and then fails with "worker died (signal 9: out of memory?)"; the
    other eleven are ok, with the bytes of a serial run."""
    root = make_projects(str(tmp_path / "p"), n=12, broken=False)
    victim = os.path.join(root, "f3", "project.toml")
    serial = batch.run([root], workers=1, out_dir=str(tmp_path / "serial"))
    marks = str(tmp_path / "marks")
    _kill_when_running(monkeypatch, victim, None, marks)
    run = batch.run([root], workers=2, out_dir=str(tmp_path / "out"))
    outcomes = _by_project(run)
    assert outcomes[victim].status == "failed" and outcomes[victim].error == "worker died (signal 9: out of memory?); run 2 times"
    assert len(open(marks).read().split()) == 2  # run, then retried once
    others = [o for p, o in outcomes.items() if p != victim]
    assert len(others) == 11 and all(o.status == "ok" for o in others)
    for o in others:
        name = o.name
        with open(os.path.join(str(tmp_path / "serial"), name, "RESULT.json"), "rb") as a, open(os.path.join(o.folder, "RESULT.json"), "rb") as b:
            assert a.read() == b.read(), name
    assert len(read_rows(str(tmp_path / "out"))) == 12 and len(serial) == 12


def test_a_worker_killed_once_is_run_again_and_the_retries_are_counted(tmp_path, monkeypatch, fork):
    """The project whose worker was killed once is ok on its second run (the default one
    retry); ``retries=0`` fails it at once; ``retries=2`` runs it three times."""
    root = make_projects(str(tmp_path / "p"), n=3, broken=False)
    victim = os.path.join(root, "f1", "project.toml")
    marks = str(tmp_path / "once")
    _kill_when_running(monkeypatch, victim, 1, marks)
    run = batch.run([root], workers=2, out_dir=str(tmp_path / "once_out"))
    assert [o.status for o in run] == ["ok"] * 3 and len(open(marks).read().split()) == 2
    marks = str(tmp_path / "never")
    _kill_when_running(monkeypatch, victim, None, marks, signal.SIGUSR2)
    run = batch.run([root], workers=2, out_dir=str(tmp_path / "no_retry"), retries=0, force=True)
    assert _by_project(run)[victim].error == "worker died (signal 12: SIGUSR2)" and len(open(marks).read().split()) == 1
    marks = str(tmp_path / "twice")
    _kill_when_running(monkeypatch, victim, None, marks)
    run = batch.run([root], workers=2, out_dir=str(tmp_path / "two_retries"), retries=2, force=True)
    assert _by_project(run)[victim].error == "worker died (signal 9: out of memory?); run 3 times" and len(open(marks).read().split()) == 3


def test_the_cli_says_which_project_a_dead_worker_cost(tmp_path):
    """``dgeo batch --retries 0``: a worker killed from outside (SIGKILL, as the OOM killer
    does) while it runs a project: that project's line says so, the others are ok, exit 1."""
    root = make_projects(str(tmp_path / "p"), n=6, broken=False, method="nonlinear")
    out, log = str(tmp_path / "out"), str(tmp_path / "log.jsonl")
    proc = subprocess.Popen(
        [sys.executable, "-m", "dgeo_graph", "batch", root, "-o", out, "--workers", "2", "--retries", "0", "--log-json", log],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    victim = None
    deadline = time.monotonic() + 60
    while victim is None and time.monotonic() < deadline and proc.poll() is None:
        children = _children(proc.pid)
        busy = [c for c in children if _cpu_ticks(c) > 0]
        if len(children) == 2 and busy:
            victim = busy[0]
        time.sleep(0.005)
    assert victim is not None, "no busy worker seen"
    os.kill(victim, signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=120)
    lines = [line for line in stdout.splitlines() if line.startswith(("ok", "failed"))]
    failed = [line for line in lines if line.startswith("failed")]
    assert proc.returncode in (0, 1), stderr
    if proc.returncode == 1:  # it was running a project (not between two)
        assert len(failed) == 1 and failed[0].endswith(": worker died (signal 9: out of memory?)"), stdout
    assert len(lines) == 6 and len(failed) <= 1 and "Traceback" not in stderr


def _children(pid: int) -> list:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as fh:
            return [int(p) for p in fh.read().split()]
    except OSError:
        return []


def _cpu_ticks(pid: int) -> int:
    """User CPU ticks of ``pid`` since its start (a forked worker starts at 0)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return int(fh.read().rsplit(")", 1)[1].split()[11])
    except (OSError, IndexError, ValueError):
        return 0


def test_a_project_over_its_time_fails_alone(tmp_path, monkeypatch, fork):
    """``timeout``: a project that hangs is stopped with its worker and failed with "timed out
    after 2 s"; the others run on."""
    root = make_projects(str(tmp_path / "p"), n=4, broken=False)
    victim = os.path.join(root, "f2", "project.toml")
    real = calibrate.run

    def hang(settings, *args, **kwargs):
        if settings.project == victim:
            time.sleep(600)
        return real(settings, *args, **kwargs)

    monkeypatch.setattr(calibrate, "run", hang)
    run = batch.run([root], workers=2, out_dir=str(tmp_path / "out"), timeout=2)
    outcomes = _by_project(run)
    assert outcomes[victim].status == "failed" and outcomes[victim].error == "timed out after 2 s"
    assert sorted(o.status for o in run) == ["failed", "ok", "ok", "ok"]


def test_a_project_over_its_memory_fails_alone(tmp_path, monkeypatch, fork):
    """``memory_limit`` (MB, set in the worker): a project that allocates far more fails with
    a line saying so; the others are ok (also with one worker: the limit is never this
    process's)."""
    root = make_projects(str(tmp_path / "p"), n=3, broken=False)
    victim = os.path.join(root, "f0", "project.toml")
    real = calibrate.run

    def greedy(settings, *args, **kwargs):
        if settings.project == victim:
            np.ones(2_000_000_000 // 8)  # 2 GB
        return real(settings, *args, **kwargs)

    monkeypatch.setattr(calibrate, "run", greedy)
    for workers in (2, 1):
        run = batch.run([root], workers=workers, out_dir=str(tmp_path / f"out{workers}"), memory_limit=300)
        error = _by_project(run)[victim].error
        assert error.startswith("exceeded the memory limit of 300 MB (MemoryError: Unable to allocate 1.86 GiB"), error
        assert sorted(o.status for o in run) == ["failed", "ok", "ok"]


def test_limits_are_checked_in_one_line(tmp_path, capsys):
    root = make_projects(str(tmp_path / "p"), n=1, broken=False)
    from dgeo_graph.cli.command import main

    for argv, message in [
        (["--timeout", "0"], "dgeo: error: --timeout: expected a number > 0, got 0.0"),
        (["--retries", "-1"], "dgeo: error: --retries: expected a whole number >= 0, got -1"),
        (["--memory-limit", "nan"], "dgeo: error: --memory-limit: expected a number > 0, got nan"),
        (["--worker-timeout", "5"], "dgeo: error: --worker-timeout: applies to a Dask scheduler's workers"),
        (
            ["--scheduler", "tcp://127.0.0.1:9", "--timeout", "5"],
            "dgeo: error: --timeout: applies to this machine's worker processes; a Dask worker has its own limits, set when it is started",
        ),
        (
            ["--scheduler", "tcp://127.0.0.1:9", "--retries", "2"],
            "dgeo: error: --retries: on Dask the scheduler runs a lost worker's projects again itself (its distributed.scheduler.allowed-failures setting)",
        ),
        (
            ["--tls-cert", "c.pem"],
            "dgeo: error: --scheduler tls://HOST:PORT needs --tls-ca-file, --tls-cert and --tls-key (the cluster's CA, this client's certificate and key)",
        ),
    ]:
        assert main(["batch", root, "-o", str(tmp_path / "out"), *argv]) == 1
        assert capsys.readouterr().err.strip() == message


def test_a_fifo_input_does_not_hang_the_batch(tmp_path):
    """Defect: a project whose JSON input (here compare's truth file) was a FIFO hung the
    whole batch (its worker's read waited for a writer for ever). Now the project fails
    with one line before any worker opens it; the others are ok."""
    root = make_projects(str(tmp_path / "p"), n=2, broken=False)
    truth = os.path.join(root, "f1", "truth.json")
    os.unlink(truth)
    os.mkfifo(truth)
    out = str(tmp_path / "out")
    argv = [sys.executable, "-m", "dgeo_graph", "batch", root, "--command", "compare", "-o", out, "--workers", "2"]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stderr
    failed = [line for line in proc.stdout.splitlines() if line.startswith("failed")]
    project = os.path.join(root, "f1", "project.toml")
    reason = "the input of setting 'truth' is not a regular file (a FIFO, device or socket); a batch reads its inputs from files"
    assert failed == [f"failed   {project}: {truth}: {reason}"]
    assert [line.split()[0] for line in proc.stdout.splitlines()[:2]].count("ok") == 1


def test_an_interrupt_never_leaves_a_folder_without_its_row(tmp_path, monkeypatch):
    """Defect (the flaky test_ctrl_c_on_the_command_line_with_a_pool): a Ctrl-C just after a
    project's folder was renamed into place, before its outcome was recorded, left the
    folder without its summary row. Here the signal comes exactly then, every time."""
    root = make_projects(str(tmp_path / "p"), n=3, broken=False)
    real, written = store.write_project_folder, []

    def write_then_interrupt(*args, **kwargs):
        folder = real(*args, **kwargs)
        written.append(folder)
        if len(written) == 2:
            signal.raise_signal(signal.SIGINT)
        return folder

    monkeypatch.setattr(store, "write_project_folder", write_then_interrupt)
    out = str(tmp_path / "out")
    with pytest.raises(KeyboardInterrupt):
        batch.run([root], workers=1, out_dir=out)
    folders = sorted(e for e in os.listdir(out) if os.path.isdir(os.path.join(out, e)))
    assert len(folders) == 2 and len(read_rows(out)) == 2


def _ctrl_c_with_a_pool(tmp_path, root, run: int):
    out, log = str(tmp_path / f"out{run}"), str(tmp_path / f"log{run}.jsonl")
    proc = interrupted_batch(root, out, log)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    rows = read_rows(out)
    folders = sorted(e for e in os.listdir(out) if os.path.isdir(os.path.join(out, e)))
    assert 1 <= len(rows) < 40 and len(folders) == len(rows), (run, len(rows), folders)
    assert not [e for e in os.listdir(out) if e.startswith(".")]


@pytest.mark.long
def test_ctrl_c_with_a_pool_fifty_times(tmp_path):
    """tests/test_batch.py::test_ctrl_c_on_the_command_line_with_a_pool, 50 times (it failed
    one run of two on a fresh clone: a folder without its row)."""
    root = make_projects(str(tmp_path / "p"), n=40, broken=False, method="nonlinear")
    for run in range(50):
        _ctrl_c_with_a_pool(tmp_path, root, run)


def test_runs_into_one_folder_take_turns_and_write_each_project_once(tmp_path, monkeypatch):
    """Defect: three library batch.run calls into one OUT folder aborted with
    FileNotFoundError (each run's start removed the others' staging folders) and wrote every
    project three times. Now they take turns: the first runs the projects, the others find
    them done (skipped)."""
    root = make_projects(str(tmp_path / "p"), n=6, broken=False)
    out = str(tmp_path / "out")
    real, writes, lock = store.write_project_folder, [], threading.Lock()

    def counted(out_dir, name, *args, **kwargs):
        with lock:
            writes.append(name)
        return real(out_dir, name, *args, **kwargs)

    monkeypatch.setattr(store, "write_project_folder", counted)
    runs, errors = [], []

    def one():
        try:
            runs.append(batch.run([root], workers=1, out_dir=out))
        except Exception as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=one) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
    assert not errors, errors
    assert sorted(writes) == sorted(set(writes)) and len(writes) == 6
    assert sorted(sorted(o.status for o in r) for r in runs) == [["ok"] * 6, ["skipped"] * 6, ["skipped"] * 6]
    assert not [e for e in os.listdir(out) if e.startswith(".")]


def test_project_folders_that_are_links_are_found(tmp_path):
    """Defect: project folders that are symbolic links were skipped silently. A link back up
    the tree is searched once (no loop)."""
    root = make_projects(str(tmp_path / "p"), n=2, broken=False)
    flights = tmp_path / "flights"
    flights.mkdir()
    os.symlink(os.path.join(root, "f0"), flights / "a")
    os.symlink(os.path.join(root, "f1"), flights / "b")
    os.symlink(flights, flights / "b_again")  # a loop
    run = batch.run([str(flights)], workers=1, out_dir=str(tmp_path / "out"))
    assert sorted(o.status for o in run) == ["ok", "ok"] and len(run) == 2


def test_an_eo_named_like_the_result_file_is_kept_and_named(tmp_path):
    """A bundle project with ``eo = "BUNDLE.json"``: in its batch folder the result is
    BUNDLE.json, so the EO is written as eo_BUNDLE.json, the same bytes as the single
    command's EO, and BATCH.json says where (``outputs``); a warning names the change."""
    from dgeo_graph.cli.command import main
    from dgeo_graph.datasets.bundle_sim import write_bundle_project
    from dgeo_graph.datasets.lab_images import simulate_lab_images

    project = tmp_path / "block"
    project.mkdir()
    write_bundle_project(simulate_lab_images(np.random.default_rng(8)), project)
    text = (project / "project.toml").read_text()
    (project / "project.toml").write_text(text.replace('eo = "EO.csv"', 'eo = "BUNDLE.json"'))
    warnings = []
    run = batch.run([str(project / "project.toml")], "bundle", workers=1, out_dir=str(tmp_path / "out"), warn=warnings.append)
    o = run.outcomes[0]
    assert o.status == "ok", o.error
    assert sorted(os.listdir(o.folder)) == ["BATCH.json", "BUNDLE.json", "eo_BUNDLE.json"]
    record = json.loads(open(os.path.join(o.folder, "BATCH.json")).read())
    assert record["outputs"] == {"eo": "eo_BUNDLE.json"}
    assert warnings == [
        f"{o.project}: setting 'eo' = BUNDLE.json is taken in its batch folder (the result, the record or another output); written as eo_BUNDLE.json"
    ]
    single = tmp_path / "single"
    single.mkdir()
    assert main(["bundle", str(project / "project.toml"), "-o", str(single / "B.json"), "--eo", str(single / "EO.csv")]) == 0
    assert (single / "EO.csv").read_bytes() == open(os.path.join(o.folder, "eo_BUNDLE.json"), "rb").read()


def test_a_pool_worker_whose_client_stopped_listening_ends_without_a_traceback(tmp_path, capfd):
    """Ctrl-C'd, the client closes its pipes while a worker finishes a project: the worker's
    send of the result found a broken pipe and multiprocessing printed its traceback
    (BrokenPipeError in _worker_main; seen under load in the Ctrl-C test). Now it just ends."""
    import multiprocessing

    from dgeo_graph.batch import pool

    root = make_projects(str(tmp_path / "p"), n=1, broken=False)
    project = next(os.path.join(d, f) for d, _, fs in os.walk(root) for f in fs if f.endswith(".toml"))
    context = multiprocessing.get_context("fork")
    client, child = context.Pipe(duplex=True)
    process = context.Process(target=pool._worker_main, args=(child, client, None), daemon=True)
    process.start()
    child.close()
    assert client.recv()[0] == "ready"
    client.send([(0, worker.Task(os.path.abspath(project), "calibrate"))])
    client.close()  # nobody listens for "started" and "done" any more
    process.join(60)
    assert process.exitcode == 0
    assert "Traceback" not in capfd.readouterr().err
