"""Falsification after a failed proof: candidate initial states ranked by the flowpipe's polynomial
map (where their images go deepest into a violation), confirmed by dense simulation."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..sets import Box
from ..simulate import first_entry, goal_miss, property_miss

Array = NDArray[np.float64]

__all__ = ["PolynomialPointMap", "unsafe_counterexample", "goal_counterexample", "property_counterexample"]


@dataclass(frozen=True, eq=False)
class PolynomialPointMap:
    """The polynomial part of each time-point Taylor model, as a map of points of X_0.

    ``poly[k]`` (shape (steps, n, M)) is step ``k``'s polynomial over its own coordinates
    with monomial exponents ``exps`` (M, n); the first frame is
    ``xi = (x0 - center) / radius``, and at a step in ``reframes`` (``A, c``) the models
    after it use ``xi = A (state - c)``.  The remainder, tiny, is left out: pushed
    points serve the metrics and the counterexample search, not the proof.
    """

    poly: Array
    exps: NDArray[np.int_]
    center: Array
    radius: Array
    reframes: dict = field(default_factory=dict)

    def push(self, points: Array) -> Array:
        """Images of points of X_0 at every sampling instant, shape (steps, N, n)."""
        xi = (np.asarray(points, dtype=float) - self.center) / np.where(self.radius > 0, self.radius, 1.0)
        out = np.empty((len(self.poly), len(xi), self.poly.shape[1]))
        for k in range(len(self.poly)):
            mono = np.prod(xi[:, None, :] ** self.exps[None, :, :], axis=2)  # (N, M)
            out[k] = mono @ self.poly[k].T
            if k in self.reframes:
                A, c = self.reframes[k]
                xi = (out[k] - c) @ A.T
        return out


def unsafe_counterexample(problem, controller, x0: Box, point_map: PolynomialPointMap, unsafe_step: int):
    """Candidates: corners, centre and the samples whose images go deepest into X_u; confirmed by scipy.

    First the samples deepest in the first two flagged periods, simulated to two periods
    past the first; when none enters X_u there, the deepest sample of every period from
    the first flagged one on, simulated over the whole horizon (a trajectory may enter
    X_u periods later; a simulation is cheap next to giving up with "unknown").
    """
    unsafe = problem.unsafe
    samples = x0.sample(256, seed=7)
    images = point_map.push(samples)
    cands = [x0.vertices(), x0.center[None]]
    A, b = unsafe.halfspaces()
    depth = (images[unsafe_step:] @ A.T - b).max(axis=2)  # (periods, samples)
    for row in depth[:2]:
        cands.append(samples[np.argsort(row)[:4]])
    short = min(problem.horizon, unsafe_step + 2)
    found = first_entry(problem, controller, np.vstack(cands), short, method="scipy")
    if found is not None or short >= problem.horizon:
        return found
    later = np.unique(np.vstack([samples[np.argmin(depth, axis=1)]] + cands), axis=0)
    return first_entry(problem, controller, later, problem.horizon, method="scipy")


def goal_counterexample(problem, controller, x0: Box, point_map: PolynomialPointMap):
    """A run outside the goal at every allowed instant: corners, centre, samples, the worst by the flowpipe's map first."""
    samples = x0.sample(1024, seed=7)
    first = [x0.vertices(), x0.center[None]]
    images = point_map.push(samples)  # (instants, N, n): any verifier's point map
    steps = [k for k in problem.goal_steps() if k < len(images)]
    if steps:  # the samples whose images stay farthest outside the goal
        A, b = problem.goal.halfspaces()
        out = np.min([(images[k] @ A.T - b).max(axis=1) for k in steps], axis=0)
        order = np.argsort(-out)
        first.append(samples[order[:62]])
        samples = samples[order[62:]]
    found = goal_miss(problem, controller, np.vstack(first))
    return found if found is not None else goal_miss(problem, controller, samples)


def property_counterexample(problem, controller, x0: Box, point_map: PolynomialPointMap):
    """A densely simulated run violating some part of the property (:func:`engine.simulate.property_miss`).

    Candidates: corners and centre of X_0 with the 62 samples whose polynomial images
    (at the sampling instants) go deepest into a violation, then the other samples.
    """
    samples = x0.sample(1024, seed=7)
    first = [x0.vertices(), x0.center[None]]
    images = point_map.push(samples)  # (steps, N, n)
    score = np.full(len(samples), -np.inf)
    with np.errstate(invalid="ignore"):
        for part in problem.parts:
            s = part.score(problem, images)
            if s is not None:
                score = np.maximum(score, s)
    order = np.argsort(-score)
    first.append(samples[order[:62]])
    found = property_miss(problem, controller, np.vstack(first))
    return found if found is not None else property_miss(problem, controller, samples[order[62:]])
