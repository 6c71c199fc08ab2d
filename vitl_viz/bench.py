"""``vitl bench reachnn``: the ReachNN table (benchmark x activation -> verdict, times, final box).

Each case is a job of :func:`engine.jobs.run_jobs`, as a sweep's runs and a suite's
instances are: one JSON record per case (``DIR/runs/<case>.json``, written whole as it
finishes, kept by ``--resume``), on this process, local processes or a Dask cluster
(:mod:`engine.executors`).  A case is timed twice: the verification in the job's own
process (``time_s``: the libraries already imported, as inside a learning loop; their
first import is ``setup_s``) and a fresh ``python -m vitl_viz verify reachnn-CASE --json``
process from launch to exit (``process_s``: start-up and imports included, what a user
of the command waits).

Beside each case: POLAR-Express's verdict and time measured on this machine kind
(issue 11: symbolic remainders on, its shipped settings, minimum of three runs on
2 shared cores; ``not sound`` marks the proofs it loses once three defects of its
Taylor-model library are fixed), and both times' ratios to it.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from engine.jobs import instance_of, number, one_of, record_problem, run_jobs

# case -> (verdict, seconds, sound?)
POLAR_EXPRESS = {
    "b1-relu": ("Yes", 0.55, False), "b1-sigmoid": ("Yes", 1.32, False), "b1-tanh": ("Yes", 3.98, False), "b1-relu_tanh": ("Yes", 0.76, False),
    "b2-relu": ("Yes", 0.15, True), "b2-sigmoid": ("Yes", 1.33, True), "b2-tanh": ("Yes", 3.35, True), "b2-relu_tanh": ("Yes", 1.25, False),
    "b3-relu": ("Yes", 2.62, True), "b3-sigmoid": ("Yes", 7.42, True), "b3-tanh": ("Yes", 7.56, True), "b3-relu_sigmoid": ("No", 2.86, True),
    "b4-relu": ("Yes", 0.14, True), "b4-sigmoid": ("No", 0.33, True), "b4-tanh": ("No", 0.30, True), "b4-relu_tanh": ("Yes", 0.15, True),
    "b5-relu": ("Yes", 4.01, True), "b5-sigmoid": ("No", 6.10, True), "b5-tanh": ("Yes", 5.72, True), "b5-relu_tanh": ("Yes", 3.07, True),
    "b6-relu": ("Yes", 0.20, True), "b6-sigmoid": ("Yes", 1.29, True), "b6-tanh": ("Yes", 1.04, True), "b6-relu_tanh": ("Yes", 0.23, True),
}

COLUMNS = ["case", "verdict", "time_s", "width_x0", "width_x1", "polar_verdict", "polar_time_s", "polar_sound", "time_ratio",
           "process_s", "process_ratio", "settings"]

ROOT = Path(__file__).resolve().parents[1]
"""The folder that holds ``vitl_viz``: the timed process runs there, so that it runs this code."""


@dataclass(frozen=True)
class BenchSpec:
    """One case of the table: a job of :func:`engine.jobs.run_jobs`."""

    case: str
    verifier: str = "{}"  # the verifier choice (engine.reach.strategy.VerifierChoice.to_json), as canonical JSON

    @property
    def key(self) -> str:
        return self.case

    def to_json(self) -> dict:
        # the default choice ("{}") is left out: records made before the flags existed stay resumable
        return {"suite": "reachnn", "case": self.case, **({"verifier": json.loads(self.verifier)} if self.verifier != "{}" else {})}

    def choice(self):
        from engine.reach.strategy import VerifierChoice

        return VerifierChoice.from_json(json.loads(self.verifier))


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


def plan_bench(only: str | None, verifier: dict | None = None) -> list[BenchSpec]:
    """The jobs of ``vitl bench reachnn --only ONLY`` in table order; ``verifier``: the verifier choice
    (:meth:`engine.reach.strategy.VerifierChoice.to_json`; None: its default)."""
    from engine.reach.strategy import VerifierChoice

    text = "{}" if verifier is None or VerifierChoice.from_json(verifier).is_default else json.dumps(verifier, sort_keys=True)
    return [BenchSpec(c, text) for c in select_cases(only)]


def process_run(case: str, choice=None) -> dict:
    """``python -m vitl_viz verify reachnn-CASE --json`` (with ``choice``'s flags) in a fresh process,
    timed from launch to exit: ``process_s`` (wall), and what it printed: its verdict and its own
    verification time."""
    import tempfile

    cmd = [sys.executable, "-m", "vitl_viz", "verify", f"reachnn-{case}", "--json"]
    with tempfile.TemporaryDirectory(prefix="vitl-bench-") as tmp:
        if choice is not None:
            path = Path(tmp) / "settings.json"  # a settings object travels as a file
            if isinstance(choice.settings, dict):
                path.write_text(json.dumps(choice.settings))
            cmd += choice.argv(str(path))
        t0 = time.perf_counter()
        p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=os.environ.copy())
        wall = time.perf_counter() - t0
    if p.returncode not in (0, 1):  # 0 proved, 1 not proved; anything else is no figure
        last = (p.stderr.strip().splitlines() or ["no message"])[-1]
        raise RuntimeError(f"`{' '.join(cmd[1:])}` exited {p.returncode}: {last}")
    doc = json.loads(p.stdout)
    return {"process_s": wall, "process_verdict": doc["verdict"], "process_verify_s": doc["time_s"]}


def run_case(spec: BenchSpec) -> dict:
    """Verify one case's shipped network here, then in a fresh process; its record (JSON-ready).

    The libraries' first import in this process (:func:`engine.suite.load_libraries`) is
    ``setup_s``, outside ``time_s``, as in the suite: start-up, not the first case's work."""
    import numpy as np

    from engine.reach import verify
    from engine.suite import load_libraries
    from scenes import get_scene

    case = spec.case
    setup_s = load_libraries()
    sc = get_scene(f"reachnn-{case}")
    options = spec.choice().options(sc.verify_options, sc.problem, sc.controller)
    t0 = time.perf_counter()
    fp = verify(sc.problem, sc.controller, options)
    dt = time.perf_counter() - t0
    done = fp.flowpipe.horizon == sc.problem.horizon
    w = np.ptp(fp.flowpipe.last.points, axis=0).tolist() if done else [None] * sc.problem.system.n
    pv, pt, sound = POLAR_EXPRESS[case]
    choice = spec.choice()
    proc = process_run(case) if choice.is_default else process_run(case, choice)  # the default: verify's own
    return {
        "spec": spec.to_json(),
        "case": case,
        "verdict": fp.verdict.kind,
        "settings": fp.info.get("settings_text", ""),
        "time_s": dt,
        "setup_s": setup_s,
        "width_x0": w[0],
        "width_x1": w[1],
        "polar_verdict": pv,
        "polar_time_s": pt,
        "polar_sound": sound,
        "time_ratio": dt / pt,
        **proc,
        "process_ratio": proc["process_s"] / pt,
    }


def check_case(doc: dict) -> str | None:
    """Why a case file cannot be reused by ``--resume`` (what the table reads), or None."""
    from engine.reach import VERDICTS

    return record_problem(doc, {
        "case": one_of(*POLAR_EXPRESS),
        "verdict": one_of(*VERDICTS),
        "time_s": number(0.0),
        "width_x0": number(0.0, none=True),
        "width_x1": number(0.0, none=True),
        "polar_verdict": one_of("Yes", "No"),
        "polar_time_s": number(0.0),
        "polar_sound": instance_of(bool, "true or false"),
        "time_ratio": number(0.0),
        "process_s": number(0.0),
        "process_ratio": number(0.0),
    })


def run_bench(
    specs: list[BenchSpec],
    out_dir: str | Path,
    executor=None,
    resume: bool = False,
    on_event: Callable[[str, BenchSpec, dict], None] | None = None,
) -> list[dict]:
    """Run ``specs`` (skipping finished ones when ``resume``), writing each record as it finishes,
    then ``reachnn.md`` and ``reachnn.csv``; the records in ``specs`` order."""
    records = run_jobs(specs, out_dir, run_case, check_case, executor, resume, on_event, "bench")
    write_tables(records, Path(out_dir))
    return records


def table_rows(records: list[dict]) -> list[dict]:
    """The records as the table prints them: a width the flowpipe did not reach is NaN."""
    return [{**r, **{k: math.nan for k in ("width_x0", "width_x1") if r[k] is None}} for r in records]


def markdown_table(records: list[dict]) -> str:
    lines = [
        "| case | verdict | time (s) | process (s) | final width x0 | final width x1 | POLAR-Express | its time (s) | ratio | process ratio | settings that decided |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    rows = table_rows(records)
    for r in rows:
        polar = r["polar_verdict"] + ("" if r["polar_sound"] else " (not sound)")
        lines.append(
            f"| {r['case']} | {r['verdict']} | {r['time_s']:.2f} | {r['process_s']:.2f} | {r['width_x0']:.4g} | {r['width_x1']:.4g} | "
            f"{polar} | {r['polar_time_s']:.2f} | {r['time_ratio']:.2f} | {r['process_ratio']:.2f} | {r.get('settings') or '-'} |"
        )
    ours = sum(r["time_s"] for r in rows)
    wall = sum(r["process_s"] for r in rows)
    theirs = sum(r["polar_time_s"] for r in rows)
    from engine.reach import verdict_group

    proved = sum(verdict_group(r["verdict"]) == "proved" for r in rows)
    violated = sum(verdict_group(r["verdict"]) == "violated" for r in rows)
    lines.append(f"| **sum** | {proved} proved, {violated} violated | {ours:.2f} | {wall:.2f} | | | | {theirs:.2f} | "
                 f"{ours / theirs:.2f} | {wall / theirs:.2f} | |")
    return "\n".join(lines)


def write_tables(records: list[dict], out: Path) -> None:
    from engine.experiment import write_table

    write_table(out / "reachnn", markdown_table(records) + "\n", COLUMNS, table_rows(records))
