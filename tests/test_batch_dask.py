"""A batch on a Dask cluster under faults (issue 18), on a loopback cluster of ``dask
scheduler`` and ``dask worker`` processes started here as users start them: a worker lost
mid-project (its project run again once, elsewhere, the same bytes), the scheduler lost,
every worker lost, wrong addresses and protocols (one line within the connect timeout,
nothing written), workers without dgeo-graph or with another version (named, left out),
and a TLS cluster with certificates made here."""

from __future__ import annotations

import csv
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest
from helpers import make_projects

from dgeo_graph import batch
from dgeo_graph.batch.projects import folder_names
from dgeo_graph.cli.command import main

distributed = pytest.importorskip("distributed")
pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="a loopback cluster of processes (Linux)")

#: a worker preload noting each project's start and end (pid, project) in $DGEO_TEST_MARKS and
#: holding a project whose path contains $DGEO_TEST_SLOW for a few seconds (time to kill its
#: worker), then readying the worker as dgeo_graph.batch.worker's preload does
PRELOAD = """
import os, time
from dgeo_graph.batch import worker
real = getattr(worker, "unwrapped_run_task", worker.run_task)  # (a preload may be run twice in one process)
worker.unwrapped_run_task = real
def run_task(task):
    marks, slow = os.environ["DGEO_TEST_MARKS"], os.environ.get("DGEO_TEST_SLOW")
    with open(marks, "a") as fh:
        fh.write(f"start {os.getpid()} {task.project}\\n")
    if slow and slow in task.project:
        time.sleep(float(os.environ.get("DGEO_TEST_SLOW_S", "4")))
    result = real(task)
    with open(marks, "a") as fh:
        fh.write(f"done {os.getpid()} {task.project}\\n")
    return result
worker.run_task = run_task
def dask_setup(w):
    worker.warm()
"""

#: a worker that cannot import dgeo-graph / that has another version of it
NO_DGEO = "import sys\nsys.modules['dgeo_graph'] = None\n"
OTHER_VERSION = "import dgeo_graph\ndgeo_graph.__version__ = '0.0-other'\n"


class Cluster:
    """``dask scheduler`` and ``dask worker`` processes (stopped by :meth:`close`)."""

    def __init__(self, folder, env=None, tls_args=()):
        self.folder, self.procs, self.tls_args = str(folder), [], list(tls_args)
        self.env = {**os.environ, **(env or {})}

    def _start(self, argv, log: str):
        fh = open(log, "w")
        proc = subprocess.Popen([sys.executable, "-m", "dask", *argv], stdout=fh, stderr=subprocess.STDOUT, env=self.env, cwd=self.folder)
        self.procs.append(proc)
        return proc

    def _wait_for(self, log: str, text: str, proc, timeout=60) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            content = open(log).read()
            if text in content:
                return content
            assert proc.poll() is None, content[-3000:]
            time.sleep(0.05)
        raise AssertionError(f"no {text!r} in {log}")

    def scheduler(self, protocol="tcp") -> str:
        log = os.path.join(self.folder, "scheduler.log")
        self.scheduler_proc = self._start(["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--protocol", protocol, *self.tls_args], log)
        content = self._wait_for(log, "Scheduler at:", self.scheduler_proc)
        self.address = content.split("Scheduler at:")[1].split()[0]
        return self.address

    def worker(self, *extra, preload=None, name="w"):
        log = os.path.join(self.folder, f"worker-{name}-{len(self.procs)}.log")
        args = ["worker", self.address, "--nthreads", "1", "--no-dashboard", "--name", f"{name}{len(self.procs)}", *self.tls_args, *extra]
        if preload is not None:
            path = os.path.join(self.folder, f"preload_{name}.py")
            with open(path, "w") as fh:
                fh.write(preload)
            args += ["--preload", path]
        proc = self._start(args, log)
        self._wait_for(log, "Registered to:", proc)
        return proc

    def close(self, kill: bool = False):
        for proc in self.procs:
            if proc.poll() is None:
                proc.kill() if kill else proc.terminate()
        for proc in self.procs:
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@pytest.fixture
def dask_cluster(tmp_path):
    marks = str(tmp_path / "marks.txt")
    c = Cluster(tmp_path, env={"DGEO_TEST_MARKS": marks})
    c.marks = marks
    yield c
    c.close()


