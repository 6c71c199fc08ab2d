"""Reach-avoid problems: a plant, its sets and a horizon (problem data only).

Algorithm settings live elsewhere (:mod:`engine.reach`, :mod:`engine.learn`);
docs/design.md, principle 4.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from .properties import AVOID, GOAL_ANY_STEP, GOAL_LAST_STEP, INSIDE, PART_KINDS, Avoid, Bound, Condition, Constraint, Part, ProblemError, Reach, StayInside, Window
from .sets import AnySet, Box, HalfSpace, Polytope
from .system import System

__all__ = ["ReachAvoidProblem", "Condition", "Constraint", "ProblemError", "GOAL_ANY_STEP", "GOAL_LAST_STEP", "INSIDE", "AVOID"]

_TIME_TOL = 1e-9


@dataclass(frozen=True)
class ReachAvoidProblem:
    """Reach-avoid specification for ``system`` from ``x0`` over ``horizon`` periods.

    Safety: ``phi(x0, t) not in unsafe`` for all ``t in [0, horizon * period]``;
    ``unsafe=None`` states no safety part (a pure reach property, as the ReachNN
    benchmarks are).
    Staying inside: ``phi(x0, t) in safe`` for all ``t`` (``safe=None``: no such part);
    its complement is an unbounded unsafe set, so it is checked as containment of
    every time-interval set in ``safe`` (TORA: stay in ``[-2, 2]^4``).
    Windowed conditions: ``conditions`` is a tuple of :class:`Condition`, each an
    inside/avoid condition active for ``t`` in its window only.
    Nonlinear constraints: ``constraints``, each a :class:`Constraint` ``g(x) <= 0``
    at all times.  Further kinds: ``extra_parts``, parts of a kind registered in
    :data:`engine.properties.PART_KINDS`; :attr:`parts` lists every part as an object.
    Goal (``goal=None``: no reach part): ``phi(x0, k * period) in goal`` for every ``x0`` at one sampling instant
    ``k`` of :meth:`goal_steps`, which ``goal_at`` chooses: ``"any-step"`` (some
    instant within the horizon, the paper's problems), ``"last-step"`` (the instant
    after the last period) or a window ``(first, last)`` of instants.  A field that is
    absent (None, empty) is not part of the property.
    ``unsafe_bounded`` is a bounded stand-in for ``unsafe`` where a measure on it is
    needed (the Wasserstein metric); it defaults to ``unsafe`` when that is bounded.
    """

    system: System
    x0: Box | Polytope
    unsafe: AnySet | None
    goal: Box | Polytope | None
    horizon: int
    unsafe_bounded: Box | Polytope | None = None
    goal_at: str | tuple[int, int] = GOAL_ANY_STEP
    safe: AnySet | None = None
    conditions: tuple[Condition, ...] = ()
    constraints: tuple[Constraint, ...] = ()
    extra_parts: tuple[Part, ...] = ()

    def __post_init__(self):
        n = self.system.n
        object.__setattr__(self, "conditions", tuple(self.conditions))
        object.__setattr__(self, "constraints", tuple(self.constraints))
        object.__setattr__(self, "extra_parts", tuple(self.extra_parts))
        for part in self.extra_parts:
            if not isinstance(part, Part) or PART_KINDS.get(part.kind) is not type(part):
                raise ProblemError(f"extra_parts must be parts of a registered kind (engine.properties.PART_KINDS), "
                                   f"got {type(part).__name__}")
        for c in self.constraints:
            if not isinstance(c, Constraint):
                raise ProblemError(f"constraints must be Constraint objects, got {type(c).__name__}")
        for c in self.conditions:
            if not isinstance(c, Condition):
                raise ProblemError(f"conditions must be Condition objects, got {type(c).__name__}")
        for name in ("x0", "unsafe", "goal", "unsafe_bounded", "safe"):
            s = getattr(self, name)
            if s is not None and s.dim != n:
                raise ProblemError(f"{name} is {s.dim}-dimensional but the plant has {n} states")
        for i, c in enumerate(self.conditions):
            if c.region.dim != n:
                raise ProblemError(f"condition {i} is {c.region.dim}-dimensional but the plant has {n} states")
            if c.end > self.horizon * self.system.period * (1 + _TIME_TOL):
                raise ProblemError(f"condition {i} ends at t = {c.end:g}, after the horizon ({self.horizon * self.system.period:g} s)")
        if not self.parts:
            raise ProblemError("the property is empty: give an unsafe set, a safe set, a goal or a windowed condition")
        if isinstance(self.x0, HalfSpace) or not getattr(self.x0, "bounded", False):
            raise ProblemError("the initial set X_0 must be bounded")
        if isinstance(self.x0, Polytope) and self.x0.volume <= 0:
            raise ProblemError("the initial set X_0 is flat (zero volume)")
        if self.goal is not None and not self.goal.bounded:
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

    @cached_property
    def parts(self) -> tuple[Part, ...]:
        """The property's parts (:mod:`engine.properties`), in this order: avoid, stay inside, the
        windowed conditions, the constraints, the extra parts, the goal."""
        out: list[Part] = []
        if self.unsafe is not None:
            out.append(Avoid(self.unsafe))
        if self.safe is not None:
            out.append(StayInside(self.safe))
        out += [Window(c, i) for i, c in enumerate(self.conditions)]
        out += [Bound(c, i) for i, c in enumerate(self.constraints)]
        out += list(self.extra_parts)
        if self.goal is not None:
            out.append(Reach(self.goal))
        return tuple(out)

    @property
    def classic(self) -> bool:
        """Only an unsafe set (or none) and a goal: the paper's kinds, decided with their verdict words."""
        return self.goal is not None and self.safe is None and not self.conditions and not self.constraints and not self.extra_parts

    @property
    def kind(self) -> str:
        """``"reach-avoid"`` (an unsafe set to avoid and a goal), ``"reach"`` (a goal only), else the
        parts of the conjunction joined by ``" & "`` (``avoid``, ``stay-inside``, ``window``, ``reach``)."""
        if self.classic:
            return "reach-avoid" if self.unsafe is not None else "reach"
        kinds: list[str] = []
        for part in self.parts:
            if part.kind not in kinds:
                kinds.append(part.kind)
        return " & ".join(kinds)

    def goal_steps(self) -> range:
        """The sampling instants at which the goal may be met (see the class docstring; empty without a goal)."""
        if self.goal is None:
            return range(0)
        if self.goal_at == GOAL_ANY_STEP:
            return range(0, self.horizon + 1)
        if self.goal_at == GOAL_LAST_STEP:
            return range(self.horizon, self.horizon + 1)
        return range(self.goal_at[0], self.goal_at[1] + 1)

    def with_x0(self, x0: Box | Polytope) -> "ReachAvoidProblem":
        return replace(self, x0=x0)

    def with_horizon(self, horizon: int) -> "ReachAvoidProblem":
        return replace(self, horizon=horizon)
