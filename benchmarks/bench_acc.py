"""ACC timings: medians over repeats, with the issue's targets and the reference figures.

    python benchmarks/bench_acc.py [--repeats N]

Everything runs in this one process, so the ratios compare like with like on a
noisy machine.  Interpreter start and imports are excluded (warm-up call first).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from engine.controllers import LinearController  # noqa: E402
from engine.learn import PartitionOptions, learn, search_initial_set  # noqa: E402
from engine.metrics import make_metric  # noqa: E402
from engine.pipeline import run_learning  # noqa: E402
from engine.reach import verify  # noqa: E402
from scenes import get_scene  # noqa: E402


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up (imports, caches)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def row(name: str, seconds: float, target: float | None = None, note: str = "") -> None:
    tgt = f"target <= {target * 1e3:8.1f} ms  ({seconds / target:5.2f} of target)" if target else ""
    print(f"{name:<46} {seconds * 1e3:10.2f} ms   {tgt} {note}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--seeds", type=int, default=5)
    args = ap.parse_args()
    sc = get_scene("acc")
    prob = sc.problem
    good = LinearController([[0.868, -3.035]])
    bad = LinearController([[0.637, 0.27]])  # a typical first iterate: unstable, meets X_u
    print(f"ACC, horizon {prob.horizon}, {args.repeats} repeats (medians)\n")
    t_v = median_time(lambda: verify(prob, good), args.repeats)
    row("verify (proved controller)", t_v, 5e-3, "(Flow*-based pipeline: 0.61 s for 50 steps)")
    row("verify (unstable controller, counterexample)", median_time(lambda: verify(prob, bad), args.repeats), 5e-3)
    for metric in ("geometric", "wasserstein"):
        m = make_metric(metric, prob)
        fp_good, fp_bad = verify(prob, good), verify(prob, bad)
        row(f"{metric} metric, near the goal", median_time(lambda: m.evaluate(fp_good), args.repeats))
        row(f"{metric} metric, unstable first iterate", median_time(lambda: m.evaluate(fp_bad), args.repeats))
        opts = sc.learn_options(metric, seed=0, max_iter=1)
        it = median_time(lambda: list(learn(prob, sc.template, opts, verify_options=sc.verify_options)), args.repeats)
        row(f"first learning iteration ({metric})", it, None, "(theta, theta +- p, then the updated theta: 4 verifications + 4 metrics)")
    part = LinearController([[0.4658, -1.5]])
    t_xi = median_time(lambda: search_initial_set(prob, part, PartitionOptions(max_depth=6)), max(3, args.repeats // 5))
    row("X_I search, partial proof (depth 6, 37 cells)", t_xi)
    print()
    for metric in ("geometric", "wasserstein"):
        times, iters = [], []
        for seed in range(args.seeds):
            t0 = time.perf_counter()
            r = run_learning(sc, sc.learn_options(metric, seed=seed))
            times.append(time.perf_counter() - t0)
            iters.append(r.final.index if r.final.proved else np.nan)
        it_ms = statistics.median(t / (i + 1) for t, i in zip(times, iters))
        row(f"whole learn run ({metric}), median of {args.seeds}", statistics.median(times), 3.0,
            f"iterations {iters}, mean {np.nanmean(iters):.1f} (paper: {'62' if metric == 'geometric' else '64'}); "
            f"{it_ms * 1e3:.1f} ms per iteration")


if __name__ == "__main__":
    main()
