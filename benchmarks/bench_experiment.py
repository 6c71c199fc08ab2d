"""Wall time of whole `vitl experiment` sweeps with 1 and 2 local workers, and their tables.

    python benchmarks/bench_experiment.py [--scenes acc,oscillator] [--seeds 5]
        [--ddpg-episodes 100] [--workers 1,2] [--out DIR]

Each scene's sweep (every method, every seed) runs once per worker count into its
own folder under DIR (kept, with the runs' JSON, tables and figures, as
``vitl experiment`` writes them); the script
prints each wall time, the speed-up of the last worker count over the first, and
checks that the tables agree (the executors must not change any number).  DDPG's
budget is capped (default 100 episodes of 200 steps, ~20,000 updates a run); the
paper's DDPG ran ~13,600 episodes, which here would be ~6 hours a run.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.executors import make_executor  # noqa: E402
from engine.experiment import Budget, markdown_table, plan, run_sweep, summarize  # noqa: E402
from scenes import get_scene  # noqa: E402
from vitl_viz.figures import write_figures  # noqa: E402

METHODS = ("ours-g", "ours-w", "ddpg", "lqr")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", default="acc,oscillator")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--ddpg-episodes", type=int, default=100)
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--out", default=None, help="keep the sweeps here (default: a temporary folder)")
    args = ap.parse_args()
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="vitl-bench-"))
    workers = [int(w) for w in args.workers.split(",")]
    for scene in args.scenes.split(","):
        budget = Budget(ddpg_episodes=args.ddpg_episodes)
        specs = plan(scene, METHODS, args.seeds, budget)
        times, tables = {}, {}
        for w in workers:
            out = root / f"{scene}-w{w}"
            shutil.rmtree(out, ignore_errors=True)
            t0 = time.perf_counter()
            with make_executor(w) as ex:
                records = run_sweep(specs, out, get_scene, ex)
            times[w] = time.perf_counter() - t0
            tables[w] = markdown_table(summarize(records))
            write_figures(get_scene(scene), records, out)
            print(f"vitl experiment {scene} ({len(specs)} runs, {args.seeds} seeds, DDPG {args.ddpg_episodes} episodes), "
                  f"{w} worker(s): {times[w]:.1f} s", flush=True)
            per = {m: sum(r["time_s"] for r in records if r["method"] == m) for m in METHODS}
            print("  run time by method: " + ", ".join(f"{m} {t:.1f} s" for m, t in per.items()), flush=True)
        first, last = workers[0], workers[-1]
        if last != first:
            print(f"  speed-up {first} -> {last} workers: {times[first] / times[last]:.2f}x", flush=True)
        same = len(set(tables.values())) == 1
        print(f"  tables identical across worker counts: {same}", flush=True)
        print(tables[first], flush=True)
    print(f"sweeps kept in {root}")


if __name__ == "__main__":
    main()
