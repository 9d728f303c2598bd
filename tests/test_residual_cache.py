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
