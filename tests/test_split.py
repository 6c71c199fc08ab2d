"""Adaptive X_0 splitting (engine.reach.split.AdaptiveSplitOptions): proofs only from proved cells
that cover X_0, violations only from confirmed runs, unknown at the limits.

The proved case is ARCH-COMP ACC over 8 periods with boxed network remainders
(``symbolic_remainders=False``): X_0 whole stops after period 6 (the abstraction widens
over the 20 m of x1), a few bisections prove it.  (With symbolic remainders, the
default, X_0 whole proves it: that verifier needs no split here.)
"""

import numpy as np
import pytest

from engine.controllers import LinearController
from engine.problem import ReachAvoidProblem
from engine.reach import PROVED, UNKNOWN, VIOLATED, AdaptiveSplitOptions, TaylorReachOptions, verify
from engine.sets import Box
from engine.simulate import property_violations, rollout
from engine.system import System
from scenes import get_scene

BASE = TaylorReachOptions(order=3, substeps=1, symbolic_remainders=False)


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
