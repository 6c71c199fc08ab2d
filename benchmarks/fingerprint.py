"""Fingerprints of verification results, to show a refactoring changed no bit.

    python benchmarks/fingerprint.py record FILE [--only a,b]   # write the fingerprints
    python benchmarks/fingerprint.py compare FILE [--only a,b]  # exit 1 on any difference

Per scene: the verdict, the number of periods, and a SHA-256 of every time-point and
time-interval set's points (float bytes, in order) and of the final set's bounding box.
The default scenes are the 24 ReachNN cases (their final boxes are the field's published
comparison), the oscillator with the paper's network, and the fast ARCH-COMP instances.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from engine.reach import verify  # noqa: E402
from scenes import get_scene  # noqa: E402
from scenes.reachnn import CASES  # noqa: E402

FAST_ARCH = ["arch-tora", "arch-tora-relu-tanh", "arch-tora-sigmoid", "arch-acc", "arch-single-pendulum",
             "arch-unicycle", "arch-attitude", "arch-quad", "arch-airplane", "arch-docking"]
DEFAULT = [f"reachnn-{c}" for c in CASES] + ["oscillator"] + FAST_ARCH


def sets_digest(fp) -> str:
    """A SHA-256 of every time-point and time-interval set's points of the flowpipe ``fp`` (float bytes, in order)."""
    h = hashlib.sha256()
    for s in list(fp.time_point_sets) + list(fp.time_interval_sets):
        h.update(np.ascontiguousarray(s.points, dtype=float).tobytes())
    return h.hexdigest()


def fingerprint(name: str) -> dict:
    sc = get_scene(name)
    controller = sc.controller
    if name == "oscillator":
        from scenes.oscillator import PAPER_NETWORK

        controller = PAPER_NETWORK
    options = getattr(sc, "verify_options", None)
    t0 = time.perf_counter()
    res = verify(sc.problem, controller, options)
    t = time.perf_counter() - t0
    fp = res.flowpipe
    last = fp.last.points
    return {"verdict": res.verdict.kind, "periods": fp.horizon, "sets": sets_digest(fp),
            "final_lo": [float(v).hex() for v in last.min(axis=0)], "final_hi": [float(v).hex() for v in last.max(axis=0)],
            "time_s": round(t, 3)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=["record", "compare"])
    ap.add_argument("file", type=Path)
    ap.add_argument("--only", default="", help="comma-separated scene names (default: the ReachNN cases, oscillator, fast ARCH)")
    a = ap.parse_args()
    names = [s for s in a.only.split(",") if s] or DEFAULT
    if a.mode == "record":
        out = {}
        for n in names:
            out[n] = fingerprint(n)
            print(f"{n:<28} {out[n]['verdict']:<12} {out[n]['time_s']:7.2f} s", flush=True)
        a.file.write_text(json.dumps(out, indent=1))
        return 0
    want = json.loads(a.file.read_text())
    bad = 0
    for n in names:
        if n not in want:
            print(f"{n:<28} not recorded")
            continue
        got = fingerprint(n)
        keys = [k for k in ("verdict", "periods", "sets", "final_lo", "final_hi") if got[k] != want[n][k]]
        bad += bool(keys)
        print(f"{n:<28} {got['verdict']:<12} {got['time_s']:7.2f} s  {'same' if not keys else 'DIFFERENT: ' + ', '.join(keys)}", flush=True)
    print(f"{len(names) - bad} of {len(names)} the same")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
