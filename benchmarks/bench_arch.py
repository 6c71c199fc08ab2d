"""The ARCH-COMP suite against issue 12's targets, printed as verdicts and ratios.

    python benchmarks/bench_arch.py [--only NAMES] [--workers N]

Runs :func:`engine.suite.run_suite` (falsification, then verification) on every
instance into a temporary folder and prints, per instance, the verdict beside the
known outcome and its time beside the issue's target where it states one
(Tora_Heterogeneous <= 1 s, Unicycle <= 10 s, TORA proved <= 60 s, ACC proved
<= 20 s, violations <= 5 s each), then the total against 10 minutes.  The machine's
2 cores are shared: read the times as upper bounds.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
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
    args = ap.parse_args()
    specs = plan_suite({f"arch-{k}": v.known for k, v in INSTANCES.items()}, args.only)
    with tempfile.TemporaryDirectory() as tmp, make_executor(args.workers) as ex:
        records = run_suite(specs, Path(tmp), get_scene, ex)
    print(f"{'instance':<22} {'verdict':<9} {'known':<9} {'agrees':<7} {'time s':>8} {'target s':>9} {'ratio':>6}")
    total = 0.0
    for r in records:
        name = r["scene"].removeprefix("arch-")
        known = r["known"]
        agrees = {"violated": r["verdict"] == "violated", "verified": r["verdict"] == "proved"}.get(known)
        target = 5.0 if r["verdict"] == "violated" else TARGETS.get(name)
        ratio = f"{r['time_s'] / target:6.2f}" if target else "     -"
        total += r["time_s"]
        print(f"{name:<22} {r['verdict']:<9} {known:<9} {str(agrees):<7} {r['time_s']:8.2f} {target or '-':>9} {ratio}")
    print(f"total {total:.1f} s against 600 s: ratio {total / 600:.2f}")


if __name__ == "__main__":
    main()
