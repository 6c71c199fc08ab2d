"""Reach-avoid problems: a plant, its sets and a horizon (problem data only).

Algorithm settings live elsewhere (:mod:`engine.reach`, :mod:`engine.learn`);
docs/design.md, principle 4.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .sets import AnySet, Box, HalfSpace, Polytope
from .system import System

__all__ = ["ReachAvoidProblem", "Condition", "Constraint", "ProblemError", "GOAL_ANY_STEP", "GOAL_LAST_STEP", "INSIDE", "AVOID"]

GOAL_ANY_STEP = "any-step"
GOAL_LAST_STEP = "last-step"
INSIDE = "inside"
AVOID = "avoid"
_TIME_TOL = 1e-9


class ProblemError(ValueError):
    """The problem data are inconsistent (dimensions, empty or unbounded sets)."""


@dataclass(frozen=True)
class Condition:
    """A set condition active over the time window ``start <= t <= end`` (seconds).

    ``kind="inside"``: ``phi(x0, t) in region`` for every such ``t`` (Single Pendulum:
    ``x1 in [0, 1]`` for ``t in [0.5, 1]``); ``kind="avoid"``: ``phi(x0, t) not in
    region`` for every such ``t``.  ``region`` may be unbounded (a half-space).
    """

    kind: str
    region: AnySet
    start: float
    end: float

    def __post_init__(self):
        if self.kind not in (INSIDE, AVOID):
            raise ProblemError(f"condition kind must be {INSIDE!r} or {AVOID!r}, got {self.kind!r}")
        if not (math.isfinite(self.start) and math.isfinite(self.end) and 0.0 <= self.start <= self.end):
            raise ProblemError(f"condition window must be 0 <= start <= end (seconds), got [{self.start}, {self.end}]")

    def periods(self, period: float, horizon: int) -> list[int]:
        """Control periods ``k`` whose open interval ``(k p, (k+1) p)`` meets the window.

        Their time-interval sets must satisfy the condition; the window's end points on
        the sampling grid are covered by :meth:`instants` (time-point sets), so a window
        that starts or ends on a sampling instant does not drag in the neighbouring period.
        """
        tol = _TIME_TOL * period
        return [k for k in range(horizon) if k * period < self.end - tol and (k + 1) * period > self.start + tol]

    def instants(self, period: float, horizon: int) -> list[int]:
        """Sampling instants ``k`` (``0..horizon``) with ``start <= k p <= end``."""
        tol = _TIME_TOL * period
        return [k for k in range(horizon + 1) if self.start - tol <= k * period <= self.end + tol]

    def active(self, times):
        """Mask of the ``times`` (seconds, an array) inside the window."""
        t = np.asarray(times, dtype=float)
        tol = _TIME_TOL * max(1.0, abs(float(self.end)))
        return (t >= self.start - tol) & (t <= self.end + tol)

    def describe(self) -> str:
        return f"{'inside' if self.kind == INSIDE else 'outside'} {_describe_set(self.region)} for t in [{self.start:g}, {self.end:g}]"


@dataclass(frozen=True)
class Constraint:
    """A nonlinear constraint ``g(x) <= 0`` at all times (Docking's speed limit).

    ``g(x, ops)`` is written like a dynamics function (``x[..., i]``, ``ops.sqrt``...)
    and returns one value per state.  Simulation evaluates it on floats; the verifier
    first on intervals over the bounding box of each time-interval set (interval
    arithmetic with outward rounding, :mod:`engine.arith.interval`), which encloses
    its range there, and where that fails on the period's Taylor models (``g`` in
    Taylor-model arithmetic, then its range bound: it keeps the dependence between
    the states that the box loses; :func:`engine.reach.result._constraint_holds`).

    ``g_models`` (optional) is a form with the same sign as ``g`` at every state, used
    on Taylor models in place of ``g`` where ``g``'s own form cannot be expanded
    (``sqrt`` of a model whose range reaches 0: Docking's speed ``|v|`` with ``v``
    around 0, compared squared).  The scene states why the signs agree.
    """

    g: object
    name: str = "g(x) <= 0"
    g_models: object = None

    def __post_init__(self):
        if not callable(self.g):
            raise ProblemError("a constraint needs a function g(x, ops)")
        if self.g_models is not None and not callable(self.g_models):
            raise ProblemError("g_models must be a function g(x, ops) (or None)")


def _describe_set(s) -> str:
    if isinstance(s, Box):
        return "the box " + " x ".join(f"[{lo:g}, {hi:g}]" for lo, hi in zip(s.lo, s.hi))
    if isinstance(s, HalfSpace):
        return f"the half-space {s.a.tolist()} . x <= {s.b:g}"
    return f"a polytope of {len(s.vertices())} vertices"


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
    at all times.
    Goal (``goal=None``: no reach part): ``phi(x0, k * period) in goal`` for every ``x0`` at one sampling instant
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
    goal: Box | Polytope | None
    horizon: int
    unsafe_bounded: Box | Polytope | None = None
    goal_at: str | tuple[int, int] = GOAL_ANY_STEP
    safe: AnySet | None = None
    conditions: tuple[Condition, ...] = ()
    constraints: tuple[Constraint, ...] = ()

    def __post_init__(self):
        n = self.system.n
        object.__setattr__(self, "conditions", tuple(self.conditions))
        object.__setattr__(self, "constraints", tuple(self.constraints))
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
        if self.goal is None and self.unsafe is None and self.safe is None and not self.conditions and not self.constraints:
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

    @property
    def classic(self) -> bool:
        """Only an unsafe set (or none) and a goal: the paper's kinds, decided with their verdict words."""
        return self.goal is not None and self.safe is None and not self.conditions and not self.constraints

    @property
    def kind(self) -> str:
        """``"reach-avoid"`` (an unsafe set to avoid and a goal), ``"reach"`` (a goal only), else the
        parts of the conjunction joined by ``" & "`` (``avoid``, ``stay-inside``, ``window``, ``reach``)."""
        if self.classic:
            return "reach-avoid" if self.unsafe is not None else "reach"
        parts = [name for name, present in (("avoid", self.unsafe is not None), ("stay-inside", self.safe is not None),
                                            ("window", bool(self.conditions)), ("constraint", bool(self.constraints)),
                                            ("reach", self.goal is not None)) if present]
        return " & ".join(parts)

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
