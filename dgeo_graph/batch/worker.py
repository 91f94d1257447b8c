"""One project's run where it is executed (this process, a pool worker or a Dask worker).

:func:`run_task` runs the command's run function (:data:`dgeo_graph.commands.COMMANDS`) and returns the bytes of the file(s) the command
writes -- calibrate and compare: made in memory by the writer's own serialiser (no file
system round trip); other commands: written into a private temporary folder and read
back -- with the summary's values: the client
writes them into OUT_DIR, so a worker needs the project's *inputs* at the same paths
(a shared file system on a cluster) but no access to OUT_DIR. Every exception a project
raises becomes a ``failed`` result with a one-line message; nothing here prints. The bytes
are the command's own writer's, so a result is the same file wherever it was computed.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import os
import signal
import sys
import tempfile
import time
from dataclasses import dataclass, field

from dgeo_graph.batch.store import RECORD_NAME
from dgeo_graph.commands import COMMANDS
from dgeo_graph.io.result_files import parse_result_json
from dgeo_graph.io.results import jsonable
from dgeo_graph.signals import STOP_SIGNALS, guard_imports

__all__ = [
    "Task",
    "TaskResult",
    "run_task",
    "run_tasks",
    "run_tasks_streamed",
    "RESULT_NAMES",
    "PRELOAD",
    "STOP_SIGNALS",
    "init_pool_worker",
    "warm",
    "dask_setup",
]

#: the file each command of a batch writes, as the single-project commands name it
RESULT_NAMES = {name: command.result for name, command in COMMANDS.items() if command.batchable}

#: commands whose file the worker makes in memory (the others write into a temporary folder)
IN_MEMORY = ("calibrate", "compare")

#: modules a worker imports once before its first project (:func:`warm`): the fork server
#: of a pool, the client before it forks a pool, a Dask worker started with this module as
#: its preload
PRELOAD = (
    "numpy",
    "scipy.special",
    "pyproj",
    "gtsam",
    "dgeo_graph.commands.calibrate",
    "dgeo_graph.commands.compare",
    "dgeo_graph.estimate.problem",
    "dgeo_graph.estimate.angle_graph",
    "dgeo_graph.estimate.compare",
    "dgeo_graph.io.results",
    "dgeo_graph.io.files",
    "dgeo_graph.io.fastcsv",
    "dgeo_graph.io.provenance",
    "dgeo_graph.estimate.bundle.linsolve",  # run_tasks' blas_threads (the bundle package: scipy.sparse, scipy.linalg)
)


#: the bundle's threads in a batch for a project file that sets none (setting 'threads'; the
#: single command's default is the machine's cores): a batch fills the cores with projects
#: (a worker per core, or one after the other), and a project's own threads only took CPU
#: from the others: a 300-photo project took 1.2-1.5 s and 1.9-2.4 CPU s on two threads,
#: 1.0-1.1 s and 1.0-1.1 CPU s on one (2 cores, serial, interleaved). One thread also makes a
#: project's numbers the same on every machine of a batch (two move the last digits of the
#: sparse path through BLAS's sums)
BATCH_THREADS = 1

#: the temporary folder of the task running in this process (removed on SIGTERM)
_CURRENT: list = []


@dataclass(frozen=True)
class Task:
    """What a worker needs to run one project (picklable, small): the project file, the
    command and, where the client has read them already, the project's settings for that
    command (the file is then not read a second time)."""

    project: str  # absolute path of the project file
    command: str
    settings: object = None  # dgeo_graph.project.settings.Settings of settings_for(project, command), or None


@dataclass(frozen=True)
class TaskResult:
    """A run's outcome as the worker saw it: status ok | suspect | failed (a run that raised,
    or a result whose quality verdict is failed; the reasons in ``error``), the files written (name ->
    bytes), the summary's values (:func:`values_from_json`), the first INS time [s] and the
    seconds the command's run took."""

    status: str
    seconds: float
    files: dict = field(default_factory=dict)
    values: dict = field(default_factory=dict)
    ins_time: float | None = None
    error: str | None = None
    outputs: dict = field(default_factory=dict)  # setting -> the file name its output took in the folder


def one_line(exc: BaseException) -> str:
    """A failure as one line: a user's error (DgeoError, a singular system) by its message,
    anything else with its type, since it is a defect rather than bad input."""
    import numpy as np

    from dgeo_graph.errors import DgeoError

    text = " ".join(str(exc).split())
    if isinstance(exc, (DgeoError, np.linalg.LinAlgError)):
        return text or type(exc).__name__
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def run_task(task: Task) -> TaskResult:
    """Run ``task`` (module docstring); never raises for a project's own failure. Its reads
    report to no progress display (a caller's reporting block would otherwise show each
    project's big files inside the batch's bar)."""
    from dgeo_graph.progress import reporting

    with reporting(None):
        return _run_task(task)