def _marks(path) -> list:
    return [line.split() for line in open(path).read().splitlines()] if os.path.exists(path) else []


def _results(out) -> dict:
    got = {}
    for name in sorted(os.listdir(out)):
        path = os.path.join(out, name, "RESULT.json")
        if os.path.isfile(path):
            got[name] = open(path, "rb").read()
    return got


def _rows(out) -> list:
    with open(os.path.join(out, "summary.csv"), newline="") as fh:
        return list(csv.DictReader(fh))


def _batch_cli(argv, **kwargs):
    return subprocess.Popen([sys.executable, "-m", "dgeo_graph", "batch", *map(str, argv)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kwargs)


def _wait_mark(path, kind: str, needle: str, timeout=120) -> list:
    def found():
        return [m for m in _marks(path) if m[0] == kind and needle in m[2]]

    _wait_for(found, f"{kind} of {needle}", timeout)
    return found()[0]


def _wait_for(condition, what: str, timeout=60):
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"no {what} within {timeout} s")
        time.sleep(0.02)


def test_a_lost_workers_project_is_run_again_elsewhere_once(tmp_path, dask_cluster):
    """A worker killed (SIGKILL) while it runs a project: Dask runs that project again on
    another worker, exactly once more; every result is the bytes of a serial run."""
    root = make_projects(str(tmp_path / "p"), n=4, broken=False)
    serial = str(tmp_path / "serial")
    batch.run([root], workers=1, out_dir=serial)
    dask_cluster.env["DGEO_TEST_SLOW"] = os.path.join("f0", "project.toml")
    dask_cluster.scheduler()
    dask_cluster.worker(preload=PRELOAD, name="a")
    dask_cluster.worker(preload=PRELOAD, name="b")
    out = str(tmp_path / "out")
    proc = _batch_cli([root, "-o", out, "--scheduler", dask_cluster.address])
    _, pid, _ = _wait_mark(dask_cluster.marks, "start", os.path.join("f0", "project.toml"))
    # what that worker finished before f0 has reached the client (a result lost with it would run again too)
    names = folder_names([os.path.join(root, f"f{k}", "project.toml") for k in range(4)])
    finished = {names[m[2]] for m in _marks(dask_cluster.marks) if m[0] == "done" and m[1] == pid and m[2] in names}
    _wait_for(lambda: os.path.isdir(out) and finished <= set(_results(out)), "the killed worker's finished results at the client")
    os.kill(int(pid), signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=180)
    assert proc.returncode == 0, stderr
    starts = [m for m in _marks(dask_cluster.marks) if m[0] == "start" and m[2].startswith(root)]  # (not the preload's warm-up)
    f0 = [m for m in starts if m[2].endswith(os.path.join("f0", "project.toml"))]
    assert len(f0) == 2 and f0[0][1] != f0[1][1]  # run again, once, by another process
    assert len(starts) == 5  # and every other project once
    assert _results(out) == _results(serial) and len(_results(out)) == 4


def test_a_lost_scheduler_is_one_line_and_a_rerun_skips_the_finished(tmp_path, dask_cluster):
    """Defect: the scheduler killed mid-run gave a 79-83-line traceback. Now: one line,
    exit 1, the finished projects' folders and rows written; a re-run on a new scheduler
    skips them."""
    root = make_projects(str(tmp_path / "p"), n=4, broken=False)
    dask_cluster.env["DGEO_TEST_SLOW"] = os.path.join("f3", "project.toml")
    dask_cluster.env["DGEO_TEST_SLOW_S"] = "30"
    dask_cluster.scheduler()
    dask_cluster.worker("--no-nanny", preload=PRELOAD, name="a")
    out = str(tmp_path / "out")
    proc = _batch_cli([root, "-o", out, "--scheduler", dask_cluster.address])
    _wait_mark(dask_cluster.marks, "start", os.path.join("f3", "project.toml"))
    dask_cluster.scheduler_proc.kill()
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 1, stderr
    assert len(stderr.strip().splitlines()) == 1 and "Traceback" not in stderr, stderr[-3000:]
    assert stderr.startswith(f"dgeo: error: scheduler {dask_cluster.address}: lost") and "a re-run skips them" in stderr
    finished = sorted({m[2] for m in _marks(dask_cluster.marks) if m[0] == "done" and m[2].startswith(root)})
    rows = _rows(out)
    # every project written had finished (one that finished as the scheduler died may be lost with it)
    assert 1 <= len(rows) <= 3 and {r["project"] for r in rows} <= set(finished) and all(r["status"] == "ok" for r in rows)
    dask_cluster.close(kill=True)  # (its worker, without a nanny, sleeps in the lost project)
    again = Cluster(tmp_path / "again")
    os.makedirs(again.folder)
    try:
        again.scheduler()
        again.worker("--no-nanny", preload=PRELOAD.replace('os.environ["DGEO_TEST_MARKS"]', "'/dev/null'"), name="c")
        rerun = batch.run([root], scheduler=again.address, out_dir=out)
    finally:
        again.close()
    assert sorted(o.status for o in rerun) == sorted(["ok"] * (4 - len(rows)) + ["skipped"] * len(rows))


