"""Property kinds beyond reach-avoid: stay inside a safe set, windowed conditions, conjunctions.

Small hand-made problems with known answers on the rotation x1' = x2, x2' = -x1
(+ u, u = 0): every run keeps its radius, so which boxes it stays in and when it
crosses x1 = 0.5 are known in closed form (x(t) = R(t) x0).
"""

import numpy as np
import pytest

from engine.controllers import LinearController
from engine.metrics import geometric_distances
from engine.problem import AVOID, INSIDE, Condition, ProblemError, ReachAvoidProblem
from engine.reach import PROVED, UNKNOWN, VIOLATED, TaylorReachOptions, verify
from engine.sets import Box, HalfSpace
from engine.simulate import property_miss, rollout, simulate
from engine.system import System

X0 = Box([0.9, -0.05], [1.0, 0.05])
CTRL = LinearController([[0.0, 0.0]])
OPTS = TaylorReachOptions(order=5, substeps=2)
R_MAX = float(np.hypot(1.0, 0.05))  # the largest radius in X_0


def _rot(x, u, ops):
    return ops.stack([x[..., 1], -x[..., 0] + u[..., 0]])


SYSTEM = System(2, 1, 0.25, _rot)


def _problem(**kw):
    kw.setdefault("goal", None)
    return ReachAvoidProblem(SYSTEM, X0, kw.pop("unsafe", None), horizon=8, **kw)


def _exact(x0, t):
    c, s = np.cos(t), np.sin(t)
    return np.array([c * x0[0] + s * x0[1], -s * x0[0] + c * x0[1]])


def _dense_inside(res, p, n=200):
    """Dense runs lie in every time-interval set (the enclosure the verdict is read from)."""
    x0s = np.vstack([p.x0.vertices(), p.x0.sample(n, seed=3)])
    traj = rollout(p.system, CTRL, x0s, p.horizon, substeps=20, method="scipy", rtol=1e-10, atol=1e-12)
    for k, s in enumerate(res.flowpipe.time_interval_sets):
        seg = traj.states[:, k * 20 : (k + 1) * 20 + 1].reshape(-1, 2)
        assert s.contains_points(seg, tol=1e-8).all(), k


def test_stay_inside_proved_violated_unknown():
    proved = verify(_problem(safe=Box([-1.2, -1.2], [1.2, 1.2])), CTRL, OPTS)
    assert proved.verdict.kind == PROVED and proved.proved and not proved.violated, proved.verdict.reason
    _dense_inside(proved, _problem(safe=Box([-1.2, -1.2], [1.2, 1.2])))

    p = _problem(safe=Box([-1.2, -0.5], [1.2, 1.2]))  # every run reaches x2 = -0.85 before t = 1.2
    bad = verify(p, CTRL, OPTS)
    assert bad.verdict.kind == VIOLATED and bad.violated, bad.verdict.reason
    x0 = bad.verdict.counterexample
    assert X0.contains_points(x0[None]).all()
    t = np.linspace(0, 2.0, 2001)
    assert min(_exact(x0, tt)[1] for tt in t) < -0.5  # the closed form confirms it
    assert "leaves the safe set" in bad.verdict.reason

    # a box the runs never leave (radius <= R_MAX) but which the enclosure cannot fit in
    tight = verify(_problem(safe=Box([-R_MAX - 2e-4] * 2, [R_MAX + 2e-4] * 2)), CTRL, OPTS)
    assert tight.verdict.kind == UNKNOWN and "stay-inside" in tight.verdict.reason, tight.verdict.reason
    assert tight.verdict.unsafe_step == 0


def test_half_space_safe_set_and_distance_metric():
    # x1 <= 1.1 always (a half-space); the tube's distance to violating it is about 1.1 - R_MAX
    p = _problem(safe=HalfSpace([1.0, 0.0], 1.1))
    res = verify(p, CTRL, OPTS)
    assert res.verdict.kind == PROVED
    d = geometric_distances(p, res.flowpipe)
    assert d["d_g"] == 0.0
    slack = np.sqrt(d["d_u"])
    assert 0.0 < slack <= 1.1 - R_MAX + 1e-9 and slack > 1.1 - R_MAX - 0.02
    bad = _problem(safe=HalfSpace([1.0, 0.0], 0.95))
    d_bad = geometric_distances(bad, verify(bad, CTRL, OPTS).flowpipe)
    assert d_bad["d_u"] < 0  # the tube leaves it: the term says how deep


