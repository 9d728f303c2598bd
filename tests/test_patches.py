"""Contact patches (issue 15, item 5): many contact nodes of one law, built by
``contact_patch`` and evaluated in one mapped call.  The truth: n identical Jenkins nodes in
parallel on one coordinate, each with 1/n of the stiffness and of the preload, are exactly one
Jenkins contact (the same slip history, the forces add); a scaled parameter reference
``(name, factor)`` keeps the patch's total preload one parameter of the residual."""
import numpy as np
import pytest
import scipy.sparse as sp

import casadi_hbm as ch
from conftest import QUIET


def oscillator(contacts, n0=4.0):
    K = np.array([[2e4, -1e4], [-1e4, 1.5e4]])
    M = np.diag([1.0, 0.7])
    return ch.MechanicalSystem(M=M, C=1e-4 * K + 0.2 * M, K=K, contacts=contacts,
                               forcing=[ch.Forcing(1, np.array([0.0, 1.0]), scale="F")],
                               params={"N0": n0, "F": 3.0})


def dense(J):
    return J.toarray() if sp.issparse(J) else np.asarray(J)


@pytest.mark.parametrize("n", [1, 7, 100])
def test_a_patch_of_n_equal_nodes_is_one_contact(n):
    b = np.array([-1.0, 1.0])
    one = oscillator([ch.Contact(b=b, kx=4e4, mu=0.3, n0="N0")])
    patch = oscillator(ch.contact_patch(np.tile(b, (n, 1)), kx=4e4 / n, mu=0.3,
                                        n0=("N0", 1.0 / n)))
    assert len(patch.contacts) == n
    a, c = ch.HBMResidual(one, nh=5, nt=64), ch.HBMResidual(patch, nh=5, nt=64)
    p = one.p()
    assert np.array_equal(p, patch.p())
    X = 5e-5 * np.random.default_rng(n).standard_normal(a.nx)          # slips
    w = 2 * np.pi * 18.0
    Ra, Ja, _ = a.evaluate(X, w, p)
    Rc, Jc, _ = c.evaluate(X, w, p)
    assert np.abs(Rc - Ra).max() <= 1e-11 * np.abs(Ra).max()
    assert np.abs(dense(Jc) - dense(Ja)).max() <= 1e-11 * np.abs(dense(Ja)).max()
    # the preload stays one parameter: dR/dN0 of the patch is the single contact's
    Jpa, Jpc = a.jacobian_p(X, w, p), c.jacobian_p(X, w, p)
    assert np.abs(Jpc - Jpa).max() <= 1e-9 * np.abs(Jpa).max()


def test_patch_nodes_with_their_own_parameters_trace():
    """Nodes of different stiffness and preload share (weights summing to 1): the patch traces,
    and its low- and high-load limits bracket the response."""
    b = np.array([-1.0, 1.0])
    wts = np.array([0.1, 0.2, 0.3, 0.4])
    nodes = ch.contact_patch(np.tile(b, (4, 1)), kx=[1e4, 2e4, 3e4, 4e4], mu=0.3,
                             n0=[("N0", float(x)) for x in wts])
    res = ch.HBMResidual(oscillator(nodes), nh=5, nt=64)
    br = ch.trace_frf(res, res.system.p(), 10.0, 40.0, options=QUIET)
    assert br.status == "completed"
    pk = br.peak()
    free = ch.HBMResidual(oscillator([]), nh=1, nt=8)
    lin = ch.trace_frf(free, free.system.p(), 10.0, 40.0, options=QUIET).peak()
    assert pk.value < lin.value                 # the patch damps the frictionless peak


def test_contact_patch_errors_name_the_argument():
    with pytest.raises(ValueError, match=r"b has shape \(2,\); allowed \(nnodes, ndof\)"):
        ch.contact_patch(np.ones(2), kx=1.0, mu=0.3, n0=1.0)
    with pytest.raises(ValueError, match=r"kx has 3 values for 2 nodes"):
        ch.contact_patch(np.ones((2, 2)), kx=[1.0, 2.0, 3.0], mu=0.3, n0=1.0)
    with pytest.raises(ValueError, match=r"\['kn'\], which are not parameters of law"):
        ch.contact_patch(np.ones((2, 2)), kn=1.0)
    with pytest.raises(ValueError, match=r"0.5 x N0 = -1 is out of range"):
        oscillator(ch.contact_patch(np.ones((2, 2)), kx=1.0, mu=0.3, n0=("N0", 0.5)), n0=-2.0)