def _run_task(task: Task) -> TaskResult:
    t0 = time.perf_counter()
    try:
        if task.command in IN_MEMORY:
            return _in_memory(task, t0)
        with tempfile.TemporaryDirectory(prefix="dgeo-batch-") as folder:
            _CURRENT.append(folder)
            try:
                return _in_folder(task, folder, t0)
            finally:
                _CURRENT.remove(folder)
    except Exception as exc:  # noqa: BLE001 - every failure of a project is reported, not raised
        return TaskResult("failed", time.perf_counter() - t0, error=one_line(exc))


def run_tasks(tasks) -> list:
    """[run_task(t) for t in tasks] with one OpenBLAS thread: one round trip to a pool or
    Dask worker for several small projects (their per-task overhead, not their work,
    dominates otherwise). A worker is one of several processes on the machine's cores:
    BLAS threads of its own would only spin and take the others' cores
    (:func:`dgeo_graph.estimate.bundle.linsolve.blas_threads`; OpenBLAS splits no sum across
    threads, so the numbers are the same)."""
    from dgeo_graph.estimate.bundle.linsolve import blas_threads

    with blas_threads(1):
        return [run_task(task) for task in tasks]


def run_tasks_streamed(group, started):
    """(index, run_task(task)) for each (index, Task) of ``group``, calling ``started(index)``
    before each run (a pool worker tells its client which project it runs), with one
    OpenBLAS thread (:func:`run_tasks`)."""
    from dgeo_graph.estimate.bundle.linsolve import blas_threads

    with blas_threads(1):
        for index, task in group:
            started(index)
            yield index, run_task(task)


def _in_memory(task: Task, t0: float) -> TaskResult:
    """calibrate and compare: the command's run without an output, its file's bytes made
    here by the writer's own serialiser (tested equal to the single command's file)."""
    from dgeo_graph.commands.calibrate import calibration_payload
    from dgeo_graph.io.results import json_bytes
    from dgeo_graph.project.toml import settings_for

    settings = task.settings if task.settings is not None else settings_for(task.project, task.command)
    settings = dataclasses.replace(settings, output=None)
    run = COMMANDS[task.command].function()(settings)
    payload = calibration_payload(settings, run.problem, run.result) if task.command == "calibrate" else run.report
    return _finished(task, {RESULT_NAMES[task.command]: json_bytes(payload)}, run, t0)


def _in_folder(task: Task, folder: str, t0: float) -> TaskResult:
    """Any other command: its output written into ``folder`` and read back."""
    from dgeo_graph.project.toml import settings_for

    function = COMMANDS[task.command].function()
    settings = settings_for(task.project, task.command, output=os.path.join(folder, RESULT_NAMES[task.command]))
    moved = _side_outputs(settings, folder, task.command)
    settings = dataclasses.replace(settings, **moved)
    if task.command == "bundle" and settings.threads is None:
        settings = dataclasses.replace(settings, threads=BATCH_THREADS)
    run = function(settings)
    files = {}
    for root, dirs, names in os.walk(folder):
        dirs.sort()
        for entry in sorted(names):
            path = os.path.join(root, entry)
            with open(path, "rb") as fh:
                files[os.path.relpath(path, folder)] = fh.read()
    result = _finished(task, files, run, t0)
    return dataclasses.replace(result, outputs={key: os.path.basename(path) for key, path in moved.items()})


#: a project's further outputs (settings naming a file or a folder: the adjusted EO, the
#: intersected points, the adjusted COLMAP model): in a batch they are written into the
#: project's folder under OUT_DIR under their own names, never where the project file
#: names them (beside the project: a batch writes nowhere but OUT_DIR)
SIDE_OUTPUTS = ("eo", "points_out", "colmap_out")


def _side_outputs(settings, folder: str, command: str) -> dict:
    """{setting: its path inside ``folder``} for the project's further outputs; a name that
    is taken (the result file, the batch record, another output) gets a prefix."""
    taken = {RESULT_NAMES[command].lower(), RECORD_NAME.lower()}
    moved = {}
    for key in SIDE_OUTPUTS:
        value = getattr(settings, key, None)
        if not value:
            continue
        name = os.path.basename(os.path.normpath(str(value))) or key
        while name.lower() in taken:
            name = f"{key}_{name}"
        taken.add(name.lower())
        moved[key] = os.path.join(folder, name)
    return moved


