"""Shared systems and fixtures of the test suite (tests/README.md says which file tests what).

Plain functions, imported by the test files (``from conftest import duffing``):

- :func:`duffing`: the 1-DOF Duffing oscillator (cubic spring, no contact) as an HBMResidual;
  its numbers ``M_, C_, K_, K3, F_`` enter the analytic single-harmonic relation.
- :func:`jenkins_oscillator`: the 1-DOF Jenkins (elastic Coulomb) oscillator, ~15.9 / 39 Hz.
- :func:`jenkins_chain`: three masses with two Jenkins elements between them (issue 12).
- :func:`complex_solution`: the linear reference, the complex receptance solve per harmonic.
- :func:`run_cli`: the installed console script run in a folder, as a user runs it.
- ``QUIET``: continuation options without progress output.

Fixtures (session scope, built once): ``disk`` (the paper's 30-sector bladed disk),
``cyclic_small`` / ``full_small`` (its cyclic / full residual at Nh = 3, Nt = 60: the small
disk), ``cyclic7`` / ``full7`` (Nh = 7, Nt = 240), ``chain_res`` (the Jenkins chain, Nh = 7).
"""
import os
import shutil
import subprocess

# One BLAS thread, set before numpy loads: with a multithreaded OpenBLAS the small dense solves
# (<= 400 unknowns, e.g. a 6-sector full model) ran 10-60x slower on the shared 2-core machine.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import casadi_hbm as ch  # noqa: E402
from casadi_hbm.bladed_disk import BladedDisk  # noqa: E402


def jenkins_oscillator(m=1.0, c=0.5, k=1e4, kx=5e4, mu=0.3, n0=10.0, a0=0.0, f=5.0):
    """m x'' + c x' + k x + f_jenkins(x) = f cos(w t): natural frequencies ~15.9 / 39 Hz."""
    return ch.MechanicalSystem(
        M=[[m]], C=[[c]], K=[[k]],
        contacts=[ch.Contact(b=np.array([1.0]), kx="kx", mu="mu", n0="N0", a0="A0")],
        forcing=[ch.Forcing(harmonic=1, cos_amp=np.array([1.0]), scale="E0")],
        params={"kx": kx, "mu": mu, "N0": n0, "A0": a0, "E0": f})


QUIET = ch.ContinuationOptions(progress=False)

M_, C_, K_, K3, F_ = 1.0, 0.05, 1.0, 1.0, 0.05


def duffing(nh, nt=None):
    """x'' + 0.05 x' + x + x^3 = 0.05 cos(w t): both folds between 0.1 and 0.35 Hz."""
    s = ch.MechanicalSystem(M=[[M_]], C=[[C_]], K=[[K_]],
                            cubic_springs=[ch.CubicSpring(b=np.ones(1), k3="k3")],
                            forcing=[ch.Forcing(1, np.ones(1), scale="F")],
                            params={"k3": K3, "F": F_})
    return ch.HBMResidual(s, nh=nh, nt=nt or 8 * nh + 8)


def jenkins_chain():
    """ground - m1 - m2 - m3, unit masses and springs, c = 0.02 k on every spring; Jenkins
    elements (kx = 20, mu N = 1) in parallel with the m1-m2 and m2-m3 springs; unit force on
    m2 (issue 12)."""
    K = np.array([[2.0, -1, 0], [-1, 2, -1], [0, -1, 1]])
    contacts = [ch.Contact(b=np.array(b, float), kx=20.0, mu=1.0, n0=1.0)
                for b in ([-1, 1, 0], [0, -1, 1])]
    return ch.MechanicalSystem(M=np.eye(3), C=0.02 * K, K=K, contacts=contacts,
                               forcing=[ch.Forcing(1, np.array([0.0, 1.0, 0.0]))])


def complex_solution(system, nh, omega, p, kx_bonded=None):
    """solve(K_h - (h w)^2 M + i h w C, Fc - i Fs) per harmonic, returned in HBM layout."""
    n = system.ndof
    X = np.zeros((n, 2 * nh + 1))
    d = system.param_dict(p)
    for h in range(0, nh + 1):
        F = np.zeros(n, dtype=complex)
        for f in system.forcing:
            if f.harmonic == h:
                s = d[f.scale] if isinstance(f.scale, str) else f.scale
                sin = np.zeros(n) if f.sin_amp is None else f.sin_amp
                F += s * (f.cos_amp - 1j * sin)
        if not np.any(F):
            continue
        K, C, M = system.dynamic_matrices(h, kx_bonded)
        Z = np.linalg.solve(K - (h * omega) ** 2 * M + 1j * h * omega * C, F)
        if h == 0:
            X[:, 0] = Z.real
        else:
            X[:, 2 * h - 1], X[:, 2 * h] = Z.real, -Z.imag
    return X.ravel()


SLOW_ELSEWHERE = {
    "test_optimal_load_study_script_quick": "studies/optimal_load.py as a script",
    "test_verify_time_benchmark_quick": "benchmarks/verify_time.py as a script",
}
"""Slow tests (``-m slow``; deselected by default, pyproject ``addopts``) in modules other
developers edit concurrently, marked here by name rather than by a decorator in their file; the
others carry ``@pytest.mark.slow``.  A script's run is slow and not needed in every run: the
library functions it calls have their own tests."""


@pytest.hookimpl(tryfirst=True)                 # before -m deselects anything
def pytest_collection_modifyitems(config, items):
    found = set()
    for item in items:
        name = getattr(item, "originalname", None) or item.name
        if name in SLOW_ELSEWHERE:
            item.add_marker(pytest.mark.slow)
            found.add(name)
    tests = os.path.dirname(os.path.abspath(__file__))
    whole = all(os.path.abspath(str(a).split("::")[0]) == tests for a in config.args)
    if whole and set(SLOW_ELSEWHERE) - found:      # a renamed test would silently turn default
        raise pytest.UsageError(f"tests/conftest.py SLOW_ELSEWHERE names no test: "
                                f"{sorted(set(SLOW_ELSEWHERE) - found)}")


@pytest.fixture(scope="session")
def disk():
    return BladedDisk()


@pytest.fixture(scope="session")
def cyclic_small(disk):
    """Cyclic bladed disk, Nh = 3, Nt = 60 (fast, for derivative checks)."""
    return ch.HBMResidual(disk.system("cyclic"), nh=3, nt=60)


@pytest.fixture(scope="session")
def full_small(disk):
    """Full bladed disk, Nh = 3, Nt = 60: the full-model twin of ``cyclic_small``."""
    return ch.HBMResidual(disk.system("full"), nh=3, nt=60)


@pytest.fixture(scope="session")
def chain_res():
    """The Jenkins chain's residual, Nh = 7, Nt = 128."""
    return ch.HBMResidual(jenkins_chain(), nh=7, nt=128)


@pytest.fixture(scope="session")
def cyclic7(disk):
    return ch.HBMResidual(disk.system("cyclic"), nh=7, nt=240)


@pytest.fixture(scope="session")
def full7(disk):
    return ch.HBMResidual(disk.system("full"), nh=7, nt=240)


def run_cli(args, cwd, timeout=300, umask=None, env=None):
    """The INSTALLED console script ``casadi-hbm`` run in ``cwd`` as a user runs it (plots
    off-screen), with an optional umask and extra environment; returns the CompletedProcess."""
    exe = shutil.which("casadi-hbm")
    assert exe, "the console script casadi-hbm is not installed"
    pre = (lambda: os.umask(umask)) if umask is not None else None
    env = os.environ | {"MPLBACKEND": "Agg"} | (env or {})
    return subprocess.run([exe, *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout, preexec_fn=pre)
