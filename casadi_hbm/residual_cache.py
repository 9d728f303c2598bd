"""Built residuals, shared: one cache of :class:`~casadi_hbm.residual.HBMResidual` objects of the
bladed disk, and the one "auto compile" rule.

Building a residual (the CasADi graphs, the contact engine) and compiling it take seconds, while
N0, A0, E0, mu and kx are symbolic inputs ``p``: every study that traces many responses of one
model structure builds it once.  :func:`cached_residual` keys a residual by what it is built
from -- the disk (a frozen, hashable :class:`~casadi_hbm.bladed_disk.BladedDisk`, mistuning
included), the model, the harmonic set (0..Nh or any other), Nt, the smoothing width eps and whether it is compiled -- and keeps the
:data:`CACHE_SIZE` most recently used ones.  The cache is per thread: a residual evaluates into
its own buffers, so two threads must not share one.  Users: the paper's studies
(:mod:`casadi_hbm.paper`) and the parameter studies' workers (:mod:`casadi_hbm.study`).
"""
from __future__ import annotations

import threading
import time
from collections import OrderedDict

from .bladed_disk import BladedDisk
from .harmonics import HarmonicLayout, check_harmonics, harmonic_set
from .residual import HBMResidual

CACHE_SIZE = 8
"""Residuals kept per thread (the least recently used is dropped: mistuned disks each need their
own build, and a full-model residual holds a few MB)."""

COMPILE_CHOICES = (True, False, "auto")

_local = threading.local()


AUTO_COMPILE_ONE = 30000
"""The smallest per-DOF coefficients x Nt (``layout.ncoef * layout.nt``) from which "auto"
compiles a system with a single contact (the cyclic model): there the VM's march costs ~5x the
compiled one per evaluation (Nh = 31, Nt = 1024: 12 ms vs 2 ms per R+J, a fresh compile ~3 s,
benchmarks/march.py), below it the first compile costs more than a trace gains (Nh = 15,
Nt = 512: 0.7 vs 0.45 ms).  The march's generated C no longer grows with Nt (2Nh+1), so there
is no upper limit: the full model compiles at Nh = 31, Nt = 1024 in a few seconds (the former
unrolled march had not compiled after 54 min)."""


def compiles(system, compile, layout=None) -> bool:
    """The one "auto compile" rule: ``compile`` True (always), False (never) or "auto" =
    generated C when the system has more than one contact (the full bladed disk: ~2x faster
    per evaluation) at any layout, or one contact with a ``layout`` of at least
    :data:`AUTO_COMPILE_ONE` coefficients x samples, weighted by its law's work
    (:func:`law_work`: a 3D contact or an Iwan element compiles already at Nh = 7).  Compiling falls back to the virtual
    machine, with a warning, if no C compiler works (``HBMResidual.compile``)."""
    if compile not in COMPILE_CHOICES:
        raise ValueError(f"compile = {compile!r} is not allowed; allowed True, False or 'auto'")
    if compile != "auto":
        return compile is True
    return len(system.contacts) > 1 or (layout is not None and bool(system.contacts) and
                                        layout.ncoef * layout.nt * law_work(system)
                                        >= AUTO_COMPILE_ONE)


def law_work(system) -> float:
    """The march's work per sample and coefficient relative to the Jenkins law's, of the
    system's most expensive law: ``d s periods / 2`` (d coordinates, s states: the tangent is
    (d (2Nh+1)) x s per sample) -- 1 for Jenkins, 4 for the 2D contact, 18 for the 3D one,
    33 for the 32-slider Iwan element, where the VM runs 4-10x slower than the compiled march
    already at Nh = 7 (benchmarks/patch.py)."""
    from .laws import get_law
    laws = {get_law(c.law) for c in system.contacts}
    return max((lw.ncoord * lw.ns * lw.periods / 2 for lw in laws), default=1.0)


def build_residual(system, nh: int | None, nt: int, eps=None, compile=False,
                   harmonics=None) -> HBMResidual:
    """A new residual of ``system`` (harmonics 0..Nh, or the set ``harmonics``), compiled by
    the :func:`compiles` rule."""
    res = HBMResidual(system, nh=nh, nt=nt, eps=eps, harmonics=harmonics)
    if compiles(system, compile, res.layout):
        res.compile()
    return res


def _store() -> OrderedDict:
    c = getattr(_local, "residuals", None)
    if c is None:
        c = _local.residuals = OrderedDict()
    return c


def cached_residual(disk: BladedDisk | None = None, model: str = "cyclic", nh: int = 7,
                    nt: int = 256, eps=None, compile=False,
                    harmonics=None) -> tuple[HBMResidual, float]:
    """This thread's residual of ``disk`` (default: Table 1) for the ``model`` ("cyclic" or
    "full"), Nh (harmonics 0..Nh) or the harmonic set ``harmonics`` (``nh`` then ignored), Nt,
    eps (None: the exact Jenkins law) and ``compile`` (:func:`compiles`): ``(residual, build
    seconds)``, the seconds 0.0 when it was cached.  The key holds the set, so 0..7 given
    either way is one residual."""
    disk = BladedDisk() if disk is None else disk
    system = disk.system(model)
    if harmonics is not None:
        harmonics = check_harmonics(harmonics)
        nh = harmonics[-1]
    hs = harmonics or harmonic_set(nh)
    key = (disk, model, hs, nt, eps,
           compiles(system, compile, HarmonicLayout(nt=nt, harmonics=hs)))
    cache = _store()
    if key in cache:
        cache.move_to_end(key)
        return cache[key], 0.0
    t0 = time.perf_counter()
    res = build_residual(system, nh, nt, eps, compile, harmonics)
    cache[key] = res
    while len(cache) > CACHE_SIZE:
        cache.popitem(last=False)
    return res, time.perf_counter() - t0


def clear():
    """Drop this thread's cached residuals."""
    _store().clear()
