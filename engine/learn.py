"""Verification-in-the-loop learning (paper, Algorithm 1) and the X_I search (Algorithm 2).

Algorithm 1 is an iterator of :class:`Iteration` records (docs/design.md, principle 7):
each record holds ``theta``, the flowpipe of ``theta`` with its verdict, the metric
values and the wall time.  Iteration ``i`` verifies ``theta_i``; unless that proves
reach-avoid it draws ``p ~ U[-r, r]^d`` and verifies ``theta_i +- p``, estimates the
gradients by central differences (eq. gradient, elementwise division)

    grad s  ~=  (s(theta + p) - s(theta - p)) / (2 p)

and ascends the two scores (larger is better, see :mod:`engine.metrics`):

    theta <- theta + alpha w_u grad s_u + beta w_g grad s_g

where ``(s_u, s_g) = (d_u, d_g)`` with weights ``(1, lambda)`` for the geometric metric
(objective ``d_u + lambda d_g``) and ``(W(r, u), -W(r, g))`` with weights
``(lambda, 1)`` for the Wasserstein metric (objective ``W(r, g) - lambda W(r, u)``,
minimised).  This is the paper's ``theta - alpha grad_u + beta grad_g`` with the signs
made explicit.  ``max_step`` optionally caps the length of one update (a trust
region), which keeps the early iterations, where the closed loop may be unstable and
the metrics huge, from throwing ``theta`` far away.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, fields, replace
from typing import Iterator

import numpy as np
from numpy.typing import NDArray

from .cancel import stage
from .metrics import GOAL_MEASURES, METRICS
from .problem import ReachAvoidProblem
from .controllers import MLPController
from .reach import UNKNOWN, AffineReachOptions, Flowpipe, ReachResult, Verdict, probe_options, verify
from .reach.result import PROVED_VERDICTS
from .sets import Box, intersects

Array = NDArray[np.float64]

__all__ = [
    "GRADIENTS",
    "LearnOptions",
    "Iteration",
    "learn",
    "Learner",
    "PartitionOptions",
    "Cell",
    "Partition",
    "iter_initial_set",
    "search_initial_set",
]


GRADIENTS = ("autodiff", "fd", "spsa")
"""The gradients Algorithm 1 can follow (:attr:`LearnOptions.gradient`)."""
_KIND_OF = {"fd": "uniform", "spsa": "sign"}


@dataclass(frozen=True)
class LearnOptions:
    """Hyper-parameters of Algorithm 1.

    alpha, beta: step lengths on the safety and goal scores.
    lam: the paper's weight lambda.
    perturbation: half-width r of p ~ U[-r, r] (a number, or one per parameter).
    perturbation_goal: a separate half-width for the goal gradient (the paper's
        oscillator uses 0.2 / 0.1); None shares one p (three verifications an
        iteration instead of five).
    perturbation_kind: ``"uniform"`` (the paper's p ~ U[-r, r]) or ``"sign"``
        (p = +-r, SPSA's Rademacher perturbations: no division by a near-zero
        component, so the gradient estimate is far less noisy).
    When the scores a gradient is taken from are identical at theta + p and
    theta - p (a flat neighbourhood), p is redrawn at twice the width, up to 16x.
    restart: when no gradient can come from theta, draw it afresh from the initial
        distribution ``U[0, 1]^d`` (the record of that iteration has
        ``restarted=True``) instead of taking a zero step: when even the widest
        probes leave every score unchanged, or when a network controller's hidden
        units are all off over the box of the whole flowpipe (its output is then
        constant and stays so under small changes of theta).
    patience: with ``restart``, also redraw theta when the goal score has not
        improved by more than 1 % on its best for this many iterations (a local
        optimum, e.g. pressed against X_u with the goal on its far side).
    safety: ``"always"`` follows the safety gradient at every iteration (the paper's
        update); ``"until-safe"`` treats safety as the constraint of the paper's
        problem (``d_u >= 0``): while the flowpipe of theta is proved to avoid X_u over
        the whole horizon, only the goal score is followed (and its probes are the
        only verifications), so a score that grows without bound away from X_u cannot
        balance the goal term short of a proof.
    reuse_safety_probe: with ``safety="until-safe"`` and a separate goal perturbation,
        an iteration at a proved-safe theta spends the safety probe's two
        verifications on a second goal probe and averages the two estimates (the
        SPSA estimate along one random sign vector is mostly noise in 6 dimensions).
    geometric_goal: ``"area"`` (the paper's ``|X_last ∩ X_g|``) or ``"fraction"``
        (``|X_last ∩ X_g| / |X_last|``, which reaches 1 exactly at containment and does
        not shrink with the set; see :func:`engine.metrics.geometric_distances`).
    stop: ``"proof"`` stops when the property is proved for all of X_0;
        ``"safe-meets-goal"`` is the paper's criterion (Algorithm 1's loop runs while
        the reachable set is not "reach-avoid" in the metrics' sense): stop once
        safety is proved over the whole horizon and the last set meets the goal;
        Algorithm 2 then proves goal-reaching on the part X_I of X_0 it can.
    max_iter: number of updates before giving up.
    max_step: cap on |delta theta| per update (None: no cap).
    seed: seeds theta's initialisation and the perturbations.
    wasserstein_samples, wasserstein_cost: see :class:`engine.metrics.WassersteinMetric`.
    train_layers: the layers (numbered from 1, input side first) of a network template whose
        weights and biases are learned; the others keep their values from theta_0
        bit for bit (perturbations, gradient estimates, steps and restarts touch only the
        free parameters).  None: every parameter.  For repairing a large shipped network
        by its last layer(s).
    runs_beyond: where the verifier stops before the horizon, measure the rest on this many
        simulated runs from fixed initial states (and X_0's corners); 0: the enclosed part
        only (the paper's).  See :mod:`engine.metrics`, "Beyond the flowpipe".
    train_biases: learn only the biases of the trained layers (``train_layers``, or every
        layer); their weights keep their values bit for bit.  A repair that shifts a shipped
        network's outputs: the last layer's biases are a handful of parameters, where the
        finite-difference gradient of the verifier's metrics is accurate.
    gradient: how the gradients are had.  ``"fd"``: central differences along
        ``p ~ U[-r, r]^d`` (the paper's; ``perturbation_kind="uniform"``); ``"spsa"``: along
        ``p = +-r`` (``perturbation_kind="sign"``); ``"autodiff"``: reverse-mode
        differentiation of the metric through the flowpipe (:mod:`engine.gradient`: the
        verifier's float computations again in torch, its remainders frozen), one evaluation
        an iteration instead of two to four perturbed verifications; ``perturbation*`` and
        ``reuse_safety_probe`` then mean nothing.  None: as ``perturbation_kind`` says
        (``fd`` for uniform, ``spsa`` for sign).  :attr:`gradient_kind` is the one in use.
    curriculum: shorter horizons to learn on first, increasing, each below the problem's (e.g.
        ``(5, 10)`` for a 20-period problem): learning runs on the first ``curriculum[0]`` periods
        until the property is proved over them, then on the next horizon, and so on to the
        problem's own; only a proof over the whole horizon ends learning.  A record of a shorter
        horizon says so (:attr:`Iteration.horizon`) and is never counted as proved.  ``()``: none.
    backtrack: when an update threw theta off a cliff, go back and take half that step instead, up
        to this many halvings, then estimate a fresh gradient at the old theta.  A cliff: the new
        theta's flowpipe stops at an earlier period than the old one's (its enclosed part then
        measures nothing useful), or the objective ``J = w_u s_u + w_g s_g`` (the metric's weights;
        the metrics are deterministic) fell by more than its own size, ``J_new < J_old - |J_old|``
        (smaller losses are the estimates' noise, which the next steps repair).  The undone theta's
        record has ``backtracked=True``.  0: every update is kept (the paper's).
    """

    metric: str = "geometric"
    alpha: float = 1e-4
    beta: float = 1e-4
    lam: float = 1.0
    perturbation: float | tuple[float, ...] = 1.0
    perturbation_goal: float | tuple[float, ...] | None = None
    perturbation_kind: str = "uniform"
    stop: str = "proof"
    safety: str = "always"
    restart: bool = False
    patience: int | None = None
    reuse_safety_probe: bool = False
    max_iter: int = 200
    max_step: float | None = None
    seed: int = 0
    wasserstein_samples: int = 64
    wasserstein_cost: str = "euclidean"
    geometric_goal: str = "area"
    train_layers: tuple[int, ...] | None = None
    runs_beyond: int = 0
    train_biases: bool = False
    gradient: str | None = None
    curriculum: tuple[int, ...] = ()
    backtrack: int = 0

    def __post_init__(self):
        if self.metric not in METRICS:
            raise ValueError(f"unknown metric {self.metric!r} (choose from {', '.join(METRICS)})")
        for name in ("alpha", "beta", "lam"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v}")
        for name in ("perturbation", "perturbation_goal"):
            v = getattr(self, name)
            if v is not None and not np.all(np.isfinite(v) & (np.asarray(v) > 0)):
                raise ValueError(f"{name} must be > 0, got {v}")
        if self.max_iter < 0:
            raise ValueError("max_iter must be >= 0")
        if self.stop not in ("proof", "safe-meets-goal"):
            raise ValueError(f"stop must be 'proof' or 'safe-meets-goal', got {self.stop!r}")
        if self.geometric_goal not in GOAL_MEASURES:
            raise ValueError(f"geometric_goal must be one of {', '.join(GOAL_MEASURES)}, got {self.geometric_goal!r}")
        if self.safety not in ("always", "until-safe"):
            raise ValueError(f"safety must be 'always' or 'until-safe', got {self.safety!r}")
        if self.perturbation_kind not in ("uniform", "sign"):
            raise ValueError(f"perturbation_kind must be 'uniform' or 'sign', got {self.perturbation_kind!r}")
        if self.patience is not None and self.patience < 1:
            raise ValueError(f"patience must be >= 1 (or None), got {self.patience}")
        if self.max_step is not None and not self.max_step > 0:
            raise ValueError("max_step must be > 0")
        if isinstance(self.runs_beyond, bool) or not isinstance(self.runs_beyond, (int, np.integer)) or self.runs_beyond < 0:
            raise ValueError(f"runs_beyond must be an integer >= 0, got {self.runs_beyond!r}")
        if self.train_layers is not None:
            layers = tuple(self.train_layers)
            if not layers or any(isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1 for k in layers):
                raise ValueError(f"train_layers must be layer numbers >= 1 (or None for all), got {list(layers)}")
            if len(set(layers)) != len(layers):
                raise ValueError(f"train_layers names a layer twice: {list(layers)}")
            object.__setattr__(self, "train_layers", tuple(sorted(int(k) for k in layers)))
        if not isinstance(self.train_biases, (bool, np.bool_)):
            raise ValueError(f"train_biases must be True or False, got {self.train_biases!r}")
        if self.gradient is not None and self.gradient not in GRADIENTS:
            raise ValueError(f"gradient must be one of {', '.join(GRADIENTS)} (or None), got {self.gradient!r}")
        if self.gradient in _KIND_OF:
            object.__setattr__(self, "perturbation_kind", _KIND_OF[self.gradient])
        stages = tuple(self.curriculum)
        if any(isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1 for k in stages) or any(
                a >= b for a, b in zip(stages, stages[1:])):
            raise ValueError(f"curriculum must be increasing horizons >= 1, got {list(stages)}")
        object.__setattr__(self, "curriculum", tuple(int(k) for k in stages))
        if isinstance(self.backtrack, bool) or not isinstance(self.backtrack, (int, np.integer)) or self.backtrack < 0:
            raise ValueError(f"backtrack must be an integer >= 0, got {self.backtrack!r}")

    @property
    def gradient_kind(self) -> str:
        """The gradient in use: ``gradient``, or the one ``perturbation_kind`` gives."""
        if self.gradient is not None:
            return self.gradient
        return "spsa" if self.perturbation_kind == "sign" else "fd"

    def make_metric(self, problem: ReachAvoidProblem):
        """The metric these options describe, on ``problem``."""
        return METRICS[self.metric].from_options(problem, self)

    def replace(self, **changes) -> "LearnOptions":
        """A copy with ``changes``; unknown names are rejected."""
        known = {f.name for f in fields(self)}
        unknown = set(changes) - known
        if unknown:
            raise TypeError(f"unknown learning option(s): {', '.join(sorted(unknown))}")
        return replace(self, **changes)


@dataclass(frozen=True, eq=False)
class Iteration:
    """One record of Algorithm 1: the state at ``theta`` before its update.

    ``reach`` is the verification of ``theta`` (None for a record read back from a
    result document, which keeps only the verdict's name, ``verdict_name``).  ``horizon``: the
    periods it covers when learning ran on a shorter horizon than the problem's (a curriculum's
    stage, :attr:`LearnOptions.curriculum`), else None; such a record is never :attr:`proved`.
    ``backtracked``: the update to this theta threw it off a cliff and was undone
    (:attr:`LearnOptions.backtrack`).
    """

    index: int
    theta: Array
    values: dict[str, float]
    reach: ReachResult | None
    time_s: float
    gradient: dict[str, Array] = field(default_factory=dict)
    restarted: bool = False
    verdict_name: str | None = None
    horizon: int | None = None
    backtracked: bool = False

    def __post_init__(self):
        # a learning run keeps every record: its flowpipe's sets, not the Taylor models they came from
        if self.reach is not None:
            object.__setattr__(self, "reach", self.reach.without_models())

    @property
    def flowpipe(self) -> Flowpipe | None:
        return None if self.reach is None else self.reach.flowpipe

    @property
    def verdict(self) -> Verdict | None:
        return None if self.reach is None else self.reach.verdict

    @property
    def verdict_kind(self) -> str | None:
        """The verdict's name: computed, or as recorded when the record has no verification."""
        return self.verdict_name if self.reach is None else self.reach.verdict.kind

    @property
    def proved(self) -> bool:
        """The property is proved (over the problem's horizon): reach-avoid, reached (a goal only) or
        proved (the other kinds)."""
        return self.horizon is None and self.verdict_kind in PROVED_VERDICTS

    def to_json(self) -> dict:
        out = {
            "iteration": self.index,
            "theta": self.theta.tolist(),
            "metrics": self.values,
            "verdict": self.verdict_kind,
            "time_s": self.time_s,
            "restarted": self.restarted,
        }
        if self.horizon is not None:
            out["horizon"] = self.horizon
        if self.backtracked:
            out["backtracked"] = True
        return out


def free_parameters(template, layers: tuple[int, ...] | None, biases: bool = False) -> Array | None:
    """Indices into theta of the weights and biases of ``layers`` (numbered from 1), or of their
    biases only (``biases``); None for all.

    Needs a network template (one with ``layer_slices()``); an unknown layer number is a
    ``ValueError`` naming the layers there are, and so is ``biases`` on a network without any.
    """
    if layers is None and not biases:
        return None
    slices = getattr(template, "layer_slices", None)
    if slices is None:
        raise ValueError("training only some layers, or only the biases, needs a network controller template (this one has no layers)")
    parts = template.bias_slices() if biases else slices()
    if layers is None:
        layers = tuple(range(1, len(parts) + 1))
    bad = [k for k in layers if not 1 <= k <= len(parts)]
    if bad:
        raise ValueError(f"layer {bad[0]} does not exist: the network has layers 1..{len(parts)}")
    free = np.concatenate([np.arange(sl.start, sl.stop) for k in layers for sl in [parts[k - 1]]])
    if free.size == 0:
        raise ValueError("training only the biases needs a network with biases (this one has none)")
    return free


class Learner:
    """Algorithm 1 as a stepper: :meth:`step` runs one iteration and returns its record.

    ``options`` may be replaced between steps (the viewer's sliders); a new metric
    takes effect at the next step.  ``theta0`` defaults to ``U[0, 1]^d`` drawn with
    ``options.seed`` (the paper's initialisation).

    ``screen_options``: a (cheaper) verifier for the iterations: each ``theta`` and its
    perturbed probes are verified with it, and where it proves the property over the whole
    horizon, ``verify_options`` verifies ``theta`` again and only that proof ends learning (the
    record then holds that verification, with the screen's metric values).  None: every
    verification is ``verify_options``' (the probes without counterexample searches).
    """

    def __init__(
        self,
        problem: ReachAvoidProblem,
        template,
        options: LearnOptions = LearnOptions(),
        theta0: Array | None = None,
        verify_options: AffineReachOptions | None = None,
        screen_options=None,
    ):
        self.problem = problem
        self.template = template
        self._stage = 0
        self._screen = screen_options
        self._came_from = None  # (theta, objective, periods reached, step, halvings) of the last update, for backtrack
        self.verify_options = verify_options
        self._rng = np.random.default_rng(options.seed)
        d = template.size
        self.theta = self._rng.uniform(0.0, 1.0, d) if theta0 is None else np.asarray(theta0, dtype=float).reshape(d)
        self.index = 0
        self.done = False
        self._metric = None
        self._best_goal, self._stalled = -np.inf, 0
        self.options = options

    @property
    def verify_options(self):
        return self._verify_options

    @property
    def _iterations_verifier(self):
        """What each iteration verifies with (and the gradients differentiate): the screen, else the verifier."""
        return self._verify_options if self._screen is None else self._screen

    @verify_options.setter
    def verify_options(self, value) -> None:
        """Verifier settings (e.g. the Bernstein degree); take effect at the next step."""
        self._verify_options = value
        # the perturbed verifications only feed metrics
        self._fast = probe_options(self._iterations_verifier)
        if getattr(self, "_options", None) is not None:
            self._check_gradient(self._options, self._metric)

    @property
    def options(self) -> LearnOptions:
        return self._options

    @options.setter
    def options(self, options: LearnOptions) -> None:
        old = getattr(self, "_options", None)
        bad = [k for k in options.curriculum if k >= self.problem.horizon]
        if bad:
            raise ValueError(f"curriculum horizon {bad[0]} is not shorter than the problem's ({self.problem.horizon} periods)")
        key = ("metric", "wasserstein_samples", "wasserstein_cost", "geometric_goal", "runs_beyond", "curriculum")
        self._curriculum = options.curriculum
        if self._metric is None or old is None or any(getattr(options, k) != getattr(old, k) for k in key):
            self._metric = options.make_metric(self.current_problem)
        free = free_parameters(self.template, options.train_layers, options.train_biases)
        mask = np.ones(self.template.size, dtype=bool)
        if free is not None:
            mask[:] = False
            mask[free] = True
        self._mask = mask
        self._check_gradient(options, self._metric)
        self._options = options

    def _check_gradient(self, options: LearnOptions, metric) -> None:
        """Autodiff gradients where the torch flowpipe covers this problem, else a ``ValueError`` saying why."""
        if options.gradient_kind == "autodiff":
            from .gradient import supports

            why = supports(self.problem, self.template, self._iterations_verifier, metric)
            if why is not None:
                raise ValueError(f"{why}; use gradient 'fd' or 'spsa'")

    @property
    def current_problem(self) -> ReachAvoidProblem:
        """The problem learned on now: the problem itself, or over a curriculum's shorter horizon."""
        if self._stage < len(self._curriculum):
            return self.problem.with_horizon(self._curriculum[self._stage])
        return self.problem

    def _staged(self) -> int | None:
        """The horizon learned on now when it is a curriculum's stage (shorter than the problem's), else None."""
        return self._curriculum[self._stage] if self._stage < len(self._curriculum) else None

    def _next_stage(self) -> None:
        """The curriculum's next horizon: its metric, and the goal's stall count afresh."""
        self._stage += 1
        self._metric = self._options.make_metric(self.current_problem)
        self._best_goal, self._stalled = -np.inf, 0
        self._came_from = None

    def _safe_meets_goal(self, res: ReachResult) -> bool:
        """Safety proved over the whole horizon, and the last set meets the goal."""
        return res.safe_over(self.problem.horizon) and intersects(res.flowpipe.last, self.problem.goal)

    def _perturbation(self, radius, d: int) -> Array:
        """p of length d, zero on the frozen parameters (``train_layers``)."""
        mask = self._mask
        r = np.broadcast_to(np.asarray(radius, dtype=float), (d,))[mask]
        p = np.zeros(d)
        if self._options.perturbation_kind == "sign":
            p[mask] = self._rng.choice([-1.0, 1.0], size=r.size) * r
        else:
            p[mask] = self._rng.uniform(-1.0, 1.0, r.size) * r
        return p

    def _slope(self, plus: float, minus: float, p: Array) -> Array:
        """Central difference ``(plus - minus) / (2 p)`` on the free parameters, 0 on the frozen ones."""
        g = np.zeros(p.size)
        g[self._mask] = (plus - minus) / (2 * p[self._mask])
        return g

    def _probe(self, radius, watch: tuple[int, ...]):
        """Scores at theta +- p, and whether they stayed flat.  A flat neighbourhood (e.g.
        every ReLU of a network dead over the flowpipe) gives a zero estimate: while the
        watched scores are equal at both points, p is redrawn at twice the width, up to 16x."""
        d, theta = self.template.size, self.theta
        scale = 1.0
        for _ in range(5):
            p = self._perturbation(np.asarray(radius, dtype=float) * scale, d)
            plus, minus = self._scores(theta + p), self._scores(theta - p)
            if any(plus[k] != minus[k] for k in watch):
                return p, plus, minus, False
            scale *= 2.0
        return p, plus, minus, True

    def _constant_control(self, ctrl, res: ReachResult) -> bool:
        """A network whose hidden units are all off over the box of every reachable state:
        its output is constant there, and stays so for small changes of theta (zero
        gradient; shown by interval propagation, :meth:`MLPController.lipschitz`)."""
        if not isinstance(ctrl, MLPController):
            return False
        bounds = [s.bounds() for s in (res.flowpipe.time_interval_sets or res.flowpipe.time_point_sets)]
        lo, hi = np.min([b[0] for b in bounds], axis=0), np.max([b[1] for b in bounds], axis=0)
        return bool(np.all(np.isfinite(lo) & np.isfinite(hi))) and ctrl.lipschitz(lo, hi) < 1e-12

    def _restart(self, i: int, theta: Array, values, res: ReachResult, t0: float, gradient) -> Iteration:
        record = Iteration(i, theta.copy(), values, res, time.perf_counter() - t0, gradient, True, horizon=self._staged())
        fresh = theta.copy()
        fresh[self._mask] = self._rng.uniform(0.0, 1.0, int(self._mask.sum()))
        self.theta = fresh
        self.index = i + 1
        self._best_goal, self._stalled = -np.inf, 0
        self._came_from = None
        return record

    def _goal_gradient(self, probes: int) -> tuple[Array, bool]:
        """The goal gradient averaged over ``probes`` independent +-q probes, and whether all were flat."""
        grads, flat = [], True
        for _ in range(probes):
            q, plus, minus, flat_q = self._probe(self._options.perturbation_goal, (1,))
            grads.append(self._slope(plus[1], minus[1], q))
            flat = flat and flat_q
        return np.mean(grads, axis=0), flat

    def report(self) -> dict:
        """What the result document adds for this learner's run (nothing for Algorithm 1)."""
        return {}

    def _scores(self, th: Array) -> tuple[float, float]:
        m = self._metric
        ctrl = self.template.build(th)
        return m.scores(self._evaluate(verify(self.current_problem, ctrl, self._fast), ctrl))

    def _evaluate(self, res: ReachResult, ctrl) -> dict[str, float]:
        """The metric's values; a metric measuring runs past the flowpipe (``runs_beyond``) gets the controller."""
        if getattr(self._metric, "runs_beyond", 0):
            return self._metric.evaluate(res, ctrl)
        return self._metric.evaluate(res)

    def step(self) -> Iteration:
        """Verify ``theta``; unless proved (or at ``max_iter``), estimate gradients and update it."""
        if self.done:
            raise StopIteration("learning has finished")
        o, d, i, theta = self._options, self.template.size, self.index, self.theta
        t0 = time.perf_counter()
        ctrl = self.template.build(theta)
        problem, staged = self.current_problem, self._staged()
        res = verify(problem, ctrl, self._iterations_verifier)
        values = self._evaluate(res, ctrl)
        if res.proved and staged is not None and i < o.max_iter:
            # proved over this stage's horizon: the next iteration verifies theta over the next one
            self._next_stage()
            self.index = i + 1
            return Iteration(i, theta.copy(), values, res, time.perf_counter() - t0, horizon=staged)
        if res.proved and self._screen is not None and staged is None:
            res = verify(problem, ctrl, self.verify_options)  # the proof is the verifier's, not the screen's
        if res.proved or i >= o.max_iter or (o.stop == "safe-meets-goal" and self._safe_meets_goal(res)):
            self.done = True
            return Iteration(i, theta.copy(), values, res, time.perf_counter() - t0, horizon=staged)
        w_u, w_g = self._metric.weights(o.lam)
        if o.backtrack:
            s_u, s_g = self._metric.scores(values)
            objective, reached = w_u * s_u + w_g * s_g, res.flowpipe.horizon
            back = self._came_from
            if back is not None and (reached < back[2] or not objective >= back[1] - abs(back[1])):
                return self._backtrack(i, theta, values, res, t0, staged)
        if o.safety == "until-safe" and res.safe_over(problem.horizon):
            # the constraint d_u >= 0 holds (proved): only the goal is pursued
            w_u = 0.0
        s_goal = self._metric.scores(values)[1]
        if not np.isfinite(self._best_goal) or s_goal > self._best_goal + 0.01 * abs(self._best_goal):
            self._best_goal, self._stalled = s_goal, 0
        else:
            self._stalled += 1
        if o.restart and (self._constant_control(ctrl, res) or (o.patience is not None and self._stalled >= o.patience)):
            return self._restart(i, theta, values, res, t0, {})
        if o.gradient_kind == "autodiff":
            g_u, g_g = self._autodiff(theta)
            flat_u = flat_g = not (np.any(g_u) or np.any(g_g))
        else:
            g_u, g_g, flat_u, flat_g = self._estimate(w_u)
        if o.restart and flat_u and flat_g:
            # nothing moves within 16x the perturbation: no gradient will ever come from here
            return self._restart(i, theta, values, res, t0, {"u": g_u, "g": g_g})
        step = o.alpha * w_u * g_u + o.beta * w_g * g_g
        if not np.all(np.isfinite(step)):
            step = np.zeros(d)
        norm = float(np.linalg.norm(step))
        if o.max_step is not None and (norm > o.max_step or (o.gradient_kind == "autodiff" and norm > 0)):
            # autodiff: every step max_step long along the gradient's direction (the exact gradient
            # is short near a proof, where the estimates' noise made their steps long)
            step *= o.max_step / norm
        record = Iteration(i, theta.copy(), values, res, time.perf_counter() - t0, {"u": g_u, "g": g_g}, horizon=staged)
        new = theta.copy()
        new[self._mask] = theta[self._mask] + step[self._mask]  # frozen parameters: not even + 0.0
        if o.backtrack:
            self._came_from = (theta.copy(), objective, reached, step, 0)
        self.theta = new
        self.index = i + 1
        return record

    def _backtrack(self, i: int, theta: Array, values, res: ReachResult, t0: float, staged) -> Iteration:
        """The update to ``theta`` threw it off a cliff: half of it from where it came from, or (after
        ``backtrack`` halvings) that theta again, where the next iteration estimates a fresh gradient."""
        record = Iteration(i, theta.copy(), values, res, time.perf_counter() - t0, horizon=staged, backtracked=True)
        before, objective, reached, step, halvings = self._came_from
        new = before.copy()
        if halvings < self._options.backtrack:
            step = 0.5 * step
            new[self._mask] = before[self._mask] + step[self._mask]
            self._came_from = (before, objective, reached, step, halvings + 1)
        else:
            self._came_from = None
        self.theta = new
        self.index = i + 1
        return record

    def _autodiff(self, theta: Array) -> tuple[Array, Array]:
        """The scores' gradients at ``theta`` by reverse mode through the flowpipe (:mod:`engine.gradient`),
        zero on the frozen parameters."""
        from .gradient import autodiff_scores

        _, g_u, g_g = autodiff_scores(self.current_problem, self.template, self._iterations_verifier, self._metric, theta)
        return np.where(self._mask, g_u, 0.0), np.where(self._mask, g_g, 0.0)

    def _estimate(self, w_u: float) -> tuple[Array, Array, bool, bool]:
        """The scores' gradients from perturbed verifications (central differences), and whether each was flat."""
        o, d = self._options, self.template.size
        flat_u = True
        if w_u == 0.0 and o.perturbation_goal is not None:
            g_u = np.zeros(d)
        else:
            p, (su_plus, sg_plus), (su_minus, sg_minus), flat_u = self._probe(o.perturbation, (0, 1))
            g_u = self._slope(su_plus, su_minus, p)
        if o.perturbation_goal is None:
            g_g = self._slope(sg_plus, sg_minus, p)
            flat_g = flat_u
        else:
            # with the safety probe skipped, reuse_safety_probe spends its two verifications
            # on a second goal probe: same cost per iteration, half the variance
            g_g, flat_g = self._goal_gradient(2 if w_u == 0.0 and o.reuse_safety_probe else 1)
        return g_u, g_g, flat_u, flat_g


def learn(
    problem: ReachAvoidProblem,
    template,
    options: LearnOptions = LearnOptions(),
    theta0: Array | None = None,
    verify_options: AffineReachOptions | None = None,
) -> Iterator[Iteration]:
    """Algorithm 1.  Yields one :class:`Iteration` per update; stops after a proof or ``max_iter`` updates.

    The last record is the proved one when learning succeeds.  See :class:`Learner`.
    """
    learner = Learner(problem, template, options, theta0, verify_options)
    while not learner.done:
        yield learner.step()


# ------------------------------------------------------------------ Algorithm 2


@dataclass(frozen=True)
class PartitionOptions:
    """Algorithm 2 settings: ``max_depth`` rounds of doubling the partition (2^depth cells at most)."""

    max_depth: int = 8

    def __post_init__(self):
        if not 0 <= self.max_depth <= 20:
            raise ValueError("max_depth must be in 0..20")


@dataclass(frozen=True, eq=False)
class Cell:
    """A cell of the X_I partition with its verdict."""

    box: Box
    verdict: str
    depth: int
    reason: str = ""

    def to_json(self) -> dict:
        return {"lo": self.box.lo.tolist(), "hi": self.box.hi.tolist(), "verdict": self.verdict, "depth": self.depth}


@dataclass(frozen=True, eq=False)
class Partition:
    """A cover of ``X_0`` by disjoint cells: the proved ones form ``X_I``."""

    cells: list[Cell]
    x0_volume: float
    depth: int
    verifications: int | None

    @property
    def proved(self) -> list[Box]:
        return [c.box for c in self.cells if c.verdict in PROVED_VERDICTS]

    @property
    def proved_fraction(self) -> float:
        return float(sum(b.volume for b in self.proved) / self.x0_volume)

    @property
    def complete(self) -> bool:
        return all(c.verdict in PROVED_VERDICTS for c in self.cells)

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for c in self.cells:
            out[c.verdict] = out.get(c.verdict, 0) + 1
        return out


def _verify_cell(job) -> tuple[str, str]:
    """One cell of the X_I search (module level, so that process pools and Dask can run it).

    A numerical failure in one cell (an integration or a linear-algebra routine that does
    not converge) makes that cell unknown, which is always sound; it does not end the
    search.  An error in the scene itself (:class:`engine.system.DynamicsError`) does.
    """
    problem, controller, box, verify_options = job
    try:
        res = verify(problem.with_x0(box), controller, verify_options)
    except (RuntimeError, ArithmeticError, np.linalg.LinAlgError) as exc:
        return UNKNOWN, f"the verification of this cell failed: {type(exc).__name__}: {exc}"
    return res.verdict.kind, res.verdict.reason


def iter_initial_set(
    problem: ReachAvoidProblem,
    controller,
    options: PartitionOptions = PartitionOptions(),
    verify_options: AffineReachOptions | None = None,
    executor=None,
    root: tuple[str, str] | None = None,
) -> Iterator[Partition]:
    """Algorithm 2, one :class:`Partition` per round.

    ``root``: the verdict ``(kind, reason)`` of X_0 whole under ``controller`` and
    ``verify_options``, when the caller already has it (learning's last verification of
    the same controller with the same settings); round 0 takes it instead of verifying
    X_0 again (the verifiers are deterministic: the same verdict).

    Round ``r`` partitions ``X_0`` evenly into ``P = 2^r`` cells (bisecting along axis
    ``(r - 1) mod n``) and verifies the cells not already inside a proved cell; this
    is the paper's loop with ``X_0 <- X_0 - X_p`` for proved cells.  Stops when every
    cell is proved (``X_I = X_0``) or after ``max_depth`` rounds.  The cells of a round
    are independent: an :class:`engine.executors.Executor` may verify them in parallel
    (the partition is the same; the problem's dynamics must then be picklable, i.e. a
    module-level function).
    """
    if not isinstance(problem.x0, Box):
        raise ValueError("the X_I search partitions a box-shaped X_0")
    n = problem.system.n
    proved: list[Cell] = []
    frontier = [problem.x0]
    count = 0
    depth = 0
    while True:
        jobs = [(k, (problem, controller, box, verify_options)) for k, box in enumerate(frontier)]
        if depth == 0 and root is not None:
            verdicts = {0: (str(root[0]), str(root[1]))}
        elif executor is None or len(jobs) == 1:
            verdicts = {}
            for k, job in jobs:
                with stage(f"X_I depth {depth}: cell", k + 1, len(jobs)):
                    verdicts[k] = _verify_cell(job)
        else:
            verdicts = {item[0]: res for item, res in executor.imap_unordered(_indexed_cell, jobs)}
        count += len(frontier)
        open_cells: list[Cell] = []
        for k, box in enumerate(frontier):
            verdict, reason = verdicts[k]
            cell = Cell(box, verdict, depth, reason)
            (proved if verdict in PROVED_VERDICTS else open_cells).append(cell)
        yield Partition(proved + open_cells, problem.x0.volume, depth, count)
        if not open_cells or depth >= options.max_depth:
            return
        axis = depth % n
        frontier = [half for c in open_cells for half in c.box.split(axis)]
        depth += 1


def _indexed_cell(item) -> tuple[str, str]:
    return _verify_cell(item[1])


def search_initial_set(
    problem, controller, options: PartitionOptions = PartitionOptions(), verify_options=None, executor=None
) -> Partition:
    """Run :func:`iter_initial_set` to the end and return the final partition."""
    last = None
    for last in iter_initial_set(problem, controller, options, verify_options, executor):
        pass
    assert last is not None
    return last

