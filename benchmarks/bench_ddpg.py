"""DDPG baseline timings: median wall time per 1,000 updates (batch 64), ACC and oscillator.

    python benchmarks/bench_ddpg.py [--repeats N] [--updates K]

One timed run is ``train_ddpg`` with the paper's networks (actor 10 tanh, critic
64-64 ReLU) and 200-step episodes, 200 warm-up steps, then ``K`` updates, one per
plant step; the figure is the run's wall time scaled to 1,000 updates, so it
includes the actor's forward pass and the plant step of every update (the warm-up,
200 random steps, is under 1% of it).  torch runs on one thread.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.baselines.ddpg import DDPGOptions, train_ddpg  # noqa: E402
from scenes import get_scene  # noqa: E402

WARMUP = 200
STEPS = 200


def per_thousand(scene, updates: int, seed: int) -> float:
    episodes = -(-(WARMUP + updates) // STEPS)
    opts = DDPGOptions(episodes=episodes, episode_steps=STEPS, warmup=WARMUP, batch=64, threshold=None, seed=seed)
    res = train_ddpg(scene, opts)
    return res.time_s * 1000.0 / res.updates


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--updates", type=int, default=1000)
    args = ap.parse_args()
    for name in ("acc", "oscillator"):
        sc = get_scene(name)
        per_thousand(sc, 200, seed=99)  # warm torch and the allocator
        ts = [per_thousand(sc, args.updates, seed=k) for k in range(args.repeats)]
        t = statistics.median(ts)
        print(f"{name:<11} DDPG, 1,000 updates (batch 64) + 1,000 plant steps   median {t:6.2f} s"
              f"   ({t:.2f} ms per update; min {min(ts):.2f} s, max {max(ts):.2f} s, {args.repeats} runs)")


if __name__ == "__main__":
    main()
