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
