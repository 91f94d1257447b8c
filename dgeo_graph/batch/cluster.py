"""A batch on a Dask cluster (``scheduler="tcp://HOST:PORT"`` or ``"tls://HOST:PORT"``).

- The connection is checked before OUT_DIR is touched: a scheme other than tcp:// and
  tls://, a TLS address without the CA file, certificate and key (:func:`security_of`:
  dask's ``Security``), or a host that does not answer as a Dask scheduler within
  :data:`CONNECT_TIMEOUT_S` (nothing listening, an HTTP server, a silent listener, a
  sender of random bytes) is one line. A plain-TCP scheduler on a non-loopback address
  gets a warning: anyone who can reach it can run code on its workers.
- Workers that cannot import dgeo-graph, or have another version of it, are named in a
  warning and get no projects (their results would not be this version's).
- Dask runs a group again elsewhere when its worker dies (up to the scheduler's
  ``distributed.scheduler.allowed-failures``, then its projects fail with "worker died"),
  also a group that had finished when its worker died but whose result had not reached
  the client yet;
  a scheduler lost, or no usable worker for ``worker_timeout`` seconds, ends the batch in
  one line: the finished projects are written, and a re-run skips them.
"""

from __future__ import annotations

import ipaddress
import itertools
import os
import secrets
import threading
import time

from dgeo_graph import __version__
from dgeo_graph.batch.worker import TaskResult, one_line, run_tasks
from dgeo_graph.errors import InputError

__all__ = ["CONNECT_TIMEOUT_S", "WORKER_TIMEOUT_S", "connect", "security_of", "dask", "usable_workers"]

#: how long to wait for a Dask scheduler's answer before saying it is unreachable [s]
CONNECT_TIMEOUT_S = 5.0
#: how long a batch waits while no usable worker is connected before it gives up [s]
WORKER_TIMEOUT_S = 60.0
#: how often the client looks at the cluster while it waits for results [s]
POLL_S = 0.5
#: the longest the client waits for the scheduler's answer to one question [s] (then: lost)
CALL_TIMEOUT_S = 30.0
#: the expression a worker evaluates to say which dgeo-graph it has (no import of ours needed to send it)
_VERSION_OF_WORKER = "__import__('dgeo_graph').__version__"


def _fail(address: str, what: str) -> InputError:
    return InputError(f"scheduler {address}: {what}", key="scheduler")


def security_of(tls) -> object | None:
    """dask's ``Security`` for ``tls`` = {"ca_file", "cert", "key"} (each an existing file;
    None: no TLS)."""
    if not tls:
        return None
    from distributed.security import Security

    names = {"ca_file": "tls_ca_file", "cert": "tls_cert", "key": "tls_key"}
    missing = [names[k] for k in names if not tls.get(k)]
    if missing:
        raise InputError(f"{', '.join(missing)}: a TLS connection needs the CA file, the certificate and its key", key=missing[0])
    for k, key in names.items():
        if not os.path.isfile(tls[k]):
            raise InputError(f"{key}: {tls[k]}: no such file", file=tls[k], key=key)
    return Security(tls_ca_file=tls["ca_file"], tls_client_cert=tls["cert"], tls_client_key=tls["key"], require_encryption=True)


def _loopback(host: str) -> bool:
    if host in ("localhost", ""):
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        import socket

        try:
            return all(ipaddress.ip_address(info[4][0]).is_loopback for info in socket.getaddrinfo(host, None))
        except (OSError, ValueError):
            return False


def _check_address(address: str, security, warn) -> None:
    scheme, sep, rest = address.partition("://")
    if not sep:  # HOST:PORT, as dask takes it: plain TCP
        scheme, rest = "tcp", address
    if scheme not in ("tcp", "tls"):
        raise _fail(address, f"the {scheme}:// protocol is not supported here; expected tcp://HOST:PORT or tls://HOST:PORT")
    if scheme == "tls" and security is None:
        raise _fail(address, "a TLS scheduler needs the CA file, the certificate and its key (tls_ca_file, tls_cert, tls_key)")
    if scheme == "tcp" and security is not None:
        raise _fail(address, "the TLS files were given for a plain-TCP address; use tls://HOST:PORT")
    host = rest.rsplit(":", 1)[0] if ":" in rest else rest
    if scheme == "tcp" and not _loopback(host):
        warn(
            f"scheduler {address}: plain TCP on a network address: anyone who can reach it can submit work to its workers"
            " (use tls:// with certificates, or a loopback address and an SSH tunnel)"
        )


