"""BLAS threads for the library's small dense work.

The dense work of casadi_hbm is many small matrices: LU factorisations of a few hundred
unknowns per Newton step, 120x120 eigenproblems, projections.  A multithreaded BLAS (OpenBLAS
starts one thread per core) spends more on waking and synchronising its threads than on such
matrices, and on a busy machine its spinning threads compete with the work itself
(``benchmarks/blas_threads.py`` measures both settings in one run).  So every public entry
point (``trace_frf``, ``solve_at``, ``Branch.peak``, the condensation, the optimisation, the
time integration, the studies and the CLI) runs with **one** BLAS thread by default, through
threadpoolctl, which limits a BLAS that is already loaded, and restores the caller's setting
when it returns.

The setting lives in one place, the environment variable ``CASADI_HBM_BLAS_THREADS`` (an
integer >= 1, or ``none`` to leave the BLAS as the process has it), read at every call, so it
reaches the API, the CLI and study workers alike; ``casadi_hbm.set_blas_threads(n)`` sets it
from Python.
"""
from __future__ import annotations

import contextlib
import functools
import os
import threading

from threadpoolctl import ThreadpoolController

ENV = "CASADI_HBM_BLAS_THREADS"
"""Environment variable: BLAS threads inside casadi_hbm calls (an integer >= 1, or ``none``)."""
DEFAULT = 1
"""BLAS threads inside casadi_hbm calls unless overridden (see the module docstring)."""

_state = threading.local()   # per thread: how deep in casadi_hbm calls it is
_controller = None    # cached: a new ThreadpoolController scans the loaded libraries (~2 ms)
_n_libraries = -1


def _blas_controller():
    """The cached controller, rebuilt when another library has been loaded meanwhile."""
    global _controller, _n_libraries
    import sys
    n = len(sys.modules)
    if _controller is None or n != _n_libraries:
        _controller, _n_libraries = ThreadpoolController(), n
    return _controller


def _parse(value, source):
    if value is None or (isinstance(value, str) and value.strip().lower() == "none"):
        return None
    if isinstance(value, bool):
        raise ValueError(f"{source} must be an integer >= 1 or None, got {value!r}")
    try:
        n = int(value)
        if n != float(value):
            raise ValueError
    except (TypeError, ValueError):
        raise ValueError(f"{source} = {value!r} is not allowed; allowed an integer >= 1 or "
                         "'none' (leave the BLAS threads as they are)") from None
    if n < 1:
        raise ValueError(f"{source} = {n} is out of range; allowed [1, inf) or 'none'")
    return n


def blas_threads() -> int | None:
    """The number of BLAS threads casadi_hbm's calls use now (None: the BLAS is left as is)."""
    raw = os.environ.get(ENV)
    return DEFAULT if raw is None or raw.strip() == "" else _parse(raw, ENV)


def set_blas_threads(n: int | None) -> int | None:
    """Set the BLAS threads of casadi_hbm's calls (an integer >= 1, or None to leave the BLAS
    as the process has it); returns the previous setting (None also when it was invalid).
    It is stored in the environment variable ``CASADI_HBM_BLAS_THREADS``, so worker processes
    started afterwards (studies) inherit it."""
    n = _parse(n, "n")
    try:
        previous = blas_threads()
    except ValueError:                      # an invalid value is what this call repairs
        previous = None
    os.environ[ENV] = "none" if n is None else str(n)
    return previous


def limited():
    """A context that holds the BLAS at ``blas_threads()`` threads (nested uses are free)."""
    return _Limit()


class _Limit:
    """The outermost casadi_hbm call of a thread sets the limit and restores the caller's
    setting on return, through threadpoolctl's context protocol (which also hands the control
    of a process-wide OpenBLAS pool back: with OpenBLAS's pthreads layer only one thread at a
    time can change the pool, and the others' limits are no-ops meanwhile)."""

    def __enter__(self):
        n = blas_threads()                  # may raise (a bad variable) before any state change
        depth = getattr(_state, "depth", 0)
        self._ctx = None
        if depth == 0 and n is not None:
            self._ctx = _blas_controller().limit(limits=n, user_api="blas").__enter__()
        _state.depth = depth + 1
        return self

    def __exit__(self, *exc):
        _state.depth -= 1
        if self._ctx is not None:
            self._ctx.__exit__(*exc)
        return False


def limit_blas(fn):
    """Decorator: run ``fn`` under ``limited()``."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with _Limit():
            return fn(*args, **kwargs)
    return wrapper


BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
"""The BLAS libraries' own variables, read once when a process loads its BLAS."""


@contextlib.contextmanager
def child_env():
    """Set the BLAS libraries' variables to ``blas_threads()`` while a pool starts its worker
    processes, so that each worker's BLAS starts with that many threads (nothing is set when
    the setting is None)."""
    n = blas_threads()
    old = {k: os.environ.get(k) for k in BLAS_ENV}
    if n is not None:
        os.environ.update({k: str(n) for k in BLAS_ENV})
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
