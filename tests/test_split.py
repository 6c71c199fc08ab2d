"""Adaptive X_0 splitting (engine.reach.split.AdaptiveSplitOptions): proofs only from proved cells
that cover X_0, violations only from confirmed runs, unknown at the limits.

The proved case is ARCH-COMP ACC over 8 periods with boxed network remainders
(``LayerwiseAbstraction(symbolic=False)``): X_0 whole stops after period 6 (the abstraction widens
over the 20 m of x1), a few bisections prove it.  (With symbolic remainders, the
default, X_0 whole proves it: that verifier needs no split here.)
"""

import numpy as np
import pytest

from engine.abstraction import LayerwiseAbstraction
from engine.controllers import LinearController
from engine.problem import ReachAvoidProblem
from engine.reach import PROVED, UNKNOWN, VIOLATED, AdaptiveSplitOptions, TaylorReachOptions, verify
from engine.sets import Box
from engine.simulate import property_violations, rollout
from engine.system import System
from scenes import get_scene

BASE = TaylorReachOptions(order=3, substeps=1, abstraction=LayerwiseAbstraction(symbolic=False))


def _acc8():
    sc = get_scene("arch-acc")
    return sc.problem.with_horizon(8), sc.controller


def test_adaptive_split_proves_what_x0_whole_does_not():
    p, ctrl = _acc8()
    whole = verify(p, ctrl, BASE)
    assert whole.verdict.kind == UNKNOWN and whole.flowpipe.horizon < 8
    res = verify(p, ctrl, AdaptiveSplitOptions(BASE))
    assert res.verdict.kind == PROVED, res.verdict.reason
    leaves = res.info["leaves"]
    assert 1 < len(leaves) == res.info["proved_cells"] <= res.info["cells"]
    assert all(kind == PROVED for _, kind in leaves)
    # the leaves are bisections of X_0: inside it, volumes summing to its volume (so they cover it)
    assert all(np.all(c.lo >= p.x0.lo) and np.all(c.hi <= p.x0.hi) for c, _ in leaves)
    flat = p.x0.hi > p.x0.lo
    vol = lambda b: float(np.prod((b.hi - b.lo)[flat]))  # noqa: E731 - X_0 is flat in x3, x6
    assert sum(vol(c) for c, _ in leaves) == pytest.approx(vol(p.x0), rel=1e-12)
    # dense runs from X_0 (500 and the corners, 20 states a period) lie in every time-interval set
    # (bounding boxes: a 6-D hull is too big to build) and none violates the proved property
    corners = p.x0.vertices()
    x0s = np.vstack([corners, p.x0.center[None], p.x0.sample(500, seed=11)])
    sub = 20
    traj = rollout(p.system, ctrl, x0s, p.horizon, substeps=sub, method="scipy", rtol=1e-10, atol=1e-12)
    assert res.flowpipe.horizon == 8
    for k, s in enumerate(res.flowpipe.time_interval_sets):
        seg = traj.states[:, k * sub : (k + 1) * sub + 1].reshape(-1, p.system.n)
        lo, hi = s.bounds()
        assert np.all((seg >= lo - 1e-7) & (seg <= hi + 1e-7)), k
    assert all(v is None for v in property_violations(p, traj))


def test_adaptive_split_stops_unknown_at_the_depth_limit():
    p, ctrl = _acc8()
    res = verify(p, ctrl, AdaptiveSplitOptions(BASE, max_depth=0))
    assert res.verdict.kind == UNKNOWN and "at the depth limit" in res.verdict.reason and res.info["cells"] == 1


def _rot(x, u, ops):
    return ops.stack([x[..., 1], -x[..., 0] + u[..., 0]])


def test_adaptive_split_violation_is_a_confirmed_run():
    """The rotation leaves ``x2 >= -0.5`` from every start: no cell proves, the failed leaf's runs confirm it."""
    p = ReachAvoidProblem(System(2, 1, 0.25, _rot), Box([0.9, -0.05], [1.0, 0.05]), None, None, horizon=8,
                          safe=Box([-1.2, -0.5], [1.2, 1.2]))
    ctrl = LinearController([[0.0, 0.0]])
    res = verify(p, ctrl, AdaptiveSplitOptions(TaylorReachOptions(order=5, substeps=2), max_depth=2))
    assert res.verdict.kind == VIOLATED and "leaves the safe set" in res.verdict.reason
    x0 = res.verdict.counterexample
    assert p.x0.contains_points(x0[None]).all()
    again = rollout(p.system, ctrl, x0[None], p.horizon, substeps=50, method="scipy", rtol=1e-11, atol=1e-12)
    assert property_violations(p, again)[0] is not None