def _probe(address: str, timeout: float, security) -> None:
    """Connect and ask for the scheduler's identity, within ``timeout`` in all (raises)."""
    import asyncio

    from distributed.comm import connect as comm_connect

    args = security.get_connection_args("client") if security is not None else {}

    async def identity():
        comm = await asyncio.wait_for(comm_connect(address, timeout=timeout, **args), timeout)
        try:
            await asyncio.wait_for(comm.write({"op": "identity", "reply": True}), timeout)
            return await asyncio.wait_for(comm.read(), timeout)
        finally:
            comm.abort()

    outcome = {}

    def run():
        try:
            outcome["reply"] = asyncio.run(identity())
        except BaseException as exc:  # noqa: BLE001 - told in one line by the caller
            outcome["error"] = exc

    thread = threading.Thread(target=run, name="dgeo-dask-probe", daemon=True)
    thread.start()
    thread.join(3 * timeout)
    if "error" in outcome:
        raise outcome["error"]
    reply = outcome.get("reply")
    if not isinstance(reply, dict) or reply.get("type") != "Scheduler":
        raise TimeoutError(
            f"no answer as a Dask scheduler within {timeout:g} s" if thread.is_alive() or not reply else "it answered, but not as a Dask scheduler"
        )


def connect(address: str, timeout: float | None = None, tls=None, warn=None):
    """A ``dask.distributed.Client`` of the scheduler at ``address`` (module docstring);
    one-line InputError when dask is missing, the address is wrong or does not answer."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise InputError("scheduler: dask.distributed is not installed (pip install 'dgeo-graph[dask]')", key="scheduler") from None
    timeout = CONNECT_TIMEOUT_S if timeout is None else timeout
    security = security_of(tls)
    _check_address(address, security, warn or (lambda message: None))
    try:
        _probe(address, timeout, security)
        return Client(address, timeout=timeout, security=security)
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - refused, timed out, garbage, a TLS handshake that failed
        reason = " ".join(str(exc).split()) or type(exc).__name__
        if len(reason) > 160:
            reason = reason[:157] + "..."
        raise _fail(address, f"unreachable within {timeout:g} s ({reason})") from None


def usable_workers(client, warn, known: dict) -> dict:
    """{address: threads} of the connected workers that run this dgeo-graph version; the
    others named in a warning once (``known``: address -> usable, updated)."""
    threads = client.nthreads(callback_timeout=CALL_TIMEOUT_S)
    new = [w for w in threads if w not in known]
    if new:
        versions = client.run(eval, _VERSION_OF_WORKER, workers=new, on_error="return", callback_timeout=CALL_TIMEOUT_S)
        bad = []
        for w in new:
            v = versions.get(w)
            known[w] = v == __version__
            if not known[w]:
                bad.append(f"{w} ({'dgeo-graph ' + v if isinstance(v, str) else 'no dgeo-graph: ' + one_line(v) if v is not None else 'no answer'})")
        if bad:
            warn(f"Dask workers left out (this client runs dgeo-graph {__version__}): {', '.join(bad)}")
    return {w: n for w, n in threads.items() if known.get(w)}


def _fetched(future):
    """``future.result()``, or None when the result was lost before it arrived: its worker
    died after the group finished, so Dask runs the group again (and ``result()`` alone
    would wait for that, without a worker forever). The fetch runs in a thread the client
    leaves once the future is no longer "finished"; a slow transfer of a big result is not
    cut short, which a timeout on ``result()`` would do (it cancels the gather)."""
    box = {}

    def fetch():
        try:
            box["value"] = future.result()
        except BaseException as exc:  # noqa: BLE001 - raised in the caller's thread
            box["error"] = exc

    thread = threading.Thread(target=fetch, name="dgeo-dask-fetch", daemon=True)
    thread.start()
    while True:
        thread.join(POLL_S)
        if not thread.is_alive():
            break
        if future.status in ("pending", "lost"):
            return None
    if "error" in box:
        raise box["error"]
    return box["value"]


def _results_of(future, n: int, address: str) -> list | None:
    """A group's TaskResults, or None when its result was lost with its worker before it
    arrived (:func:`_fetched`: the group stays in flight); a lost scheduler ends the batch,
    a worker that died (Dask gave up on the group) or an error past run_task fails the
    group's projects."""
    if future.status == "cancelled":
        raise _fail(address, "lost (the connection to the scheduler was closed); the finished projects are written, a re-run skips them")
    try:
        return _fetched(future)
    except Exception as exc:  # noqa: BLE001 - KilledWorker, a worker without our code
        if type(exc).__name__ == "KilledWorker":
            return [TaskResult("failed", 0.0, error=f"worker died (Dask gave up on it after its workers died: {one_line(exc)})")] * n
        if type(exc).__name__ in ("CancelledError", "FuturesCancelledError", "CommClosedError"):
            raise _fail(address, f"lost ({one_line(exc)}); the finished projects are written, a re-run skips them") from None
        return [TaskResult("failed", 0.0, error=f"the worker failed: {one_line(exc)}")] * n


