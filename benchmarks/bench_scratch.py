"""Learning ARCH-COMP controllers from scratch to a proof, beside the shipped networks' verification.

    python benchmarks/bench_scratch.py [--only tora,unicycle] [--seed N] [--budget S] [--template SIZES]
                                       [--init random|trim] [--metric geometric|wasserstein] [--opts JSON]
                                       [--out FILE]

Per case, in the same run: the shipped network verified by the scene's verifier (what
``vitl verify arch-<case>`` does, timed), then ``vitl learn arch-<case> --from-scratch``: Algorithm 1
from a random initialisation of the scene's from-scratch template (``ScratchDefaults`` in
``scenes/arch.py``: template, init, learning options with their curriculum, the learning
iterations' verifier) until the scene's own verifier proves the property, ``max_iter`` or
``--budget`` seconds; then the learned network verified again by the scene's verifier (timed,
beside the shipped one's time) and densely simulated (X_0's corners and 1000 Sobol points, 40
states a period; every run must keep the property).  Prints the iterations (per curriculum
stage), the learning time against the issue's 10 minutes, the network's size, both
verification times and their ratio.  ``--opts`` overrides learning options (JSON, e.g.
``'{"curriculum": []}'``).  The machine's cores are shared: read the times as upper bounds.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.atomic import write_text  # noqa: E402
from engine.reach import verify  # noqa: E402
from engine.simulate import property_violations, rollout  # noqa: E402
from scenes import get_scene  # noqa: E402

CASES = ("tora", "unicycle")
TARGET_S = 600.0


def dense_violations(problem, controller, n: int = 1000) -> tuple[int, int]:
    """Runs from X_0's corners and ``n`` Sobol points, 40 states a period, that break the property."""
    x0s = np.vstack([problem.x0.vertices(), problem.x0.sample(n, seed=1)])
    traj = rollout(problem.system, controller, x0s, problem.horizon, substeps=40)
    return sum(v is not None for v in property_violations(problem, traj)), len(x0s)


def timed_verify(scene, controller) -> tuple[str, str, float]:
    t0 = time.perf_counter()
    res = verify(scene.problem, controller, scene.verify_options)
    return res.verdict.kind, res.verdict.reason, time.perf_counter() - t0


def run(case: str, seed: int, budget: float, template: str | None, init: str | None, opts: dict, metric: str | None = None) -> dict:
    shipped = get_scene(f"arch-{case}")
    kind, _, shipped_s = timed_verify(shipped, shipped.controller)
    sizes = (shipped.controller.n,) + tuple(W.shape[0] for W, _, _ in shipped.controller.layers)
    print(f"{case}: shipped network {'-'.join(map(str, sizes))} ({shipped.template.size} parameters): {kind} in {shipped_s:.1f} s",
          flush=True)
    scene = shipped.from_scratch(template, seed=seed, init=init)
    options = scene.learn_options(metric, seed=seed, **opts)
    learner = scene.make_learner(options)
    t0 = time.perf_counter()
    stages: dict = {}
    it = None
    while not learner.done and time.perf_counter() - t0 < budget:
        it = learner.step()
        stages[it.horizon or scene.problem.horizon] = stages.get(it.horizon or scene.problem.horizon, 0) + 1
        print(f"  {case} iter {it.index:3d} {it.verdict_kind:<9} periods {it.horizon or scene.problem.horizon:3d}  "
              + "  ".join(f"{k}={v:+.4e}" for k, v in it.values.items()) + f"  {it.time_s:.2f} s", file=sys.stderr, flush=True)
    learn_s = time.perf_counter() - t0
    ctrl = scene.template.build(it.theta)
    out = {"case": case, "seed": seed, "metric": options.metric, "gradient": options.gradient_kind, "template": scene.template_spec, "parameters": scene.template.size, "init": scene.init,
           "trim_input": scene.trim_input().tolist(), "curriculum": list(options.curriculum), "iterations": it.index,
           "stage_iterations": {str(k): v for k, v in stages.items()}, "learn_s": learn_s, "proved": it.proved,
           "verdict": it.verdict_kind, "reason": it.verdict.reason, "shipped_template": "-".join(map(str, sizes)),
           "shipped_parameters": shipped.template.size, "shipped_verdict": kind, "shipped_verify_s": shipped_s,
           "theta": it.theta.tolist()}
    if it.proved:
        kind, _, out["learned_verify_s"] = timed_verify(scene, ctrl)
        out["learned_verdict"] = kind
    out["dense_violations"] = dense_violations(scene.problem, ctrl)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", help="comma-separated cases (default: tora,unicycle)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--budget", type=float, default=TARGET_S, help="seconds of learning per case")
    ap.add_argument("--template", default=None)
    ap.add_argument("--init", default=None, choices=("random", "trim"))
    ap.add_argument("--metric", default=None, choices=("geometric", "wasserstein"), help="default: the scene's")
    ap.add_argument("--opts", default="{}", help="learning options to override, JSON")
    ap.add_argument("--out", help="write each case's record (and final theta) here, JSON")
    args = ap.parse_args()
    opts = {k: tuple(v) if isinstance(v, list) else v for k, v in json.loads(args.opts).items()}
    metric = opts.pop("metric", args.metric)
    results = []
    for case in CASES if args.only is None else tuple(args.only.split(",")):
        r = run(case, args.seed, args.budget, args.template, args.init, opts, metric)
        results.append(r)
        if args.out is not None:
            write_text(args.out, json.dumps(results, indent=1))
        stages = ", ".join(f"{v} on {k} periods" for k, v in r["stage_iterations"].items())
        print(f"{case}: from scratch {r['template']} ({r['parameters']} parameters, {r['init']} init, seed {r['seed']}, "
              f"{r['metric']} metric, {r['gradient']} gradients): "
              f"{r['verdict']} after {r['iterations']} iterations ({stages}), {r['learn_s']:.1f} s of learning "
              f"(target {TARGET_S:.0f} s, ratio {r['learn_s'] / TARGET_S:.2f})")
        if not r["proved"]:
            print(f"  not proved: {r['reason']}")
        else:
            print(f"  the learned network under the scene's verifier: {r['learned_verdict']} in {r['learned_verify_s']:.1f} s; "
                  f"the shipped {r['shipped_template']} ({r['shipped_parameters']} parameters): {r['shipped_verdict']} in "
                  f"{r['shipped_verify_s']:.1f} s (ratio {r['learned_verify_s'] / r['shipped_verify_s']:.2f})")
        print(f"  dense simulation of the learned network: {r['dense_violations'][0]} of {r['dense_violations'][1]} runs violate")


if __name__ == "__main__":
    main()
