"""Hulls of flat and nearly flat point sets lose no point (engine.sets.sound_hull).

Qhull alone, fed such a set, returns facets that leave real extreme points outside (NAV's
time-point set at t = 0.4, where the saturated control makes x3 = -0.4 up to rounding,
missed 236 of 533 simulated states by up to 6e-4).  Every check here is exact: a float is a
rational, and tests/exact.py decides containment in rationals (the H-representation row
by row, the V-representation by an exact linear program).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import special_ortho_group

from engine.sets import Box, Polytope, contains, sound_hull
from exact import in_hull, rows_hold


def _embedded(points_k: np.ndarray, n: int, noise: float, seed: int) -> np.ndarray:
    """Points of R^k placed in R^n by a random rotation and offset, with ``noise`` off the subspace."""
    rng = np.random.default_rng(seed)
    m, k = points_k.shape
    Q = special_ortho_group.rvs(n, random_state=seed) if n > 1 else np.eye(1)
    lifted = np.hstack([points_k, noise * rng.standard_normal((m, n - k))])
    return lifted @ Q.T + rng.uniform(-3.0, 3.0, size=n)


def _assert_holds(P: np.ndarray):
    h = sound_hull(P)
    assert rows_hold(h.A, h.b, P).all(), "a point violates the H-representation"
    inside = in_hull(P, h.vertices)
    assert inside.all(), f"{np.count_nonzero(~inside)} of {len(P)} points outside the hull of the vertices"
    return h


CASES = [(n, d, noise) for n in (2, 3, 4, 6, 8, 12) for d in (1, 2, 3) if d < n
         for noise in (0.0, 1e-15, 1e-13, 1e-11, 1e-9)]


@pytest.mark.parametrize("n,d,noise", CASES)
def test_every_point_of_a_flat_cloud_is_inside_both_representations(n, d, noise):
    k = n - d
    rng = np.random.default_rng(100 * n + 10 * d)
    m = 3 * (k + 1) if k < 6 else k + 4
    P = _embedded(rng.uniform(-1.0, 1.0, size=(m, k)), n, noise, seed=n * d)
    h = _assert_holds(P)
    assert h.rank <= n
    if noise <= 1e-9:  # below the 1e-7 resolution: the thin directions are seen as thin
        assert h.rank == k and h.volume == 0.0 and Polytope(P).flat


@pytest.mark.parametrize("shape", ["segment", "square", "simplex"])
@pytest.mark.parametrize("n", [3, 5, 7])
def test_exact_low_dimensional_shapes_embedded(shape, n):
    """Segments, squares and simplices with points on their edges and inside, no noise."""
    rng = np.random.default_rng(n)
    if shape == "segment":
        base = np.array([[0.0], [1.0]])
    elif shape == "square":
        base = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    else:
        base = np.vstack([np.zeros(3), np.eye(3)])
    w = rng.dirichlet(np.ones(len(base)), size=10)
    edge = np.array([t * base[0] + (1 - t) * base[-1] for t in rng.uniform(size=4)])
    pts = np.vstack([base, w @ base, edge, base.mean(axis=0)])
    P = _embedded(pts, n, 0.0, seed=7 * n)
    h = _assert_holds(P)
    assert h.rank == base.shape[1]
    # the hull is thin: it reaches no farther than a rounding allowance off the subspace
    assert np.abs(h.vertices - P.mean(axis=0)).max() <= np.abs(P - P.mean(axis=0)).max() * (1 + 1e-9) + 1e-12


def test_single_points_and_repeated_points():
    for n in (1, 2, 5):
        P = np.repeat(np.linspace(-2, 3, n)[None], 5, axis=0)
        h = _assert_holds(P)
        assert h.rank == 0 and h.volume == 0.0
    zero = np.zeros((3, 4))
    assert rows_hold(*Polytope(zero).halfspaces(), zero).all()


def test_full_dimensional_sets_keep_their_hull():
    rng = np.random.default_rng(4)
    for n in (2, 3, 5):
        P = rng.normal(size=(40, n))
        h = _assert_holds(P)
        assert h.rank == n
        from scipy.spatial import ConvexHull

        assert h.volume == pytest.approx(ConvexHull(P).volume, rel=1e-9)
        # not a box: a point of the bounding box outside the hull is outside the H-representation
        corner = P.max(axis=0) + 0.0
        assert not Polytope(P).contains_points(corner[None], tol=0.0)[0]


def test_the_exact_checks_see_one_ulp():
    """The helpers themselves: a vertex of the unit square nudged out by one ulp is outside."""
    V = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    out = np.array([[np.nextafter(1.0, 2.0), 0.5]])
    assert not in_hull(out, V)[0] and in_hull([[1.0, 0.5]], V)[0]
    A, b = np.array([[1.0, 0.0]]), np.array([1.0])
    assert not rows_hold(A, b, out)[0] and rows_hold(A, b, [[1.0, 0.5]])[0]
    # 0.1 + 0.2 > 0.3 in rationals of the floats, though the float sum rounds past it
    assert not rows_hold([[1.0, 1.0]], [0.30000000000000004], [[0.1, 0.2]])[0] is False


def test_a_saturated_coordinate_in_a_4d_cloud():
    """x3 = -0.4 up to 1e-13 across a 4-D cloud, as NAV's states at t = 0.4."""
    rng = np.random.default_rng(0)
    m = 300
    P = np.column_stack([3.0 + 0.08 * rng.random(m), 2.95 + 0.03 * rng.random(m),
                         -0.4 + 1e-13 * rng.standard_normal(m), 0.39 + 0.01 * rng.random(m)])
    h = _assert_holds(P)
    assert h.rank == 3


