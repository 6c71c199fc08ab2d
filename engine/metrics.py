"""Feedback metrics over a flowpipe (paper, Section 3.2).  Pure functions of flowpipes.

Geometric (eq. heuristic_safe / heuristic_goal), with ``X_r`` the reachable tube
(the union of the time-interval sets):

    d_u = -|X_r ∩ X_u|            if they meet,  else  min |x_r - x_u|^2
    d_g =  |X_last ∩ X_g|         if they meet,  else -min |x_r - x_g|^2

Other property kinds (:func:`_inside_terms`): staying inside ``S`` adds the term
``s |s|`` with ``s`` the tube's distance to violating ``S`` (negative: how deep it
leaves), a windowed condition the same over its window's sets, a constraint
``g(x) <= 0`` the same with ``s = min -g`` over the tube's vertices (in ``g``'s units);
``d_u`` is the smallest term.  Without a goal ``d_g = 0``.

Both are "larger is better": ``d_u > 0`` iff the tube avoids ``X_u``.  The goal term
is measured on the last time-point set ``X_last``, as the paper's Wasserstein metric
is: the proof needs a time-point set *inside* ``X_g``, and the whole tube meets the
goal as soon as it passes through it, after which its overlap stops pointing
towards containment.  A goal restricted in time (``goal_at`` the last instant or a
window of instants) is measured at those instants instead, the best one counting
(``max_k d_g(X_k)``, ``min_k W(r_k, g)``; :func:`goal_instants`).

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

Wasserstein for the other property kinds (:func:`transport_slack`).  Staying inside a
closed set ``S`` has no unsafe *distribution* to compare with (the complement of ``S``
is unbounded); its place is taken by the set of all distributions on the violating
side.  With ``mu_k`` the uniform measure on the images ``x_1..x_N`` of the fixed
samples at instant ``k``, and ``P(A)`` the probability measures on ``A``,

    W(mu, P(A)) = inf_{nu in P(A)} W(mu, nu) = (1/N) sum_i c(dist(x_i, A))

(each sample travels to its nearest point of ``A``: that plan is optimal, as any other
moves some sample farther), with ``c(d) = d`` for the ``euclidean`` ground cost
(``W_1``) and ``d^2`` for ``sqeuclidean`` (``W_2^2``).  The term is

    w_S(mu_k) =  W(mu_k, P(S^c))   when every sample is in S   (the transport it takes
                                    to carry the whole reached distribution out of S)
    w_S(mu_k) = -W(mu_k, P(S))     otherwise                  (minus the transport that
                                    brings it back inside)

so it has ``W(r, u)``'s sign convention and scale: positive iff every sample is
inside, larger farther from the boundary, decreasing as the distribution leaves
(it jumps from the mean depth to about 0 when the first sample crosses, and is
negative and decreasing from there).  ``S`` the safe set: ``min_k`` over every
instant; an ``inside`` condition (a set to be in during a time window, Single
Pendulum's): the same over the instants of its window; an ``avoid`` condition: the
paper's ``min_k W(r_k, u)`` against uniform samples of its region over the window when
that is bounded, else ``w`` with the roles of the region and its complement swapped;
a constraint ``g(x) <= 0``: ``w`` with ``-g(x_i)`` in place of the distance to the
boundary.  ``W_u`` is the smallest of all safety terms (``W(r, u)`` included); without
any, ``W_u = 0``; without a goal, ``W_g = 0``.  Distances are exact for boxes and
half-spaces; outside a general polytope ``max_i (a_i x - b_i) / |a_i|`` (a lower bound)
stands in for the distance.

Beyond the flowpipe (``runs_beyond > 0``, both metrics).  When the verifier stops
before the horizon (the enclosure blew up), both metrics above see only the enclosed
periods, and a network that violates the property later looks safe to them.  With
``runs_beyond = N`` the rest of the horizon is measured on the simulated runs from
fixed initial states (X_0's corners, up to 64, and ``N`` Sobol points; the same
states at every evaluation, so the terms are continuous in ``theta``): the
geometric metric adds the terms above with the run states at and after the time the
flowpipe stops (20 a period) in place of the sets' vertices; the Wasserstein metric
extends the images of its samples past the last enclosed instant with their
simulated states.  The true reachable set holds every run, so a negative run term
is a violation that any enclosure would show.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .problem import GOAL_ANY_STEP, ReachAvoidProblem
from .properties import transport_slack
from .reach.result import Flowpipe, ReachResult
from .sets import Box, HalfSpace, distance, hulls_2d, intersection_volume, intersects, shapely_of, window

__all__ = ["GeometricMetric", "WassersteinMetric", "make_metric", "METRICS", "geometric_distances", "wasserstein",
           "transport_slack"]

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


def _inside_terms(problem: ReachAvoidProblem, fp: Flowpipe) -> list[float]:
    """The safety terms of the parts other than the unsafe set, each ``s |s|`` of a signed slack ``s``
    (:meth:`engine.properties.Part.set_term`).

    Stay inside ``S``: ``s = min`` over the tube's vertices of ``-outside_depth(S, v)``,
    the distance to violating ``S`` (exact for boxes and half-spaces; positive iff the
    tube is inside).  Windowed conditions: the same over the sets of the window's
    periods and instants, with ``outside_depth`` for ``avoid`` (how far the sets keep
    out of the region; for an ``avoid`` region that is met, 0, as the overlap's
    depth is not measured).  A constraint ``g(x) <= 0``: ``s = min -g(v)`` over the
    tube's vertices.
    """
    terms = (part.set_term(problem, fp) for part in problem.parts if part.safety)
    return [s for s in terms if s is not None]


def _run_terms(problem: ReachAvoidProblem, states: np.ndarray, times: np.ndarray) -> list[float]:
    """The safety terms ``s |s|`` of the run ``states`` (N, T, n) at ``times`` (module docstring, "Beyond"):
    per safety part, its smallest slack (:meth:`engine.properties.Part.run_term`)."""
    with np.errstate(invalid="ignore", over="ignore"):
        terms = [part.run_term(problem, states, times) for part in problem.parts if part.safety]
    return [s for s in terms if s is not None]


def _runs_from(problem: ReachAvoidProblem, controller, x0s: np.ndarray, substeps: int):
    """Simulated runs from ``x0s`` over the whole horizon (the trajectories object of :func:`engine.simulate.rollout`)."""
    from .simulate import rollout

    return rollout(problem.system, controller, x0s, problem.horizon, substeps=substeps)


def _fixed_initial_states(problem: ReachAvoidProblem, n: int, seed: int) -> np.ndarray:
    """X_0's corners (a box of up to 6 states) and ``n`` Sobol points of it."""
    pts = [problem.x0.sample(n, seed=seed)]
    if isinstance(problem.x0, Box) and problem.x0.dim <= 6:
        pts.insert(0, problem.x0.vertices())
    return np.concatenate(pts)


