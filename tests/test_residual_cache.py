"""The shared cache of built residuals (residual_cache.py) and the one "auto compile" rule."""
import pytest

import casadi_hbm as ch


def test_shared_residual_cache_and_the_one_compile_rule():
    from casadi_hbm import residual_cache as rc
    disk = ch.BladedDisk(n_sectors=6)
    a, build = rc.cached_residual(disk, "cyclic", 1, 16)
    b, again = rc.cached_residual(ch.BladedDisk(n_sectors=6), "cyclic", 1, 16)
    assert a is b and build > 0 and again == 0.0           # an equal disk is the same key
    assert rc.cached_residual(disk, "cyclic", 1, 17)[0] is not a
    assert rc.cached_residual(disk, "cyclic", 1, 16, eps=1e-3)[0].eps == 1e-3
    full, cyc = disk.system("full"), disk.system("cyclic")
    assert rc.compiles(full, "auto") and not rc.compiles(cyc, "auto")
    assert rc.compiles(cyc, True) and not rc.compiles(full, False)
    with pytest.raises(ValueError, match="compile"):
        rc.compiles(full, "yes")


def test_auto_compile_covers_every_layout_of_the_full_model(disk):
    """"auto" compiles the full model at every layout (the march's C compiles in seconds at
    any Nh and Nt; the former unrolled march took more than 54 minutes at Nh = 31, Nt = 1024),
    and the one-contact cyclic model from AUTO_COMPILE_ONE coefficients x samples (where the
    VM's march costs several times the compiled one); True and False always win."""
    from casadi_hbm.harmonics import HarmonicLayout
    from casadi_hbm.residual_cache import AUTO_COMPILE_ONE, compiles
    full, cyc = disk.system("full"), disk.system("cyclic")
    small, big, huge = HarmonicLayout(7, 270), HarmonicLayout(31, 1024), HarmonicLayout(63, 2048)
    assert small.ncoef * small.nt < AUTO_COMPILE_ONE <= big.ncoef * big.nt
    assert all(compiles(full, "auto", lay) for lay in (small, big, huge, None))
    assert compiles(cyc, "auto", big) and not compiles(cyc, "auto", small)
    assert not compiles(cyc, "auto")
    assert compiles(full, True, big) and not compiles(full, False, small)
    assert not compiles(cyc, False, huge) and compiles(cyc, True, small)


def test_auto_compile_weighs_the_law_of_a_single_contact():
    """One contact of an expensive law (the 3D contact marched 4 periods, the 32-slider Iwan
    element) compiles already at Nh = 7; the 2D contact (4x the Jenkins work) not yet."""
    import numpy as np
    import casadi_hbm as ch
    from casadi_hbm.harmonics import HarmonicLayout
    from casadi_hbm.residual_cache import compiles, law_work
    small = HarmonicLayout(7, 270)
    M = np.eye(3)

    def one(law, b, **q):
        return ch.MechanicalSystem(M=M, C=M, K=M, contacts=[ch.Contact(b=b, law=law,
                                                                     law_params=q)])
    fq = dict(kt=1.0, mu=0.3, kn=1.0, n0=1.0, a0=0.0, phase=0.0, g0=0.0)
    f3 = one("friction3d", np.eye(3), **fq)
    f2 = one("friction2d", np.eye(3)[:2], **fq)
    iw = one("iwan4", np.eye(3)[0], fs=1.0, kt=1.0, chi=-0.5, beta=1.0)
    assert (law_work(f3), law_work(f2), law_work(iw)) == (18.0, 4.0, 33.0)
    assert compiles(f3, "auto", small) and compiles(iw, "auto", small)
    assert not compiles(f2, "auto", small) and not compiles(f3, "auto")