def test_all_workers_lost_for_the_worker_timeout_is_one_line(tmp_path, dask_cluster):
    """Defect: all workers lost and none coming back: the client waited silently forever.
    Now, after --worker-timeout seconds without a worker: one line, exit 1."""
    root = make_projects(str(tmp_path / "p"), n=3, broken=False)
    dask_cluster.env["DGEO_TEST_SLOW"] = os.path.join("f1", "project.toml")
    dask_cluster.scheduler()
    dask_cluster.worker("--no-nanny", preload=PRELOAD, name="a")
    out = str(tmp_path / "out")
    proc = _batch_cli([root, "-o", out, "--scheduler", dask_cluster.address, "--worker-timeout", "3"])
    _, pid, _ = _wait_mark(dask_cluster.marks, "start", os.path.join("f1", "project.toml"))
    _wait_for(lambda: os.path.isdir(out) and _results(out), "f0's result at the client")  # (not lost with the worker: the next test)
    os.kill(int(pid), signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 1, stderr
    assert stderr.strip() == f"dgeo: error: scheduler {dask_cluster.address}: no usable worker for 3 s; the finished projects are written, a re-run skips them"
    assert [r["project"] for r in _rows(out)] == [os.path.join(root, "f0", "project.toml")]


def test_a_result_lost_with_its_worker_before_it_arrived_is_waited_for_as_in_flight(tmp_path, dask_cluster, monkeypatch, capsys):
    """Defect (CI, 1 in ~10 runs under load): a worker killed after it finished a group but
    before the client had fetched its result: ``future.result()`` waited for Dask to run it
    again, and with no worker left it waited forever, past --worker-timeout. Now the group
    counts as in flight again: no worker for the timeout is one line, exit 1. The race is
    forced: the client's first "done" is held until the worker is killed and the scheduler
    has told the client that the result is lost."""
    import dask.distributed

    root = make_projects(str(tmp_path / "p"), n=2, broken=False)
    dask_cluster.scheduler()
    dask_cluster.worker("--no-nanny", preload=PRELOAD, name="a")
    real_wait, killed = dask.distributed.wait, []

    def wait(futures, **kwargs):
        got = real_wait(futures, **kwargs)
        if got.done and not killed:
            (pid,) = {m[1] for m in _marks(dask_cluster.marks) if m[0] == "done" and m[2].startswith(root)}
            os.kill(int(pid), signal.SIGKILL)
            killed.append(pid)
            _wait_for(lambda: all(f.status != "finished" for f in got.done), "the lost result told to the client")
        return got

    monkeypatch.setattr(dask.distributed, "wait", wait)
    out = str(tmp_path / "out")

    def hung(signum, frame):
        raise AssertionError("the batch still waits for a result lost with its worker")

    previous = signal.signal(signal.SIGALRM, hung)
    signal.alarm(45)
    try:
        rc = main(["batch", root, "-o", out, "--scheduler", dask_cluster.address, "--worker-timeout", "3"])
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    assert killed and rc == 1
    err = capsys.readouterr().err
    assert err.strip() == f"dgeo: error: scheduler {dask_cluster.address}: no usable worker for 3 s; the finished projects are written, a re-run skips them"
    assert _rows(out) == []  # the finished project's result never arrived: a re-run runs it


def test_workers_without_dgeo_or_with_another_version_are_named_and_left_out(tmp_path, dask_cluster, capsys):
    """Defect: workers without dgeo-graph dropped out and the client silently ran every
    project itself. Now they are named in a warning and get no project; the usable worker
    runs them all."""
    root = make_projects(str(tmp_path / "p"), n=3, broken=False)
    dask_cluster.scheduler()
    dask_cluster.worker("--no-nanny", preload=PRELOAD, name="good")
    dask_cluster.worker("--no-nanny", preload=NO_DGEO, name="nodgeo")
    dask_cluster.worker("--no-nanny", preload=OTHER_VERSION, name="other")
    rc = main(["batch", root, "-o", str(tmp_path / "out"), "--scheduler", dask_cluster.address])
    err = capsys.readouterr().err
    assert rc == 0, err
    warning = [line for line in err.splitlines() if "Dask workers left out" in line]
    assert len(warning) == 1 and "(dgeo-graph 0.0-other)" in warning[0] and "(no dgeo-graph: " in warning[0], err
    ours = [m for m in _marks(dask_cluster.marks) if m[2].startswith(root)]
    assert len({m[1] for m in ours}) == 1 and len([m for m in ours if m[0] == "done"]) == 3  # all on the good worker, none here


# ---- the connection ------------------------------------------------------------------------


def _listener(kind: str):
    """A loopback port answering ``kind``: "silent" (accepts, says nothing) or "random" bytes."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(8)

    def serve():
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            if kind == "random":
                try:
                    conn.sendall(os.urandom(1 << 16))
                except OSError:
                    pass
            threading.Thread(target=lambda c=conn: (time.sleep(60), c.close()), daemon=True).start()

    threading.Thread(target=serve, daemon=True).start()
    return server, server.getsockname()[1]


@pytest.fixture
def http_port():
    proc = subprocess.Popen([sys.executable, "-m", "http.server", "0", "--bind", "127.0.0.1"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    line = proc.stdout.readline()
    yield int(line.split("port ")[1].split()[0])
    proc.kill()
    proc.wait()


def test_wrong_addresses_and_protocols_fail_in_one_line_and_write_nothing(tmp_path, http_port, capsys, monkeypatch):
    """Defect: an HTTP server or a silent listener hung the client (>= 300 s), random bytes
    gave numpy's ArrayMemoryError, tls:// and ucx:// 45-53-line tracebacks, and an
    unreachable scheduler left summary.csv and drift.csv with headers only. Now each is one
    line within the connect timeout, and OUT_DIR is not made."""
    from dgeo_graph.batch import cluster

    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 2.0)
    root = make_projects(str(tmp_path / "p"), n=1, broken=False)
    silent, silent_port = _listener("silent")
    noise, noise_port = _listener("random")
    certs = _certificates(tmp_path / "certs")
    tls = ["--tls-ca-file", certs["ca"], "--tls-cert", certs["client"], "--tls-key", certs["client_key"]]
    cases = {
        "http": ([f"tcp://127.0.0.1:{http_port}"], "unreachable within 2 s"),
        "silent": ([f"tcp://127.0.0.1:{silent_port}"], "unreachable within 2 s"),
        "random": ([f"tcp://127.0.0.1:{noise_port}"], "unreachable within 2 s"),
        "tls without certificates": ([f"tls://127.0.0.1:{silent_port}"], "needs --tls-ca-file, --tls-cert and --tls-key"),
        "tls to a silent listener": ([f"tls://127.0.0.1:{silent_port}", *tls], "unreachable within 2 s"),
        "ucx": (["ucx://127.0.0.1:8786"], "the ucx:// protocol is not supported here"),
        "no scheme: plain TCP, as dask takes it": ([f"127.0.0.1:{_closed_port()}"], "unreachable within 2 s"),
    }
    try:
        for case, (scheduler, needle) in cases.items():
            out = tmp_path / f"out-{case.replace(' ', '_')}"
            t0 = time.monotonic()
            rc = main(["batch", root, "-o", str(out), "--scheduler", *scheduler])
            err = capsys.readouterr().err
            assert rc == 1 and time.monotonic() - t0 < 30, (case, err)
            assert len(err.strip().splitlines()) == 1 and err.startswith("dgeo: error: ") and needle in err, (case, err)
            assert not out.exists(), case
    finally:
        silent.close()
        noise.close()


def test_a_plain_tcp_scheduler_on_the_network_gets_a_warning(tmp_path, monkeypatch):
    """Anyone who can reach a plain-TCP scheduler can run code on its workers: a
    non-loopback tcp:// address is warned about (here one that does not answer)."""
    from dgeo_graph.batch import cluster

    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 0.5)
    root = make_projects(str(tmp_path / "p"), n=1, broken=False)
    warnings = []
    with pytest.raises(Exception, match="unreachable within 0.5 s"):
        batch.run([root], scheduler="tcp://192.0.2.1:8786", out_dir=str(tmp_path / "out"), warn=warnings.append)
    assert len(warnings) == 1 and "anyone who can reach it can submit work to its workers" in warnings[0]
    warnings.clear()
    with pytest.raises(Exception, match="unreachable"):
        batch.run([root], scheduler=f"tcp://127.0.0.1:{_closed_port()}", out_dir=str(tmp_path / "out"), warn=warnings.append)
    assert warnings == []  # loopback: no warning


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ---- TLS -----------------------------------------------------------------------------------