def geometric_distances(problem: ReachAvoidProblem, fp: Flowpipe, goal: str = "area", runs=None) -> dict[str, float]:
    """``{"d_u": ..., "d_g": ...}`` as defined in the module docstring.

    ``goal="fraction"`` measures an overlap with the goal as ``|X_last ∩ X_g| / |X_last|``
    (1 exactly when the last set is inside the goal) instead of the area.  ``runs``: simulated
    trajectories whose states after the flowpipe's end add safety terms ("Beyond").
    """
    if goal not in GOAL_MEASURES:
        raise ValueError(f"unknown goal measure {goal!r} (choose from {', '.join(GOAL_MEASURES)})")
    terms = []
    if problem.unsafe is not None:
        overlap = _tube_unsafe_overlap(problem, fp)
        terms.append(-overlap if overlap > 0 else _tube_distance(problem, fp) ** 2)
    terms += _inside_terms(problem, fp)
    if runs is not None and fp.horizon < problem.horizon:
        after = runs.times >= fp.horizon * problem.system.period - 1e-12
        terms += _run_terms(problem, runs.states[:, after], runs.times[after])
    d_u = min(terms) if terms else 0.0
    d_g = 0.0 if problem.goal is None else max(_goal_term(fp.time_point_sets[k], problem.goal, goal) for k in goal_instants(problem, fp))
    return {"d_u": float(d_u), "d_g": float(d_g)}


def goal_instants(problem: ReachAvoidProblem, fp: Flowpipe) -> list[int]:
    """The sampling instants the goal terms are measured at: the last set for a goal that may be met
    at any instant (the paper's choice, module docstring); for a goal restricted in time (the last
    instant, a window of instants) the allowed instants the flowpipe reached, the best one
    counting; the last set reached when the flowpipe stopped before them."""
    last = len(fp.time_point_sets) - 1
    if problem.goal_at == GOAL_ANY_STEP:
        return [last]
    ks = [k for k in problem.goal_steps() if k <= last]
    return ks or [last]


