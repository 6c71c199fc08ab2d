"""The whole job: learn (Algorithm 1), search X_I (Algorithm 2), simulate; one result record.

The CLI and the viewer both run this and write the same JSON (``vitl learn --out``).
A hybrid scene (:func:`engine.hybrid.hybrid_options_of`) is learned in two phases by
:func:`engine.hybrid.learn_hybrid`; the X_I search and the simulations then use the
switched controller over the whole horizon.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

from .hybrid import HybridResult, hybrid_options_of, learn_hybrid
from .learn import Iteration, LearnOptions, Partition, iter_initial_set, learn
from .scene import Scene
from .simulate import SimulationResult, simulate

__all__ = ["LearnResult", "run_learning", "result_json"]


@dataclass(frozen=True, eq=False)
class LearnResult:
    """Outcome of :func:`run_learning`."""

    scene: Scene
    options: LearnOptions
    history: list[Iteration]
    partition: Partition
    simulation: SimulationResult
    time_s: float
    hybrid: HybridResult | None = None

    @property
    def final(self) -> Iteration:
        return self.history[-1]

    @property
    def controller(self):
        if self.hybrid is not None:
            return self.hybrid.controller
        return self.scene.template.build(self.final.theta)

    def to_json(self) -> dict:
        return result_json(self)


def run_learning(
    scene: Scene,
    options: LearnOptions,
    on_iteration: Callable[[Iteration], None] | None = None,
    on_partition: Callable[[Partition], None] | None = None,
    n_simulations: int = 500,
) -> LearnResult:
    """Algorithm 1 to a proof or ``max_iter``, then Algorithm 2 and ``n_simulations`` runs.

    For a hybrid scene ``options`` are phase 2's settings (and ``options.seed`` seeds both
    phases); the history is every step of both phases plus the end-to-end record.
    """
    t0 = time.perf_counter()
    hybrid_options = hybrid_options_of(scene)
    hybrid = None
    verify_options = scene.verify_options
    if hybrid_options is not None:
        hybrid_options = hybrid_options.for_run(options)
        hybrid = learn_hybrid(scene, hybrid_options, on_iteration)
        history = hybrid.history
        controller = hybrid.controller
        verify_options = hybrid_options.verify
    else:
        history = []
        for it in learn(scene.problem, scene.template, options, verify_options=scene.verify_options):
            history.append(it)
            if on_iteration is not None:
                on_iteration(it)
        controller = scene.template.build(history[-1].theta)
    partition = None
    for partition in iter_initial_set(scene.problem, controller, scene.partition_options, verify_options):
        if on_partition is not None:
            on_partition(partition)
    assert partition is not None
    sim = simulate(scene.problem, controller, n=n_simulations, seed=options.seed)
    return LearnResult(scene, options, history, partition, sim, time.perf_counter() - t0, hybrid)


def result_json(r: LearnResult) -> dict:
    """The ``vitl learn --out`` document."""
    final = r.final
    out = {
        "scene": r.scene.name,
        "metric": r.options.metric,
        "seed": r.options.seed,
        "horizon": r.scene.problem.horizon,
        "iterations": final.index,
        "verdict": final.verdict.kind,
        "reason": final.verdict.reason,
        "theta": final.theta.tolist(),
        "controller": r.controller.to_json(),
        "x_i": [[b.lo.tolist(), b.hi.tolist()] for b in r.partition.proved],
        "x_i_fraction": r.partition.proved_fraction,
        "partition": [c.to_json() for c in r.partition.cells],
        "safe_rate": r.simulation.safe_rate,
        "goal_rate": r.simulation.goal_rate,
        "simulations": int(r.simulation.safe.size),
        "history": [it.to_json() for it in r.history],
        "flowpipe": final.reach.to_json(),
        "options": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(r.options).items()},
        "time_s": r.time_s,
    }
    if r.hybrid is not None:
        out["hybrid"] = r.hybrid.to_json()
    return out
