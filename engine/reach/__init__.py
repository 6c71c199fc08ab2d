"""Reachability front door: ``verify(problem, controller)`` picks the verifier.

Affine plant with an affine controller: the exact affine verifier
(:mod:`engine.reach.linear`); anything else, a problem without an unsafe set or
with a goal restricted in time, or :class:`TaylorReachOptions` asked for
explicitly: Taylor-model flowpipes (:mod:`engine.reach.taylor`).  :class:`AutoReachOptions`
(:mod:`engine.reach.strategy`) searches their settings, and splits of X_0, until one decides.  Either returns
a :class:`ReachResult`: the :class:`Flowpipe` (sets), the :class:`Verdict` and the
backend's point map.

Both take the controller of each period from ``controller.at(k)``: a switched
controller (:class:`engine.controllers.SwitchedController`) gets one flowpipe over
the whole horizon, its parts' flowpipes concatenated at the switch, and one verdict
for all of it.  It is affine, and goes to the exact verifier, only when both parts are.

A discrete-time plant (``System(discrete=True)``) goes to :mod:`engine.reach.discrete`
(reachable boxes, branching on a mode-switching controller's possible modes), the only
verifier that takes one, and the only one that takes a controller with a set of inputs.
"""

from __future__ import annotations

from .discrete import DiscreteReachOptions, reach_discrete
from .linear import AffinePointMap, AffineReachOptions, reach_affine
from .result import (PROVED, PROVED_VERDICTS, REACH_AVOID, REACHED, UNKNOWN, UNSAFE, VERDICTS, VIOLATED, VIOLATED_VERDICTS,
                     Flowpipe, PointMap, ReachResult, ReachSet, Verdict, verdict_group)
from .split import AdaptiveSplitOptions, SplitReachOptions, probe_options, without_counterexample, work_of
from .strategy import AutoReachOptions, VerifierChoice, describe_settings, settings_from_json, settings_to_json
from .taylor import PolynomialPointMap, TaylorReachOptions, reach_taylor

ReachOptions = (AffineReachOptions | TaylorReachOptions | DiscreteReachOptions | SplitReachOptions | AdaptiveSplitOptions
                | AutoReachOptions)
"""Settings of a verifier (or of a search over them, :class:`AutoReachOptions`)."""

__all__ = [
    "verify",
    "ReachOptions",
    "AffineReachOptions",
    "TaylorReachOptions",
    "SplitReachOptions",
    "DiscreteReachOptions",
    "reach_discrete",
    "AdaptiveSplitOptions",
    "AutoReachOptions",
    "VerifierChoice",
    "settings_to_json",
    "settings_from_json",
    "describe_settings",
    "work_of",
    "without_counterexample",
    "probe_options",
    "Flowpipe",
    "ReachSet",
    "Verdict",
    "PointMap",
    "AffinePointMap",
    "PolynomialPointMap",
    "ReachResult",
    "REACH_AVOID",
    "REACHED",
    "PROVED",
    "VIOLATED",
    "UNSAFE",
    "UNKNOWN",
    "VERDICTS",
]


def verify(problem, controller, options: ReachOptions | None = None) -> ReachResult:
    """Over-approximate the closed loop's reachable sets and decide the problem's property.

    ``options.reach(problem, controller)`` does the work: any object with that method
    selects its own backend, so a new verifier needs no change here.

    Returns a :class:`ReachResult` whose ``verdict.kind`` is ``reach-avoid`` only when proved.
    """
    n, m = problem.system.n, problem.system.m
    if (controller.n, controller.m) != (n, m):
        raise ValueError(
            f"controller maps {controller.n} states to {controller.m} inputs; the plant has {n} states and {m} inputs"
        )
    discrete = bool(getattr(problem.system, "discrete", False))
    if discrete and options is None:
        options = DiscreteReachOptions()
    if discrete != bool(getattr(options, "discrete_time", False)):
        raise ValueError("a discrete-time plant needs DiscreteReachOptions, which take discrete-time plants only"
                         if discrete else f"{type(options).__name__} need a discrete-time plant (System(discrete=True))")
    if getattr(controller, "set_valued", False) and not discrete:
        raise ValueError("a controller with a set of inputs (a mode-switching controller) is verified on discrete-time plants only")
    # the options pick their backend (each options type's ``reach``); the default is the
    # affine one's, which hands anything not affine to Taylor models
    return (options if options is not None else AffineReachOptions()).reach(problem, controller)