def test_windowed_conditions():
    inside = Box([0.5, -1.0], [1.1, 1.0])
    early = verify(_problem(conditions=(Condition(INSIDE, inside, 0.0, 0.5),)), CTRL, OPTS)
    assert early.verdict.kind == PROVED, early.verdict.reason
    # x1(t) = cos t x1 + sin t x2 drops below 0.5 before t = 1.1 for every x0
    late = verify(_problem(conditions=(Condition(INSIDE, inside, 0.5, 2.0),)), CTRL, OPTS)
    assert late.verdict.kind == VIOLATED, late.verdict.reason
    x0 = late.verdict.counterexample
    assert any(_exact(x0, t)[0] < 0.5 for t in np.linspace(0.5, 2.0, 1501))
    # x1 > 0 for t <= 1 (cos 1 * 0.9 - sin 1 * 0.05 > 0): the region x1 <= 0 is avoided then, not later
    avoid = Box([-2.0, -2.0], [0.0, 2.0])
    assert verify(_problem(conditions=(Condition(AVOID, avoid, 0.0, 1.0),)), CTRL, OPTS).verdict.kind == PROVED
    later = verify(_problem(conditions=(Condition(AVOID, avoid, 1.0, 2.0),)), CTRL, OPTS)
    assert later.verdict.kind == VIOLATED and "is not outside" in later.verdict.reason


def test_window_on_the_grid_checks_the_time_point_set():
    c = Condition(INSIDE, Box([0, 0], [1, 1]), 0.5, 1.0)
    assert c.periods(0.25, 8) == [2, 3] and c.instants(0.25, 8) == [2, 3, 4]
    c2 = Condition(INSIDE, Box([0, 0], [1, 1]), 0.6, 0.6)
    assert c2.periods(0.25, 8) == [2] and c2.instants(0.25, 8) == []


def test_conjunction_and_kind_names():
    p = _problem(safe=Box([-1.2, -1.2], [1.2, 1.2]), conditions=(Condition(AVOID, Box([-2, -2], [0, 2]), 0.0, 1.0),),
                 goal=Box([-1.2, -1.2], [0.2, 0.0]), goal_at="last-step")
    assert p.kind == "stay-inside & window & reach" and not p.classic
    res = verify(p, CTRL, OPTS)
    assert res.verdict.kind == PROVED and res.verdict.goal_step == 8
    # the same with a goal the runs miss: one false part makes the conjunction violated
    miss = _problem(safe=Box([-1.2, -1.2], [1.2, 1.2]), goal=Box([0.5, -1.2], [1.2, 0.0]), goal_at="last-step")
    v = verify(miss, CTRL, OPTS)
    assert v.verdict.kind == VIOLATED and "misses the goal" in v.verdict.reason
    end = _exact(v.verdict.counterexample, 2.0)
    assert end[0] < 0.5
    sim = simulate(miss, CTRL, n=64)
    assert sim.safe_rate == 1.0 and sim.goal_rate == 0.0


def test_property_miss_confirms_only_real_violations():
    p = _problem(safe=Box([-1.2, -1.2], [1.2, 1.2]))
    assert property_miss(p, CTRL, X0.sample(50, seed=1)) is None
    q = _problem(safe=Box([-1.2, -1.2], [0.99, 1.2]))  # the corner (1, 0.05) starts outside
    found = property_miss(q, CTRL, np.array([[0.9, 0.0], [1.0, 0.05]]))
    assert found is not None and np.allclose(found[0], [1.0, 0.05]) and found[2] == 0.0


def test_bad_property_data():
    with pytest.raises(ProblemError, match="property is empty"):
        _problem()
    with pytest.raises(ProblemError, match="after the horizon"):
        _problem(conditions=(Condition(INSIDE, Box([0, 0], [1, 1]), 0.5, 3.0),))
    with pytest.raises(ProblemError, match="start <= end"):
        Condition(INSIDE, Box([0, 0], [1, 1]), 1.0, 0.5)
    with pytest.raises(ProblemError, match="kind"):
        Condition("near", Box([0, 0], [1, 1]), 0.0, 0.5)
    with pytest.raises(ProblemError, match="3-dimensional"):
        _problem(safe=Box([0, 0, 0], [1, 1, 1]))


def test_split_options_cover_x0_and_combine_verdicts():
    from engine.reach import SplitReachOptions

    split = SplitReachOptions(OPTS, (2, 3))
    cells = split.boxes(X0)
    assert len(cells) == 6 and sum(c.volume for c in cells) == pytest.approx(X0.volume)
    assert np.allclose(np.min([c.lo for c in cells], axis=0), X0.lo) and np.allclose(np.max([c.hi for c in cells], axis=0), X0.hi)
    ok = verify(_problem(safe=Box([-1.2, -1.2], [1.2, 1.2])), CTRL, split)
    assert ok.verdict.kind == PROVED and "each of the 6 cells" in ok.verdict.reason
    assert ok.flowpipe.horizon == 8
    bad = verify(_problem(safe=Box([-1.2, -0.5], [1.2, 1.2])), CTRL, split)
    assert bad.verdict.kind == VIOLATED and X0.contains_points(bad.verdict.counterexample[None]).all()
    with pytest.raises(ValueError, match="2-dimensional"):
        verify(_problem(safe=Box([-1.2, -1.2], [1.2, 1.2])), CTRL, SplitReachOptions(OPTS, (2, 2, 2)))


