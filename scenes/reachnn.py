"""ReachNN benchmarks #1-#6 under their shipped networks (24 scenes, one per network).

Scene ``reachnn-b<N>-<activation>`` is benchmark ``N`` with the network
``scenes/data/reachnn/benchmark<N>/nn_<N>_<activation>`` (POLAR's text format; see
the README there for the source).  Property: every state is in the target box
after the last period; there is no unsafe set (``goal_at="last-step"``,
``unsafe=None``).  State coordinates the target leaves free get the bounds
``+-1e6`` (the box must be bounded; no reachable state comes near them).

    #1  x0' = x1,  x1' = u x1^2 - x0
    #2  x0' = x1 - x0^3,  x1' = u
    #3  x0' = -x0 (0.1 + (x0 + x1)^2),  x1' = (u + x0)(0.1 + (x0 + x1)^2)
    #4  x0' = -x0 + x1 - x2,  x1' = -x0 (x2 + 1) - x1,  x2' = -x0 + u
    #5  x0' = x2^3 - x1,  x1' = x2,  x2' = u
    #6  TORA: x0' = x1,  x1' = -x0 + 0.1 sin(x2),  x2' = x3,  x3' = u

Verifier settings per benchmark (Taylor order, sub-steps a period, activation
degree): the cheapest of a sweep over orders 2-4, 1-5 sub-steps and degrees 2-3
that proves all of the benchmark's provable cases (``/tmp`` sweep of this branch,
recorded in the report), POLAR's own where no cheaper one did.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from engine.abstraction import LayerwiseAbstraction
from engine.controllers import MLPTemplate
from engine.formats.polar import read_polar
from engine.problem import GOAL_LAST_STEP, ReachAvoidProblem
from engine.reach import TaylorReachOptions
from engine.scene import Scene, SceneError
from engine.sets import Box
from engine.system import System

DATA = Path(__file__).with_name("data") / "reachnn"
FREE = 1e6


def _d1(x, u, ops):
    x0, x1 = x[..., 0], x[..., 1]
    return ops.stack([x1, u[..., 0] * x1 * x1 - x0])


def _d2(x, u, ops):
    x0, x1 = x[..., 0], x[..., 1]
    return ops.stack([x1 - x0 * x0 * x0, u[..., 0]])


def _d3(x, u, ops):
    x0, x1 = x[..., 0], x[..., 1]
    s = x0 + x1
    g = s * s + 0.1
    return ops.stack([-x0 * g, (u[..., 0] + x0) * g])


def _d4(x, u, ops):
    x0, x1, x2 = x[..., 0], x[..., 1], x[..., 2]
    return ops.stack([-x0 + x1 - x2, -x0 * (x2 + 1.0) - x1, -x0 + u[..., 0]])


def _d5(x, u, ops):
    x0, x1, x2 = x[..., 0], x[..., 1], x[..., 2]
    return ops.stack([x2 * x2 * x2 - x1, x2, u[..., 0]])


def _d6(x, u, ops):
    x0, x1, x2, x3 = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
    return ops.stack([x1, -x0 + 0.1 * ops.sin(x2), x3, u[..., 0]])


@dataclass(frozen=True)
class Benchmark:
    """One ReachNN problem: dynamics, X_0, period x steps, the target's bounds on its first two states."""

    number: int
    n: int
    dynamics: object
    x0: tuple
    period: float
    steps: int
    target: tuple
    activations: tuple[str, ...]
    order: int
    substeps: int
    degree: int

    def problem(self) -> ReachAvoidProblem:
        lo = [self.target[0][0], self.target[1][0]] + [-FREE] * (self.n - 2)
        hi = [self.target[0][1], self.target[1][1]] + [FREE] * (self.n - 2)
        system = System(n=self.n, m=1, period=self.period, dynamics=self.dynamics, state_names=tuple(f"x{i}" for i in range(self.n)))
        return ReachAvoidProblem(
            system=system,
            x0=Box(*self.x0),
            unsafe=None,
            goal=Box(lo, hi),
            horizon=self.steps,
            goal_at=GOAL_LAST_STEP,
        )