#: commands whose run record's ``report`` is the dict their result file was written from
#: (its last change before the file): the summary's values are taken from it, not from the
#: file parsed again (BUNDLE.json of 300 photos: 20-30 ms)
REPORTED = ("bundle",)
#: the keys of a result file the summary's values and the status come from
SUMMARY_KEYS = ("quality", "misalignment_deg", "misalignment_std_deg", "s0", "n_photos", "blunders")


def _finished(task: Task, files: dict, run, t0: float) -> TaskResult:
    name = RESULT_NAMES[task.command]
    seconds = time.perf_counter() - t0
    if name not in files:
        return TaskResult("failed", seconds, error=f"the {task.command} run wrote no {name}")
    report = getattr(run, "report", None) if task.command in REPORTED else None
    if isinstance(report, dict):  # the file's values as parsing it gives them (jsonable: NaN -> None, arrays -> lists)
        payload = jsonable({key: report[key] for key in SUMMARY_KEYS if key in report})
    else:
        payload = parse_result_json(files[name], name)
    values = values_from_json(task.command, payload)
    status, reasons = quality_of(payload)
    return TaskResult(status, seconds, files, values, _first_time(run), "; ".join(reasons) if reasons else None)


def quality_of(payload: dict) -> tuple:
    """(status, reasons) of a result file's ``quality`` verdict (:mod:`dgeo_graph.estimate.quality`):
    ok, suspect or failed; ok for a file without one."""
    q = payload.get("quality")
    if not isinstance(q, dict) or q.get("status") not in ("ok", "suspect", "failed"):
        return "ok", []
    return q["status"], [str(r) for r in q.get("reasons") or ()]


def _first_time(run) -> float | None:
    """The first INS (exposure) time [s] of the run's problem, if its records have times."""
    times = getattr(getattr(getattr(run, "problem", None), "ins", None), "time", None)
    if times is None or len(times) == 0:
        return None
    value = float(min(times))
    return value if math.isfinite(value) else None


def values_from_json(command: str, payload: dict) -> dict:
    """The summary's numbers from a result file's JSON: a comparison's nonlinear estimate,
    any other file's top level (RESULT.json's keys: misalignment_deg, misalignment_std_deg,
    s0, n_photos, blunders; ``blunders`` None where the method does no data snooping)."""
    source = payload.get("nonlinear", payload) if command == "compare" else payload
    blunders = source.get("blunders")
    return {
        "misalignment_deg": source.get("misalignment_deg"),
        "misalignment_std_deg": source.get("misalignment_std_deg"),
        "s0": source.get("s0"),
        "photos": source.get("n_photos"),
        "blunders": None if blunders is None else len(blunders),
    }


def _terminate(signum, frame):
    for folder in list(_CURRENT):  # a stopped batch leaves no temporary folder behind
        import shutil

        shutil.rmtree(folder, ignore_errors=True)
    os._exit(128 + signum)


def warm() -> None:
    """Ready this process for projects: import what a run imports (:data:`PRELOAD`), look up
    the software versions its result names, and calibrate the shipped lab project once in
    memory (the first run's one-time costs: pyarrow's CSV reader, PROJ's database and CRS
    objects, modules imported on first use), so that a worker's first projects do not pay
    them: about a second of imports for numpy, scipy, pyproj and gtsam, and 0.1-0.3 s more
    in a worker's first group without the run. The run writes nothing; its failure (a
    project's failure is its result, never an exception) changes nothing."""
    for name in PRELOAD:
        importlib.import_module(name)
    from dgeo_graph.commands.demo import calibration_project
    from dgeo_graph.io.provenance import software_json

    software_json()  # the installed versions, looked up once (each RESULT.json names them)
    run_tasks([Task(calibration_project(), "calibrate")])


def dask_setup(worker) -> None:
    """Dask's preload hook: ``dask worker tcp://HOST:PORT --preload dgeo_graph.batch.worker``
    imports the engine when the worker starts instead of with its first project; pycolmap
    too, here in the worker's main thread and guarded (:mod:`dgeo_graph.signals`), so that its
    failure-signal handler does not take SIGTERM from the worker (imported by a project, in a
    worker thread, it would: the worker's stop then printed a C++ stack trace)."""
    guard_imports()
    importlib.import_module("pycolmap")
    warm()


def init_pool_worker() -> None:
    """A pool worker leaves Ctrl-C to the client (which stops the pool), cleans up on
    SIGTERM and SIGHUP (a forked worker would otherwise keep the client's handlers; kept over
    pycolmap's failure-signal handler, :mod:`dgeo_graph.signals`), and on
    Linux is sent SIGTERM when the process that started it ends (a client killed outright
    must not leave its workers waiting for work for ever)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for signum in STOP_SIGNALS[1:]:
        signal.signal(signum, _terminate)
    guard_imports()  # pycolmap, imported by a project, must not take SIGTERM from _terminate
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
