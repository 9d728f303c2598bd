"""Generated C for CasADi functions: generate, compile with the system compiler, load with
``casadi.external``, cache on disk.

The cache key is a hash of ``Function.serialize()`` (deterministic), the compiler, its version
and flags, and the CasADi version, so a changed model never loads a stale library.  A library is
compiled to a temporary file and moved into place with ``os.replace`` (atomic), so two processes
building the same entry do not break each other, and a half-written file is never loaded; an
entry that fails to load is rebuilt.  Without a working compiler a one-time warning is issued
and the function is returned unchanged (CasADi's virtual machine).
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca

DEFAULT_FLAGS = ("-O3",)
"""-O3: the contact march (laws.march_function, a small step block iterated in a chain of
calls) compiles in 1-4 s at any layout and runs ~1.2x faster than at -O1 (benchmarks/march.py);
the former fully unrolled march needed -O1 (~25 s at Nh = 7, Nt = 256)."""

_warned = set()


def cache_dir() -> Path:
    """$CASADI_HBM_CACHE, else ~/.cache/casadi_hbm."""
    d = os.environ.get("CASADI_HBM_CACHE") or os.path.join(os.path.expanduser("~"), ".cache",
                                                           "casadi_hbm")
    return Path(d)


def find_compiler() -> str | None:
    """$CC, else gcc, else cc (None if none runs)."""
    for c in (os.environ.get("CC"), "gcc", "cc"):
        if c and shutil.which(c):
            return shutil.which(c)
    return None


def compiler_version(cc: str) -> str:
    """The first line of ``cc --version`` ("unknown" if it does not run)."""
    try:
        return subprocess.run([cc, "--version"], capture_output=True, text=True,
                              timeout=30).stdout.splitlines()[0]
    except (OSError, subprocess.SubprocessError, IndexError):
        return "unknown"


def cache_key(f: ca.Function, cc: str, flags) -> str:
    h = hashlib.sha256()
    h.update(f.serialize().encode())
    for part in (cc, compiler_version(cc), " ".join(flags), ca.__version__):
        h.update(b"\0" + part.encode())
    return h.hexdigest()[:24]


def _warn_once(msg):
    if msg not in _warned:
        _warned.add(msg)
        warnings.warn(msg, RuntimeWarning, stacklevel=3)


def compile_function(f: ca.Function, flags=DEFAULT_FLAGS, directory=None, verbose=False):
    """Return ``(function, info)``: the compiled ``casadi.external`` of ``f`` (from the cache when
    possible) or ``f`` itself if no compiler works.  ``info`` has ``compiled`` (bool),
    ``cached`` (bool), ``compile_s`` and ``path``."""
    import time
    flags = tuple(flags)
    info = {"compiled": False, "cached": False, "compile_s": 0.0, "path": None}
    cc = find_compiler()
    if cc is None:
        _warn_once("casadi_hbm: no C compiler found ($CC, gcc, cc); using CasADi's virtual "
                   "machine (slower)")
        return f, info
    root = Path(directory) if directory is not None else cache_dir()
    key = cache_key(f, cc, flags)
    entry = root / key
    lib = entry / f"{f.name()}.so"
    if lib.exists():
        try:
            g = ca.external(f.name(), str(lib))
            info.update(compiled=True, cached=True, path=str(lib))
            return g, info
        except RuntimeError:
            lib.unlink(missing_ok=True)          # corrupt entry: rebuild it
    t0 = time.perf_counter()
    entry.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=entry) as tmp:
        src = f"{f.name()}.c"
        cg = ca.CodeGenerator(src, {"with_header": False})
        cg.add(f)
        cg.generate(tmp + os.sep)
        out = os.path.join(tmp, f"{f.name()}.so")
        cmd = [cc, *flags, "-fPIC", "-shared", os.path.join(tmp, src), "-o", out, "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            _warn_once(f"casadi_hbm: compiling {f.name()} failed ({proc.stderr.strip()[:200]}); "
                       "using CasADi's virtual machine")
            return f, info
        os.replace(out, lib)
    g = ca.external(f.name(), str(lib))
    info.update(compiled=True, cached=False, compile_s=time.perf_counter() - t0, path=str(lib))
    if verbose:
        print(f"compiled {f.name()} in {info['compile_s']:.1f} s -> {lib}")
    return g, info


class BufferedCall:
    """Evaluate a ``casadi.Function`` into preallocated numpy arrays (no DM conversions; the
    Python call costs ~10 us instead of ~1 ms for large outputs)."""

    def __init__(self, f: ca.Function):
        import numpy as np
        self.f = f
        self._buf, self._trigger = f.buffer()
        self.args = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        self.res = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        for i, a in enumerate(self.args):
            self._buf.set_arg(i, memoryview(a))
        for i, r in enumerate(self.res):
            self._buf.set_res(i, memoryview(r))

    def __call__(self, *args):
        """Copy the inputs (dense column-major nonzeros) in, evaluate, return the output arrays
        (views into the buffers: copy them to keep)."""
        for a, v in zip(self.args, args):
            a[...] = v
        self._trigger()
        return self.res


class LazyCall:
    """A :class:`BufferedCall` built by ``build()`` on the first call (e.g. the virtual
    machine's march, whose SX expansion is not needed once the residual is compiled)."""

    def __init__(self, build):
        self._build = build
        self._call = None

    @property
    def call(self) -> BufferedCall:
        """The built call."""
        if self._call is None:
            self._call = self._build()
        return self._call

    def __call__(self, *args):
        return self.call(*args)
