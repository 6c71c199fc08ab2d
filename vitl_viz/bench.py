"""``vitl bench reachnn``: the ReachNN table (benchmark x activation -> verdict, time, final box).

Beside each case: POLAR-Express's verdict and time measured on this machine kind
(issue 11: symbolic remainders on, its shipped settings, minimum of three runs on
2 shared cores; ``not sound`` marks the proofs it loses once three defects of its
Taylor-model library are fixed).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

# case -> (verdict, seconds, sound?)
POLAR_EXPRESS = {
    "b1-relu": ("Yes", 0.55, False), "b1-sigmoid": ("Yes", 1.32, False), "b1-tanh": ("Yes", 3.98, False), "b1-relu_tanh": ("Yes", 0.76, False),
    "b2-relu": ("Yes", 0.15, True), "b2-sigmoid": ("Yes", 1.33, True), "b2-tanh": ("Yes", 3.35, True), "b2-relu_tanh": ("Yes", 1.25, False),
    "b3-relu": ("Yes", 2.62, True), "b3-sigmoid": ("Yes", 7.42, True), "b3-tanh": ("Yes", 7.56, True), "b3-relu_sigmoid": ("No", 2.86, True),
    "b4-relu": ("Yes", 0.14, True), "b4-sigmoid": ("No", 0.33, True), "b4-tanh": ("No", 0.30, True), "b4-relu_tanh": ("Yes", 0.15, True),
    "b5-relu": ("Yes", 4.01, True), "b5-sigmoid": ("No", 6.10, True), "b5-tanh": ("Yes", 5.72, True), "b5-relu_tanh": ("Yes", 3.07, True),
    "b6-relu": ("Yes", 0.20, True), "b6-sigmoid": ("Yes", 1.29, True), "b6-tanh": ("Yes", 1.04, True), "b6-relu_tanh": ("Yes", 0.23, True),
}

COLUMNS = ["case", "verdict", "time_s", "width_x0", "width_x1", "polar_verdict", "polar_time_s", "polar_sound", "time_ratio"]


def select_cases(only: str | None) -> list[str]:
    """The cases named by ``--only`` (comma-separated names or prefixes such as ``b1`` or ``b6-relu``)."""
    from scenes.reachnn import CASES

    if not only:
        return list(CASES)
    picked = []
    for part in (p.strip() for p in only.split(",")):
        if not part:
            continue
        part = part.removeprefix("reachnn-")
        hits = [c for c in CASES if c == part] or [c for c in CASES if c.startswith(part + "-") or c.startswith(part)]
        if not hits:
            raise ValueError(f"--only: no ReachNN case matches {part!r} (cases: {', '.join(CASES)})")
        picked += [c for c in hits if c not in picked]
    if not picked:
        raise ValueError(f"--only {only!r} names no case (cases: {', '.join(CASES)})")
    return picked


def run_case(case: str) -> dict:
    """Verify one case's shipped network; the row of the table."""
    from engine.reach import verify
    from scenes import get_scene

    sc = get_scene(f"reachnn-{case}")
    t0 = time.perf_counter()
    fp = verify(sc.problem, sc.controller, sc.verify_options)
    dt = time.perf_counter() - t0
    done = fp.flowpipe.horizon == sc.problem.horizon
    w = np.ptp(fp.flowpipe.last.points, axis=0) if done else np.full(sc.problem.system.n, np.nan)
    pv, pt, sound = POLAR_EXPRESS[case]
    return {
        "case": case,
        "verdict": fp.verdict.kind,
        "time_s": dt,
        "width_x0": float(w[0]),
        "width_x1": float(w[1]),
        "polar_verdict": pv,
        "polar_time_s": pt,
        "polar_sound": sound,
        "time_ratio": dt / pt,
    }


def run_reachnn(cases: list[str], progress=sys.stderr) -> list[dict]:
    """Every case in turn, with a progress bar on ``progress``."""
    rows = []
    total = len(cases)
    for i, case in enumerate(cases):
        if progress is not None:
            bar = "#" * (20 * i // total) + "." * (20 - 20 * i // total)
            print(f"[{bar}] {i}/{total} reachnn-{case} ...", file=progress, flush=True)
        rows.append(run_case(case))
    if progress is not None:
        print(f"[{'#' * 20}] {total}/{total} done in {sum(r['time_s'] for r in rows):.2f} s", file=progress, flush=True)
    return rows


def markdown_table(rows: list[dict]) -> str:
    lines = [
        "| case | verdict | time (s) | final width x0 | final width x1 | POLAR-Express | its time (s) | ratio |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        polar = r["polar_verdict"] + ("" if r["polar_sound"] else " (not sound)")
        lines.append(
            f"| {r['case']} | {r['verdict']} | {r['time_s']:.2f} | {r['width_x0']:.4g} | {r['width_x1']:.4g} | "
            f"{polar} | {r['polar_time_s']:.2f} | {r['time_ratio']:.2f} |"
        )
    ours = sum(r["time_s"] for r in rows)
    theirs = sum(r["polar_time_s"] for r in rows)
    proved = sum(r["verdict"] == "reached" for r in rows)
    violated = sum(r["verdict"] == "violated" for r in rows)
    lines.append(f"| **sum** | {proved} proved, {violated} violated | {ours:.2f} | | | | {theirs:.2f} | {ours / theirs:.2f} |")
    return "\n".join(lines)


def write_tables(rows: list[dict], out: Path) -> None:
    from engine.experiment import write_table

    write_table(out / "reachnn", markdown_table(rows) + "\n", COLUMNS, rows)