_ACTS = ("relu", "sigmoid", "tanh", "relu_tanh")
BENCHMARKS = {
    1: Benchmark(1, 2, _d1, ([0.8, 0.5], [0.9, 0.6]), 0.2, 35, ((0.0, 0.2), (0.05, 0.3)), _ACTS, 4, 2, 2),
    2: Benchmark(2, 2, _d2, ([0.7, 0.7], [0.9, 0.9]), 0.2, 10, ((-0.3, 0.1), (-0.35, 0.5)), _ACTS, 4, 1, 2),
    3: Benchmark(3, 2, _d3, ([0.8, 0.4], [0.9, 0.5]), 0.1, 60, ((0.2, 0.3), (-0.3, -0.05)), ("relu", "sigmoid", "tanh", "relu_sigmoid"), 4, 2, 2),
    4: Benchmark(4, 3, _d4, ([0.25, 0.08, 0.25], [0.27, 0.1, 0.27]), 0.1, 10, ((-0.2, -0.1), (0.0, 0.05)), _ACTS, 2, 1, 2),
    5: Benchmark(5, 3, _d5, ([0.38, 0.45, 0.25], [0.4, 0.47, 0.27]), 0.2, 10, ((-0.43, -0.15), (0.05, 0.22)), _ACTS, 2, 1, 3),
    6: Benchmark(6, 4, _d6, ([-0.77, -0.45, 0.51, -0.3], [-0.75, -0.43, 0.53, -0.28]), 0.5, 10, ((-0.1, 0.2), (-0.9, -0.6)), _ACTS, 4, 1, 3),
}

CASES = tuple(f"b{b.number}-{act}" for b in BENCHMARKS.values() for act in b.activations)
"""Scene-name suffixes: ``b1-relu`` ... ``b6-relu_tanh``."""


def network_path(number: int, activation: str) -> Path:
    return DATA / f"benchmark{number}" / f"nn_{number}_{activation}"


def _parse_case(case: str) -> tuple[Benchmark, str]:
    head, _, act = case.partition("-")
    try:
        bench = BENCHMARKS[int(head[1:])]
    except (ValueError, KeyError):
        raise ValueError(f"unknown ReachNN case {case!r} (known: {', '.join(CASES)})") from None
    if not head.startswith("b") or act not in bench.activations:
        raise ValueError(f"unknown ReachNN case {case!r} (known: {', '.join(CASES)})")
    return bench, act


@dataclass(frozen=True)
class ShippedNetworkScene(Scene):
    """A scene whose point is its shipped network: it has no unsafe set, which learning needs."""

    def _no_learning(self):
        return SceneError(
            f"scene {self.name!r} has no unsafe set, which learning needs; verify its shipped network with `vitl verify {self.name}`"
        )

    def learn_options(self, metric: str | None = None, **overrides):
        raise self._no_learning()

    def make_learner(self, *args, **kwargs):
        raise self._no_learning()


def make_scene(case: str = "b1-relu") -> Scene:
    """The scene ``reachnn-<case>`` (``case`` like ``b6-relu_tanh``)."""
    bench, act = _parse_case(case)
    ctrl = read_polar(network_path(bench.number, act))
    sizes = (ctrl.n,) + tuple(W.shape[0] for W, _, _ in ctrl.layers)
    template = MLPTemplate(sizes=sizes, activations=tuple(a for _, _, a in ctrl.layers), bias=True)
    core = ctrl.layers[: len(ctrl.layers) - _fold_layers(ctrl)]
    hidden = "-".join(str(s) for s in (ctrl.n,) + tuple(W.shape[0] for W, _, _ in core))
    return ShippedNetworkScene(
        name=f"reachnn-{case}",
        title=f"ReachNN benchmark #{bench.number} ({hidden} {act} network, shipped)",
        problem=bench.problem(),
        template=template,
        verify_options=TaylorReachOptions(order=bench.order, substeps=bench.substeps, abstraction=LayerwiseAbstraction(degree=bench.degree)),
        description=f"ReachNN benchmark #{bench.number} under its shipped {act} network: the set must lie in the target after period {bench.steps}.",
        controller=ctrl,
    )


def _fold_layers(ctrl) -> int:
    """How many trailing layers are the file's offset / scale (identity-shaped linear layers)."""
    k = 0
    for W, b, act in reversed(ctrl.layers[1:]):
        if act == "linear" and W.shape[0] == W.shape[1] and np.count_nonzero(W - np.diag(np.diag(W))) == 0:
            k += 1
        else:
            break
    return k