def _certificates(folder) -> dict:
    """A CA and two certificates it signs (the cluster's, with 127.0.0.1 as its address,
    and the client's), made with the openssl command: {name: path}."""
    if shutil.which("openssl") is None:
        pytest.skip("needs the openssl command")
    folder = str(folder)
    os.makedirs(folder, exist_ok=True)
    paths = {k: os.path.join(folder, f"{k}.pem") for k in ("ca", "ca_key", "node", "node_key", "client", "client_key")}

    def openssl(*args):
        subprocess.run(["openssl", *args], check=True, capture_output=True)

    openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj", "/CN=dgeo test CA", "-keyout", paths["ca_key"], "-out", paths["ca"])
    ext = os.path.join(folder, "san.cnf")
    with open(ext, "w") as fh:
        fh.write("subjectAltName = IP:127.0.0.1, DNS:localhost\n")
    for name in ("node", "client"):
        csr = os.path.join(folder, f"{name}.csr")
        openssl("req", "-newkey", "rsa:2048", "-nodes", "-subj", f"/CN={name}", "-keyout", paths[f"{name}_key"], "-out", csr)
        openssl(
            "x509", "-req", "-in", csr, "-CA", paths["ca"], "-CAkey", paths["ca_key"], "-CAcreateserial", "-days", "2", "-extfile", ext, "-out", paths[name]
        )
    return paths


