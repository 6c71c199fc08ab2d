"""Flowpipes and verdicts: what every verifier returns (DESIGN.md principle 5)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..sets import Polytope

Array = NDArray[np.float64]

REACH_AVOID = "reach-avoid"
UNSAFE = "unsafe"
UNKNOWN = "unknown"
VERDICTS = (REACH_AVOID, UNSAFE, UNKNOWN)

__all__ = ["Flowpipe", "REACH_AVOID", "UNSAFE", "UNKNOWN", "VERDICTS", "decide", "poly_images"]


def decide(period: float, horizon: int, computed: int, unsafe_step, goal_step, find_counterexample, stop_reason: str = ""):
    """Verdict, reason and counterexample from what a verifier found (shared by all verifiers).

    ``computed`` periods of ``horizon`` were enclosed (fewer when the flowpipe stopped,
    with ``stop_reason``); ``find_counterexample()`` returns ``(x0, t)`` or None and is
    only called when some time-interval set meets the unsafe set.
    """
    if unsafe_step is None and goal_step is not None and computed == horizon:
        return REACH_AVOID, (
            f"proved: no time-interval set meets the unsafe set over {horizon} periods, "
            f"and every state is in the goal at step {goal_step} (t = {goal_step * period:.4g})"
        ), None
    if unsafe_step is not None:
        found = find_counterexample()
        if found is not None:
            x0, t_hit = found
            return UNSAFE, (
                f"counterexample: the trajectory from x0 = {np.array2string(np.asarray(x0), precision=6)} "
                f"enters the unsafe set at t = {t_hit:.4g}"
            ), np.asarray(x0)
        return UNKNOWN, (
            f"the time-interval set of period {unsafe_step} "
            f"(t in [{unsafe_step * period:.4g}, {(unsafe_step + 1) * period:.4g}]) "
            "meets the unsafe set; no counterexample found"
        ), None
    if computed < horizon:
        return UNKNOWN, stop_reason or f"the flowpipe stops after period {computed} of {horizon}", None
    return UNKNOWN, f"safe over {horizon} periods, but no time-point set lies inside the goal", None


def poly_images(points: Array, x0_center: Array, x0_radius: Array, poly: Array, exps: Array, reframes: dict) -> Array:
    """Images of points of ``X_0`` under a Taylor-model flowpipe's polynomials, (steps, N, n).

    ``poly[k]`` is the polynomial of step ``k`` over its own coordinates; at a step in
    ``reframes`` (``A, c``) the models after it use ``xi = A (state - c)``.
    """
    xi = (np.asarray(points, dtype=float) - x0_center) / np.where(x0_radius > 0, x0_radius, 1.0)
    out = np.empty((len(poly), len(xi), poly.shape[1]))
    for k in range(len(poly)):
        mono = np.prod(xi[:, None, :] ** exps[None, :, :], axis=2)  # (N, M)
        out[k] = mono @ poly[k].T
        if k in reframes:
            A, c = reframes[k]
            xi = (out[k] - c) @ A.T
    return out


@dataclass(frozen=True, eq=False)
class Flowpipe:
    """Over-approximation of the closed loop's reachable states over a horizon.

    ``time_point_sets[k]`` encloses every state at the sampling instant ``k * period``
    (``k = 0 .. horizon``); ``time_interval_sets[k]`` encloses every state during the
    ``k``-th control period ``[k * period, (k + 1) * period]`` (``k = 0 .. horizon-1``).
    ``controls[k]`` bounds the control input of period ``k`` as ``(lo, hi)`` rows.

    ``verdict`` is one of ``reach-avoid`` (proved), ``unsafe`` (a simulated trajectory
    from ``counterexample`` enters the unsafe set) or ``unknown``, with a ``reason``.
    ``goal_step`` is the first sampling instant whose set lies inside the goal;
    ``unsafe_step`` the first period whose time-interval set meets the unsafe set.

    ``meets_unsafe[k]`` says whether time-interval set ``k`` meets the unsafe set.

    ``maps`` / ``offsets`` (shape (horizon+1, n, n) and (horizon+1, n)), when present,
    give each time-point set as the affine image ``maps[k] @ x0 + offsets[k]`` of
    the initial set: :meth:`push_all` moves points of ``X_0`` along the flow with them.
    A Taylor-model flowpipe instead carries ``poly`` (shape (horizon+1, n, M)), the
    polynomial part of each time-point model over ``xi = (x0 - x0_center) / x0_radius``
    with monomial exponents ``poly_exps``; :meth:`push_all` evaluates it (the remainder,
    tiny, is left out: pushed points serve the metrics, not the proof).
    """

    time_point_sets: list[Polytope]
    time_interval_sets: list[Polytope]
    controls: Array
    verdict: str
    reason: str
    period: float
    counterexample: Array | None = None
    goal_step: int | None = None
    unsafe_step: int | None = None
    maps: Array | None = None
    offsets: Array | None = None
    meets_unsafe: NDArray[np.bool_] | None = None
    poly: Array | None = None
    poly_exps: NDArray[np.int_] | None = None
    x0_center: Array | None = None
    x0_radius: Array | None = None
    info: dict = field(default_factory=dict)

    @property
    def horizon(self) -> int:
        return len(self.time_interval_sets)

    @property
    def proved(self) -> bool:
        return self.verdict == REACH_AVOID

    def safe_over(self, horizon: int) -> bool:
        """Proved safe for ``horizon`` periods: all of them enclosed, none meeting X_u."""
        return self.unsafe_step is None and self.horizon == horizon

    @property
    def last(self) -> Polytope:
        return self.time_point_sets[-1]

    def push_all(self, points: Array) -> Array:
        """Images of points of ``X_0`` at every sampling instant, shape (horizon+1, N, n)."""
        pts = np.asarray(points, dtype=float)
        if self.maps is not None:
            return np.einsum("kab,nb->kna", self.maps, pts) + self.offsets[:, None, :]
        if self.poly is None:
            raise NotImplementedError("this flowpipe carries no point map")
        return poly_images(pts, self.x0_center, self.x0_radius, self.poly, self.poly_exps, self.info.get("reframes", {}))

    def to_json(self) -> dict:
        """The ``vitl verify --json`` object: verdict, reason and every set's vertices."""
        return {
            "verdict": self.verdict,
            "reason": self.reason,
            "period": self.period,
            "horizon": self.horizon,
            "goal_step": self.goal_step,
            "unsafe_step": self.unsafe_step,
            "counterexample": None if self.counterexample is None else self.counterexample.tolist(),
            "controls": self.controls.tolist(),
            "time_point_sets": [s.vertices().tolist() for s in self.time_point_sets],
            "time_interval_sets": [s.vertices().tolist() for s in self.time_interval_sets],
        }