def test_split_options_without_counterexample_search_keep_the_proof_and_skip_the_search():
    """The learner's perturbed verifications turn the search off with ``replace(options, counterexample=False)``."""
    from dataclasses import replace

    from engine.reach import SplitReachOptions

    fast = replace(SplitReachOptions(OPTS, (2, 1)), counterexample=False)
    ok = verify(_problem(safe=Box([-1.2, -1.2], [1.2, 1.2])), CTRL, fast)
    assert ok.verdict.kind == PROVED
    bad = verify(_problem(safe=Box([-1.2, -0.5], [1.2, 1.2])), CTRL, fast)
    assert bad.verdict.kind == UNKNOWN and bad.verdict.counterexample is None  # met, but no search: not "violated"


def test_without_counterexample_reaches_through_wrappers():
    from engine.reach import AdaptiveSplitOptions, SplitReachOptions, without_counterexample

    assert without_counterexample(OPTS).counterexample is False and OPTS.counterexample is True
    assert without_counterexample(SplitReachOptions(OPTS, (2, 1))).counterexample is False
    nested = without_counterexample(AdaptiveSplitOptions(SplitReachOptions(OPTS, (2, 1))))
    assert nested.base.counterexample is False and nested.base.base.counterexample is True  # the wrapper's own setting
    assert without_counterexample(None) is None


def test_nonlinear_constraint_checked_on_boxes_and_taylor_models():
    from engine.problem import Constraint

    def radius(limit):
        return Constraint(lambda x, ops: ops.sqrt(x[..., 0] ** 2 + x[..., 1] ** 2) - limit, f"|x| <= {limit}")

    ok = verify(_problem(constraints=(radius(1.2),)), CTRL, OPTS)
    assert ok.verdict.kind == PROVED and _problem(constraints=(radius(1.2),)).kind == "constraint"
    bad = verify(_problem(constraints=(radius(0.95),)), CTRL, OPTS)  # X_0's far corners start outside
    assert bad.verdict.kind == VIOLATED and "violates the constraint |x| <= 0.95" in bad.verdict.reason
    assert np.hypot(*bad.verdict.counterexample) > 0.95
    # the runs keep |x| <= R_MAX, but a box around an arc of the circle reaches past it:
    # the box check fails there, and g on the period's Taylor models proves it
    from engine.properties import constraint_holds as _constraint_holds

    p = _problem(constraints=(radius(R_MAX + 1e-3),))
    res = verify(p, CTRL, OPTS)
    assert res.verdict.kind == PROVED, res.verdict.reason
    boxes = [_constraint_holds(p.constraints[0], s) for s in res.flowpipe.time_interval_sets]
    assert not any(boxes)  # every period's box reaches past R_MAX + 1e-3
    _dense_inside(res, p)
    x0s = np.vstack([X0.vertices(), X0.sample(500, seed=8)])
    traj = rollout(SYSTEM, CTRL, x0s, p.horizon, substeps=20, method="scipy", rtol=1e-10, atol=1e-12)
    assert np.hypot(traj.states[..., 0], traj.states[..., 1]).max() <= R_MAX + 1e-9  # nothing proved is violated
    # a form of the same sign for the models (|x|^2 - limit^2) proves it as well; a non-function is refused
    sq = Constraint(radius(R_MAX + 1e-3).g, "squared", g_models=lambda x, ops: x[..., 0] ** 2 + x[..., 1] ** 2 - (R_MAX + 1e-3) ** 2)
    assert verify(_problem(constraints=(sq,)), CTRL, OPTS).verdict.kind == PROVED
    with pytest.raises(ProblemError, match="g_models"):
        Constraint(radius(1.0).g, g_models=1.0)
    # just inside the largest radius: X_0's far corner starts outside, a confirmed violation
    tight = verify(_problem(constraints=(radius(R_MAX - 1e-4),)), CTRL, OPTS)
    assert tight.verdict.kind == VIOLATED and np.hypot(*tight.verdict.counterexample) > R_MAX - 1e-4


def _parabola():
    """x(xi) = (xi, xi - xi^2) on xi in [-1, 1]: x2 ranges over [-2, 0.25], its monomial bound is [-2, 1]."""
    from engine.arith.taylor import space

    sp = space(1, 3)
    xi = sp.variables()[0]
    from engine.arith.taylor import TM

    return TM.stack([xi, xi - xi * xi])


