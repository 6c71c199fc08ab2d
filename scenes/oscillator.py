"""Van der Pol oscillator under a 2-2-1 network controller (the paper's second experiment).

    x1' = x2,    x2' = gamma (1 - x1^2) x2 - x1 + u,    gamma = 1,   control period 0.1 s

X_0 = [-0.51, -0.49] x [0.49, 0.51], unsafe [-0.3, -0.25] x [0.2, 0.35], goal
[-0.05, 0.05]^2, horizon 15 periods.  Controller: the original code's network,
ReLU hidden layer of 2, tanh output, no biases (so |u| < 1), 6 weights initialised
from U[0, 1].  Verified with Taylor-model flowpipes and the network's Bernstein
abstraction (degree [2, 2] by default, the paper's "tight" setting).

Learning defaults: the paper's step lengths (geometric 5 for d_u, 1 for d_g;
Wasserstein 1 and 1, here 1 and 2) and perturbation widths (0.2 safety, 0.1 goal),
with changes measured to matter (seeds 0-4 or 0-9 of each metric; see
benchmarks/bench_oscillator.py --learn):

* perturbations are +-r (SPSA signs) rather than U[-r, r], whose near-zero
  components blow the estimate up, and one update is capped at 0.3 (uncapped, the
  first updates throw theta to |theta| ~ 30 where both ReLUs are dead);
* safety is the constraint of the paper's problem (``safety="until-safe"``): once
  the flowpipe is proved to avoid X_u, only the goal is followed.  Following the
  ever-growing d_u as well balanced the goal term short of containment (geometric
  seeds hovered at d_g ~ -0.003 for 300 iterations);
* a network whose ReLUs are all off over the flowpipe is redrawn (``restart``):
  such a theta has no gradient (one Wasserstein seed sat there for 75 iterations),
  and so is one whose goal score has not improved for 40 iterations (a seed of each
  metric stalled pressed against X_u with the goal on its far side);
* the geometric goal overlap is a fraction of the last set (``geometric_goal=
  "fraction"``): the paper's area is at most |X_last| ~ 1e-4 here, so its gradient
  moved theta by ~1e-3 an iteration once the set met the goal;
* (geometric) at a proved-safe theta the two verifications of the skipped safety
  probe go to a second goal probe (``reuse_safety_probe``): the same four perturbed
  verifications an iteration as the paper's, half the variance of the goal
  gradient.  Five seeds: 117 -> 76 iterations on average.  The Wasserstein metric
  did worse with it (seeds 0-3: 224, 40, 224, 38 against 83, 87, 157, 65), so it
  keeps one probe;
* (Wasserstein) goal step length 2 instead of the paper's 1, and a 0.4 cap.  Ten
  seeds (0-9), mean iterations: paper's 1 / 0.3 cap 126.7, 2 / 0.3 98.0,
  2 / 0.4 92.5 (seeds 0-4: 51.2, 5-9: 133.8); every one of the 30 runs proved.
"""

from __future__ import annotations

from engine.controllers import MLPTemplate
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
        verify_options=TaylorReachOptions(order=4, bernstein_degree=2, bernstein_grid=32),
        description=__doc__.split("\n\n")[0],
    )
