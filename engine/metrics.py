"""Feedback metrics over a flowpipe (paper, Section 3.2).  Pure functions of flowpipes.

Geometric (eq. heuristic_safe / heuristic_goal), with ``X_r`` the reachable tube
(the union of the time-interval sets):

    d_u = -|X_r ∩ X_u|            if they meet,  else  min |x_r - x_u|^2
    d_g =  |X_last ∩ X_g|         if they meet,  else -min |x_r - x_g|^2

Other property kinds (:func:`_inside_terms`): staying inside ``S`` adds the term
``s |s|`` with ``s`` the tube's distance to violating ``S`` (negative: how deep it
leaves), a windowed condition the same over its window's sets; ``d_u`` is the
smallest term.  Without a goal ``d_g = 0``.

Both are "larger is better": ``d_u > 0`` iff the tube avoids ``X_u``.  The goal term
is measured on the last time-point set ``X_last``, as the paper's Wasserstein metric
is: the proof needs a time-point set *inside* ``X_g``, and the whole tube meets the
goal as soon as it passes through it, after which its overlap stops pointing
towards containment.

Wasserstein (eq. Wasserstein): ``W(r, g)`` between uniform distributions on
``X_last`` and on ``X_g``, and ``W(r, u)`` between the time-point set nearest the
bounded unsafe region and that region, ``min_k W(r_k, u)``: safety concerns every
step, and the last set of a goal-reaching flowpipe is far from ``X_u`` whatever
happened on the way (the paper's code measured ``W(r, u)`` at a separate 5-6 step
safety horizon for this reason).  Each is computed exactly (``ot.emd2``) between
fixed quasi-random samples; the minimum over ``k`` skips steps whose lower bound
``|mean r_k - mean u|`` (Jensen) already exceeds the best value.  The samples of
``X_last`` are the images of fixed samples of ``X_0`` under the flowpipe's point map
(common random numbers), so ``W`` is a deterministic, continuous function of
``theta`` and finite differences measure its slope rather than sampling noise.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .problem import ReachAvoidProblem
from .reach.result import Flowpipe, ReachResult
from .sets import HalfSpace, distance, hulls_2d, intersection_volume, intersects, shapely_of, window

__all__ = ["GeometricMetric", "WassersteinMetric", "make_metric", "METRICS", "geometric_distances", "wasserstein"]

GOAL_MEASURES = ("area", "fraction")


def _tube(fp: Flowpipe):
    """The sets whose union is the reachable tube (just ``X_0`` for a flowpipe cut at step 0)."""
    return fp.time_interval_sets or fp.time_point_sets[:1]


def _tube_unsafe_overlap(problem: ReachAvoidProblem, fp: Flowpipe) -> float:
    """``|X_r ∩ X_u|``: area of the union of the per-period overlaps (2-D), else their sum."""
    parts = [s for s in _tube(fp) if intersects(s, problem.unsafe)]
    if not parts:
        return 0.0
    if problem.system.n == 2:
        import shapely

        u = shapely_of(problem.unsafe, window(*parts))
        return float(shapely.union_all(shapely.intersection(hulls_2d([s.points for s in parts]), u)).area)
    return float(sum(intersection_volume(s, problem.unsafe) for s in parts))


def _tube_distance(problem: ReachAvoidProblem, fp: Flowpipe) -> float:
    """``min_k dist(T_k, X_u)`` with a bounding-box lower bound to skip far periods."""
    unsafe = problem.unsafe
    if isinstance(unsafe, HalfSpace):
        pts = np.concatenate([s.points for s in _tube(fp)])
        return float(max(0.0, np.min(unsafe.signed_distance(pts))))
    lo_u, hi_u = unsafe.bounds()
    best = np.inf
    tube = _tube(fp)
    boxes = [s.bounds() for s in tube]
    lower = [np.linalg.norm(np.maximum(0, np.maximum(lo - hi_u, lo_u - hi))) for lo, hi in boxes]
    for k in np.argsort(lower):
        if lower[k] >= best:
            break
        best = min(best, distance(tube[k], unsafe))
    return float(best)


def _signed_square(d: float) -> float:
    return float(d * abs(d))


def _inside_terms(problem: ReachAvoidProblem, fp: Flowpipe) -> list[float]:
    """Safety terms of the other property kinds, each ``s |s|`` of a signed slack ``s``.

    Stay inside ``S``: ``s = min`` over the tube's vertices of ``-outside_depth(S, v)``,
    the distance to violating ``S`` (exact for boxes and half-spaces; positive iff the
    tube is inside).  Windowed conditions: the same over the sets of the window's
    periods and instants, with ``outside_depth`` for ``avoid`` (how far the sets keep
    out of the region; for an ``avoid`` region that is met, 0, as the overlap's
    depth is not measured).
    """
    from .problem import INSIDE
    from .simulate import outside_depth

    out = []
    tube = _tube(fp)
    if problem.safe is not None:
        out.append(_signed_square(min(float((-outside_depth(problem.safe, s.points)).min()) for s in tube)))
    period, H = problem.system.period, problem.horizon
    for c in problem.conditions:
        sets = [fp.time_interval_sets[k] for k in c.periods(period, H) if k < len(fp.time_interval_sets)]
        sets += [fp.time_point_sets[k] for k in c.instants(period, H) if k < len(fp.time_point_sets)]
        if not sets:
            continue
        if c.kind == INSIDE:
            out.append(_signed_square(min(float((-outside_depth(c.region, s.points)).min()) for s in sets)))
        else:
            out.append(_signed_square(max(0.0, min(distance(s, c.region) for s in sets))))
    return out


def geometric_distances(problem: ReachAvoidProblem, fp: Flowpipe, goal: str = "area") -> dict[str, float]:
    """``{"d_u": ..., "d_g": ...}`` as defined in the module docstring.

    ``goal="fraction"`` measures an overlap with the goal as ``|X_last ∩ X_g| / |X_last|``
    (1 exactly when the last set is inside the goal) instead of the area.
    """
    if goal not in GOAL_MEASURES:
        raise ValueError(f"unknown goal measure {goal!r} (choose from {', '.join(GOAL_MEASURES)})")
    terms = []
    if problem.unsafe is not None:
        overlap = _tube_unsafe_overlap(problem, fp)
        terms.append(-overlap if overlap > 0 else _tube_distance(problem, fp) ** 2)
    terms += _inside_terms(problem, fp)
    d_u = min(terms) if terms else 0.0
    last = fp.last
    if problem.goal is None:
        d_g = 0.0
    elif intersects(last, problem.goal):
        d_g = intersection_volume(last, problem.goal)
        if goal == "fraction":
            d_g /= max(last.volume, np.finfo(float).tiny) if d_g > 0 else 1.0
    else:
        d_g = -distance(last, problem.goal) ** 2
    return {"d_u": float(d_u), "d_g": float(d_g)}


def wasserstein(x: np.ndarray, y: np.ndarray, cost: str = "euclidean") -> float:
    """Exact optimal-transport cost between uniform empirical measures on ``x`` and ``y``.

    ``cost="euclidean"``: ``W_1`` with ground cost ``|x - y|``; ``"sqeuclidean"``: ``W_2^2``.
    """
    # POT probes every array backend on import (torch alone costs ~1 s); numpy is all we use.
    for key in ("PYTORCH", "JAX", "CUPY", "TENSORFLOW"):
        os.environ.setdefault(f"POT_BACKEND_DISABLE_{key}", "1")
    import ot

    M = ot.dist(x, y, metric="sqeuclidean")
    if cost == "euclidean":
        M = np.sqrt(M)
    elif cost != "sqeuclidean":
        raise ValueError(f"unknown ground cost {cost!r}")
    a = np.full(len(x), 1.0 / len(x))
    b = np.full(len(y), 1.0 / len(y))
    return float(ot.emd2(a, b, M))


@dataclass(frozen=True, eq=False)
class GeometricMetric:
    """The paper's geometric metric; scores ``s_u = d_u``, ``s_g = d_g`` (larger is better)."""

    problem: ReachAvoidProblem
    goal: str = "area"
    name = "geometric"
    keys = ("d_u", "d_g")

    def __post_init__(self):
        if self.goal not in GOAL_MEASURES:
            raise ValueError(f"unknown goal measure {self.goal!r} (choose from {', '.join(GOAL_MEASURES)})")

    @classmethod
    def from_options(cls, problem: ReachAvoidProblem, options) -> "GeometricMetric":
        """The metric a :class:`engine.learn.LearnOptions` describes (its ``geometric_goal``)."""
        return cls(problem, goal=options.geometric_goal)

    @staticmethod
    def weights(lam: float) -> tuple[float, float]:
        """Weights of the safety and goal scores in the objective ``d_u + lambda d_g``."""
        return 1.0, lam

    def evaluate(self, result: ReachResult) -> dict[str, float]:
        return geometric_distances(self.problem, result.flowpipe, self.goal)

    def scores(self, values: dict[str, float]) -> tuple[float, float]:
        return values["d_u"], values["d_g"]


