"""Hybrid control learning (paper, discussion): a network for safety, then a linear controller.

Phase 1 learns a small network (:class:`engine.controllers.MLPTemplate`) for
*safety only* over the first ``switch`` periods: Algorithm 1 on the problem cut to
``switch`` periods, with the goal step ``beta = 0``, stopped as soon as its flowpipe
is proved to avoid ``X_u`` over all ``switch`` periods.  Phase 2 learns the scene's
(linear) template for reach-avoid from ``X_0'``, the bounding box of the network's
time-point set at step ``switch``, over the remaining ``horizon - switch`` periods,
with the scene's own learning settings.  The two make a
:class:`engine.controllers.SwitchedController`, which is then verified end to end
over the whole horizon from the original ``X_0``: only that verdict counts.

:class:`HybridLearner` is the stepper (the interface of :class:`engine.learn.Learner`);
:func:`learn_hybrid` runs it to the end.  A :class:`HybridScene` (a
:class:`engine.scene.Scene` with a ``hybrid`` setting) is learned this way: its
:meth:`HybridScene.make_learner` returns a :class:`HybridLearner`, which
:func:`engine.pipeline.run_learning` and the viewer drive like any learner.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
from numpy.typing import NDArray

from .controllers import ACTIVATIONS, MLPTemplate, SwitchedController, SwitchedTemplate
from .learn import Iteration, Learner, LearnOptions
from .problem import ReachAvoidProblem
from .reach import AffineReachOptions, Flowpipe, ReachResult, TaylorReachOptions, verify
from .scene import Scene
from .sets import Box

Array = NDArray[np.float64]

__all__ = [
    "HybridOptions",
    "HybridResult",
    "HybridLearner",
    "HybridScene",
    "learn_hybrid",
]

PHASES = ("first", "second", "end-to-end", "done")

# Phase 1 on ACC (measured): SPSA signs of 0.05 on every weight and steps capped at 0.3
# (alpha = 1 makes nearly every step the capped one: a normalised ascent on d_u).  From
# the paper's U[0, 1] initialisation (full throttle) it brakes safely in 12-41 iterations
# (seeds 0-9); with alpha = 0.01 seed 3 stalls with every hidden unit dead and u ~ b_2 ~ 1.
FIRST_DEFAULTS = LearnOptions(
    metric="geometric", alpha=1.0, beta=0.0, perturbation=0.05, perturbation_kind="sign", max_step=0.3, max_iter=300
)


@dataclass(frozen=True)
class HybridOptions:
    """Settings of hybrid learning.

    switch: periods of the network (phase 1); the linear controller takes over at ``switch``.
    sizes, activations, bias: the network (:class:`MLPTemplate`; input size first).
    first: Algorithm 1's settings for phase 1; ``beta`` must be 0 (the goal plays no
        part).  Use the geometric metric: its ``d_u`` sees every time-interval set,
        while the Wasserstein ``W_u`` is a minimum over time-point sets that includes
        ``X_0`` itself, flat in ``theta`` over so short a horizon (measured: it stalls).
    second: phase 2's settings; None takes the scene's defaults (or those given to
        :func:`engine.pipeline.run_learning`).
    verify: Taylor-model settings for phase 1 and for the end-to-end verification.
    second_verify: verifier settings for phase 2 (None: the front door's default, the
        exact affine verifier for a linear controller of an affine plant).
    """

    switch: int = 6
    sizes: tuple[int, ...] = (2, 4, 1)
    activations: tuple[str, ...] = ("relu", "linear")
    bias: bool = True
    first: LearnOptions = FIRST_DEFAULTS
    second: LearnOptions | None = None
    verify: TaylorReachOptions = TaylorReachOptions()
    second_verify: AffineReachOptions | TaylorReachOptions | None = None

    def __post_init__(self):
        if isinstance(self.switch, bool) or not isinstance(self.switch, (int, np.integer)) or self.switch < 1:
            raise ValueError(f"switch must be an integer >= 1 (periods of the network), got {self.switch!r}")
        sizes, acts = tuple(self.sizes), tuple(self.activations)
        if len(sizes) < 2 or not all(isinstance(s, (int, np.integer)) and not isinstance(s, bool) and s >= 1 for s in sizes):
            raise ValueError(f"sizes must list at least two layer sizes >= 1 (input first), got {self.sizes!r}")
        if len(acts) != len(sizes) - 1:
            raise ValueError(f"one activation per layer: {len(sizes) - 1} for sizes {sizes}, got {len(acts)}")
        unknown = [a for a in acts if a not in ACTIVATIONS]
        if unknown:
            raise ValueError(f"unknown activation(s) {unknown} (known: {', '.join(ACTIVATIONS)})")
        object.__setattr__(self, "sizes", tuple(int(s) for s in sizes))
        object.__setattr__(self, "activations", acts)
        if not isinstance(self.first, LearnOptions):
            raise ValueError("first must be LearnOptions")
        if self.first.beta != 0:
            raise ValueError(f"phase 1 learns safety only: first.beta must be 0, got {self.first.beta}")
        if self.second is not None and not isinstance(self.second, LearnOptions):
            raise ValueError("second must be LearnOptions or None")
        if not isinstance(self.verify, TaylorReachOptions):
            raise ValueError("verify must be TaylorReachOptions (the network needs the Taylor-model verifier)")
        if self.second_verify is not None and not isinstance(self.second_verify, (AffineReachOptions, TaylorReachOptions)):
            raise ValueError("second_verify must be AffineReachOptions, TaylorReachOptions or None")

    def network(self) -> MLPTemplate:
        return MLPTemplate(sizes=self.sizes, activations=self.activations, bias=self.bias)

    def template(self, second) -> SwitchedTemplate:
        """The switched template: this network, then ``second`` (e.g. the scene's affine template)."""
        return SwitchedTemplate(self.network(), second, self.switch)

    def for_run(self, options: LearnOptions) -> "HybridOptions":
        """Phase 2 with ``options``, and phase 1 seeded with its seed (what ``vitl learn --seed`` asks)."""
        return replace(self, first=self.first.replace(seed=options.seed), second=options)

    def check(self, problem: ReachAvoidProblem) -> None:
        """Reject settings that do not fit ``problem`` (ValueError)."""
        n, m = problem.system.n, problem.system.m
        if (self.sizes[0], self.sizes[-1]) != (n, m):
            raise ValueError(f"the network maps {self.sizes[0]} -> {self.sizes[-1]}; the plant has {n} states and {m} inputs")
        if self.switch >= problem.horizon:
            raise ValueError(f"switch ({self.switch}) must be below the horizon ({problem.horizon}): phase 2 needs periods")
        if not isinstance(problem.x0, Box):
            raise ValueError("hybrid learning needs a box-shaped X_0")


@dataclass(frozen=True)
class HybridScene(Scene):
    """A :class:`Scene` learned in two phases (``hybrid``); its ``template`` is the switched one."""

    hybrid: HybridOptions = HybridOptions()

    def make_learner(self, options: LearnOptions, verify_options=None, problem: ReachAvoidProblem | None = None):
        """A :class:`HybridLearner`: ``options`` are phase 2's (their seed seeds both phases);
        Taylor-model ``verify_options`` replace phase 1's and the end-to-end check's."""
        hybrid = self.hybrid
        if isinstance(verify_options, TaylorReachOptions):
            hybrid = replace(hybrid, verify=verify_options)
        return HybridLearner(problem or self.problem, self.template, options, hybrid.for_run(options))


def _second_template(template, hybrid: HybridOptions):
    """Phase 2's template from a scene template: the second part of a switched one, else itself."""
    if isinstance(template, SwitchedTemplate):
        if template.switch != hybrid.switch or template.first != hybrid.network():
            raise ValueError("the scene's switched template disagrees with its hybrid settings (switch or network)")
        return template.second
    return template


@dataclass(frozen=True, eq=False)
class HybridResult:
    """Outcome of :func:`learn_hybrid`.

    ``first`` / ``second`` are the two phases' records (their own problems and
    ``theta``), ``final`` the end-to-end record (switched ``theta``), ``reach`` its
    verification over the whole horizon from ``X_0``; ``x0_switch`` is phase 2's ``X_0'``
    (None when phase 1 did not prove safety).  ``history`` holds every record in step
    order with the switched ``theta``.
    """

    options: HybridOptions
    first: list[Iteration]
    second: list[Iteration]
    history: list[Iteration]
    controller: SwitchedController
    reach: ReachResult
    x0_switch: Box | None
    time_s: float

    @property
    def final(self) -> Iteration:
        return self.history[-1]

    @property
    def proved(self) -> bool:
        return self.reach.proved

    @property
    def first_safe(self) -> bool:
        return self.x0_switch is not None

    def to_json(self) -> dict:
        return {
            "switch": self.options.switch,
            "network": {"sizes": list(self.options.sizes), "activations": list(self.options.activations), "bias": self.options.bias},
            "first_options": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(self.options.first).items()},
            "first_iterations": len(self.first),
            "first_safe": self.first_safe,
            "second_iterations": len(self.second),
            "second_verdict": self.second[-1].verdict.kind if self.second else None,
            "x0_switch": None if self.x0_switch is None else [self.x0_switch.lo.tolist(), self.x0_switch.hi.tolist()],
            "verdict": self.reach.verdict.kind,
            "reason": self.reach.verdict.reason,
            "time_s": self.time_s,
        }


