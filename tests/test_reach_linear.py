"""The exact affine verifier against independent simulation (scipy RK45, tight tolerances).

Soundness: every simulated state, recorded densely inside each control period,
lies in that period's time-interval set, and every sampling-instant state in its
time-point set.  Exactness: the vertex trajectories of X_0 lie on the boundary of
the time-point sets, so the sets are no larger than the true reachable sets.
"""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from engine.controllers import LinearController
from engine.problem import ReachAvoidProblem
from engine.reach import REACH_AVOID, UNKNOWN, UNSAFE, AffineReachOptions, verify
from engine.sets import Box, HalfSpace, Polytope
from engine.simulate import rollout
from scenes.acc import make_problem, make_system

# RK45 at rtol = atol = 1e-10 on states of size ~150 is accurate to ~1e-7;
# containment is checked with this allowance for the *simulator's* error.
SIM_TOL = 1e-6


def _initial_states(box: Box, n: int, seed: int) -> np.ndarray:
    """Random interior points plus the corners and edge midpoints (the extreme starts)."""
    rng = np.random.default_rng(seed)
    corners = box.vertices()
    mids = 0.5 * (corners + np.roll(corners, 1, axis=0))
    return np.vstack([corners, mids, box.lo + rng.random((n, box.dim)) * (box.hi - box.lo)])


def _assert_enclosed(problem, fp, ctrl, x0s, substeps=25):
    traj = rollout(problem.system, ctrl, x0s, fp.flowpipe.horizon, substeps=substeps, method="scipy")
    for k in range(fp.flowpipe.horizon):
        seg = traj.states[:, k * substeps : (k + 1) * substeps + 1].reshape(-1, problem.system.n)
        inside = fp.flowpipe.time_interval_sets[k].contains_points(seg, tol=SIM_TOL)
        assert inside.all(), f"period {k}: {np.count_nonzero(~inside)} simulated states outside the time-interval set"
    for k in range(fp.flowpipe.horizon + 1):
        pts = traj.samples[:, k]
        inside = fp.flowpipe.time_point_sets[k].contains_points(pts, tol=SIM_TOL)
        assert inside.all(), f"step {k}: {np.count_nonzero(~inside)} sampled states outside the time-point set"


def _verify(problem, ctrl, **opts):
    return verify(problem, ctrl, AffineReachOptions(**opts))


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    theta1=st.floats(-1.0, 4.0),
    theta2=st.floats(-12.0, 1.0),
    bias=st.floats(-20.0, 20.0),
    horizon=st.integers(5, 25),
    substeps=st.sampled_from([1, 2, 4]),
)
def test_trajectories_lie_in_computed_sets(theta1, theta2, bias, horizon, substeps):
    problem = make_problem(horizon)
    ctrl = LinearController([[theta1, theta2]], [bias])
    fp = _verify(problem, ctrl, substeps=substeps, blowup=1e30)
    assert fp.flowpipe.horizon == horizon
    _assert_enclosed(problem, fp, ctrl, _initial_states(problem.x0, 1500, seed=horizon))


def test_full_horizon_thousands_of_trajectories(acc):
    """The paper's learned controller over the scene's whole horizon, 2,000 runs."""
    ctrl = LinearController([[0.868, -3.035]])
    fp = _verify(acc.problem, ctrl)
    assert fp.verdict.kind == REACH_AVOID
    _assert_enclosed(acc.problem, fp, ctrl, _initial_states(acc.problem.x0, 2000, seed=1), substeps=20)


def test_polytope_initial_set_and_box_unsafe():
    """A triangular X_0 and a bounded unsafe box: the general (LP / shapely) paths."""
    problem = ReachAvoidProblem(
        system=make_system(),
        x0=Polytope([[122, 48], [124, 48], [123, 52]]),
        unsafe=Box([100, 30], [120, 45]),
        goal=Box([145, 39.5], [155, 40.5]),
        horizon=30,
    )
    ctrl = LinearController([[1.5, -5.0]])
    fp = _verify(problem, ctrl)
    rng = np.random.default_rng(0)
    w = rng.dirichlet(np.ones(3), size=800)
    x0s = np.vstack([problem.x0.vertices(), w @ problem.x0.vertices()])
    _assert_enclosed(problem, fp, ctrl, x0s)


