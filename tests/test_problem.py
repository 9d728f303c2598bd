"""Problem / algorithm / result: the FRFProblem's checks, the algorithm objects against the
front door trace_frf, a Branch that is plain data (pickle, peak refinement given its problem
again), the work counters, and plotting that never solves."""
import copy
import pickle

import numpy as np
import pytest

import casadi_hbm as ch

QUIET = ch.ContinuationOptions(progress=False)


class Counting:
    """A residual that counts its evaluations and delegates everything to the real one."""

    def __init__(self, res):
        self.res, self.calls = res, 0

    def evaluate(self, x, omega, p):
        self.calls += 1
        return self.res.evaluate(x, omega, p)

    def __getattr__(self, name):
        return getattr(self.res, name)


def _same_branch(a, b):
    for k in ("omega", "X", "s", "ds", "newton_iterations", "residual_norm"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    assert a.status == b.status and a.message == b.message


@pytest.mark.parametrize("solver, algo", [("pseudo", ch.PseudoArclength),
                                          ("paper", ch.ArcLengthLagrange)])
def test_algorithm_objects_are_what_trace_frf_runs(cyclic_small, solver, algo):
    res = cyclic_small
    p = res.system.p(N0=900.0)
    front = ch.trace_frf(res, p, 548.0, 552.0, solver=solver, options=QUIET)
    problem = ch.FRFProblem(res, p, 548.0, 552.0)
    br = algo(QUIET).solve(problem)
    assert br.success and br.converged and br.meta["solver"] == solver
    _same_branch(front, br)
    assert br.problem is problem


def test_tracer_keeps_its_methods(cyclic_small):
    res = cyclic_small
    p = res.system.p()
    tr = ch.Tracer(res, p, options=QUIET)
    _same_branch(tr.pseudo_arclength(548.0, 552.0),
                 ch.trace_frf(res, p, 548.0, 552.0, options=QUIET))
    _same_branch(tr.paper(548.0, 552.0, m=3),
                 ch.trace_frf(res, p, 548.0, 552.0, solver="paper", m=3, options=QUIET))
    br = tr.pseudo_arclength(548.0, 552.0)
    k = int(np.argmax(br.records["tip_amp_m"]))
    from casadi_hbm.peaks import refine_near
    a, b = tr.refine_peak(br, "tip_amp_m", k), refine_near(br, br.problem, "tip_amp_m", k)
    assert a.value == b.value and a.f_hz == b.f_hz and a.value > br.records["tip_amp_m"][k]


def test_problem_is_checked_once_with_clear_errors(cyclic_small, disk):
    res = cyclic_small
    p = res.system.p()
    with pytest.raises(ValueError, match="f_end_hz"):
        ch.FRFProblem(res, p, 548.0, -1.0)
    with pytest.raises(ValueError, match="must differ"):
        ch.FRFProblem(res, p, 548.0, 548.0)
    with pytest.raises(ValueError, match="p"):
        ch.FRFProblem(res, p[:-1], 548.0, 552.0)
    with pytest.raises(ValueError, match="Record"):
        ch.FRFProblem(res, p, 548.0, 552.0, records=["tip_amp_m"])
    with pytest.raises(ValueError, match="distinct"):
        ch.FRFProblem(res, p, 548.0, 552.0, records=[ch.max_amplitude(res, "tip")] * 2)
    with pytest.raises(ValueError, match="pass frequencies in Hz"):
        ch.FRFProblem(res, p, 2 * np.pi * 548.0, 2 * np.pi * 552.0)
    with pytest.raises(ValueError, match="m"):
        ch.ArcLengthLagrange(QUIET, m=1)
    with pytest.raises(ValueError, match="options"):
        ch.PseudoArclength({"ds": 0.1})
    with pytest.raises(ValueError, match="df_init_hz"):           # before any solve
        ch.ArcLengthLagrange(QUIET, df_init_hz=10.0).solve(ch.FRFProblem(res, p, 548.0, 552.0))
    pb = ch.FRFProblem(res, p, 552.0, 548.0, measure=ch.measure("rms", group="tip"))
    assert pb.f_range_hz == (552.0, 548.0) and pb.measure == "tip_rms_m"
    assert [r.name for r in pb.records][:2] == ["tip_rms_m", "tip_amp_m"]


@pytest.mark.parametrize("condense", [False, True])
def test_a_traced_branch_pickles_and_refines_again_with_its_problem(cyclic_small, condense):
    res = cyclic_small
    p = res.system.p(N0=900.0)
    opts = ch.ContinuationOptions(progress=False, condense=condense)
    br = ch.trace_frf(res, p, 548.0, 552.0, options=opts)
    assert br.meta["condensed"] is condense
    problem = br.problem
    pk = br.peak()
    assert pk.value > br.records["tip_amp_m"].max()                  # refined between points
    back = pickle.loads(pickle.dumps(br))
    assert back.problem is None and br.problem is problem            # the original keeps it
    np.testing.assert_array_equal(back.X, br.X)
    assert back.meta == br.meta and back.records.keys() == br.records.keys()
    assert back.peak().value == br.records["tip_amp_m"].max()        # no problem: best point
    for again in (back.peak(problem=problem), ch.refine_peak(back, problem),
                  back.peak(problem=res), ch.refine_peak(back, res)):
        assert again.value == pk.value and again.f_hz == pk.f_hz
        np.testing.assert_array_equal(again.X, pk.X)
    with pytest.raises(ValueError, match="problem"):
        ch.refine_peak(back)
    # a copy keeps the problem (shared, not copied); only pickling drops it
    assert copy.copy(br).problem is problem and copy.deepcopy(br).problem is problem
    assert copy.deepcopy(br).peak().value == pk.value
    other = ch.FRFProblem(res, res.system.p(N0=1000.0), 548.0, 552.0)
    with pytest.raises(ValueError, match="other parameters"):
        back.peak(problem=other)
    with pytest.raises(ValueError, match="not a record of the problem"):
        # the rebuilt problem has the default records only: a custom measure must be given
        ch.trace_frf(res, p, 548.0, 552.0, options=QUIET,
                     measure=ch.measure("rms", group="tip")).peak(problem=res)


def test_counters_count_the_work(cyclic_small, tmp_path):
    """Every residual evaluation of the trace is counted (a counting residual agrees
    exactly); a Newton iteration factors once, a tangent at most once more."""
    res = Counting(cyclic_small)
    p = cyclic_small.system.p()
    for solver in ("pseudo", "paper"):
        res.calls = 0
        br = ch.trace_frf(res, p, 548.0, 552.0, solver=solver, options=QUIET)
        c = br.counters
        assert set(c) == {"residual_evaluations", "factorizations", "newton_iterations",
                          "krylov_iterations"}
        assert c["krylov_iterations"] == 0                 # the small systems keep one LU a step
        assert c["residual_evaluations"] == res.calls
        assert c["newton_iterations"] >= br.newton_iterations.sum()
        # each Newton run evaluates once more than it iterates; each accepted point ran one
        assert c["residual_evaluations"] >= c["newton_iterations"] + br.n_points
        assert c["newton_iterations"] <= c["factorizations"] <= c["newton_iterations"] \
            + br.n_points
    assert br.metadata()["counters"] == c and br.metadata()["success"] is True
    br.save(tmp_path / "b.npz")
    assert ch.Branch.load(tmp_path / "b.npz").counters == c


def test_plotting_never_solves(cyclic_small, tmp_path):
    pytest.importorskip("matplotlib")
    from casadi_hbm import plot
    res = Counting(cyclic_small)
    br = ch.trace_frf(res, cyclic_small.system.p(), 548.0, 552.0, options=QUIET)
    pk = br.peak()
    res.calls = 0
    plot.frf([br], ["a"], path=tmp_path / "a.png")
    plot.frf([br], ["a"], path=tmp_path / "b.png", peaks=[pk])
    plot.frf([br, br], path=tmp_path / "c.png", peaks=[None, (pk.value, pk.f_hz)])
    assert res.calls == 0 and (tmp_path / "b.png").stat().st_size > 1000
    with pytest.raises(ValueError, match="one entry per branch"):
        plot.frf([br], path=tmp_path / "d.png", peaks=[pk, pk])
