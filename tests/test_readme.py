"""The README's quoted model numbers stay true (its quick start: test_quickstart.py)."""
from pathlib import Path

from casadi_hbm import BladedDisk

README = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")


def test_quoted_nd1_frequencies_are_computed_values():
    m = BladedDisk().modes()
    f0, f1 = m["frictionless_hz"][1], m["bonded_hz"][1]
    assert f"**{f0:.2f} Hz frictionless**" in README
    assert f"**{f1:.2f} Hz bonded**" in README
    assert f"{552.37 - f0:.2f} Hz ({100 * (552.37 - f0) / 552.37:.2f} %)" in README
    assert f"{555.13 - f1:.2f} Hz ({100 * (555.13 - f1) / 555.13:.2f} %)" in README
    assert f"({f1 - f0:.2f} Hz here" in README



def test_pytest_m_slow_runs_the_slow_tests():
    """The quick start's claim: the default run leaves the slow tests out (pyproject addopts)
    and `pytest -m slow` has tests to run (decorated, or named in conftest.SLOW_ELSEWHERE)."""
    import shlex
    try:
        import tomllib
    except ModuleNotFoundError:                  # Python 3.10
        import tomli as tomllib
    from conftest import SLOW_ELSEWHERE
    assert "`pytest -m slow` runs them" in README
    root = Path(__file__).resolve().parents[1]
    ini = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]
    opts = shlex.split(ini["addopts"])
    assert opts[opts.index("-m") + 1] == "not slow"
    decorated = [f.name for f in (root / "tests").glob("test_*.py")
                 if "@pytest.mark.slow" in f.read_text(encoding="utf-8")]
    assert decorated and SLOW_ELSEWHERE
