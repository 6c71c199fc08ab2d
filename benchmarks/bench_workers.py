"""An adaptive split's cells on local workers: wall times on 1 and N workers, the same result, and
the cells' time distribution from which the speed-up on many workers can be read off.

    python benchmarks/bench_workers.py [--only double-pendulum-less,nav-point] [--workers 1,2] [--repeat N]

For each ARCH-COMP instance (default: Double Pendulum "less robust" and NAV point, both adaptive
splits of their scene's settings, about 170 and 90 cells), the scene's settings are verified in
this process (1 worker) and with the cells on a pool of N local processes
(:class:`engine.executors.PoolExecutor`, started and warmed before the clock: its start-up is
printed apart).  Printed per instance and worker count: the median wall time of ``--repeat`` runs
and its ratio to 1 worker, and whether the result is the same as on 1 worker (verdict, reason,
counts, leaves and a digest of every set's bits: it must be; the digest's hash is printed, to
compare runs made in two processes).  Then the cells' seconds on 1 worker
(median, p90, max, sum), the split's levels, the critical path (the longest chain of a cell and
its ancestors, each waiting for its parent's result) and the part outside the cells (the search's
own work: unions, the falsification's simulations), and from them the wall time on 16 and 64
workers: at least ``max(sum / N, critical path) + outside``, at most ``sum / N + critical path +
outside`` (a greedy schedule's bound).  Both in wall seconds and in processor seconds (each
cell's process's, and this process's for the whole): on a machine whose cores are shared the
processor seconds are what an idle machine's wall times would be.  Read the wall times as upper
bounds, the ratios and the estimates from the processor seconds as the figures.
"""

from __future__ import annotations

import argparse
import hashlib
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
from fingerprint import sets_digest  # noqa: E402

from engine.executors import PoolExecutor  # noqa: E402
from engine.reach import verify  # noqa: E402
from engine.reach.split import split_summary  # noqa: E402
from engine.reach.strategy import on_executor  # noqa: E402
from engine.suite import load_libraries  # noqa: E402
from scenes import get_scene  # noqa: E402

DEFAULT = "double-pendulum-less,nav-point"


def digest(res) -> tuple:
    """What must not depend on the number of workers."""
    v = res.verdict
    leaves = tuple((c.lo.tobytes(), c.hi.tobytes(), k) for c, k in res.info.get("leaves", ()))
    ce = None if v.counterexample is None else np.asarray(v.counterexample).tobytes()
    return (v.kind, v.reason, v.goal_step, v.unsafe_step, ce, res.info.get("cells"), res.info.get("work"),
            tuple(res.info.get("cell_paths", ())), leaves, sets_digest(res.flowpipe))


def critical_path(paths: list[str], seconds: list[float]) -> float:
    """The longest chain's seconds: a cell waits for its parent (the path without its last step)."""
    chain: dict[str, float] = {}
    for p, s in zip(paths, seconds):
        parent = p.rsplit(".", 1)[0] if "." in p else None
        chain[p] = s + (chain[parent] if parent is not None else 0.0)
    return max(chain.values(), default=0.0)


def warm(pool: PoolExecutor) -> float:
    """Start every worker of ``pool`` and import the libraries there; the seconds it took."""
    t0 = time.perf_counter()
    futures = [pool.submit(_warm_job, i) for i in range(pool.workers)]
    for f in futures:
        f.result()
    return time.perf_counter() - t0


def _warm_job(_):
    import engine.reach.taylor  # noqa: F401 - the verifier's modules, imported once per worker

    return load_libraries()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default=DEFAULT, help=f"comma-separated ARCH-COMP instances (default {DEFAULT})")
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts (default 1,2; 1 is this process; "
                    "the first is the one compared with, and the distribution is printed when it is 1)")
    ap.add_argument("--repeat", type=int, default=1, help="runs per worker count (the median is printed)")
    a = ap.parse_args()
    counts = sorted({int(w) for w in a.workers.split(",")})
    load_libraries()
    import engine.reach.taylor  # noqa: F401

    print(f"cells of an adaptive split on local workers; {a.repeat} run(s) each, median wall time; "
          "the machine's cores are shared with other work")
    for name in [n.strip() for n in a.only.split(",") if n.strip()]:
        sc = get_scene(name if name.startswith("arch-") else f"arch-{name}")
        base = None
        for w in counts:
            pool = PoolExecutor(w) if w > 1 else None
            start = warm(pool) if pool is not None else 0.0
            times, cpus, res = [], [], None
            try:
                for _ in range(a.repeat):
                    t0, c0 = time.perf_counter(), time.process_time()
                    res = verify(sc.problem, sc.controller, on_executor(sc.verify_options, pool))
                    times.append(time.perf_counter() - t0)
                    cpus.append(time.process_time() - c0)
            finally:
                if pool is not None:
                    pool.close()
            wall = statistics.median(times)
            if base is None:
                base = (wall, digest(res), res, statistics.median(cpus))
            same = digest(res) == base[1]
            print(f"{sc.name}: {w} worker{'s' * (w > 1)}: {res.verdict.kind}, {res.info['cells']} cells, {wall:.1f} s"
                  f" (x{base[0] / wall:.2f} of {counts[0]}; pool start {start:.1f} s); same result as {counts[0]}: {same}; "
                  f"result digest {hashlib.sha256(repr(digest(res)).encode()).hexdigest()[:16]}", flush=True)
            if not same:
                print(f"  DIFFERENT: {res.verdict.reason[:200]}")
        if counts[0] != 1:
            continue  # the distribution is read from one worker's run
        wall1, _, res1, cpu1 = base
        paths = res1.info["cell_paths"]
        print(f"  {len(paths)} cells in {split_summary(res1.info)['levels']} levels (1 worker's run)")
        for what, secs, whole in (("wall", res1.info["cell_s"], wall1), ("processor", res1.info["cell_cpu_s"], cpu1)):
            total, cp = float(sum(secs)), critical_path(paths, secs)
            outside = max(0.0, whole - total)
            print(f"  cells' {what} seconds: median {statistics.median(secs):.2f}, p90 {np.percentile(secs, 90):.2f}, "
                  f"max {max(secs):.2f}, sum {total:.1f}; critical path {cp:.1f}; outside the cells {outside:.1f}")
            for n in (2, 16, 64):
                lo = max(total / n, cp) + outside
                hi = total / n + cp + outside
                print(f"    estimated on {n} workers from these: {lo:.1f}-{hi:.1f} s (x{whole / hi:.1f}-x{whole / lo:.1f} of 1 worker)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
