"""BLAS threads: the library runs its dense work on its own thread count (one by default),
restores the caller's setting, honours the documented overrides, and passes them to study
workers."""
import concurrent.futures as cf
import multiprocessing as mp
import subprocess
import sys

import numpy as np
import pytest
from threadpoolctl import threadpool_info, threadpool_limits

import casadi_hbm as ch
from casadi_hbm import _threads

from conftest import jenkins_oscillator


def _blas():
    return sorted({d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"})


@pytest.fixture
def restore_setting(monkeypatch):
    monkeypatch.delenv(_threads.ENV, raising=False)
    yield
    monkeypatch.delenv(_threads.ENV, raising=False)


def _trace_seen_threads():
    """BLAS threads seen from inside a trace (a record is evaluated at every point)."""
    seen = set()

    def spy(X, omega, p):
        seen.update(_blas())
        return 0.0

    res = ch.HBMResidual(jenkins_oscillator(), nh=3, nt=64)
    br = ch.trace_frf(res, res.system.p(), 10.0, 12.0, records=[ch.Record("spy", spy)],
                      options=ch.ContinuationOptions(progress=False))
    assert br.converged
    return seen


def test_one_thread_inside_the_caller_setting_restored(restore_setting):
    with threadpool_limits(2, user_api="blas"):
        assert _blas() == [2]
        assert _trace_seen_threads() == {1}
        assert _blas() == [2]                 # the caller's setting is back


def test_override_by_api_and_environment(restore_setting, monkeypatch):
    with threadpool_limits(2, user_api="blas"):
        assert ch.set_blas_threads(None) == 1             # the default was 1
        assert _trace_seen_threads() == {2}               # left as the caller has it
        monkeypatch.setenv(_threads.ENV, "1")
        assert ch.blas_threads() == 1 and _trace_seen_threads() == {1}
        monkeypatch.setenv(_threads.ENV, "none")
        assert ch.blas_threads() is None


@pytest.mark.parametrize("value, words", [(0, ["n = 0", "[1, inf)"]), (1.5, ["1.5", "integer"]),
                                          ("two", ["'two'", "integer >= 1"]),
                                          (True, ["integer"])])
def test_bad_setting_names_the_range(restore_setting, value, words):
    with pytest.raises(ValueError) as e:
        ch.set_blas_threads(value)
    for w in words:
        assert w in str(e.value)


def test_bad_environment_value_names_the_variable(restore_setting, monkeypatch):
    monkeypatch.setenv(_threads.ENV, "-3")
    with pytest.raises(ValueError, match=f"{_threads.ENV} = -3 is out of range"):
        ch.blas_threads()


def _worker_threads():
    import numpy  # noqa: F401  -- the BLAS loaded in the worker
    with _threads.limited():
        inside = _blas()
    return inside, _blas()


@pytest.mark.parametrize("setting", [1, 2])
def test_study_workers_take_the_setting(restore_setting, setting):
    """A pool started as run_study starts it (spawn, under child_env) sees the setting both at
    start-up (the BLAS variables) and inside the library's calls."""
    ch.set_blas_threads(setting)
    with _threads.child_env(), cf.ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as ex:
        inside, at_start = ex.submit(_worker_threads).result(timeout=120)
    assert inside == [setting] and at_start == [setting]


def test_cli_environment_override_is_checked():
    """The CLI reads the same variable; a bad value is a one-line error, status 2."""
    p = subprocess.run([sys.executable, "-m", "casadi_hbm", "modes", "--nd", "1"],
                       env={"PATH": "/usr/bin:/bin", _threads.ENV: "0"}, capture_output=True,
                       text=True)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and _threads.ENV in p.stderr


def test_results_do_not_depend_on_the_thread_count(restore_setting):
    res = ch.HBMResidual(jenkins_oscillator(), nh=3, nt=64)
    out = []
    for n in (1, 2):
        ch.set_blas_threads(n)
        sol = ch.solve_at(res, 2 * np.pi * 11.0, res.system.p())
        out.append(sol.x)
    assert np.allclose(out[0], out[1], rtol=1e-12, atol=1e-15)


def test_a_call_hands_the_blas_control_back(restore_setting):
    """With OpenBLAS's process-wide pool only the thread that last limited it may change it
    until it releases it: after a casadi_hbm call, another thread can set limits again."""
    import threading
    _trace_seen_threads()
    seen = []

    def other():
        with threadpool_limits(2, user_api="blas"):
            seen.append(_blas())

    t = threading.Thread(target=other)
    t.start()
    t.join()
    assert seen == [[2]]


def test_a_bad_variable_does_not_disable_later_limits(restore_setting, monkeypatch):
    monkeypatch.setenv(_threads.ENV, "0")
    with pytest.raises(ValueError):
        with _threads.limited():
            pass
    assert ch.set_blas_threads(1) is None          # repairs the invalid value
    with threadpool_limits(2, user_api="blas"):
        assert _trace_seen_threads() == {1}
