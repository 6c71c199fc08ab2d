"""Metrics against hand-computed cases, and the Wasserstein metric's determinism."""

import math

import numpy as np
import pytest

from engine.controllers import LinearController
from engine.metrics import GeometricMetric, WassersteinMetric, geometric_distances, wasserstein
from engine.problem import ReachAvoidProblem
from engine.reach import UNKNOWN, Flowpipe, ReachResult, Verdict, verify
from engine.sets import Box, HalfSpace
from engine.system import System


def _flowpipe(interval_boxes, last_box):
    """A hand-made flowpipe: time-interval sets as given boxes, the last time-point set ``last_box``."""
    tubes = [b.to_polytope() for b in interval_boxes]
    points = [interval_boxes[0].to_polytope()] + [b.to_polytope() for b in interval_boxes[1:]] + [last_box.to_polytope()]
    return Flowpipe(points, tubes, np.zeros((len(tubes), 1, 2)), period=1.0)


def _problem(unsafe, goal, unsafe_bounded=None):
    sysm = System(n=2, m=1, period=1.0, dynamics=lambda x, u, ops: x)
    return ReachAvoidProblem(sysm, Box([0, 0], [1, 1]), unsafe, goal, horizon=1, unsafe_bounded=unsafe_bounded)


def test_geometric_two_boxes_disjoint():
    # tube [0,1]^2 and [1,2]x[0,1]; unsafe [4,5]x[0,1] (gap 2 in x); goal [2,3]x[3,4]
    problem = _problem(Box([4, 0], [5, 1]), Box([2, 3], [3, 4]))
    fp = _flowpipe([Box([0, 0], [1, 1]), Box([1, 0], [2, 1])], last_box=Box([1, 0], [2, 1]))
    d = geometric_distances(problem, fp)
    assert d["d_u"] == pytest.approx(4.0)  # +dist^2 = 2^2
    assert d["d_g"] == pytest.approx(-(0**2 + 2**2))  # last set [1,2]x[0,1] to goal: dy = 2


def test_geometric_overlaps_are_areas_of_the_union():
    # two tube sets overlapping each other and the unsafe box [0.5, 1.5] x [0, 1]
    problem = _problem(Box([0.5, 0], [1.5, 1]), Box([1, 0.5], [3, 3]))
    fp = _flowpipe([Box([0, 0], [1, 1]), Box([0.75, 0], [1.75, 1])], last_box=Box([0.75, 0], [1.75, 1]))
    d = geometric_distances(problem, fp)
    assert d["d_u"] == pytest.approx(-1.0)  # union covers [0.5, 1.5] x [0, 1] once: area 1, not 0.5 + 0.75
    assert d["d_g"] == pytest.approx(0.75 * 0.5)  # last set ∩ goal = [1, 1.75] x [0.5, 1]


def test_geometric_box_and_halfspace():
    problem = _problem(HalfSpace([1, 0], -1.0), Box([5, 5], [6, 6]))  # unsafe x <= -1
    fp = _flowpipe([Box([0, 0], [1, 1])], last_box=Box([5.5, 5.5], [7, 7]))
    d = geometric_distances(problem, fp)
    assert d["d_u"] == pytest.approx(1.0)  # distance 1, squared
    assert d["d_g"] == pytest.approx(0.25)
    fp2 = _flowpipe([Box([-3, 0], [1, 2])], last_box=Box([5.5, 5.5], [7, 7]))
    assert geometric_distances(problem, fp2)["d_u"] == pytest.approx(-2 * 2)  # [-3,-1] x [0,2]


@pytest.mark.parametrize("shift", [(3.0, 0.0), (1.0, -2.0), (0.0, 0.5)])
def test_wasserstein_translated_samples(shift):
    """Equal point sets translated by ``shift``: W1 = |shift| and W2^2 = |shift|^2 exactly."""
    x = Box([0, 0], [2, 1]).sample(128, seed=0)
    y = x + np.array(shift)
    assert wasserstein(x, y, "euclidean") == pytest.approx(math.hypot(*shift), rel=1e-9)
    assert wasserstein(x, y, "sqeuclidean") == pytest.approx(shift[0] ** 2 + shift[1] ** 2, rel=1e-9)


def test_wasserstein_uniform_boxes_closed_form():
    """Uniform measures on two translated equal boxes: W2^2 = |shift|^2 up to the sampling error."""
    a = Box([0, 0], [1, 1]).sample(256, seed=4)
    b = Box([3, 4], [4, 5]).sample(256, seed=9)  # other fixed samples, same law
    assert wasserstein(a, b, "sqeuclidean") == pytest.approx(25.0, rel=0.01)
    assert wasserstein(a, b, "euclidean") == pytest.approx(5.0, rel=0.01)


def test_wasserstein_metric_is_deterministic_and_smooth(acc):
    """Common random numbers: the same theta gives the same value, nearby thetas nearby values."""
    metric = WassersteinMetric(acc.problem)
    th = np.array([0.8, -3.0])

    def val(t):
        return metric.evaluate(verify(acc.problem, acc.template.build(t)))

    v1, v2 = val(th), val(th)
    assert v1 == v2
    # finite-difference slopes at two step sizes agree: no sampling noise
    for key in ("W_u", "W_g"):
        g1 = (val(th + [1e-3, 0])[key] - val(th - [1e-3, 0])[key]) / 2e-3
        g2 = (val(th + [1e-4, 0])[key] - val(th - [1e-4, 0])[key]) / 2e-4
        assert g1 == pytest.approx(g2, rel=0.05, abs=1e-3)


def test_metric_scores_signs(acc):
    good = verify(acc.problem, LinearController([[0.868, -3.035]]))
    bad = verify(acc.problem, LinearController([[0.1, 0.0]]))
    geo = GeometricMetric(acc.problem)
    su_good, sg_good = geo.scores(geo.evaluate(good))
    su_bad, sg_bad = geo.scores(geo.evaluate(bad))
    assert su_good > 0 > su_bad
    assert sg_good > sg_bad
    w = WassersteinMetric(acc.problem)
    assert w.scores(w.evaluate(good))[1] > w.scores(w.evaluate(bad))[1]


def test_geometric_goal_fraction_is_one_exactly_at_containment():
    problem = _problem(Box([10, 10], [11, 11]), Box([1, 0.5], [3, 3]))
    half_in = _flowpipe([Box([0, 0], [1, 1])], last_box=Box([0.5, 1], [1.5, 2]))  # area 1, half inside
    assert geometric_distances(problem, half_in, "fraction")["d_g"] == pytest.approx(0.5)
    assert geometric_distances(problem, half_in, "area")["d_g"] == pytest.approx(0.5)
    small_in = _flowpipe([Box([0, 0], [1, 1])], last_box=Box([1.5, 1], [1.6, 1.1]))  # inside, area 0.01
    assert geometric_distances(problem, small_in, "fraction")["d_g"] == pytest.approx(1.0)
    assert geometric_distances(problem, small_in, "area")["d_g"] == pytest.approx(0.01)
    apart = _flowpipe([Box([0, 0], [1, 1])], last_box=Box([4, 0.5], [5, 1]))  # 1 to the right of the goal
    assert geometric_distances(problem, apart, "fraction")["d_g"] == pytest.approx(-1.0)  # as the paper's
    assert GeometricMetric(problem, goal="fraction").evaluate(ReachResult(small_in, Verdict(UNKNOWN, "hand-made")))["d_g"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="goal measure"):
        GeometricMetric(problem, goal="volume")
