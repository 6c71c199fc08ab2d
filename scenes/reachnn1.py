"""ReachNN benchmark #1 under a network controller trained by this project.

    x1' = x2,    x2' = u x2^2 - x1,    control period 0.2 s, 35 periods

X_0 = [0.8, 0.9] x [0.5, 0.6], goal [0, 0.2] x [0.05, 0.3] (ReachNN's benchmark
#1).  ReachNN states no unsafe set for it; this scene adds the box
[0.3, 0.5] x [0.1, 0.3] between the start and the goal, which a controller must
steer around, so that the problem is a reach-avoid one like the paper's.

Controller: a 2-8-1 network (tanh hidden layer, linear output, with biases) shipped
in ``reachnn1_controller.json`` beside this file; ``scripts/train_reachnn1.py``
makes it (seeded Adam on closed-loop rollouts from X_0 towards the goal's centre,
see that script).  Learning in the loop starts from those weights (``initial_theta``).
"""

from __future__ import annotations

import json
from pathlib import Path

from engine.controllers import MLPTemplate, controller_from_json
from engine.learn import LearnOptions
from engine.problem import ReachAvoidProblem
from engine.reach import TaylorReachOptions
from engine.scene import Scene
from engine.sets import Box
from engine.system import System

PERIOD = 0.2
HORIZON = 35
WEIGHTS = Path(__file__).with_name("reachnn1_controller.json")
TEMPLATE = MLPTemplate(sizes=(2, 8, 1), activations=("tanh", "linear"), bias=True)


def dynamics(x, u, ops):
    x1, x2 = x[..., 0], x[..., 1]
    return ops.stack([x2, u[..., 0] * x2 * x2 - x1])


def make_problem(horizon: int = HORIZON) -> ReachAvoidProblem:
    system = System(n=2, m=1, period=PERIOD, dynamics=dynamics, state_names=("x1", "x2"))
    return ReachAvoidProblem(
        system=system,
        x0=Box([0.8, 0.5], [0.9, 0.6]),
        unsafe=Box([0.3, 0.1], [0.5, 0.3]),
        goal=Box([0.0, 0.05], [0.2, 0.3]),
        horizon=horizon,
    )


def shipped_controller():
    """The trained network from the sidecar file."""
    return controller_from_json(json.loads(WEIGHTS.read_text()))


def make_scene() -> Scene:
    return Scene(
        name="reachnn1",
        title="ReachNN benchmark #1 (2-8-1 tanh network, trained here)",
        problem=make_problem(),
        template=TEMPLATE,
        learn_defaults={
            "geometric": LearnOptions(metric="geometric", alpha=1.0, beta=1.0, perturbation=0.05, max_step=0.1, max_iter=100),
            "wasserstein": LearnOptions(metric="wasserstein", alpha=1.0, beta=1.0, perturbation=0.05, max_step=0.1, max_iter=100),
        },
        # |u| reaches ~3.6: four sub-steps a period keep the Picard remainder contracting
        verify_options=TaylorReachOptions(order=4, substeps=4),
        description=__doc__.split("\n\n")[0],
        initial_theta=tuple(TEMPLATE.theta_of(shipped_controller())),
    )
