"""Van der Pol oscillator under a 2-2-1 network controller (the paper's second experiment).

    x1' = x2,    x2' = gamma (1 - x1^2) x2 - x1 + u,    gamma = 1,   control period 0.1 s

X_0 = [-0.51, -0.49] x [0.49, 0.51], unsafe [-0.3, -0.25] x [0.2, 0.35], goal
[-0.05, 0.05]^2, horizon 15 periods.  Controller: the original code's network,
ReLU hidden layer of 2, tanh output, no biases (so |u| < 1), 6 weights initialised
from U[0, 1].  Verified with Taylor-model flowpipes and the network's Bernstein
abstraction (degree [2, 2] by default, the paper's "tight" setting).

Learning defaults: the paper's step lengths (geometric 5 for d_u, 1 for d_g;
Wasserstein 1 and 1, here 1 and 2) and perturbation widths (0.2 safety, 0.1 goal),
with ±r sign perturbations, a cap on one update (0.3; Wasserstein 0.4), safety as
the constraint of the paper's problem (``safety="until-safe"``), a fresh theta when
every hidden unit is off over the flowpipe or the goal score stalls for 40
iterations (``restart``), and for the geometric metric the goal overlap as a
fraction of the last set and a second goal probe at a proved-safe theta.  Why each,
with the measurements: docs/benchmarks.md, "Oscillator learning defaults".
"""

from __future__ import annotations

import numpy as np

from engine.abstraction import BernsteinAbstraction
from engine.baselines.ddpg import DDPGTask
from engine.controllers import MLPController, MLPTemplate
from engine.learn import LearnOptions
from engine.problem import ReachAvoidProblem
from engine.reach import TaylorReachOptions
from engine.scene import Scene
from engine.sets import Box
from engine.system import System

GAMMA = 1.0
PERIOD = 0.1
HORIZON = 15


def dynamics(x, u, ops):
    x1, x2 = x[..., 0], x[..., 1]
    return ops.stack([x2, GAMMA * (1.0 - x1 * x1) * x2 - x1 + u[..., 0]])


def make_problem(horizon: int = HORIZON) -> ReachAvoidProblem:
    system = System(n=2, m=1, period=PERIOD, dynamics=dynamics, state_names=("x1", "x2"))
    return ReachAvoidProblem(
        system=system,
        x0=Box([-0.51, 0.49], [-0.49, 0.51]),
        unsafe=Box([-0.3, 0.2], [-0.25, 0.35]),
        goal=Box([-0.05, -0.05], [0.05, 0.05]),
        horizon=horizon,
    )


# Safety as the constraint it is in the paper's problem, and a fresh draw when every
# hidden unit is dead over the flowpipe (see the module docstring).
_SEARCH = {"safety": "until-safe", "restart": True, "patience": 40}

TEMPLATE = MLPTemplate(sizes=(2, 2, 1), activations=("relu", "tanh"), bias=False)

# The network of the paper's oscillator experiment (W1, w2 as published): what the verifier
# benchmarks measure tightness on, against simulation and POLAR-Express.
PAPER_NETWORK = MLPController(
    [([[-0.63371481, 1.50678591], [-0.44615674, 1.14919887]], None, "relu"), ([[0.47319613, 1.40928968]], None, "tanh")]
)


def reward(x_next):
    """The paper's DDPG reward: ``-50`` in X_u = [-0.3, -0.25] x [0.2, 0.35], else ``5 - 10|x1| - 10|x2|``."""
    x = np.asarray(x_next, dtype=float)
    x1, x2 = x[..., 0], x[..., 1]
    unsafe = (x1 >= -0.3) & (x1 <= -0.25) & (x2 >= 0.2) & (x2 <= 0.35)
    return np.where(unsafe, -50.0, 5.0 - 10.0 * np.abs(x1) - 10.0 * np.abs(x2))


# The paper's threshold; its network ends in tanh, so |u| < 1.
DDPG = DDPGTask(reward=reward, penalty=-50.0, threshold=750.0, u_bound=1.0)


def make_scene() -> Scene:
    return Scene(
        name="oscillator",
        title="Van der Pol oscillator (2-2-1 ReLU/tanh network)",
        problem=make_problem(),
        template=TEMPLATE,
        learn_defaults={
            "geometric": LearnOptions(
                metric="geometric", alpha=5.0, beta=1.0, perturbation=0.2, perturbation_goal=0.1,
                perturbation_kind="sign", max_step=0.3, max_iter=300, **_SEARCH, geometric_goal="fraction",
                reuse_safety_probe=True,
            ),
            "wasserstein": LearnOptions(
                metric="wasserstein", alpha=1.0, beta=2.0, perturbation=0.2, perturbation_goal=0.1,
                perturbation_kind="sign", max_step=0.4, max_iter=300, **_SEARCH,
            ),
        },
        # verification: the layer-wise abstraction (the default for networks), order 4, two
        # sub-steps a period under the symbolic flow: the paper's network's last box 1.008x / 1.004x
        # the simulated hull (README, "The ReachNN benchmarks")
        verify_options=TaylorReachOptions(order=4, substeps=2),
        # learning: the global Bernstein abstraction: the layer-wise one left geometric seed 2
        # unproved after 216 iterations (docs/benchmarks.md, "Oscillator abstraction"); this
        # network's remainder is ~1e-8 under either
        learn_verify_options=TaylorReachOptions(order=4, abstraction=BernsteinAbstraction(degree=2, grid=32)),
        description=__doc__.split("\n\n")[0],
        ddpg=DDPG,
    )
