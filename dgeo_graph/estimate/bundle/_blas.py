"""Limit the OpenBLAS thread pools of numpy and scipy for the duration of a solve.

Why: numpy and scipy each load their own OpenBLAS with a thread per core. On the 2-core
machine this solver was measured on, the Ladybug-49 solve took 8–13 s with the default
pools (idle BLAS workers spin and steal the core the Python thread's element-wise numpy work
needs) and 2.2 s with one thread. The environment variables (OPENBLAS_NUM_THREADS) are left
alone; this calls ``openblas_set_num_threads`` on the libraries already loaded, as
threadpoolctl does, and restores the previous counts afterwards. No-op where the libraries
or their symbols are not found (another BLAS, another OS).
"""

from __future__ import annotations

import contextlib
import ctypes

__all__ = ["blas_threads"]

_SETTERS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads", "openblas_set_num_threads64_", "openblas_set_num_threads")
_GETTERS = ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads", "openblas_get_num_threads64_", "openblas_get_num_threads")


def _loaded_openblas() -> list:
    """Paths of the OpenBLAS shared libraries mapped into this process (Linux only)."""
    try:
        with open("/proc/self/maps") as maps:
            paths = {line.split()[-1] for line in maps if "openblas" in line.lower() and "/" in line}
    except OSError:
        return []
    return sorted(paths)


def _controls(path: str):
    try:
        lib = ctypes.CDLL(path)
    except OSError:
        return None
    setter = next((getattr(lib, name) for name in _SETTERS if hasattr(lib, name)), None)
    getter = next((getattr(lib, name) for name in _GETTERS if hasattr(lib, name)), None)
    if setter is None or getter is None:
        return None
    setter.argtypes, setter.restype, getter.restype = [ctypes.c_int], None, ctypes.c_int
    return setter, getter


@contextlib.contextmanager
def blas_threads(count: int | None):
    """Run the block with at most ``count`` OpenBLAS threads per library (None: unchanged)."""
    if count is None:
        yield
        return
    controls = [c for c in (_controls(p) for p in _loaded_openblas()) if c is not None]
    previous = [getter() for _, getter in controls]
    for setter, _ in controls:
        setter(int(count))
    try:
        yield
    finally:
        for (setter, _), old in zip(controls, previous):
            setter(int(old))
