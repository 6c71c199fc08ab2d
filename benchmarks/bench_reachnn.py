"""Network verification at the field's scale (issue 11): the targets, printed as ratios.

    python benchmarks/bench_reachnn.py [--repeats N] [--skip-scaling]

* the 24 ReachNN cases: verdict, time (minimum of N runs) against POLAR-Express's
  time on this machine kind, and the sum against the 30 s target;
* the oscillator with the paper's network: final box against the simulated hull
  (targets 1.2x and 1.06x) and time (target 150 ms), at the scene's settings and at
  the tight ones (order 4, two sub-steps, no reframing);
* TORA (#6) relu against 0.3 s; a 4-100-100-100-1 ReLU network on TORA's dynamics
  against 0.5 s a period;
* the layer-wise abstraction's time against the state dimension and layer width,
  so the growth is visible (2-12 states, 20-500 neurons).

Everything runs in this one process, after a warm-up; the machine's 2 cores are
shared, so the minimum of the repeats is the figure to read.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from engine.abstraction import BernsteinAbstraction, LayerwiseAbstraction  # noqa: E402
from engine.arith.taylor import space  # noqa: E402
from engine.controllers import MLPController  # noqa: E402
from engine.reach import TaylorReachOptions, verify  # noqa: E402
from engine.simulate import rollout  # noqa: E402
from scenes import get_scene  # noqa: E402
from scenes.oscillator import PAPER_NETWORK  # noqa: E402
from scenes.reachnn import CASES  # noqa: E402
from vitl_viz.bench import POLAR_EXPRESS  # noqa: E402



def best_time(fn, repeats: int, warmup: bool = True):
    """The shortest of ``repeats`` timed calls of ``fn`` (after one untimed call, ``warmup``) and the last result."""
    out = fn() if warmup else None
    times = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def reachnn(repeats: int) -> None:
    print("ReachNN #1-#6, shipped networks (min of %d runs)" % repeats)
    print(f"{'case':<18} {'verdict':<9} {'time':>8} {'POLAR-E':>8} {'ratio':>6}  {'final widths x0, x1':<24} POLAR's verdict")
    total = 0.0
    worse = []
    for case in CASES:
        sc = get_scene(f"reachnn-{case}")
        t, fp = best_time(lambda: verify(sc.problem, sc.controller, sc.verify_options), repeats)
        total += t
        pv, pt, sound = POLAR_EXPRESS[case]
        w = np.ptp(fp.flowpipe.last.points, axis=0)[:2]
        if t > pt:
            worse.append(case)
        print(f"{case:<18} {fp.verdict.kind:<9} {t:7.2f}s {pt:7.2f}s {t / pt:6.2f}  {w[0]:.4g}, {w[1]:.4g}{'':<10} {pv}{'' if sound else ' (not sound)'}")
    print(f"sum of 24: {total:.2f} s   (target <= 30 s: {total / 30:.2f} of target; POLAR-Express {sum(v[1] for v in POLAR_EXPRESS.values()):.2f} s)")
    print(f"slower than POLAR-Express: {len(worse)} of 24 ({', '.join(worse) or 'none'})")


def oscillator_hull(p) -> np.ndarray:
    """Widths of the simulated end states of the paper's network (X_0's corners and 2,000 samples)."""
    x0s = np.vstack([p.x0.vertices(), p.x0.sample(2000, seed=0)])
    end = rollout(p.system, PAPER_NETWORK, x0s, p.horizon, substeps=20, method="scipy", rtol=1e-10, atol=1e-12).samples[:, -1]
    return np.ptp(end, axis=0)


def oscillator(repeats: int) -> None:
    sc = get_scene("oscillator")
    p = sc.problem
    hull = oscillator_hull(p)
    print(f"\noscillator, the paper's network, 15 periods; simulated hull widths {hull[0]:.5f}, {hull[1]:.5f}")
    settings = {
        "scene settings": sc.verify_options,
        "global Bernstein (before)": TaylorReachOptions(order=4, abstraction=BernsteinAbstraction(degree=2, grid=32)),
        # the symbolic flow (the default) never re-frames
        "tight: order 4, 2 sub-steps, no reframe": TaylorReachOptions(order=4, substeps=2),
        "order 5, refine 3, no reframe": TaylorReachOptions(order=5, refine=3),
    }
    for name, o in settings.items():
        o = replace(o, counterexample=False)
        t, fp = best_time(lambda: verify(p, PAPER_NETWORK, o), repeats)
        r = np.ptp(fp.flowpipe.last.points, axis=0) / hull
        print(f"  {name:<42} x1 {r[0]:5.3f}x (target 1.2: {r[0] / 1.2:4.2f})  x2 {r[1]:5.3f}x (target 1.06: {r[1] / 1.06:4.2f})"
              f"  {t * 1e3:7.1f} ms (target 150 ms: {t / 0.15:4.2f})")


def tora(repeats: int) -> None:
    sc = get_scene("reachnn-b6-relu")
    t, fp = best_time(lambda: verify(sc.problem, sc.controller, sc.verify_options), repeats)
    print(f"\nTORA (#6) relu, 10 periods: {t:.3f} s (target 0.3 s: {t / 0.3:.2f})  {fp.verdict.kind}")
    rng = np.random.default_rng(0)
    sizes = (4, 100, 100, 100, 1)
    # He-scaled hidden layers; a small output layer keeps the random loop bounded over the periods
    layers = [(rng.normal(0, np.sqrt(2 / i), (o, i)), rng.normal(0, 0.05, o), "relu") for i, o in zip(sizes[:-2], sizes[1:-1])]
    layers.append((rng.normal(0, 0.02, (1, 100)), np.zeros(1), "linear"))
    big = MLPController(layers)
    p = sc.problem.with_horizon(4)
    o = replace(sc.verify_options, substeps=5, counterexample=False)  # POLAR's step 0.1
    t, fp = best_time(lambda: verify(p, big, o), repeats)
    k = max(fp.flowpipe.horizon, 1)
    print(f"TORA dynamics, 4-100-100-100-1 ReLU (random, seed 0): {t / k:.3f} s a period over {k} periods "
          f"(target 0.5 s: {t / k / 0.5:.2f})  {fp.verdict.reason[:60]}")


def scaling() -> None:
    print("\nlayer-wise abstraction, one 2-hidden-layer network on an order-3 model of a box (seconds)")
    widths = (20, 100, 500)
    print(f"{'states':>6} " + " ".join(f"{'width ' + str(w):>10}" for w in widths) + "   (ReLU; tanh)")
    rng = np.random.default_rng(1)
    for n in (2, 4, 6, 8, 12):
        row = []
        for w in widths:
            sp = space(n, 3)
            x = sp.variables() * 0.05 + rng.uniform(-0.5, 0.5, n)
            cells = []
            for act in ("relu", "tanh"):
                net = MLPController([(rng.normal(0, 1 / np.sqrt(n), (w, n)), rng.normal(0, 0.1, w), act),
                                     (rng.normal(0, 1 / np.sqrt(w), (w, w)), rng.normal(0, 0.1, w), act),
                                     (rng.normal(0, 1 / np.sqrt(w), (1, w)), None, "linear")])
                t0 = time.perf_counter()
                LayerwiseAbstraction().abstract(net, x)
                cells.append(time.perf_counter() - t0)
            row.append(f"{cells[0]:5.2f};{cells[1]:5.2f}")
        print(f"{n:>6} " + " ".join(f"{c:>10}" for c in row), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skip-scaling", action="store_true")
    args = ap.parse_args()
    reachnn(args.repeats)
    oscillator(args.repeats)
    tora(args.repeats)
    if not args.skip_scaling:
        scaling()


if __name__ == "__main__":
    main()