def test_model_checks_bound_each_inequality_by_branch_and_bound():
    from engine.properties import models_inside as _models_inside, models_miss as _models_miss

    x = _parabola()
    assert x[1].range().hi == pytest.approx(1.0)  # the monomial bound: a box check would see x2 up to 1
    xi = np.linspace(-1, 1, 20001)
    top = float((xi - xi**2).max())
    assert top == pytest.approx(0.25)
    # inside: true where every value is, false as soon as one value is outside (sound both ways)
    lo1, hi1 = -1.0 - 1e-9, 1.0 + 1e-9  # x1 = xi reaches +-1: a face exactly there is not proved (rounding)
    assert _models_inside(Box([lo1, -2.0 - 1e-9], [hi1, 0.3]), [x])
    assert not _models_inside(Box([lo1, -2.0 - 1e-9], [hi1, top - 1e-3]), [x])
    assert not _models_inside(Box([-0.9, -2.0 - 1e-9], [hi1, 0.3]), [x])  # x1 = -1 is outside
    assert _models_inside(HalfSpace([0.0, 2.0], 0.6), [x])  # 2 x2 <= 0.6, the form normalised
    assert not _models_inside(HalfSpace([0.0, 2.0], 2 * top - 1e-3), [x])
    # miss: some inequality of the region is violated by every value
    assert _models_miss(Box([-1.0, 0.3], [1.0, 2.0]), [x])
    assert not _models_miss(Box([-1.0, top - 1e-3], [1.0, 2.0]), [x])
    assert not _models_miss(Box([0.4, 0.2], [0.6, 2.0]), [x])  # x(0.5) = (0.5, 0.25) is in it
    assert _models_miss(Box([0.4, 0.26 + 0.03], [0.6, 2.0]), [x]) and not _models_miss(Box([-2, -3], [2, 3]), [x])


def test_stay_inside_falls_back_on_the_flow_models():
    """A box 1e-3 around the runs' largest radius: no period's set fits in it (the polytope
    check alone leaves it unknown), the sub-steps' flow models bounded by branch and bound do;
    dense runs stay in it and in every set.  A box the runs leave is never proved."""
    import engine.properties as result

    p = _problem(safe=Box([-R_MAX - 1e-3] * 2, [R_MAX + 1e-3] * 2))
    res = verify(p, CTRL, OPTS)
    assert res.verdict.kind == PROVED, res.verdict.reason
    _dense_inside(res, p)
    x0s = np.vstack([X0.vertices(), X0.sample(500, seed=8)])
    traj = rollout(SYSTEM, CTRL, x0s, p.horizon, substeps=20, method="scipy", rtol=1e-10, atol=1e-12)
    assert np.abs(traj.states).max() <= R_MAX + 1e-9
    from engine.sets import contains

    assert not any(contains(p.safe, s) for s in res.flowpipe.time_interval_sets[:1])
    orig = result.models_inside
    try:
        result.models_inside = lambda region, models: False
        assert verify(p, CTRL, OPTS).verdict.kind == UNKNOWN
    finally:
        result.models_inside = orig
    # the runs reach |x1| = R_MAX (X_0's corner (1, 0.05) turns onto the x1 axis): just inside it, violated
    bad = verify(_problem(safe=Box([-R_MAX + 1e-4] * 2, [R_MAX - 1e-4] * 2)), CTRL, OPTS)
    assert bad.verdict.kind == VIOLATED, bad.verdict.reason


def test_windowed_conditions_fall_back_on_the_models():
    """An inside-window whose region hugs the runs: proved by the models where the sets fail, and
    an avoid-window just beyond the runs' reach likewise; both agree with the closed form."""
    import engine.properties as result

    region = Box([-R_MAX - 1e-3] * 2, [R_MAX + 1e-3] * 2)
    p = _problem(conditions=(Condition(INSIDE, region, 0.5, 1.5),))
    res = verify(p, CTRL, OPTS)
    assert res.verdict.kind == PROVED, res.verdict.reason
    # outside the disc of radius R_MAX around the origin, past x1 = R_MAX + 1e-3: avoided for t in [0, 2]
    far = Box([R_MAX + 1e-3, -2.0], [3.0, 2.0])
    q = _problem(conditions=(Condition(AVOID, far, 0.0, 2.0),))
    assert verify(q, CTRL, OPTS).verdict.kind == PROVED
    orig_in, orig_miss = result.models_inside, result.models_miss
    try:
        result.models_inside = result.models_miss = lambda region, models: False
        assert verify(p, CTRL, OPTS).verdict.kind == UNKNOWN
        assert verify(q, CTRL, OPTS).verdict.kind == UNKNOWN
    finally:
        result.models_inside, result.models_miss = orig_in, orig_miss
    t = np.linspace(0, 2.0, 4001)
    pts = np.array([_exact(x0, tt) for x0 in X0.vertices() for tt in t])
    assert pts[:, 0].max() <= R_MAX + 1e-9 and np.abs(pts).max() <= R_MAX + 1e-9
