"""The cyclic FE sector (casadi_hbm/fe/cyclic.py) against the whole ring built on its own."""
import math

import numpy as np
import pytest
import scipy.linalg as sla

from casadi_hbm.fe.cyclic import CyclicSector, rotation

from fe_models import ring, sector


@pytest.mark.parametrize("nb", [5, 6])
def test_nd_frequencies_are_the_full_rings(nb):
    K, M, _, _ = ring(nb)
    full = np.sort(np.sqrt(sla.eigh(K, M, eigvals_only=True)) / (2 * math.pi))
    cs = CyclicSector(sector(nb))
    n = cs.n_independent
    assert n * nb == K.shape[0]
    parts = np.sort(np.concatenate([cs.frequencies(k, n=n) for k in range(nb)]))
    np.testing.assert_allclose(parts, full, rtol=1e-10)
    for k in range(nb):
        assert cs.is_real(k) == (k == 0 or 2 * k == nb)
        Kk, Mk, _ = cs.matrices(k)
        assert np.iscomplexobj(Kk.toarray()) != cs.is_real(k)
        assert abs(Kk - Kk.conj().T).max() <= 1e-12 * abs(Kk).max()
        # k and Nb - k are complex conjugates
        Kc, _, _ = cs.matrices((nb - k) % nb)
        np.testing.assert_allclose(Kc.toarray(), Kk.toarray().conj(), atol=1e-9)


def test_assembled_disk_equals_the_ring():
    nb = 5
    K, M, _, _ = ring(nb)
    cs = CyclicSector(sector(nb))
    Kd, Md, _, dof_of = cs.disk()
    f1 = np.sort(sla.eigh(K, M, eigvals_only=True))
    f2 = np.sort(sla.eigh(Kd.toarray(), Md.toarray(), eigvals_only=True))
    np.testing.assert_allclose(f2, f1, rtol=1e-10)


def test_expanded_mode_solves_the_disk():
    """A nodal-diameter mode expanded sector by sector is an eigenvector of the assembled
    disk with the same eigenvalue."""
    nb, k = 6, 2
    cs = CyclicSector(sector(nb))
    Kk, Mk, _ = cs.matrices(k)
    lam, V = sla.eigh(Kk.toarray(), Mk.toarray())
    Kd, Md, _, dof_of = cs.disk()
    x = np.zeros(Kd.shape[0], dtype=complex)
    for j in range(nb):
        x[dof_of[j]] = cs.expand(V[:, 0], k, sector=j)
    r = Kd @ x - lam[0] * (Md @ x)
    assert np.linalg.norm(r) <= 1e-9 * np.linalg.norm(Kd @ x)


def test_rotation_and_errors():
    Q = rotation((0, 0, 1), math.pi / 2)
    np.testing.assert_allclose(Q @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    fe = sector(5)
    with pytest.raises(ValueError, match="n_sectors"):
        CyclicSector(fe, n_sectors=1)
    with pytest.raises(ValueError, match="right-face node"):
        CyclicSector(fe, n_sectors=6)                  # the faces do not match 6 sectors
    with pytest.raises(ValueError, match="nd = 5 is out of range"):
        CyclicSector(fe).matrices(5)
    with pytest.raises(ValueError, match="node set 'rim'"):
        CyclicSector(fe, left="rim")