def test_adaptive_split_bad_settings():
    with pytest.raises(ValueError, match="axis"):
        AdaptiveSplitOptions(BASE, axis="random")
    with pytest.raises(ValueError, match="max_depth"):
        AdaptiveSplitOptions(BASE, max_depth=-1)
    with pytest.raises(ValueError, match="base"):
        AdaptiveSplitOptions(object())


def test_adaptive_split_reach_avoid_counterexample_enters_the_unsafe_set():
    """A reach-avoid problem: the rotation carries every start through ``x ~ (0, -R)`` at ``t ~ pi/2``."""
    from engine.reach import UNSAFE
    from engine.simulate import first_entry

    p = ReachAvoidProblem(System(2, 1, 0.25, _rot), Box([0.9, -0.05], [1.0, 0.05]), Box([-0.2, -1.2], [0.2, -0.8]),
                          Box([-2.0, -2.0], [2.0, 2.0]), horizon=8)
    assert p.classic
    ctrl = LinearController([[0.0, 0.0]])
    res = verify(p, ctrl, AdaptiveSplitOptions(TaylorReachOptions(order=5, substeps=2), max_depth=1))
    assert res.verdict.kind == UNSAFE and "enters the unsafe set" in res.verdict.reason
    x0 = res.verdict.counterexample
    assert p.x0.contains_points(x0[None]).all() and first_entry(p, ctrl, x0[None], p.horizon) is not None


def test_a_violated_controller_is_found_after_the_grid_not_after_the_refinement():
    """Once the grid is verified with a cell not proved, X_0's corners, centre and samples are
    simulated before any bisection: the rotation that leaves ``x2 >= -0.5`` is violated after the
    grid's 4 cells (with a depth limit of 6 that would otherwise refine), the run confirmed, and the
    flowpipe covers X_0 (the grid's sets)."""
    p = ReachAvoidProblem(System(2, 1, 0.25, _rot), Box([0.9, -0.05], [1.0, 0.05]), None, None, horizon=8,
                          safe=Box([-1.2, -0.5], [1.2, 1.2]))
    ctrl = LinearController([[0.0, 0.0]])
    res = verify(p, ctrl, AdaptiveSplitOptions(TaylorReachOptions(order=5, substeps=2), cells=(2, 2), max_depth=6))
    assert res.verdict.kind == VIOLATED and "leaves the safe set" in res.verdict.reason
    assert res.info["cells"] == 4 and res.flowpipe.horizon == 8
    x0 = res.verdict.counterexample
    again = rollout(p.system, ctrl, x0[None], p.horizon, substeps=50, method="scipy", rtol=1e-11, atol=1e-12)
    assert p.x0.contains_points(x0[None]).all() and property_violations(p, again)[0] is not None
    # a safe box the enclosure cannot prove on the grid: the screen finds nothing, the refinement goes on
    ok = ReachAvoidProblem(System(2, 1, 0.25, _rot), Box([0.9, -0.05], [1.0, 0.05]), None, None, horizon=8,
                           safe=Box([-1.0016] * 2, [1.0016] * 2))  # the runs reach radius 1.00125
    res = verify(ok, ctrl, AdaptiveSplitOptions(TaylorReachOptions(order=5, substeps=2), cells=(1, 1), max_depth=3))
    assert res.verdict.kind != VIOLATED and res.info["cells"] > 1, res.verdict.reason