def _goal_term(s, goal_set, measure: str) -> float:
    if intersects(s, goal_set):
        d = intersection_volume(s, goal_set)
        if measure == "fraction":
            d /= max(s.volume, np.finfo(float).tiny) if d > 0 else 1.0
        return float(d)
    return -distance(s, goal_set) ** 2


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
    runs_beyond: int = 0
    name = "geometric"
    keys = ("d_u", "d_g")

    def __post_init__(self):
        if self.goal not in GOAL_MEASURES:
            raise ValueError(f"unknown goal measure {self.goal!r} (choose from {', '.join(GOAL_MEASURES)})")
        if self.runs_beyond:
            object.__setattr__(self, "_runs_x0", _fixed_initial_states(self.problem, self.runs_beyond, seed=5))

    @classmethod
    def from_options(cls, problem: ReachAvoidProblem, options) -> "GeometricMetric":
        """The metric a :class:`engine.learn.LearnOptions` describes (its ``geometric_goal``, ``runs_beyond``)."""
        return cls(problem, goal=options.geometric_goal, runs_beyond=getattr(options, "runs_beyond", 0))

    @staticmethod
    def weights(lam: float) -> tuple[float, float]:
        """Weights of the safety and goal scores in the objective ``d_u + lambda d_g``."""
        return 1.0, lam

    def evaluate(self, result: ReachResult, controller=None) -> dict[str, float]:
        """``d_u, d_g`` of the flowpipe; with ``runs_beyond`` and the ``controller``, also past its end."""
        runs = None
        if self.runs_beyond and controller is not None and result.flowpipe.horizon < self.problem.horizon:
            runs = _runs_from(self.problem, controller, self._runs_x0, 20)
        return geometric_distances(self.problem, result.flowpipe, self.goal, runs)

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
    runs_beyond: int = 0
    name = "wasserstein"
    keys = ("W_u", "W_g")

    def __post_init__(self):
        p = self.problem
        if p.unsafe is not None and p.unsafe_bounded is None:
            raise ValueError("the Wasserstein metric needs a bounded unsafe region (scene.unsafe_bounded)")
        object.__setattr__(self, "_x0", p.x0.sample(self.n_samples, seed=self.seed))
        object.__setattr__(self, "_goal", None if p.goal is None else p.goal.sample(self.n_samples, seed=self.seed + 1))
        # per safety part, the fixed samples of the region its term transports to (None: it uses slacks)
        object.__setattr__(self, "_samples", [part.transport_samples(p, self.n_samples, self.seed) for part in p.parts])

    @classmethod
    def from_options(cls, problem: ReachAvoidProblem, options) -> "WassersteinMetric":
        """The metric a :class:`engine.learn.LearnOptions` describes (its sample count and ground cost)."""
        return cls(problem, n_samples=options.wasserstein_samples, cost=options.wasserstein_cost,
                   runs_beyond=getattr(options, "runs_beyond", 0))

    @staticmethod
    def weights(lam: float) -> tuple[float, float]:
        """Weights of the safety and goal scores: the objective ``W(r, g) - lambda W(r, u)`` is minimised."""
        return lam, 1.0

    def _nearest(self, r: np.ndarray, target: np.ndarray) -> float:
        """``min_k W(r_k, target)``, skipping the ``k`` whose Jensen lower bound exceeds the best so far."""
        lower = np.linalg.norm(r.mean(axis=1) - target.mean(axis=0), axis=1)
        if self.cost == "sqeuclidean":
            lower = lower**2
        best = np.inf
        for k in np.argsort(lower):
            if lower[k] >= best:
                break
            best = min(best, wasserstein(r[k], target, self.cost))
        return float(best)

    def evaluate(self, result: ReachResult, controller=None) -> dict[str, float]:
        """``W_u`` (the smallest safety term) and ``W_g``, as the module docstring defines them; with
        ``runs_beyond`` and the ``controller``, the samples' images continue past the flowpipe's end
        as their simulated states."""
        p = self.problem
        r = result.push(self._x0)  # (steps, N, n)
        if self.runs_beyond and controller is not None and len(r) < p.horizon + 1:
            sim = _runs_from(p, controller, self._x0, 1).samples  # (N, horizon + 1, n)
            r = np.concatenate([r, np.swapaxes(sim[:, len(r):], 0, 1)])
        if self._goal is None:
            w_g = 0.0
        else:
            ks = [k for k in p.goal_steps() if k < len(r)] if p.goal_at != GOAL_ANY_STEP else []
            w_g = min(wasserstein(r[k], self._goal, self.cost) for k in (ks or [len(r) - 1]))
        terms = []
        for part, samples in zip(p.parts, self._samples):
            if part.safety:
                term = part.transport_term(p, r, self.cost, samples, self._nearest)
                if term is not None:
                    terms.append(term)
        return {"W_u": float(min(terms)) if terms else 0.0, "W_g": w_g}

    def scores(self, values: dict[str, float]) -> tuple[float, float]:
        return values["W_u"], -values["W_g"]


METRICS: dict[str, type] = {"geometric": GeometricMetric, "wasserstein": WassersteinMetric}
"""Metric name -> class: the one list the CLI's choices, the viewer's dropdown and the learner read."""


def make_metric(name: str, problem: ReachAvoidProblem, **kwargs):
    """The metric called ``name`` (a key of :data:`METRICS`; kwargs go to its class)."""
    if name not in METRICS:
        raise ValueError(f"unknown metric {name!r} (choose from {', '.join(METRICS)})")
    return METRICS[name](problem, **kwargs)