@pytest.mark.slow  # minutes: the second stage (make test-slow)
def test_nav_states_at_t_04_lie_in_the_reported_time_point_set():
    """The reported case: ``vitl verify arch-nav-point --json``'s ``time_point_sets[2]`` (t = 0.4,
    u1 saturated so x3 = -0.4) excluded 236 of these 533 simulated states by up to 6e-4, the
    run from the issue's x0 among them.  Checked exactly, against the exported vertices and
    the H-representation."""
    import json

    from engine.reach import verify
    from engine.simulate import rollout
    from scenes import get_scene

    sc = get_scene("arch-nav-point")
    p = sc.problem.with_horizon(3)
    res = verify(p, sc.controller, sc.verify_options)
    rng = np.random.default_rng(1)
    x0s = np.vstack([p.x0.lo + (p.x0.hi - p.x0.lo) * rng.random((516, 4)),
                     [[3.0996442964300512, 2.9848118571564557, 0.0, 0.0]], p.x0.vertices()])
    traj = rollout(p.system, sc.controller, x0s, 3, substeps=2, method="scipy", rtol=1e-11, atol=1e-12)
    states = traj.samples[:, 2]
    assert np.ptp(states[:, 2]) < 1e-9  # the flat direction
    assert np.allclose(states[-len(p.x0.vertices()) - 1], [3.02277865, 2.96394435, -0.4, 0.397974], atol=1e-6)
    s = res.flowpipe.time_point_sets[2]
    exported = np.array(json.loads(json.dumps(res.flowpipe.to_json()))["time_point_sets"][2])
    assert rows_hold(*s.halfspaces(), states).all()
    inside = in_hull(states, exported)
    assert inside.all(), f"{np.count_nonzero(~inside)} of {len(states)} states outside the exported set"


def test_from_halfspaces_of_a_thin_slab_holds_its_points():
    """``{x : A x <= b}`` 1e-12 thick along a slanted direction: the result holds the slab's points."""
    rng = np.random.default_rng(2)
    Q = special_ortho_group.rvs(3, random_state=2)
    A = np.vstack([Q, -Q])
    b = np.r_[1.0, 1.0, 1e-12, 1.0, 1.0, 1e-12]
    p = Polytope.from_halfspaces(A, b)
    inner = rng.uniform(-1, 1, size=(200, 3)) * [1, 1, 1e-12]
    X = inner @ Q  # Q x = inner: the slab's points (their own rounding is far below its 1e-12)
    assert rows_hold(*p.halfspaces(), X).all()
    assert in_hull(X[:20], p.vertices()).all()
    # a well-shaped one keeps its vertices (not a box)
    tri = Polytope.from_halfspaces([[-1, 0], [0, -1], [1, 1]], [0, 0, 1])
    assert len(tri.vertices()) == 3 and tri.volume == pytest.approx(0.5)
    corners = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    assert in_hull(corners, tri.vertices()).all()


