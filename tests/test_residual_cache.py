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


def test_auto_compile_skips_a_layout_whose_c_would_take_too_long(disk):
    """"auto" compiles the full model at the paper's layout but not at Nh = 31, Nt = 1024 (its
    generated C took more than 54 minutes to compile); True still compiles any layout."""
    from casadi_hbm.harmonics import HarmonicLayout
    from casadi_hbm.residual_cache import AUTO_COMPILE_MAX, compiles
    full = disk.system("full")
    small, big = HarmonicLayout(7, 270), HarmonicLayout(31, 1024)
    assert small.ncoef * small.nt <= AUTO_COMPILE_MAX < big.ncoef * big.nt
    assert compiles(full, "auto", small) and not compiles(full, "auto", big)
    assert compiles(full, True, big) and not compiles(full, False, small)
    assert not compiles(disk.system("cyclic"), "auto", small)
