"""The ARCH-COMP suite against issue 12's targets, printed as verdicts and ratios.

    python benchmarks/bench_arch.py [--only NAMES] [--workers N] [--scheduler ADDRESS|local]

Runs :func:`engine.suite.run_suite` (falsification, then verification) on every
instance into a temporary folder and prints, per instance, the verdict beside the
known outcome and its time beside the issue's target where it states one
(Tora_Heterogeneous <= 1 s, Unicycle <= 10 s, TORA proved <= 60 s, ACC proved
<= 20 s, violations <= 5 s each), then the total against 10 minutes.  ``setup s`` is
the worker's first import of the libraries (:func:`engine.suite.load_libraries`), not
part of an instance's time.  The machine's
2 cores are shared: read the times as upper bounds.  ``--scheduler local`` starts a
``dask.distributed.LocalCluster`` of ``--workers`` processes in this process and runs
the suite on it (an address uses a running cluster); the verdicts must not depend on
where the jobs run.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.executors import make_executor  # noqa: E402
from engine.suite import plan_suite, run_suite  # noqa: E402
from scenes import get_scene  # noqa: E402
from scenes.arch import INSTANCES  # noqa: E402

TARGETS = {"tora-relu-tanh": 1.0, "tora-sigmoid": 1.0, "unicycle": 10.0, "tora": 60.0, "acc": 20.0}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--scheduler", help="a Dask scheduler's address, or 'local' for a LocalCluster of --workers processes")
    args = ap.parse_args()
    specs = plan_suite({f"arch-{k}": v.known for k, v in INSTANCES.items()}, args.only)
    with contextlib.ExitStack() as stack:
        scheduler = args.scheduler
        if scheduler == "local":
            import distributed

            cluster = stack.enter_context(distributed.LocalCluster(n_workers=args.workers, threads_per_worker=1,
                                                                   processes=True, dashboard_address=None))
            scheduler = cluster.scheduler_address
        tmp = stack.enter_context(tempfile.TemporaryDirectory())
        ex = stack.enter_context(make_executor(args.workers, scheduler))
        print(f"{len(specs)} instances on {ex.describe()}", flush=True)
        t0 = time.perf_counter()
        records = run_suite(specs, Path(tmp), get_scene, ex)
        wall = time.perf_counter() - t0
    from scenes.arch_published import PUBLISHED, SOURCE

    print(f"{'instance':<22} {'verdict':<9} {'known':<9} {'agrees':<7} {'time s':>8} {'target s':>9} {'ratio':>6} "
          f"{'falsify s':>9} {'verify s':>9} {'setup s':>8} {'best published s':>22} {'ours/best':>9}")
    total = 0.0
    for r in records:
        name = r["scene"].removeprefix("arch-")
        known = r["known"]
        agrees = {"violated": r["verdict"] == "violated", "verified": r["verdict"] == "proved"}.get(known)
        target = 5.0 if r["verdict"] == "violated" else TARGETS.get(name)
        ratio = f"{r['time_s'] / target:6.2f}" if target else "     -"
        total += r["time_s"]
        tool, best, _, _ = PUBLISHED.get(r["scene"], ("", None, "", ""))
        best_txt = f"{best:g} ({tool})" if best else "-"
        vs = f"{r['time_s'] / best:9.2f}" if best else "        -"
        print(f"{name:<22} {r['verdict']:<9} {known:<9} {str(agrees):<7} {r['time_s']:8.2f} {target or '-':>9} {ratio} "
              f"{r['falsify_s']:9.2f} {r['verify_s']:9.2f} {r.get('setup_s', 0.0):8.2f} {best_txt:>22} {vs}")
    print(f"compute {total:.1f} s in all; wall {wall:.1f} s against 600 s: ratio {wall / 600:.2f}")
    print(f"best published times: {SOURCE}")


if __name__ == "__main__":
    main()