def test_goal_containment_fails_for_a_flat_set_partly_outside():
    """A flat reach set (a segment in R^3, saturated in x3) with one end 1e-9 past the goal's face."""
    goal = Box([-1.0, -1.0, -1.0], [1.0, 1.0, 1.0])
    seg = np.array([[0.0, 0.0, -0.4], [1.0 + 1e-9, 0.5, -0.4]])
    cloud = np.vstack([seg, [t * seg[0] + (1 - t) * seg[1] for t in np.linspace(0, 1, 50)]])
    flat = Polytope(cloud)
    assert flat.flat
    assert not contains(goal, flat)
    assert not contains(goal.to_polytope(), flat)
    assert contains(goal, Polytope(cloud * [0.99, 1, 1]))
    # the flat set as the outer one: the end point is in it, a point beside it is not
    assert flat.contains_points(seg, tol=0.0).all()
    assert not flat.contains_points([[0.5, 0.25, -0.4 + 1e-6]], tol=0.0)[0]


@pytest.mark.parametrize("noise", [0.0, 1e-15, 1e-13, 1e-11, 1e-9])
def test_the_batched_2d_hulls_lose_no_point_either(noise):
    """The drawn polygons and the 2-D metrics take hulls from shapely (GEOS, exact orientation
    tests) rather than from :func:`sound_hull`: nearly collinear clouds lie in them exactly."""
    import shapely

    from engine.sets import hulls_2d

    rng = np.random.default_rng(int(noise * 1e15) + 3)
    clouds = []
    for _ in range(4):
        s, ang = rng.uniform(-1, 1, 40), rng.uniform(0, np.pi)
        clouds.append(np.column_stack([s * np.cos(ang), s * np.sin(ang)])
                      + noise * rng.standard_normal((40, 2)) + rng.uniform(-3, 3, 2))
    for P, g in zip(clouds, hulls_2d(clouds)):
        assert in_hull(P, shapely.get_coordinates(g)).all()


def test_a_large_cloud_whose_interior_is_pruned_before_qhull():
    """Above 2,000 points the points deep inside the hull of a few extreme ones skip Qhull and
    the facet checks; every point is still inside both representations."""
    from engine.sets import _not_deep_inside

    rng = np.random.default_rng(8)
    cells = [rng.normal(size=3) * 0.3 + rng.uniform(-0.05, 0.05, (200, 3)) for _ in range(30)]
    P = np.vstack(cells) + 2.0  # full-dimensional: the pruning sees these coordinates
    keep = _not_deep_inside(P - P.mean(axis=0), float(np.abs(P - P.mean(axis=0)).max()))
    assert 0 < keep.sum() < 0.8 * len(P)  # the pruning is at work
    h = sound_hull(P)
    assert rows_hold(h.A, h.b, P).all()
    far = np.argsort(-np.linalg.norm(P - P.mean(axis=0), axis=1))[:40]
    sample = np.random.default_rng(1).choice(len(P), 20, replace=False)
    assert in_hull(P[np.r_[far, sample]], h.vertices).all()


def test_runs_start_from_members_of_the_set_not_from_the_outward_vertices():
    """``vertices()`` lie a rounding allowance outside a thin set; ``extreme_points()`` and
    ``sample()`` (where runs and counterexamples start) are members: given points, and convex
    combinations of them."""
    rng = np.random.default_rng(5)
    P = np.column_stack([rng.uniform(0, 1, 60), 1e-4 * rng.uniform(0, 1, 60)]) + 100.0  # thin, far from 0
    p = Polytope(P)
    ext = p.extreme_points()
    assert all((P == e).all(axis=1).any() for e in ext)
    assert not in_hull(p.vertices(), P).all()  # the allowance: some vertex is outside the points' hull
    # the fan's convex combinations of given points: inside their hull (Qhull's facets of the
    # given points, a set 1e-4 thick, well within its precision) up to the combination's rounding
    from scipy.spatial import ConvexHull

    eq = ConvexHull(P).equations
    s = p.sample(200, seed=2)
    assert np.all(s @ eq[:, :-1].T + eq[:, -1] <= 1e-12)
