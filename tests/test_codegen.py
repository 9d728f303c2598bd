"""Generated C: same numbers as the virtual machine, on-disk cache, corrupt entries, races."""
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import casadi_hbm as ch
from casadi_hbm import codegen

needs_cc = pytest.mark.skipif(codegen.find_compiler() is None, reason="no C compiler")


def small(disk, nt=16):
    return ch.HBMResidual(disk.system("cyclic"), nh=2, nt=nt)


@needs_cc
def test_compiled_equals_vm_and_is_cached(disk, tmp_path):
    vm = small(disk)
    X = np.random.default_rng(0).standard_normal(vm.nx) * 1e-5
    p, w = vm.system.p(A0=300.0), 2 * np.pi * 550.0
    R0, J0, w0 = vm.jacobian(X, w, p)
    cc = small(disk).compile(directory=tmp_path)
    assert cc.compiled and not cc.compile_info["cached"]
    R1, J1, w1 = cc.jacobian(X, w, p)
    np.testing.assert_allclose(R1, R0, rtol=1e-13, atol=1e-9)
    assert abs(J1 - J0).max() <= 1e-13 * abs(J0).max()
    again = small(disk).compile(directory=tmp_path)
    assert again.compile_info["cached"] and again.compile_info["path"] == cc.compile_info["path"]
    # a changed model (another Nt) never loads the stale library
    other = small(disk, nt=20).compile(directory=tmp_path)
    assert other.compile_info["path"] != cc.compile_info["path"]


@needs_cc
def test_corrupt_entry_is_rebuilt(disk, tmp_path):
    # build the entry in another process (a library loaded here must not be overwritten)
    code = (f"import casadi_hbm as ch; r = ch.HBMResidual(ch.BladedDisk().system('cyclic'), "
            f"nh=2, nt=22).compile(directory={str(tmp_path)!r}); print(r.compile_info['path'])")
    path = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True).stdout.strip()
    with open(path, "wb") as fh:
        fh.write(b"\x7fELF half written")
    again = small(disk, nt=22).compile(directory=tmp_path)
    assert again.compiled and not again.compile_info["cached"]
    assert again.compile_info["path"] == path
    X = np.full(again.nx, 1e-6)
    p = again.system.p()
    ref = small(disk, nt=22)
    np.testing.assert_allclose(again.jacobian(X, 3000.0, p)[0], ref.jacobian(X, 3000.0, p)[0],
                               rtol=1e-12, atol=1e-9)


@needs_cc
def test_two_processes_build_the_same_entry(tmp_path):
    code = textwrap.dedent(f"""
        import numpy as np, casadi_hbm as ch
        r = ch.HBMResidual(ch.BladedDisk().system("cyclic"), nh=2, nt=18).compile(directory={str(tmp_path)!r})
        assert r.compiled
        print(float(np.abs(r.jacobian(np.ones(r.nx) * 1e-6, 3000.0, r.system.p())[0]).sum()))
    """)
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = [p.communicate(timeout=300)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs)
    assert outs[0] == outs[1]


def test_no_compiler_falls_back_with_one_warning(disk, monkeypatch, tmp_path):
    monkeypatch.setattr(codegen, "find_compiler", lambda: None)
    monkeypatch.setattr(codegen, "_warned", set())
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        r = small(disk).compile(directory=tmp_path)
    assert not r.compiled
    R = r.jacobian(np.zeros(r.nx), 3000.0, r.system.p())[0]
    assert np.all(np.isfinite(R))


def test_cache_key_holds_the_harmonic_set():
    """The compiled library of a harmonic set is its own: the key hashes the serialized march,
    whose transforms are the set's (odd-only and 0..Nh never share an entry)."""
    from casadi_hbm.codegen import DEFAULT_FLAGS, cache_key
    from casadi_hbm.harmonics import HarmonicLayout
    from casadi_hbm.laws import get_law, march_function
    law = get_law("jenkins")
    keys = {hs: cache_key(march_function(law, HarmonicLayout(nt=64, harmonics=hs)).function,
                          "cc", DEFAULT_FLAGS)
            for hs in ((0, 1, 2, 3), (1, 3), (0, 1, 3))}
    assert len(set(keys.values())) == 3
    assert keys[(0, 1, 2, 3)] == cache_key(march_function(law, HarmonicLayout(3, 64)).function,
                                           "cc", DEFAULT_FLAGS)


def test_march_code_does_not_grow_with_the_layout(tmp_path):
    """The march's generated C (laws.march_function: a step block iterated by mapaccum, the
    tangent rows as data) grows with log Nt and 2Nh+1, not with Nt (2Nh+1): the former
    unrolled march had ~Nt (2Nh+1) statements and did not compile within an hour at Nh = 31,
    Nt = 1024."""
    import casadi as ca
    from casadi_hbm.harmonics import HarmonicLayout
    from casadi_hbm.laws import Jenkins, march_function

    def source_bytes(nh, nt):
        m = march_function(Jenkins(), HarmonicLayout(nh, nt))
        cg = ca.CodeGenerator(f"m{nh}_{nt}.c", {"with_header": False})
        cg.add(m.function)
        cg.generate(str(tmp_path) + "/")
        return (tmp_path / f"m{nh}_{nt}.c").stat().st_size, m

    small, m_small = source_bytes(3, 64)
    more_t, _ = source_bytes(3, 1024)
    big, m_big = source_bytes(31, 1024)
    assert more_t < 2 * small                      # Nt x16: the chain of calls grows by log
    assert big < 4 * small                         # Nt (2Nh+1) x144
    # the rows are data, not literals: the data hold the Nt (2Nh+1) numbers
    assert sum(d.size for d in m_big.data) == 1024 * 63
    assert big < 8 * sum(d.size for d in m_big.data)


@needs_cc
def test_march_compiles_at_nh31_nt1024_to_the_vm_numbers(tmp_path):
    """A layout the unrolled march could not compile: the compiled march gives the virtual
    machine's numbers to the bit, force and tangent."""
    from casadi_hbm.codegen import BufferedCall, compile_function
    from casadi_hbm.harmonics import HarmonicLayout
    from casadi_hbm.laws import Jenkins, march_function
    lay = HarmonicLayout(31, 1024)
    m = march_function(Jenkins(), lay)
    g, info = compile_function(m.function, directory=tmp_path)
    assert info["compiled"] and not info["cached"]
    rc = np.random.default_rng(3).standard_normal(lay.ncoef) * 2e-6 / np.arange(1, 64)
    rc[1] = 6e-6
    q = np.array([2e8, 0.3, 1100.0, 700.0, 0.4])
    dr, w = m.Dm @ rc, np.asarray(m.loads(q)).ravel()[m.n]
    f_vm, G_vm = m.evaluate(dr, w, q)
    call = BufferedCall(g)
    f_c, GT_c = call(dr, w, q, *[d.ravel(order="F") for d in m.data])
    np.testing.assert_array_equal(f_c, f_vm)
    np.testing.assert_array_equal(GT_c.reshape(lay.nt, lay.ncoef), G_vm)
    assert np.any(np.abs(f_vm) == w[-lay.nt:].max()) or np.ptp(f_vm) > 0    # it slips
    assert np.any(G_vm == 0) and np.any(G_vm != 0)                          # stick and slip