def test_time_point_sets_are_exact(acc):
    """Each time-point set is the hull of the simulated corner trajectories: no over-approximation."""
    ctrl = LinearController([[0.868, -3.035]])
    fp = _verify(acc.problem, ctrl)
    traj = rollout(acc.problem.system, ctrl, acc.problem.x0.vertices(), fp.flowpipe.horizon, method="scipy")
    for k in range(fp.flowpipe.horizon + 1):
        verts = fp.flowpipe.time_point_sets[k].vertices()
        sims = traj.samples[:, k]
        gap = np.linalg.norm(verts[:, None, :] - sims[None, :, :], axis=2).min(axis=1)
        assert gap.max() < 1e-5, f"step {k}: a vertex of the set is {gap.max():.2e} from every simulated corner"


def test_hull_of_time_points_is_not_an_enclosure():
    """Why the time-interval sets exist: between samples states leave conv(X_k ∪ X_k+1)."""
    problem = make_problem(10)
    ctrl = LinearController([[3.0, -12.0]])  # stiff braking: strongly curved trajectories
    fp = _verify(problem, ctrl)
    traj = rollout(problem.system, ctrl, problem.x0.vertices(), 10, substeps=40, method="scipy")
    escaped = 0
    for k in range(10):
        hull = Polytope(np.vstack([fp.flowpipe.time_point_sets[k].vertices(), fp.flowpipe.time_point_sets[k + 1].vertices()]))
        seg = traj.states[:, k * 40 : (k + 1) * 40 + 1].reshape(-1, 2)
        escaped += np.count_nonzero(~hull.contains_points(seg, tol=1e-9))
        assert fp.flowpipe.time_interval_sets[k].contains_points(seg, tol=SIM_TOL).all()
    assert escaped > 0


def test_verdicts(acc):
    proved = verify(acc.problem, LinearController([[0.868, -3.035]]))
    assert proved.verdict.kind == REACH_AVOID and proved.verdict.goal_step is not None
    assert acc.problem.goal.contains_points(proved.flowpipe.time_point_sets[proved.verdict.goal_step].vertices()).all()

    # Unsafe: the counterexample is real; an independent simulation from it enters s <= 120.
    bad = LinearController([[0.1, 0.0]])
    fp = verify(acc.problem, bad)
    assert fp.verdict.kind == UNSAFE
    assert acc.problem.x0.contains_points(fp.verdict.counterexample[None])[0]
    traj = rollout(acc.problem.system, bad, fp.verdict.counterexample[None], acc.problem.horizon, method="scipy")
    assert (traj.states[0, :, 0] <= 120).any()

    # Safe but never inside the goal: unknown, with the reason.
    lazy = LinearController([[0.0, -5.0]], [200.0])  # v -> 40, s drifts, never near 150 in time
    fp = verify(acc.problem.with_horizon(20), lazy)
    assert fp.verdict.kind == UNKNOWN
    assert "goal" in fp.verdict.reason


def test_goal_must_hold_for_all_of_x0(acc):
    """A controller whose final set only partly meets the goal is not proved."""
    ctrl = LinearController([[0.868, -3.035]])
    fp = verify(acc.problem.with_horizon(60), ctrl)  # not yet converged into the goal
    assert fp.verdict.kind != REACH_AVOID
    assert fp.verdict.goal_step is None


def test_divergent_loop_stops_with_partial_flowpipe(acc):
    # v' = 2.8 v - 200 from v = 50: v -> -inf, s -> +inf (safe, but unstable)
    fp = verify(acc.problem, LinearController([[0.0, 3.0]], [-200.0]))
    assert fp.verdict.kind == UNKNOWN
    assert fp.flowpipe.horizon < acc.problem.horizon
    assert "diverges" in fp.verdict.reason
    assert np.isfinite(np.concatenate([s.points for s in fp.flowpipe.time_interval_sets])).all()


