"""Reachability front door: ``verify(problem, controller)`` picks the verifier.

Affine plant with an affine controller: the exact affine verifier
(:mod:`engine.reach.linear`).  Other combinations need the Taylor-model verifier,
which is not part of this release yet.
"""

from __future__ import annotations

from .linear import AffineReachOptions, reach_affine
from .result import REACH_AVOID, UNKNOWN, UNSAFE, VERDICTS, Flowpipe

__all__ = ["verify", "AffineReachOptions", "Flowpipe", "REACH_AVOID", "UNSAFE", "UNKNOWN", "VERDICTS"]


def verify(problem, controller, options: AffineReachOptions | None = None) -> Flowpipe:
    """Over-approximate the closed loop's reachable sets and decide reach-avoid.

    Returns a :class:`Flowpipe` whose ``verdict`` is ``reach-avoid`` only when proved.
    """
    n, m = problem.system.n, problem.system.m
    if (getattr(controller, "n", n), getattr(controller, "m", m)) != (n, m):
        raise ValueError(
            f"controller maps {controller.n} states to {controller.m} inputs; the plant has {n} states and {m} inputs"
        )
    if problem.system.affine is not None and getattr(controller, "is_affine", False):
        return reach_affine(problem, controller, options or AffineReachOptions())
    raise NotImplementedError(
        "only affine plants with affine controllers can be verified so far "
        "(the Taylor-model verifier for nonlinear plants and network controllers is planned)"
    )
