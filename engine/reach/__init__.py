"""Reachability front door: ``verify(problem, controller)`` picks the verifier.

Affine plant with an affine controller: the exact affine verifier
(:mod:`engine.reach.linear`); anything else, a problem without an unsafe set or
with a goal restricted in time, or :class:`TaylorReachOptions` asked for
explicitly: Taylor-model flowpipes (:mod:`engine.reach.taylor`).

Both take the controller of each period from ``controller.at(k)``: a switched
controller (:class:`engine.controllers.SwitchedController`) gets one flowpipe over
the whole horizon, its parts' flowpipes concatenated at the switch, and one verdict
for all of it.  It is affine, and goes to the exact verifier, only when both parts are.
"""

from __future__ import annotations

from .linear import AffineReachOptions, reach_affine
from .result import REACH_AVOID, REACHED, UNKNOWN, UNSAFE, VERDICTS, VIOLATED, Flowpipe
from .taylor import TaylorReachOptions, reach_taylor

__all__ = [
    "verify",
    "AffineReachOptions",
    "TaylorReachOptions",
    "Flowpipe",
    "REACH_AVOID",
    "REACHED",
    "VIOLATED",
    "UNSAFE",
    "UNKNOWN",
    "VERDICTS",
]


def verify(problem, controller, options: AffineReachOptions | TaylorReachOptions | None = None) -> Flowpipe:
    """Over-approximate the closed loop's reachable sets and decide reach-avoid.

    Returns a :class:`Flowpipe` whose ``verdict`` is ``reach-avoid`` only when proved.
    """
    n, m = problem.system.n, problem.system.m
    if (getattr(controller, "n", n), getattr(controller, "m", m)) != (n, m):
        raise ValueError(
            f"controller maps {controller.n} states to {controller.m} inputs; the plant has {n} states and {m} inputs"
        )
    if isinstance(options, TaylorReachOptions):
        return reach_taylor(problem, controller, options)
    if problem.unsafe is None or problem.goal_at != "any-step":  # other property kinds: Taylor models
        return reach_taylor(problem, controller, TaylorReachOptions())
    if problem.system.affine is not None and getattr(controller, "is_affine", False):
        return reach_affine(problem, controller, options or AffineReachOptions())
    return reach_taylor(problem, controller, TaylorReachOptions())