def test_json_export_lists_vertices(acc):
    fp = verify(acc.problem, LinearController([[0.868, -3.035]]))
    obj = fp.to_json()
    assert len(obj["time_point_sets"]) == acc.problem.horizon + 1
    assert len(obj["time_interval_sets"]) == acc.problem.horizon
    assert all(len(v) >= 3 and len(v[0]) == 2 for v in obj["time_interval_sets"])


def test_halfspace_helpers_agree_with_generic_path():
    """The vectorised half-space safety check and the shapely/LP path give one answer."""
    sysm = make_system()
    box_unsafe = Box([0, 0], [120, 100])  # the half-space s <= 120 within the states seen
    for theta in ([[0.868, -3.035]], [[0.2, -0.5]], [[1.0, -1.0]]):
        ctrl = LinearController(theta)
        a = verify(ReachAvoidProblem(sysm, Box([122, 48], [124, 52]), HalfSpace([1, 0], 120), Box([145, 39.5], [155, 40.5]), 40), ctrl)
        b = verify(ReachAvoidProblem(sysm, Box([122, 48], [124, 52]), box_unsafe, Box([145, 39.5], [155, 40.5]), 40), ctrl)
        assert a.verdict.unsafe_step == b.verdict.unsafe_step


def test_counterexample_from_the_interior_of_x0():
    """A tiny unsafe box hit only by interior trajectories: the LP finds one, scipy confirms it."""
    sysm = make_system()
    ctrl = LinearController([[0.5, -2.0]])
    centre = rollout(sysm, ctrl, [[123.0, 50.0]], 2, substeps=20, method="scipy").states[0, 27]  # t = 0.135
    unsafe = Box(centre - 0.005, centre + 0.005)
    problem = ReachAvoidProblem(sysm, Box([122, 48], [124, 52]), unsafe, Box([145, 39.5], [155, 40.5]), 30)
    corners = rollout(sysm, ctrl, problem.x0.vertices(), 30, substeps=40, method="scipy")
    assert not unsafe.contains_points(corners.states).any()  # no vertex start is a witness
    fp = verify(problem, ctrl)
    assert fp.verdict.kind == UNSAFE
    x0 = fp.verdict.counterexample
    assert problem.x0.contains_points(x0[None])[0]
    traj = rollout(sysm, ctrl, x0[None], 30, substeps=200, method="scipy")
    assert unsafe.contains_points(traj.states[0]).any()


def test_time_point_sets_hold_float_states_with_no_tolerance(acc):
    """Outward rounding: states simulated in floating point (a different float path: per-period
    matrix exponentials instead of the composed maps) lie inside the time-point sets with no
    allowance at all.  Without the rounding (``rounding=0``) they do not lie in the sets'
    points: some leave the points' coordinate ranges (an exact comparison, no hull involved;
    the polytopes' own hulls lie a rounding allowance outside their points, see
    ``engine.sets.sound_hull``, so they would hide it)."""
    ctrl = LinearController([[0.868, -3.035]])
    x0s = _initial_states(acc.problem.x0, 300, seed=3)
    traj = rollout(acc.problem.system, ctrl, x0s, acc.problem.horizon, substeps=1, method="exact")
    outside, escapes = {}, {}
    for rounding in (1e-9, 0.0):
        fp = _verify(acc.problem, ctrl, rounding=rounding)
        sets = fp.flowpipe.time_point_sets
        outside[rounding] = sum(
            int(np.count_nonzero(~sets[k].contains_points(traj.samples[:, k], tol=0.0)))
            for k in range(fp.flowpipe.horizon + 1)
        )
        escapes[rounding] = sum(
            int(np.count_nonzero(np.any((traj.samples[:, k] < sets[k].points.min(axis=0))
                                        | (traj.samples[:, k] > sets[k].points.max(axis=0)), axis=1)))
            for k in range(fp.flowpipe.horizon + 1)
        )
    assert outside[1e-9] == 0 and escapes[1e-9] == 0
    assert escapes[0.0] > 0
