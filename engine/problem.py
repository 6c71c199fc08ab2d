"""Reach-avoid problems: a plant, its sets and a horizon (problem data only).

Algorithm settings live elsewhere (:mod:`engine.reach`, :mod:`engine.learn`);
docs/design.md, principle 4.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from .sets import AnySet, Box, HalfSpace, Polytope
from .system import System

__all__ = ["ReachAvoidProblem", "ProblemError"]


class ProblemError(ValueError):
    """The problem data are inconsistent (dimensions, empty or unbounded sets)."""


@dataclass(frozen=True)
class ReachAvoidProblem:
    """Reach-avoid specification for ``system`` from ``x0`` over ``horizon`` periods.

    Safety: ``phi(x0, t) not in unsafe`` for all ``t in [0, horizon * period]``.
    Goal: ``phi(x0, t') in goal`` for some sampling instant ``t'`` within the horizon.
    ``unsafe_bounded`` is a bounded stand-in for ``unsafe`` where a measure on it is
    needed (the Wasserstein metric); it defaults to ``unsafe`` when that is bounded.
    """

    system: System
    x0: Box | Polytope
    unsafe: AnySet
    goal: Box | Polytope
    horizon: int
    unsafe_bounded: Box | Polytope | None = None

    def __post_init__(self):
        n = self.system.n
        for name in ("x0", "unsafe", "goal", "unsafe_bounded"):
            s = getattr(self, name)
            if s is not None and s.dim != n:
                raise ProblemError(f"{name} is {s.dim}-dimensional but the plant has {n} states")
        if isinstance(self.x0, HalfSpace) or not getattr(self.x0, "bounded", False):
            raise ProblemError("the initial set X_0 must be bounded")
        if isinstance(self.x0, Polytope) and self.x0.volume <= 0:
            raise ProblemError("the initial set X_0 is flat (zero volume)")
        if not self.goal.bounded:
            raise ProblemError("the goal set must be bounded")
        if self.horizon < 1:
            raise ProblemError(f"horizon must be at least 1 period, got {self.horizon}")
        if self.unsafe_bounded is None:
            if self.unsafe.bounded:
                object.__setattr__(self, "unsafe_bounded", self.unsafe)
        elif not self.unsafe_bounded.bounded:
            raise ProblemError("unsafe_bounded must be a bounded set")

    def with_x0(self, x0: Box | Polytope) -> "ReachAvoidProblem":
        return replace(self, x0=x0)

    def with_horizon(self, horizon: int) -> "ReachAvoidProblem":
        return replace(self, horizon=horizon)