def dask(tasks, n: int, client, address: str, *, group_size, worker_timeout: float | None = None, warn=None):
    """Run ``tasks`` on the cluster of ``client`` (module docstring): about two groups per
    usable worker thread in flight (kept to the usable workers where others are connected;
    a group whose allowed workers are all gone is sent again); yields (index, TaskResult) as
    groups finish. The client is closed at the end."""
    from dask.distributed import wait

    worker_timeout = WORKER_TIMEOUT_S if worker_timeout is None else worker_timeout
    warn = warn or (lambda message: None)
    tasks, token, known, seconds, count = iter(tasks), secrets.token_hex(6), {}, [], 0
    pending, allowed = {}, {}  # future -> group; future -> the workers it may run on (None: any)

    def submit(group):
        nonlocal count
        restrict = sorted(usable) if not all(known.values()) else None
        future = client.submit(run_tasks, [t for _, t in group], pure=False, key=f"dgeo-batch-{token}-{count}", workers=restrict, allow_other_workers=False)
        pending[future], allowed[future], count = group, restrict, count + 1

    try:
        while True:
            usable = _wait_for_workers(client, address, warn, known, worker_timeout)
            for future in [f for f, w in allowed.items() if w is not None and not set(w) & set(usable) and not f.done()]:
                client.cancel([future])  # its workers are gone (a restarted worker has a new address)
                allowed.pop(future)
                submit(pending.pop(future))
            while len(pending) < 2 * sum(usable.values()):
                group = list(itertools.islice(tasks, group_size(seconds, n, sum(usable.values()))))
                if not group:
                    break
                submit(group)
            if not pending:
                return
            try:
                done = wait(list(pending), timeout=POLL_S, return_when="FIRST_COMPLETED").done
            except TimeoutError:
                done = ()
            except Exception as exc:  # noqa: BLE001 - FuturesCancelledError: the scheduler's connection was lost
                raise _fail(address, f"lost ({one_line(exc).splitlines()[0][:160]}); the finished projects are written, a re-run skips them") from None
            for future in done:
                results = _results_of(future, len(pending[future]), address)
                if results is None:  # lost with its worker before it arrived: Dask runs it again
                    continue
                group = pending.pop(future)
                allowed.pop(future, None)
                seconds.extend(r.seconds for r in results)
                yield from zip([i for i, _ in group], results)
    finally:
        running = [f for f in pending if not f.done()]
        if running and client.status == "running":
            client.cancel(running)
        client.close(timeout=CALL_TIMEOUT_S)


def _wait_for_workers(client, address: str, warn, known: dict, worker_timeout: float) -> list:
    """The usable workers, waiting up to ``worker_timeout`` s while there is none; a
    scheduler that is gone ends the batch."""
    since = time.monotonic()
    while True:
        if client.status != "running":
            raise _fail(address, "lost (the connection to the scheduler was closed); the finished projects are written, a re-run skips them")
        try:
            usable = usable_workers(client, warn, known)
        except Exception as exc:  # noqa: BLE001 - the scheduler's connection closed or timed out
            raise _fail(address, f"lost ({one_line(exc)}); the finished projects are written, a re-run skips them") from None
        if usable:
            return usable
        if time.monotonic() - since > worker_timeout:
            raise _fail(address, f"no usable worker for {worker_timeout:g} s; the finished projects are written, a re-run skips them")
        time.sleep(POLL_S)
