"""What every verifier returns: a flowpipe (sets), a verdict, and a point map.

:func:`engine.reach.verify` returns a :class:`ReachResult` with three parts kept apart:

* :class:`Flowpipe`: the sets only (time-point and time-interval enclosures, the
  bounds of the controls, which periods meet X_u);
* :class:`Verdict`: reach-avoid / unsafe / unknown, the reason, a confirmed
  counterexample, the first goal and unsafe steps;
* a point map (:class:`PointMap`): how points of X_0 move along the flow, given by
  each backend beside its verifier (:class:`engine.reach.linear.AffinePointMap`,
  :class:`engine.reach.taylor.PolynomialPointMap`); metrics push samples through it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from ..sets import Polytope

Array = NDArray[np.float64]

REACH_AVOID = "reach-avoid"
UNSAFE = "unsafe"
UNKNOWN = "unknown"
VERDICTS = (REACH_AVOID, UNSAFE, UNKNOWN)

__all__ = ["Flowpipe", "Verdict", "PointMap", "ReachResult", "REACH_AVOID", "UNSAFE", "UNKNOWN", "VERDICTS", "decide"]


@dataclass(frozen=True, eq=False)
class Flowpipe:
    """Over-approximation of the closed loop's reachable states over a horizon (sets only).

    ``time_point_sets[k]`` encloses every state at the sampling instant ``k * period``
    (``k = 0 .. horizon``); ``time_interval_sets[k]`` encloses every state during the
    ``k``-th control period ``[k * period, (k + 1) * period]`` (``k = 0 .. horizon-1``).
    ``controls[k]`` bounds the control input of period ``k`` as ``(lo, hi)`` rows, shape
    (horizon, m, 2).  ``meets_unsafe[k]`` says whether time-interval set ``k`` meets X_u.
    """

    time_point_sets: list[Polytope]
    time_interval_sets: list[Polytope]
    controls: Array
    period: float
    meets_unsafe: NDArray[np.bool_] | None = None

    @property
    def horizon(self) -> int:
        """Number of enclosed control periods (fewer than the problem's when the flowpipe stopped)."""
        return len(self.time_interval_sets)

    @property
    def last(self) -> Polytope:
        return self.time_point_sets[-1]

    def to_json(self) -> dict:
        return {
            "period": self.period,
            "horizon": self.horizon,
            "controls": self.controls.tolist(),
            "time_point_sets": [s.vertices().tolist() for s in self.time_point_sets],
            "time_interval_sets": [s.vertices().tolist() for s in self.time_interval_sets],
        }


@dataclass(frozen=True, eq=False)
class Verdict:
    """The decision on a flowpipe: ``kind`` is ``reach-avoid`` (proved), ``unsafe`` or ``unknown``.

    ``unsafe`` comes with ``counterexample``, an initial state whose densely simulated
    trajectory enters X_u.  ``goal_step`` is the first sampling instant whose set lies
    inside X_g; ``unsafe_step`` the first period whose time-interval set meets X_u.
    """

    kind: str
    reason: str
    counterexample: Array | None = None
    goal_step: int | None = None
    unsafe_step: int | None = None

    def __post_init__(self):
        if self.kind not in VERDICTS:
            raise ValueError(f"unknown verdict {self.kind!r} (one of {', '.join(VERDICTS)})")

    def __eq__(self, other):
        if isinstance(other, str):  # a migration hazard: `verdict == "reach-avoid"` would be silently False
            raise TypeError("compare verdict.kind with a verdict name, not the Verdict object")
        return NotImplemented

    __hash__ = object.__hash__

    @property
    def proved(self) -> bool:
        return self.kind == REACH_AVOID

    def to_json(self) -> dict:
        return {
            "verdict": self.kind,
            "reason": self.reason,
            "goal_step": self.goal_step,
            "unsafe_step": self.unsafe_step,
            "counterexample": None if self.counterexample is None else np.asarray(self.counterexample).tolist(),
        }


@runtime_checkable
class PointMap(Protocol):
    """How points of X_0 move along a verifier's flow."""

    def push(self, points: Array) -> Array:
        """Images of points of X_0 (shape (N, n)) at every sampling instant, shape (steps, N, n)."""
        ...


@dataclass(frozen=True, eq=False)
class ReachResult:
    """What a verifier returns: ``flowpipe`` (sets), ``verdict`` and ``point_map`` (None if the backend has none).

    ``info`` holds the backend's settings worth reporting (order, sub-steps, error radii).
    """

    flowpipe: Flowpipe
    verdict: Verdict
    point_map: PointMap | None = None
    info: dict = field(default_factory=dict)

    @property
    def proved(self) -> bool:
        return self.verdict.proved

    def safe_over(self, horizon: int) -> bool:
        """Proved safe for ``horizon`` periods: all of them enclosed, none meeting X_u."""
        return self.verdict.unsafe_step is None and self.flowpipe.horizon == horizon

    def push(self, points: Array) -> Array:
        """Images of points of X_0 at every sampling instant, shape (steps, N, n)."""
        if self.point_map is None:
            raise NotImplementedError("this verifier's result carries no point map")
        return self.point_map.push(points)

    def to_json(self) -> dict:
        """The ``vitl verify --json`` object: verdict, reason and every set's vertices."""
        return {**self.verdict.to_json(), **self.flowpipe.to_json()}


def decide(period: float, horizon: int, computed: int, unsafe_step, goal_step, find_counterexample, stop_reason: str = "") -> Verdict:
    """The verdict from what a verifier found (shared by all verifiers).

    ``computed`` periods of ``horizon`` were enclosed (fewer when the flowpipe stopped,
    with ``stop_reason``); ``find_counterexample()`` returns ``(x0, t)`` or None and is
    only called when some time-interval set meets the unsafe set.
    """
    steps = {"goal_step": goal_step, "unsafe_step": unsafe_step}
    if unsafe_step is None and goal_step is not None and computed == horizon:
        return Verdict(REACH_AVOID, (
            f"proved: no time-interval set meets the unsafe set over {horizon} periods, "
            f"and every state is in the goal at step {goal_step} (t = {goal_step * period:.4g})"
        ), **steps)
    if unsafe_step is not None:
        found = find_counterexample()
        if found is not None:
            x0, t_hit = found
            return Verdict(UNSAFE, (
                f"counterexample: the trajectory from x0 = {np.array2string(np.asarray(x0), precision=6)} "
                f"enters the unsafe set at t = {t_hit:.4g}"
            ), np.asarray(x0), **steps)
        return Verdict(UNKNOWN, (
            f"the time-interval set of period {unsafe_step} "
            f"(t in [{unsafe_step * period:.4g}, {(unsafe_step + 1) * period:.4g}]) "
            "meets the unsafe set; no counterexample found"
        ), **steps)
    if computed < horizon:
        return Verdict(UNKNOWN, stop_reason or f"the flowpipe stops after period {computed} of {horizon}", **steps)
    return Verdict(UNKNOWN, f"safe over {horizon} periods, but no time-point set lies inside the goal", **steps)
