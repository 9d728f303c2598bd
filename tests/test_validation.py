"""Bad input raises ValueError naming the parameter and the allowed range."""
import numpy as np
import pytest

import casadi_hbm as ch
from casadi_hbm.bladed_disk import BladedDisk

from conftest import jenkins_oscillator


@pytest.mark.parametrize("kw,word", [
    ({"m_tip": 0.0}, "m_tip"), ({"m_disk": -1.0}, "m_disk"), ({"k_root": -5.0}, "k_root"),
    ({"kx": -1.0}, "kx"), ({"mu": -0.1}, "mu"), ({"n_sectors": 2}, "n_sectors"),
    ({"c_tip": float("nan")}, "c_tip"), ({"engine_order": 30}, "engine_order"),
])
def test_bladed_disk_rejects(kw, word):
    with pytest.raises(ValueError, match=word):
        BladedDisk(**kw)


def test_system_rejects_bad_matrices():
    good = dict(M=[[1.0, 0], [0, 1.0]], C=np.zeros((2, 2)), K=[[2.0, -1], [-1, 2.0]])
    with pytest.raises(ValueError, match="K must be symmetric"):
        ch.MechanicalSystem(**(good | {"K": [[2.0, -1], [0, 2.0]]}))
    with pytest.raises(ValueError, match="M must be symmetric positive definite"):
        ch.MechanicalSystem(**(good | {"M": [[1.0, 0], [0, 0.0]]}))
    with pytest.raises(ValueError, match="C must be 2x2"):
        ch.MechanicalSystem(**(good | {"C": np.zeros((3, 3))}))
    with pytest.raises(ValueError, match="K must be finite"):
        ch.MechanicalSystem(**(good | {"K": [[np.nan, 0], [0, 1.0]]}))
    with pytest.raises(ValueError, match="M must be square"):
        ch.MechanicalSystem(**(good | {"M": np.ones((2, 3))}))


def test_contact_parameter_ranges():
    s = jenkins_oscillator()
    with pytest.raises(ValueError, match=r"kx = -1 is out of range; allowed \[0, inf\)"):
        s.p(kx=-1.0)
    with pytest.raises(ValueError, match="mu"):
        s.p(mu=-0.3)
    with pytest.raises(ValueError, match="N0 must be finite"):
        s.p(N0=np.nan)
    with pytest.raises(ValueError, match="unknown parameter"):
        s.p(foo=1.0)
    with pytest.raises(ValueError, match=r"contacts\[0\].kx"):
        ch.MechanicalSystem(M=[[1.0]], C=[[0.0]], K=[[1.0]],
                            contacts=[ch.Contact(b=np.ones(1), kx=-2.0, mu=0.3, n0=1.0)])
    with pytest.raises(ValueError, match="names parameter"):
        ch.MechanicalSystem(M=[[1.0]], C=[[0.0]], K=[[1.0]],
                            contacts=[ch.Contact(b=np.ones(1), kx="kx", mu=0.3, n0=1.0)])


def test_residual_rejects_bad_evaluation_inputs():
    r = ch.HBMResidual(jenkins_oscillator(), nh=2, nt=16)
    p = r.system.p()
    with pytest.raises(ValueError, match="X must have shape"):
        r.residual(np.zeros(3), 10.0, p)
    with pytest.raises(ValueError, match="omega"):
        r.residual(np.zeros(5), -1.0, p)
    with pytest.raises(ValueError, match="X must be finite"):
        r.residual(np.full(5, np.nan), 10.0, p)
    with pytest.raises(ValueError, match="nt"):
        ch.HBMResidual(jenkins_oscillator(), nh=7, nt=10)
    with pytest.raises(ValueError, match="harmonic"):
        ch.HBMResidual(ch.MechanicalSystem(M=[[1.0]], C=[[0.0]], K=[[1.0]],
                                           forcing=[ch.Forcing(5, np.ones(1))]), nh=2, nt=16)
