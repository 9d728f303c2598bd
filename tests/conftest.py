"""Shared fixtures: a 1-DOF Jenkins oscillator, a Duffing-free linear chain, the bladed disk."""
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
