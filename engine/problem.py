"""Reach-avoid problems: a plant, its sets and a horizon (problem data only).

Algorithm settings live elsewhere (:mod:`engine.reach`, :mod:`engine.learn`);
docs/design.md, principle 4.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .sets import AnySet, Box, HalfSpace, Polytope
from .system import System

__all__ = ["ReachAvoidProblem", "ProblemError", "GOAL_ANY_STEP", "GOAL_LAST_STEP"]

GOAL_ANY_STEP = "any-step"
GOAL_LAST_STEP = "last-step"


class ProblemError(ValueError):
    """The problem data are inconsistent (dimensions, empty or unbounded sets)."""


@dataclass(frozen=True)
class ReachAvoidProblem:
    """Reach-avoid specification for ``system`` from ``x0`` over ``horizon`` periods.

    Safety: ``phi(x0, t) not in unsafe`` for all ``t in [0, horizon * period]``;
    ``unsafe=None`` states no safety part (a pure reach property, as the ReachNN
    benchmarks are).
    Goal: ``phi(x0, k * period) in goal`` for every ``x0`` at one sampling instant
    ``k`` of :meth:`goal_steps`, which ``goal_at`` chooses: ``"any-step"`` (some
    instant within the horizon, the paper's problems), ``"last-step"`` (the instant
    after the last period) or a window ``(first, last)`` of instants.  Further
    property kinds (staying inside a set, conjunctions) are to be added here as
    fields with the same shape: absent means "not part of the property".
    ``unsafe_bounded`` is a bounded stand-in for ``unsafe`` where a measure on it is
    needed (the Wasserstein metric); it defaults to ``unsafe`` when that is bounded.
    """

    system: System
    x0: Box | Polytope
    unsafe: AnySet | None
    goal: Box | Polytope
    horizon: int
    unsafe_bounded: Box | Polytope | None = None
    goal_at: str | tuple[int, int] = GOAL_ANY_STEP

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
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, (int, np.integer)):
            raise ProblemError(f"horizon must be a whole number of periods, got {self.horizon!r}")
        if self.horizon < 1:
            raise ProblemError(f"horizon must be at least 1 period, got {self.horizon}")
        ga = self.goal_at
        if isinstance(ga, tuple):
            if len(ga) != 2 or not all(isinstance(k, int) and not isinstance(k, bool) for k in ga) or not 0 <= ga[0] <= ga[1] <= self.horizon:
                raise ProblemError(f"goal_at window must be (first, last) sampling instants within 0..{self.horizon}, got {ga!r}")
        elif ga not in (GOAL_ANY_STEP, GOAL_LAST_STEP):
            raise ProblemError(f"goal_at must be {GOAL_ANY_STEP!r}, {GOAL_LAST_STEP!r} or a (first, last) window, got {ga!r}")
        if self.unsafe is None:
            if self.unsafe_bounded is not None:
                raise ProblemError("unsafe_bounded needs an unsafe set")
        elif self.unsafe_bounded is None:
            if self.unsafe.bounded:
                object.__setattr__(self, "unsafe_bounded", self.unsafe)
        elif not self.unsafe_bounded.bounded:
            raise ProblemError("unsafe_bounded must be a bounded set")

    @property
    def has_unsafe(self) -> bool:
        return self.unsafe is not None

    @property
    def kind(self) -> str:
        """``"reach-avoid"`` (an unsafe set to avoid and a goal) or ``"reach"`` (a goal only)."""
        return "reach-avoid" if self.unsafe is not None else "reach"

    def goal_steps(self) -> range:
        """The sampling instants at which the goal may be met (see the class docstring)."""
        if self.goal_at == GOAL_ANY_STEP:
            return range(0, self.horizon + 1)
        if self.goal_at == GOAL_LAST_STEP:
            return range(self.horizon, self.horizon + 1)
        return range(self.goal_at[0], self.goal_at[1] + 1)

    def with_x0(self, x0: Box | Polytope) -> "ReachAvoidProblem":
        return replace(self, x0=x0)

    def with_horizon(self, horizon: int) -> "ReachAvoidProblem":
        return replace(self, horizon=horizon)
