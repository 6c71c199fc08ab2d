"""Repair by learning on the ARCH-COMP scenes: iterations, time and distance from the shipped network.

    python benchmarks/bench_repair.py [--only NAMES] [--budget S] [--metric geometric|wasserstein]
                                      [--train-layers last|2,3|all] [--biases-only] [--partition]

For each case, Algorithm 1 runs from the shipped network (theta_0) with the scene's
repair defaults until the verifier proves the property, ``max_iter`` or ``--budget``
seconds of learning; then it prints the verdict (and why, when not proved), the
iterations, the learning time and the distance report (:func:`engine.repair.repair_report`:
relative Frobenius change of each layer, and the largest change of the output over X_0
as a sampled lower bound and a sound upper bound).  ``--partition`` also runs
Algorithm 2 on the final network and prints its cells' verdicts.

Cases: ``double-pendulum-more`` (the shipped network is violated; the scene learns only
the output layer's biases, ``--train-layers last --biases-only``), ``double-pendulum-less`` (the competition lists it violated; proved
by the shipped network under the shared specification with the scene's adaptive split,
which is the whole of its time), ``single-pendulum`` (proved by the shipped network under
the shared specification, so it stops at iteration 0), and ``single-pendulum-wide``
(:mod:`scenes.arch_variants`): the same with ``x1(0) in [1, 1.2]`` instead of
``[1, 1.175]``, where the shipped network is violated (a stricter variant offered for
the repair; the shared specification file says 1.175).  The issue's target: Single Pendulum repaired to a proof in <= 5 minutes.
The machine's cores are shared: read the times as upper bounds.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.atomic import write_text  # noqa: E402
from engine.learn import iter_initial_set  # noqa: E402
from engine.repair import repair_report  # noqa: E402
from engine.simulate import property_violations, rollout  # noqa: E402
from scenes import get_scene  # noqa: E402
from vitl_viz.cli import _train_layers  # noqa: E402  (the --train-layers words of vitl learn)

CASES = ("single-pendulum", "single-pendulum-wide", "double-pendulum-more", "double-pendulum-less")


def scene_of(case: str):
    return get_scene(f"arch-{case}")


def run(case: str, metric: str, budget: float, layers, partition: bool, biases: bool | None = None) -> dict:
    """One case; ``layers`` / ``biases`` as ``vitl learn``'s flags (None: the scene's choice)."""
    scene = scene_of(case)
    overrides = {}
    if layers is not None:
        overrides["train_layers"] = _train_layers(scene, layers)
        overrides["train_biases"] = False
    if biases:
        overrides["train_biases"] = True
    options = scene.learn_options(metric, **overrides)
    tl, biases = options.train_layers, options.train_biases
    learner = scene.make_learner(options)
    t0 = time.perf_counter()
    first = None
    while not learner.done and time.perf_counter() - t0 < budget:
        it = learner.step()
        first = first or it
        print(f"  {case} iter {it.index:3d} {it.verdict_kind:<9} " + "  ".join(f"{k}={v:+.3e}" for k, v in it.values.items())
              + f"  {it.time_s:.2f} s", file=sys.stderr, flush=True)
    learn_s = time.perf_counter() - t0
    rep = repair_report(scene.template, np.asarray(scene.initial_theta), it.theta, scene.problem.x0,
                        iterations=it.index, time_s=learn_s, layers=tl, proved=it.proved, biases_only=bool(biases))
    out = {"case": case, "start": first.verdict_kind, "verdict": it.verdict_kind, "reason": it.verdict.reason, **rep,
           "theta": it.theta.tolist()}
    # the final network under dense simulation: 1000 Sobol runs and the corners of X_0, 20 states a period
    p, ctrl = scene.problem, scene.template.build(it.theta)
    x0s = np.vstack([p.x0.vertices(), p.x0.sample(1000, seed=1)])
    traj = rollout(p.system, ctrl, x0s, p.horizon, substeps=20)
    out["simulated_violations"] = (sum(v is not None for v in property_violations(p, traj)), len(x0s))
    if partition:
        ctrl = scene.template.build(it.theta)
        for part in iter_initial_set(scene.problem, ctrl, dataclasses.replace(scene.partition_options, max_depth=4),
                                     scene.verify_options):
            pass
        out["partition"] = (part.counts(), part.proved_fraction)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", help="comma-separated cases (default: all)")
    ap.add_argument("--budget", type=float, default=300.0, help="seconds of learning per case")
    ap.add_argument("--metric", default="geometric")
    ap.add_argument("--train-layers", default=None)
    ap.add_argument("--biases-only", action="store_true", default=None)
    ap.add_argument("--partition", action="store_true")
    ap.add_argument("--out", help="write each case's report and final theta here (JSON)")
    args = ap.parse_args()
    results = []
    cases = CASES if args.only is None else tuple(args.only.split(","))
    for case in cases:
        r = run(case, args.metric, args.budget, args.train_layers, args.partition, args.biases_only)
        results.append(r)
        if args.out is not None:
            write_text(args.out, json.dumps(results, indent=1))
        out = r["max_output_change_over_x0"]
        print(f"{r['case']}: start {r['start']}, end {r['verdict']} after {r['iterations']} iterations, "
              f"{r['time_s']:.1f} s of learning (target for Single Pendulum: 300 s, ratio {r['time_s'] / 300:.2f})")
        if r["verdict"] not in ("proved", "reach-avoid", "reached"):
            print(f"  not proved: {r['reason']}")
        layers = ", ".join(f"{lay['layer']}: {lay['relative_change']:.4f}" for lay in r["layers"])
        trained = "all layers" if r["trained_layers"] is None else f"layers {r['trained_layers']}"
        print(f"  trained: {trained}" + (" (biases only)" if r["trained_biases_only"] else ""))
        print(f"  |theta - theta0| / |theta0| = {r['theta_relative_change']:.4f}; per layer {layers}")
        print(f"  dense simulation of the final network: {r['simulated_violations'][0]} of {r['simulated_violations'][1]} runs violate")
        print(f"  max |u - u0| over X_0: sampled lower bound {out['sampled_lower_bound']:.4g}, sound upper bound {out['upper_bound']:.4g}")
        if "partition" in r:
            print(f"  X_I search (depth <= 4): {r['partition'][0]}, proved fraction {r['partition'][1]:.3f}")


if __name__ == "__main__":
    main()
