"""Adaptive cruise control (the paper's first experiment, Section 4).

Ego vehicle behind a lead vehicle driving at v_f = 40 m/s; state (s, v) = (gap [m],
ego speed [m/s]):

    s' = v_f - v,    v' = k v + u,    k = -0.2,    control period 0.1 s.

X_0 = [122, 124] x [48, 52]; unsafe s <= 120 (a half-space; the bounded stand-in
[118, 120] x [25, 55] from the original code serves the Wasserstein metric, which
needs a measure on it); goal [145, 155] x [39.5, 40.5].  Controller template
u = theta_1 s + theta_2 v, theta initialised from U[0, 1]^2 as in the paper.

Horizon: 120 periods (12 s).  The paper's 50 steps cannot be met by this template
(docs/paper.md, "ACC horizon": no u = theta_1 s + theta_2 v brings even the centre
of X_0 into the goal within 50 steps without entering s <= 120, and all of X_0
needs about 96).
With 120 the proved controllers form a band around the line of controllers whose
equilibrium s* = (8 - 40 theta_2) / theta_1 lies in [145, 155], the paper's
learned 0.868 s - 3.035 v among them (goal reached at step 103).  Every figure
this scene reports is for exactly this horizon.
"""

from __future__ import annotations

import numpy as np

from engine.baselines.ddpg import DDPGTask
from engine.controllers import AffineTemplate
from engine.learn import LearnOptions
from engine.problem import ReachAvoidProblem
from engine.scene import Scene
from engine.sets import Box, HalfSpace
from engine.system import AffineForm, System

V_FRONT = 40.0
K_DRAG = -0.2
PERIOD = 0.1
HORIZON = 120


def dynamics(x, u, ops):
    """``(s', v') = (v_f - v, k v + u)`` for stacked states ``x[..., (s, v)]``."""
    v = x[..., 1]
    return ops.stack([V_FRONT - v, K_DRAG * v + u[..., 0]])


def make_system() -> System:
    return System(
        n=2,
        m=1,
        period=PERIOD,
        dynamics=dynamics,
        affine=AffineForm(A=[[0.0, -1.0], [0.0, K_DRAG]], B=[[0.0], [1.0]], c=[V_FRONT, 0.0]),
        state_names=("s", "v"),
        state_units=("m", "m/s"),
    )


def make_problem(horizon: int = HORIZON) -> ReachAvoidProblem:
    return ReachAvoidProblem(
        system=make_system(),
        x0=Box([122.0, 48.0], [124.0, 52.0]),
        unsafe=HalfSpace([1.0, 0.0], 120.0),
        goal=Box([145.0, 39.5], [155.0, 40.5]),
        horizon=horizon,
        unsafe_bounded=Box([118.0, 25.0], [120.0, 55.0]),
    )


def reward(x_next):
    """The paper's DDPG reward: ``-100`` if ``s <= 120`` (X_u), else ``20 - 0.25|s - 150| - 0.75|v - 40|``."""
    x = np.asarray(x_next, dtype=float)
    s, v = x[..., 0], x[..., 1]
    return np.where(s <= 120.0, -100.0, 20.0 - 0.25 * np.abs(s - 150.0) - 0.75 * np.abs(v - 40.0))


# The paper's threshold on the mean return of the last 100 episodes; |u| <= 60.  Braking
# bounds it from below: from the corner (122, 52) of X_0 a constant u = -25 still
# crosses s = 120 (about -28 is the least that stops in time), and the paper's learned
# 0.868 s - 3.035 v commands u in [-51.5, 8.5] along its runs from X_0 to the goal.  60
# holds that range with tanh unsaturated (|tanh| <= 0.86) and the equilibrium input
# u* = 0.2 * 40 = 8 well inside.
DDPG = DDPGTask(reward=reward, penalty=-100.0, threshold=1250.0, u_bound=60.0)


def make_scene() -> Scene:
    return Scene(
        name="acc",
        title="Adaptive cruise control (linear plant, u = θ1 s + θ2 v)",
        problem=make_problem(),
        template=AffineTemplate(n=2, m=1, bias=False),
        learn_defaults={
            "geometric": LearnOptions(metric="geometric", alpha=1e-4, beta=1e-4, perturbation=1.0, max_step=0.5, max_iter=200),
            "wasserstein": LearnOptions(
                metric="wasserstein", alpha=1e-2, beta=1e-2, lam=3.0, perturbation=1.0, max_step=0.5, max_iter=200
            ),
        },
        description=__doc__.split("\n\n")[0],
        ddpg=DDPG,
    )