def test_probe_options_verify_the_first_grid_without_counterexamples():
    """The learner's perturbed verifications: an adaptive split's first grid, each cell once with
    the base and no counterexample search (a fixed cost, the same sets' cover of X_0); any other
    verifier without its counterexample search."""
    from engine.learn import Learner
    from engine.reach import SplitReachOptions, probe_options

    base = TaylorReachOptions(order=3, substeps=2)
    probe = probe_options(AdaptiveSplitOptions(base, cells=(2, 1, 3), max_depth=4))
    assert isinstance(probe, SplitReachOptions) and probe.cells == (2, 1, 3) and not probe.counterexample
    assert probe.base.counterexample is False and probe.base.substeps == 2
    assert probe_options(AdaptiveSplitOptions(base)) == TaylorReachOptions(order=3, substeps=2, counterexample=False)
    assert probe_options(base) == TaylorReachOptions(order=3, substeps=2, counterexample=False)
    sc = get_scene("arch-nav-point")
    learner = Learner(sc.problem, sc.template, sc.learn_options("geometric"), sc.initial_theta, sc.verify_options)
    assert isinstance(learner._fast, SplitReachOptions) and learner._fast.cells == sc.verify_options.cells
    p, ctrl = _acc8()
    grid = verify(p, ctrl, probe_options(AdaptiveSplitOptions(BASE, cells=(2, 1, 1, 1, 1, 1))))
    assert grid.info["cells"] == 2 and grid.verdict.reason.startswith("cell 1 of 2")  # the grid once, no bisection


def test_the_verdict_does_not_depend_on_the_clock(monkeypatch):
    """No time limit unless one is set: with the clock jumping an hour at every reading the
    split still proves; a limit set in seconds is what stops it (unknown, naming the limit)."""
    import itertools

    import engine.reach.split as split

    p, ctrl = _acc8()
    clock = itertools.count(0.0, 3600.0)
    jump = staticmethod(lambda: next(clock))  # both clocks the split reads (wall, and a cell's processor time)
    monkeypatch.setattr(split, "time", type("Clock", (), {"perf_counter": jump, "process_time": jump}))
    assert AdaptiveSplitOptions(BASE).budget_s is None
    res = verify(p, ctrl, AdaptiveSplitOptions(BASE))
    assert res.proved, res.verdict.reason
    limited = verify(p, ctrl, AdaptiveSplitOptions(BASE, budget_s=60))
    assert not limited.proved and "the time limit" in limited.verdict.reason


def test_a_grid_split_is_summarised_in_counts_and_x0_whole_is_not_a_split():
    """:func:`split_summary` (``vitl verify --json``'s ``"split"``) of a fixed grid: every cell a leaf at
    level 1, the work each cell's periods; a violated grid stops at its first cell; X_0 whole: None."""
    from engine.reach import SplitReachOptions
    from engine.reach.split import split_summary

    ctrl = LinearController([[0.0, 0.0]])
    base = TaylorReachOptions(order=5, substeps=2)
    x0 = Box([0.9, -0.05], [1.0, 0.05])
    ok = ReachAvoidProblem(System(2, 1, 0.25, _rot), x0, None, None, horizon=8, safe=Box([-1.2] * 2, [1.2] * 2))
    grid = SplitReachOptions(base, (2, 2))
    res = verify(ok, ctrl, grid)
    assert res.proved, res.verdict.reason
    summary = split_summary(res.info, leaves=True)
    cells = summary.pop("leaf_cells")
    assert summary == {"type": "split", "grid": [2, 2], "cells": 4, "proved_cells": 4, "leaves": 4, "levels": 1,
                       "work": 4 * ok.horizon}
    assert [(c["lo"], c["hi"]) for c in cells] == [(b.lo.tolist(), b.hi.tolist()) for b in grid.boxes(x0)]
    assert all(c["verdict"] == PROVED for c in cells)
    assert "leaf_cells" not in split_summary(res.info)
    bad = ReachAvoidProblem(System(2, 1, 0.25, _rot), x0, None, None, horizon=8, safe=Box([-1.2, -0.5], [1.2, 1.2]))
    res = verify(bad, ctrl, grid)
    assert res.verdict.kind == VIOLATED
    summary = split_summary(res.info, leaves=True)
    assert (summary["cells"], summary["proved_cells"], summary["leaves"]) == (1, 0, 1)
    assert summary["leaf_cells"] == [{"lo": [0.9, -0.05], "hi": [0.95, 0.0], "verdict": VIOLATED}]
    assert split_summary(verify(ok, ctrl, base).info) is None
