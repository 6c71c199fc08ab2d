"""Adaptive cruise control under a hybrid controller (the paper's discussion / appendix).

The ACC problem of :mod:`scenes.acc` (same plant, sets and 120-period horizon),
controlled by a 2-4-1 network (ReLU hidden layer, linear output, biases) for the
first 6 periods and a linear controller u = theta_1 s + theta_2 v from period 6 on.
Learned in two phases (:mod:`engine.hybrid`): the network for safety over the first
6 periods (Taylor-model flowpipes with its Bernstein abstraction), then the linear
controller for reach-avoid from the bounding box X_0' of the network's set at step 6
over the remaining 114 periods (exact affine verifier, the ACC scene's learning
settings); the result counts only when the switched controller is proved
reach-avoid end to end over all 120 periods from X_0.

Horizon: 6 + 114 = 120 periods, the ACC scene's (why not the paper's 6 + 50:
docs/benchmarks.md, "Hybrid ACC horizon").
"""

from __future__ import annotations

from engine.hybrid import HybridOptions, HybridScene
from engine.learn import PartitionOptions
from scenes.acc import make_problem, make_scene as make_acc_scene

HYBRID = HybridOptions(switch=6, sizes=(2, 4, 1), activations=("relu", "linear"), bias=True)


def make_scene() -> HybridScene:
    acc = make_acc_scene()
    return HybridScene(
        name="acc-hybrid",
        title="Adaptive cruise control, hybrid: 2-4-1 network for 6 periods, then u = θ1 s + θ2 v",
        problem=make_problem(),
        template=HYBRID.template(acc.template),
        learn_defaults=acc.learn_defaults,
        verify_options=HYBRID.verify,
        # every cell is a Taylor-model verification of 120 periods (~0.5 s): keep the search short
        partition_options=PartitionOptions(max_depth=4),
        description=__doc__.split("\n\n")[0],
        hybrid=HYBRID,
        ddpg=acc.ddpg,
    )
