"""Sets: volumes, distances, intersections and sampling against hand-computed values."""

import math

import numpy as np
import pytest

from engine.sets import (
    Box,
    HalfSpace,
    Polytope,
    SetError,
    contains,
    distance,
    intersection,
    intersection_volume,
    intersects,
)


def test_box_basics():
    b = Box([0, 1], [2, 4])
    assert b.volume == 6.0
    assert b.vertices().shape == (4, 2)
    assert np.allclose(b.center, [1, 2.5])
    lo, hi = b.split(0)
    assert lo.volume + hi.volume == pytest.approx(6.0)
    assert np.allclose(lo.hi, [1, 4]) and np.allclose(hi.lo, [1, 1])


@pytest.mark.parametrize(
    "lo,hi,msg",
    [([1, 0], [0, 1], "empty"), ([0, float("nan")], [1, 1], "finite"), ([0, 0, 0], [1, 1], "length")],
)
def test_box_rejects_bad_bounds(lo, hi, msg):
    with pytest.raises(SetError, match=msg):
        Box(lo, hi)


def test_two_boxes_overlap_and_distance():
    a = Box([0, 0], [2, 2])
    b = Box([1, 1], [4, 3])
    assert intersects(a, b)
    assert intersection_volume(a, b) == pytest.approx(1.0)  # [1,2] x [1,2]
    c = Box([5, 6], [6, 7])
    assert not intersects(a, c)
    assert intersection_volume(a, c) == 0.0
    assert distance(a, c) == pytest.approx(math.hypot(3, 4))
    # a polytope copy gives the same numbers through the shapely path
    assert distance(a.to_polytope(), c.to_polytope()) == pytest.approx(5.0)
    assert intersection_volume(a.to_polytope(), b) == pytest.approx(1.0)


def test_box_and_halfspace():
    box = Box([122, 48], [124, 52])
    h = HalfSpace([1, 0], 120)  # s <= 120
    assert not intersects(box, h)
    assert distance(box, h) == pytest.approx(2.0)
    moved = Box([119, 48], [124, 52])
    assert intersects(moved, h)
    assert intersection_volume(moved, h) == pytest.approx(1.0 * 4.0)
    assert distance(moved, h) == 0.0
    # a slanted half-space x + y <= 1 against the unit square: area 1/2, distance of [1,2]^2 is 1/sqrt 2
    slant = HalfSpace([1, 1], 1)
    assert intersection_volume(Box([0, 0], [1, 1]), slant) == pytest.approx(0.5)
    assert distance(Box([1, 1], [2, 2]), slant) == pytest.approx(1 / math.sqrt(2))


def test_contains_with_margin():
    goal = Box([0, 0], [10, 1])
    inner = Polytope([[1, 0.2], [2, 0.2], [1.5, 0.8]])
    assert contains(goal, inner)
    assert contains(goal, inner, margin=0.19)
    assert not contains(goal, inner, margin=0.21)
    assert contains(HalfSpace([0, 1], 1.0), inner)


def test_polytope_hull_and_volume():
    pts = np.array([[0, 0], [2, 0], [2, 2], [0, 2], [1, 1], [0.5, 1.5]])
    p = Polytope(pts)
    assert len(p.vertices()) == 4
    assert p.volume == pytest.approx(4.0)
    A, b = p.halfspaces()
    assert np.all(p.contains_points(pts))
    assert not p.contains_points([[2.1, 1.0]])[0]
    assert A.shape[1] == 2 and b.shape == (A.shape[0],)


def test_polytope_from_halfspaces_and_errors():
    # the triangle x >= 0, y >= 0, x + y <= 1
    tri = Polytope.from_halfspaces([[-1, 0], [0, -1], [1, 1]], [0, 0, 1])
    assert tri.volume == pytest.approx(0.5)
    with pytest.raises(SetError, match="unbounded"):
        Polytope.from_halfspaces([[-1, 0], [0, -1]], [0, 0])
    with pytest.raises(SetError, match="empty"):
        Polytope.from_halfspaces([[1, 0], [-1, 0], [0, 1], [0, -1]], [0, -1, 1, 1])


def test_three_dimensional_ops():
    a = Box([0, 0, 0], [1, 1, 1])
    b = Box([0.5, 0.5, 0.5], [2, 2, 2])
    assert intersection_volume(a.to_polytope(), b) == pytest.approx(0.125)
    c = Box([2, 2, 2], [3, 3, 3])
    assert distance(a.to_polytope(), c.to_polytope()) == pytest.approx(math.sqrt(3), rel=1e-5)
    assert intersects(a.to_polytope(), b.to_polytope())
    assert not intersects(a.to_polytope(), c.to_polytope())


def test_sampling_is_uniform_and_fixed():
    tri = Polytope([[0, 0], [4, 0], [0, 4]])
    x = tri.sample(4096, seed=3)
    assert np.all(tri.contains_points(x, tol=1e-12))
    # centroid of a uniform triangle is the vertex mean
    assert np.allclose(x.mean(axis=0), [4 / 3, 4 / 3], atol=0.02)
    # the region x < 2 holds 3/4 of the area
    assert np.mean(x[:, 0] < 2) == pytest.approx(0.75, abs=0.01)
    assert np.array_equal(x, tri.sample(4096, seed=3))
    b = Box([0, 0], [2, 1]).sample(1000, seed=0)
    assert np.allclose(b.mean(axis=0), [1, 0.5], atol=0.01)


def test_intersection_sets():
    inter = intersection(Box([0, 0], [2, 2]), HalfSpace([1, 1], 2))  # triangle below x + y = 2
    assert inter.volume == pytest.approx(2.0)
    assert len(inter.vertices()) == 3
    assert intersection(Box([0, 0], [1, 1]), Box([2, 2], [3, 3])) is None
    cube = intersection(Box([0, 0, 0], [2, 2, 2]).to_polytope(), Box([1, 1, 1], [3, 3, 3]))
    assert cube.volume == pytest.approx(1.0)
    assert np.allclose(cube.bounds()[0], [1, 1, 1]) and np.allclose(cube.bounds()[1], [2, 2, 2])


def test_batched_hulls_match_qhull():
    import shapely

    from engine.sets import hulls_2d

    rng = np.random.default_rng(0)
    sets = [rng.normal(size=(k, 2)) for k in (3, 7, 20, 20, 50)]
    areas = shapely.area(hulls_2d(sets))
    assert np.allclose(areas, [Polytope(s).volume for s in sets])
    same = [rng.normal(size=(12, 2)) for _ in range(6)]  # the equal-size fast path
    assert np.allclose(shapely.area(hulls_2d(same)), [Polytope(s).volume for s in same])


def test_polygon_area_is_the_shoelace_of_ordered_vertices_and_zero_when_flat():
    from engine.polygons import clip_polygons, hull_polygons, polygon_area

    rng = np.random.default_rng(3)
    for _ in range(20):
        pts = rng.normal(size=(12, 2)) * rng.uniform(0.1, 10) + rng.uniform(-1e3, 1e3, size=2)
        ring = hull_polygons([pts])[0]
        assert polygon_area(ring) == pytest.approx(Polytope(pts).volume, rel=1e-9)
    assert polygon_area(np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 3.0]])) == pytest.approx(3.0)
    assert polygon_area(np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]])) == 0.0  # collinear
    assert polygon_area(np.zeros((0, 2))) == 0.0
    flat = clip_polygons(hull_polygons([np.array([[0.0, 0.0], [1.0, 1.0]])]), (np.array([-1.0, -1.0]), np.array([2.0, 2.0])))[0]
    assert polygon_area(flat) == 0.0