@dataclass(frozen=True, eq=False)
class WassersteinMetric:
    """The paper's Wasserstein metric; scores ``s_u = W(r, u)``, ``s_g = -W(r, g)``.

    ``n_samples`` fixed Sobol points on ``X_0``, ``X_g`` and the bounded unsafe region.
    """

    problem: ReachAvoidProblem
    n_samples: int = 64
    cost: str = "euclidean"
    seed: int = 0
    name = "wasserstein"
    keys = ("W_u", "W_g")

    def __post_init__(self):
        if self.problem.unsafe_bounded is None:
            raise ValueError("the Wasserstein metric needs a bounded unsafe region (scene.unsafe_bounded)")
        object.__setattr__(self, "_x0", self.problem.x0.sample(self.n_samples, seed=self.seed))
        object.__setattr__(self, "_goal", self.problem.goal.sample(self.n_samples, seed=self.seed + 1))
        object.__setattr__(self, "_unsafe", self.problem.unsafe_bounded.sample(self.n_samples, seed=self.seed + 2))

    @classmethod
    def from_options(cls, problem: ReachAvoidProblem, options) -> "WassersteinMetric":
        """The metric a :class:`engine.learn.LearnOptions` describes (its sample count and ground cost)."""
        return cls(problem, n_samples=options.wasserstein_samples, cost=options.wasserstein_cost)

    @staticmethod
    def weights(lam: float) -> tuple[float, float]:
        """Weights of the safety and goal scores: the objective ``W(r, g) - lambda W(r, u)`` is minimised."""
        return lam, 1.0

    def evaluate(self, result: ReachResult) -> dict[str, float]:
        r = result.push(self._x0)  # (steps, N, n)
        w_g = wasserstein(r[-1], self._goal, self.cost)
        lower = np.linalg.norm(r.mean(axis=1) - self._unsafe.mean(axis=0), axis=1)
        if self.cost == "sqeuclidean":
            lower = lower**2
        w_u = np.inf
        for k in np.argsort(lower):
            if lower[k] >= w_u:
                break
            w_u = min(w_u, wasserstein(r[k], self._unsafe, self.cost))
        return {"W_u": float(w_u), "W_g": w_g}

    def scores(self, values: dict[str, float]) -> tuple[float, float]:
        return values["W_u"], -values["W_g"]


METRICS: dict[str, type] = {"geometric": GeometricMetric, "wasserstein": WassersteinMetric}
"""Metric name -> class: the one list the CLI's choices, the viewer's dropdown and the learner read."""


def make_metric(name: str, problem: ReachAvoidProblem, **kwargs):
    """The metric called ``name`` (a key of :data:`METRICS`; kwargs go to its class)."""
    if name not in METRICS:
        raise ValueError(f"unknown metric {name!r} (choose from {', '.join(METRICS)})")
    return METRICS[name](problem, **kwargs)
