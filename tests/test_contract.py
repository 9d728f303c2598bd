"""The residual contract (protocol.py) and the module boundaries: both residuals implement the
contract, and no module reaches another module's private names."""
import ast
from pathlib import Path

import numpy as np
import pytest

import casadi_hbm as ch
from casadi_hbm.condense import CondensedResidual
from casadi_hbm.protocol import Residual

ROOT = Path(__file__).resolve().parents[1]


def test_both_residuals_implement_the_contract(cyclic_small):
    res = cyclic_small
    p = res.system.p(N0=800.0)
    w = 2 * np.pi * 550.0
    sol = ch.solve_at(res, w, p)
    assert sol.success
    X = sol.x
    cres = CondensedResidual(res)
    for r, x in ((res, X), (cres, cres.reduce(X))):
        assert isinstance(r, Residual)
        R, J, Jw = r.evaluate(x, w, p)
        R2, J2, Jw2 = r.jacobian(x, w, p)
        np.testing.assert_array_equal(R, R2)
        np.testing.assert_array_equal(Jw, Jw2)
        assert R.shape == (r.nx,) and J.shape == (r.nx, r.nx)
    # the full coefficients recovered from the condensed unknowns solve the full residual as
    # well as X does (X is a converged point)
    Xe = cres.expand(cres.reduce(X), w, p)
    assert np.linalg.norm(res.evaluate(Xe, w, p)[0]) <= 10 * max(
        np.linalg.norm(res.evaluate(X, w, p)[0]), 1e-9 * np.linalg.norm(res.excitation(p)))
    assert res.expand(X, w, p) is not None and not res.condensed and cres.condensed


STDLIB_PUBLIC = {"os._exit", "sys._getframe"}
"""Documented standard-library functions whose names start with an underscore."""


def _private_reaches(path: Path):
    """(line, text) of every use of another module's private name in one file: ``x._name``
    where x is not self/cls, and ``from m import _name`` (dunders and ``_`` alone excepted)."""
    tree = ast.parse(path.read_text(), str(path))
    out = []
    own = set()                                   # private names this file defines itself
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            own.add(node.name)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            own.add(node.attr)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            own.add(node.id)
        elif isinstance(node, ast.keyword) and node.arg == "dest" \
                and isinstance(node.value, ast.Constant):
            own.add(node.value.value)

    def private(name):
        return name.startswith("_") and not (name.startswith("__") and name.endswith("__")) \
            and name != "_"
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and private(node.attr):
            base = node.value
            if (isinstance(base, ast.Name) and base.id in ("self", "cls")) or node.attr in own \
                    or ast.unparse(node) in STDLIB_PUBLIC:
                continue
            if isinstance(base, ast.Call) and isinstance(base.func, ast.Name) \
                    and base.func.id == "super":
                continue
            out.append((node.lineno, ast.unparse(node)))
        elif isinstance(node, ast.ImportFrom) and node.module != "__future__":
            for a in node.names:
                mod = node.module or ""
                if private(a.name) and not mod.startswith("_") and node.level == 0:
                    out.append((node.lineno, f"from {mod} import {a.name}"))
    return out


SOURCES = sorted([*ROOT.glob("casadi_hbm/*.py"), *ROOT.glob("casadi_hbm/fe/*.py"),
                  *ROOT.glob("benchmarks/*.py"),
                  *ROOT.glob("studies/*.py")])


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_module_reaches_private_names(path):
    bad = _private_reaches(path)
    assert not bad, "\n".join(f"{path.relative_to(ROOT)}:{ln}: {t}" for ln, t in bad)