def test_a_tls_cluster(tmp_path):
    """``--scheduler tls://...`` with --tls-ca-file, --tls-cert and --tls-key (dask's
    Security) on a loopback cluster whose scheduler and worker use certificates of the same
    CA: the same bytes as a serial run; a client certificate of another CA is refused in
    one line."""
    root = make_projects(str(tmp_path / "p"), n=3, broken=False)
    serial = str(tmp_path / "serial")
    batch.run([root], workers=1, out_dir=serial)
    certs = _certificates(tmp_path / "certs")
    node = ["--tls-ca-file", certs["ca"], "--tls-cert", certs["node"], "--tls-key", certs["node_key"]]
    c = Cluster(tmp_path, tls_args=node)
    try:
        address = c.scheduler(protocol="tls")
        assert address.startswith("tls://127.0.0.1:")
        c.worker("--no-nanny", "--preload", "dgeo_graph.batch.worker", name="tls")
        out = str(tmp_path / "out")
        client = ["--tls-ca-file", certs["ca"], "--tls-cert", certs["client"], "--tls-key", certs["client_key"]]
        proc = subprocess.run(
            [sys.executable, "-m", "dgeo_graph", "batch", root, "-o", out, "--scheduler", address, *client], capture_output=True, text=True, timeout=180
        )
        assert proc.returncode == 0, proc.stderr
        assert _results(out) == _results(serial) and len(_results(out)) == 3
        other = _certificates(tmp_path / "other")
        stranger = ["--tls-ca-file", other["ca"], "--tls-cert", other["client"], "--tls-key", other["client_key"]]
        proc = subprocess.run(
            [sys.executable, "-m", "dgeo_graph", "batch", root, "-o", str(tmp_path / "out2"), "--scheduler", address, *stranger],
            capture_output=True,
            text=True,
            timeout=180,
        )
        assert proc.returncode == 1 and len(proc.stderr.strip().splitlines()) == 1 and "unreachable within" in proc.stderr, proc.stderr
    finally:
        c.close()