class HybridLearner:
    """Hybrid learning as a stepper with :class:`engine.learn.Learner`'s interface.

    Each :meth:`step` is one iteration of the current phase (its record's
    ``flowpipe`` is that phase's flowpipe: the first ``switch`` periods from ``X_0``,
    then the rest from ``X_0'``), and the last step verifies the switched controller
    end to end (its record's flowpipe covers the whole horizon; ``proved`` only when
    that is reach-avoid).  Records are indexed consecutively and carry the switched
    ``theta`` (network parameters, then the linear ones), so ``template.build`` of any
    record's ``theta`` is a :class:`SwitchedController`.

    ``template`` is phase 2's template, or a :class:`SwitchedTemplate` whose first part
    and switch agree with ``hybrid``; ``options`` are phase 2's learning settings (the
    scene's); ``verify_options`` are the Taylor-model settings of phase 1 and of the
    end-to-end check (``hybrid.verify``).
    """

    def __init__(self, problem: ReachAvoidProblem, template, options: LearnOptions, hybrid: HybridOptions = HybridOptions()):
        if not isinstance(hybrid, HybridOptions):
            raise ValueError("hybrid must be HybridOptions")
        hybrid.check(problem)
        self.problem = problem
        self.hybrid = hybrid
        second = _second_template(template, hybrid)
        self.template = hybrid.template(second)
        self._options = options
        # phase 2's initial theta, the draw Learner makes from the seed (shown during phase 1)
        self._theta2 = np.random.default_rng(options.seed).uniform(0.0, 1.0, second.size)
        self._theta1: Array | None = None
        self._first = Learner(problem.with_horizon(hybrid.switch), self.template.first, hybrid.first, verify_options=hybrid.verify)
        self._second: Learner | None = None
        self.phase = "first"
        self.index = 0
        self.done = False
        self.first_records: list[Iteration] = []
        self.second_records: list[Iteration] = []
        self.history: list[Iteration] = []
        self.x0_switch: Box | None = None
        self.final_reach: ReachResult | None = None

    # Learner's interface -------------------------------------------------
    @property
    def options(self) -> LearnOptions:
        """Phase 2's learning settings; replacing them takes effect at phase 2's next step."""
        return self._options

    @options.setter
    def options(self, options: LearnOptions) -> None:
        self._options = options
        if self._second is not None:
            self._second.options = options

    @property
    def verify_options(self) -> TaylorReachOptions:
        return self.hybrid.verify

    @verify_options.setter
    def verify_options(self, value) -> None:
        if not isinstance(value, TaylorReachOptions):
            raise ValueError("a hybrid learner's verify_options are TaylorReachOptions")
        self.hybrid = replace(self.hybrid, verify=value)
        self._first.verify_options = value

    @property
    def theta(self) -> Array:
        """The switched parameters the next step starts from."""
        first = self._first.theta if self.phase == "first" else self._theta1
        second = self._second.theta if self.phase == "second" else self._theta2
        return np.concatenate([first, second])

    @property
    def controller(self) -> SwitchedController:
        return self.template.build(self.theta)

    # stepping -------------------------------------------------------------
    def _record(self, rec: Iteration, theta: Array) -> Iteration:
        out = replace(rec, index=self.index, theta=theta)
        self.index += 1
        self.history.append(out)
        return out

    def step(self) -> Iteration:
        """One iteration of the current phase, or the end-to-end verification at the end."""
        if self.done:
            raise StopIteration("learning has finished")
        if self.phase == "first":
            rec = self._first.step()
            self.first_records.append(rec)
            safe = rec.reach.safe_over(self.hybrid.switch)
            if safe or self._first.done:
                self._first.done = True
                self._theta1 = rec.theta.copy()
                if safe:
                    self._start_second(rec.flowpipe)
                else:
                    self.phase = "end-to-end"
            return self._record(rec, np.concatenate([rec.theta, self._theta2]))
        if self.phase == "second":
            rec = self._second.step()
            self.second_records.append(rec)
            if self._second.done:
                self._theta2 = rec.theta.copy()
                self.phase = "end-to-end"
            return self._record(rec, np.concatenate([self._theta1, rec.theta]))
        return self._end_to_end()

    def _start_second(self, fp: Flowpipe) -> None:
        """X_0' = the bounding box of the network's set at step ``switch``; phase 2 from there."""
        lo, hi = fp.time_point_sets[self.hybrid.switch].bounds()
        self.x0_switch = Box(lo, hi)
        p2 = self.problem.with_x0(self.x0_switch).with_horizon(self.problem.horizon - self.hybrid.switch)
        # no theta0: the Learner draws it from the seed (self._theta2, shown during phase 1), so
        # phase 2 runs exactly as Algorithm 1 from X_0' would
        self._second = Learner(p2, self.template.second, self._options, verify_options=self.hybrid.second_verify)
        self._theta2 = self._second.theta.copy()
        self.phase = "second"

    def _end_to_end(self) -> Iteration:
        t0 = time.perf_counter()
        theta = self.theta
        res = verify(self.problem, self.template.build(theta), self.hybrid.verify).without_models()  # a record kept for long
        values = self._options.make_metric(self.problem).evaluate(res)
        self.final_reach = res
        self.phase = "done"
        self.done = True
        return self._record(Iteration(0, theta, values, res, time.perf_counter() - t0), theta)

    def report(self) -> dict:
        """What the result document adds for a hybrid run (``"hybrid"``: both phases and the switch)."""
        return {"hybrid": self.result().to_json()} if self.done else {}

    def result(self, time_s: float = float("nan")) -> HybridResult:
        """The :class:`HybridResult` once :attr:`done`."""
        if not self.done:
            raise RuntimeError("hybrid learning has not finished")
        return HybridResult(
            options=self.hybrid,
            first=list(self.first_records),
            second=list(self.second_records),
            history=list(self.history),
            controller=self.template.build(self.history[-1].theta),
            reach=self.final_reach,
            x0_switch=self.x0_switch,
            time_s=time_s,
        )


def learn_hybrid(
    scene: Scene,
    options: HybridOptions | None = None,
    on_iteration: Callable[[Iteration], None] | None = None,
) -> HybridResult:
    """Both phases and the end-to-end verification on ``scene`` (see the module docstring).

    ``options`` default to the scene's hybrid settings (or :class:`HybridOptions`);
    phase 2 takes ``options.second`` or else the scene's default learning settings.
    """
    options = options or HybridOptions()
    t0 = time.perf_counter()
    learner = HybridLearner(scene.problem, scene.template, options.second or scene.learn_options(), options)
    while not learner.done:
        rec = learner.step()
        if on_iteration is not None:
            on_iteration(rec)
    return learner.result(time.perf_counter() - t0)

