"""One autodiff gradient vs one central-difference gradient vs one verification (engine/gradient.py).

    python benchmarks/bench_gradient.py [--repeat 5]

On the oscillator (6 weights, Taylor models with the Bernstein abstraction) and ACC (2 gains, the
exact affine verifier).  "fd" is what Algorithm 1 spends on one gradient today: two perturbed
verifications (the probe settings, no counterexample search) per score pair.  Double Pendulum's
827-parameter network is verified with the layer-wise abstraction's symbolic flow, which the torch
path does not cover: it is reported as not covered.  Medians of --repeat runs; the machine may be
shared and loaded, so compare ratios, not seconds.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from bench_acc import median_time  # noqa: E402
from engine.gradient import autodiff_scores, supports  # noqa: E402
from engine.reach import probe_options, verify  # noqa: E402
from scenes import get_scene  # noqa: E402

CASES = [("oscillator", [0.3, 0.8, 0.5, 0.2, 0.9, 0.4]), ("acc", [0.5, -1.5]), ("arch-double-pendulum-more", None)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    print("scene                       params  verify s  fd-gradient s  autodiff s  autodiff/verify  autodiff/fd")
    for name, theta in CASES:
        sc = get_scene(name)
        theta = np.asarray(theta if theta is not None else (sc.initial_theta or np.zeros(sc.template.size)), dtype=float)
        metric = sc.learn_options("geometric").make_metric(sc.problem)
        why = supports(sc.problem, sc.template, sc.verify_options, metric)
        if why is not None:
            print(f"{name:<27} {theta.size:6d}  not covered: {why}")
            continue
        ctrl = sc.template.build(theta)
        fast = probe_options(sc.verify_options)
        p = np.full(theta.size, 0.1)
        t_v = median_time(lambda: verify(sc.problem, ctrl, sc.verify_options), args.repeat)
        t_fd = median_time(lambda: [metric.evaluate(verify(sc.problem, sc.template.build(theta + s * p), fast)) for s in (1, -1)], args.repeat)
        t_ad = median_time(lambda: autodiff_scores(sc.problem, sc.template, sc.verify_options, metric, theta), args.repeat)
        print(f"{name:<27} {theta.size:6d}  {t_v:8.3f}  {t_fd:13.3f}  {t_ad:10.3f}  {t_ad / t_v:15.2f}  {t_ad / t_fd:11.2f}")


if __name__ == "__main__":
    main()
