"""Oscillator timings (Taylor-model verifier, 2-2-1 network): medians and the reference figures.

    python benchmarks/bench_oscillator.py [--repeats N] [--profile] [--learn] [--seeds 5]

Targets: one verification (15 steps) <= 150 ms; one learning iteration (theta,
theta +- p, theta +- q and the metrics) <= 0.5 s.  Reference: the authors'
Flow* + ReachNN pipeline, 58 s per 15-step query and 120-135 s per iteration.
``--learn`` also runs whole ``vitl learn oscillator`` jobs (learning + X_I + 500
simulations) for seeds 0..N-1 and both metrics: iterations and wall time per run,
against the paper's 65 ± 4 (geometric) and 55 ± 13 (Wasserstein) iterations; per
metric the median run against the target of issue 11 (to a proof in <= 20 s, the
median of seeds 0-4) and the median time of one iteration over the runs.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from engine.learn import Learner  # noqa: E402
from engine.reach import verify  # noqa: E402
from scenes import get_scene  # noqa: E402

REFERENCE_QUERY_S = 58.0
REFERENCE_ITERATION_S = 127.5  # middle of 120-135 s
LEARN_TARGET_S = 20.0  # issue 11: `vitl learn oscillator` to a proof, median of seeds 0-4, each metric


def median_time(fn, repeats: int) -> float:
    fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


PAPER_ITERATIONS = {"geometric": "65 (± 4)", "wasserstein": "55 (± 13)"}


def learn_runs(sc, seeds: int) -> None:
    from engine.pipeline import run_learning

    for metric in ("geometric", "wasserstein"):
        its, times, per_it, proved = [], [], [], 0
        for seed in range(seeds):
            r = run_learning(sc, sc.learn_options(metric, seed=seed), n_simulations=500)
            restarts = sum(it.restarted for it in r.history)
            its.append(r.final.index)
            times.append(r.time_s)
            per_it.append(sum(it.time_s for it in r.history) / len(r.history))
            proved += r.final.proved
            print(f"  {metric:<11} seed {seed}: {r.final.verdict.kind:<11} {r.final.index:4d} iterations "
                  f"({restarts} restarts)  {r.time_s:6.1f} s  safe {100 * r.simulation.safe_rate:.1f} %  "
                  f"goal {100 * r.simulation.goal_rate:.1f} %  X_I {r.partition.proved_fraction:.3f}", flush=True)
        print(f"vitl learn oscillator --metric {metric:<11}: proved {proved}/{seeds}, iterations "
              f"{np.mean(its):.1f} (± {np.std(its, ddof=1) if seeds > 1 else 0.0:.1f}) [paper {PAPER_ITERATIONS[metric]}], "
              f"iterations median {statistics.median(its):.0f}, median run {statistics.median(times):.1f} s "
              f"({statistics.median(times) / LEARN_TARGET_S:.2f} of the {LEARN_TARGET_S:.0f} s target), max {max(times):.1f} s, "
              f"median iteration {1e3 * statistics.median(per_it):.0f} ms", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--learn", action="store_true", help="whole learning runs for --seeds seeds and both metrics")
    ap.add_argument("--seeds", type=int, default=5)
    args = ap.parse_args()
    sc = get_scene("oscillator")
    rng = np.random.default_rng(0)
    thetas = [rng.uniform(0, 1, sc.template.size) for _ in range(args.repeats)] + [
        np.array([4.22, 4.67, -5.09, -5.89, -2.49, -1.19])
    ]
    ctrls = [sc.template.build(t) for t in thetas]
    k = iter(range(10**9))

    def one_verify():
        return verify(sc.problem, ctrls[next(k) % len(ctrls)], sc.verify_options)

    t_v = median_time(one_verify, args.repeats)
    print(f"one verification (15 steps)       median {1e3 * t_v:8.1f} ms   target <= 150 ms ({t_v / 0.15:.2f} of target)"
          f"   Flow*+ReachNN {REFERENCE_QUERY_S:.0f} s: {REFERENCE_QUERY_S / t_v:,.0f}x faster")
    for metric in ("geometric", "wasserstein"):
        learner = Learner(sc.problem, sc.template, sc.learn_options(metric, seed=0), verify_options=sc.verify_options)
        t_it = median_time(learner.step, args.repeats)
        print(f"one learning iteration ({metric:<11}) median {t_it:8.3f} s    target <= 0.5 s ({t_it / 0.5:.2f} of target)"
              f"   reference {REFERENCE_ITERATION_S:.0f} s: {REFERENCE_ITERATION_S / t_it:,.0f}x faster (theta and the goal probes; the safety probes too while unsafe: 3-5 verifications)")
    if args.learn:
        learn_runs(sc, args.seeds)
    if args.profile:
        pr = cProfile.Profile()
        pr.enable()
        for _ in range(5):
            one_verify()
        pr.disable()
        pstats.Stats(pr).sort_stats("cumtime").print_stats(18)


if __name__ == "__main__":
    main()
