"""Benchmark suites: every instance falsified by simulation, then verified, as the competition does.

A suite is a list of scene names (``vitl suite arch-comp``: the ARCH-COMP AINNCS set of
:mod:`scenes.arch`; the scenes are loaded by a function handed in, as in
:mod:`engine.experiment`, so that ``engine`` does not import ``scenes``).  One instance is one
job (:func:`run_instance`): first a cheap, seeded falsification (``n_falsify`` Sobol
points of X_0 plus corners, simulated at 10 states a period; a run that violates the
property there is re-simulated densely by :func:`engine.simulate.property_miss`, and
only that confirmation counts), then, if nothing was found, the verifier with the
scene's settings.  An instance's time is those two phases; the worker's first import of
the libraries they use is start-up, timed apart (:func:`load_libraries`).  Records are JSON-ready and hold what the figure needs (the
flowpipe's sets and a few simulated runs projected on the scene's projection), so the
PNGs are redrawn from a finished folder.

Running a suite reuses :mod:`engine.experiment`'s machinery: the executors, the record
files written as each job finishes (``DIR/runs/<instance>.json``, written to a
temporary file and renamed) and resumes, through :func:`engine.jobs.run_jobs` as sweeps do.

**Instances and cells on one set of workers** (``--workers N``, ``--scheduler``): an instance
whose verifier starts as an adaptive split of X_0 (the scene's settings are one: Double
Pendulum, NAV; :func:`splits`) spends its time in the split's cells, independent
verifications, while every other instance is one verification of X_0 or a few.  So the
instances that split are run in this process, one after another, their cells spread over the
executor's workers (:class:`engine.reach.split.AdaptiveSplitOptions`' ``executor``), while the
others are jobs on the same workers, several at once (:class:`_SuiteExecutor`).  Verdicts and
reasons are the same on any workers; times are wall-clock, and a record says on how many
workers its cells were verified (``cell_workers``).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Callable

import numpy as np

from .executors import Executor
from .experiment import ExperimentError, write_table
from .jobs import instance_of, number, one_of, record_problem, run_jobs

__all__ = ["SuiteSpec", "plan_suite", "falsify", "load_libraries", "run_instance", "run_suite", "splits", "suite_rows", "markdown_table", "write_tables"]


@dataclass(frozen=True)
class SuiteSpec:
    """One instance of a suite: its scene, the falsification's seed and number of runs, the known outcome."""

    scene: str
    seed: int = 0
    n_falsify: int = 256
    known: str = ""
    verifier: str = "{}"  # the verifier choice (engine.reach.strategy.VerifierChoice.to_json), as canonical JSON

    @property
    def key(self) -> str:
        return self.scene

    def to_json(self) -> dict:
        # the default choice ("{}") is left out: records made before the flags existed stay resumable
        out = asdict(self)
        if self.verifier == "{}":
            del out["verifier"]
        else:
            out["verifier"] = json.loads(self.verifier)
        return out

    def options(self, scene, controller):
        """The verifier options this spec asks for on ``scene`` (its settings the starting point)."""
        from .reach.strategy import VerifierChoice

        return VerifierChoice.from_json(json.loads(self.verifier)).options(scene.verify_options, scene.problem, controller)


def plan_suite(instances: dict[str, str], only: str | None = None, seed: int = 0, n_falsify: int = 256,
               verifier: dict | None = None) -> list[SuiteSpec]:
    """The specs of ``instances`` (scene name -> known outcome, in table order), or of those named
    in ``only`` (comma-separated; the ``arch-`` prefix may be left off); ``verifier``: the verifier
    choice (:meth:`engine.reach.strategy.VerifierChoice.to_json`; None: its default, the automatic
    strategy from the scene's settings)."""
    names = tuple(instances)
    if only:
        want = []
        for part in (p.strip() for p in only.split(",")):
            if not part:
                continue
            full = part if part in names else f"arch-{part}"
            if full not in names:
                raise ExperimentError(f"unknown instance {part!r} in --only (known: {', '.join(n.removeprefix('arch-') for n in names)})")
            want.append(full)
        names = tuple(n for n in names if n in want)
        if not names:
            raise ExperimentError(f"--only {only!r} names no instance (known: {', '.join(n.removeprefix('arch-') for n in instances)})")
    if n_falsify < 1:
        raise ExperimentError(f"the falsification needs at least one run, got {n_falsify}")
    from .reach.strategy import VerifierChoice

    text = "{}" if verifier is None or VerifierChoice.from_json(verifier).is_default else json.dumps(verifier, sort_keys=True)
    return [SuiteSpec(n, seed, n_falsify, instances[n], text) for n in names]


def _starts(x0, n: int, seed: int) -> np.ndarray:
    """``n`` Sobol points of X_0 and its corners (all of them up to 256, else 256 chosen by the seed)."""
    corners = x0.vertices()
    if len(corners) > 256:
        corners = corners[np.random.default_rng(seed).choice(len(corners), 256, replace=False)]
    return np.vstack([corners, x0.center[None], x0.sample(n, seed=seed)])


def falsify(problem, controller, n: int = 256, seed: int = 0):
    """A confirmed counterexample ``(x0, what, t, x_t)`` from a cheap simulation, or None."""
    from .simulate import property_miss, property_violations, rollout

    x0s = _starts(problem.x0, n, seed)
    traj = rollout(problem.system, controller, x0s, problem.horizon, substeps=10, method="auto", rtol=1e-8, atol=1e-9)
    bad = [i for i, v in enumerate(property_violations(problem, traj)) if v is not None]
    if not bad:
        return None, traj
    return property_miss(problem, controller, x0s[bad[:16]]), traj


def _project(points: np.ndarray, dims) -> list[list[float]]:
    """The hull of ``points`` projected on ``dims``, counter-clockwise (:func:`engine.sets.sound_hull`: a
    flat projection is a thin polygon around its segment or point, never one that drops a point)."""
    from .sets import sound_hull

    return sound_hull(points[:, list(dims)]).vertices.tolist()


def load_libraries() -> float:
    """Import the library modules the falsification and the verifiers call into; the seconds it took.

    A process's first Sobol sample imports all of ``scipy.stats`` (0.4-1 s on the shared
    machine) and its first rollout ``scipy.integrate`` (about as long): start-up of the
    worker, not work on the instance that happens to run first there, so
    :func:`run_instance` does it before its clock starts and records it as ``setup_s``
    (0 once a worker has them), outside ``time_s``.
    """
    import importlib

    t0 = time.perf_counter()
    for name in ("scipy.stats.qmc", "scipy.integrate", "scipy.linalg", "scipy.sparse", "scipy.spatial"):
        importlib.import_module(name)
    return time.perf_counter() - t0


def run_instance(spec: SuiteSpec, load_scene: Callable[[str], object], cells: Executor | None = None) -> dict:
    """Falsify, then verify, one instance (the scene ``load_scene(spec.scene)``); the record
    (JSON-ready) with verdict, reason and times (the libraries' first import, :func:`load_libraries`,
    is ``setup_s``, not part of ``time_s``).  ``cells``: where an adaptive split's cells are
    verified (None: this process); the verdict does not depend on it."""
    from .reach import verify
    from .reach.strategy import on_executor

    setup_s = load_libraries()
    scene = load_scene(spec.scene)
    problem, ctrl, dims = scene.problem, scene.controller, scene.projection
    t0 = time.perf_counter()
    found, traj = falsify(problem, ctrl, spec.n_falsify, spec.seed)
    t_fals = time.perf_counter() - t0
    fp_sets = []
    if found is not None:
        x0, what, t, xt = found
        verdict, reason, t_ver = "violated", (
            f"falsified by simulation: the trajectory from x0 = {np.array2string(np.asarray(x0), precision=6)} "
            f"{what} at t = {t:.4g}"), 0.0
        counterexample = np.asarray(x0).tolist()
    else:
        t1 = time.perf_counter()
        res = verify(problem, ctrl, on_executor(spec.options(scene, ctrl), cells))
        t_ver = time.perf_counter() - t1
        verdict = "proved" if res.proved else ("violated" if res.violated else "unknown")
        reason = res.verdict.reason
        counterexample = None if res.verdict.counterexample is None else np.asarray(res.verdict.counterexample).tolist()
        fp_sets = [_project(s.points, dims) for s in res.flowpipe.time_interval_sets]
    runs = traj.states[:: max(1, len(traj.states) // 24)][:, :, list(dims)]
    regions = _regions(problem, dims, runs, fp_sets)

    return {
        "spec": spec.to_json(),
        "scene": scene.name,
        "title": scene.title,
        "kind": problem.kind,
        "verdict": verdict,
        "reason": reason,
        "counterexample": counterexample,
        "settings": None if found is not None else res.info.get("settings"),
        "time_s": t_fals + t_ver,
        "falsify_s": t_fals,
        "verify_s": t_ver,
        "setup_s": setup_s,
        "cell_workers": 1 if cells is None else cells.workers,
        "known": spec.known,
        "projection": list(dims),
        "labels": [problem.system.labels[i] for i in dims],
        "interval_sets": fp_sets,
        "regions": regions,
        "runs": np.round(runs, 9).tolist(),
    }


def _regions(problem, dims, runs, fp_sets) -> list[list]:
    """The property's sets projected on ``dims`` and clipped to a window around the runs and the
    flowpipe: ``[name, polygon]`` pairs (``unsafe``, ``safe``, ``goal``, ``condition k``)."""
    from .geometry import clip_polygons, polygon

    pts = [np.asarray(runs).reshape(-1, 2)] + [np.asarray(p) for p in fp_sets]
    pts = np.vstack([p for p in pts if p.size])
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 0.25 * np.maximum(hi - lo, 1e-6)
    window = (lo - pad, hi + pad)
    out = []
    for name, region, _ in (r for part in problem.parts for r in part.regions()):
        poly = clip_polygons([polygon(region, tuple(dims), window)], window)[0]
        if len(poly) >= 3:
            out.append([name, np.round(poly, 9).tolist()])
    return out


def run_suite(
    specs: list[SuiteSpec],
    out_dir: str | Path,
    load_scene: Callable[[str], object],
    executor: Executor | None = None,
    resume: bool = False,
    on_event: Callable[[str, SuiteSpec, dict], None] | None = None,
    published: dict | None = None,
    source: str = "",
) -> list[dict]:
    """Run ``specs`` (skipping finished ones when ``resume``), writing each record as it finishes,
    then ``suite.md`` and ``suite.csv`` (with the best published times, ``published``, from ``source``);
    the records in ``specs`` order."""
    if executor is not None and executor.workers > 1:
        executor = _SuiteExecutor(executor, load_scene)
    records = run_jobs(specs, out_dir, partial(run_instance, load_scene=load_scene), check_instance, executor, resume,
                       on_event, "suite")
    write_tables(out_dir, records, published, source)
    return records


def splits(spec: SuiteSpec, load_scene: Callable[[str], object]) -> bool:
    """Whether the verifier ``spec`` asks for starts as an adaptive split of X_0 (then its cells are
    most of its work: see the module docstring)."""
    from .reach import AdaptiveSplitOptions, AutoReachOptions

    scene = load_scene(spec.scene)
    options = spec.options(scene, scene.controller)
    if isinstance(options, AutoReachOptions):
        options = options.start
    return isinstance(options, AdaptiveSplitOptions)


class _SuiteExecutor(Executor):
    """A suite's instances on ``executor``'s workers (the module docstring): the instances that
    split (:func:`splits`) run here, one after another, with their cells on the workers; the others
    are the workers' jobs.  Both go on at once (two threads of this process feed one queue)."""

    def __init__(self, executor: Executor, load_scene):
        self._executor, self._load_scene = executor, load_scene
        self.workers = executor.workers

    def imap_unordered(self, fn, items):
        import queue
        import threading

        items = list(items)
        here = [s for s in items if splits(s, self._load_scene)]
        there = [s for s in items if s not in here]
        out: queue.Queue = queue.Queue()
        stop = threading.Event()

        def feed(pairs):
            try:
                for pair in pairs:
                    out.put(("pair", pair))
                    if stop.is_set():
                        break
            except BaseException as exc:  # noqa: BLE001 - raised again in the caller's thread
                out.put(("error", exc))
            out.put(("end", None))

        cells = ((s, run_instance(s, self._load_scene, cells=self._executor)) for s in here)
        threads = [threading.Thread(target=feed, args=(pairs,), daemon=True)
                   for pairs in (cells, self._executor.imap_unordered(fn, there) if there else iter(()))]
        for t in threads:
            t.start()
        try:
            ended = 0
            while ended < len(threads):
                kind, value = out.get()
                if kind == "pair":
                    yield value
                elif kind == "error":
                    raise value
                else:
                    ended += 1
        finally:
            stop.set()

    def close(self) -> None:
        self._executor.close()

    def describe(self) -> str:
        return self._executor.describe()


def check_instance(doc: dict) -> str | None:
    """Why an instance file cannot be reused by ``--resume`` (what the table and figure read), or None."""
    return record_problem(doc, {
        "scene": instance_of(str, "a scene name"),
        "verdict": one_of("proved", "violated", "unknown"),
        "reason": instance_of(str, "a sentence"),
        "known": instance_of(str, "a sentence"),
        "time_s": number(0.0),
        "falsify_s": number(0.0),
        "verify_s": number(0.0),
    })


COLUMNS = ("instance", "verdict", "time_s", "known", "falsify_s", "verify_s", "best_s", "best_tool", "ratio", "reason")


def suite_rows(records: list[dict], published: dict | None = None) -> list[dict]:
    """The competition's table: instance, verdict, time (plus the known outcome, the two phases, the
    best published time with its tool and our time's ratio to it, the reason).  ``published``: scene
    name -> ``(tool, seconds, outcome, note)`` (:data:`scenes.arch_published.PUBLISHED`)."""
    published = published or {}
    rows = []
    for r in records:
        tool, best, _, _ = published.get(r["scene"], ("", None, "", ""))
        rows.append({
            "instance": r["scene"].removeprefix("arch-"),
            "verdict": r["verdict"],
            "time_s": round(r["time_s"], 3),
            "known": r["known"],
            "falsify_s": round(r["falsify_s"], 3),
            "verify_s": round(r["verify_s"], 3),
            "best_s": best,
            "best_tool": tool,
            "ratio": None if not best else round(r["time_s"] / best, 3),
            "reason": r["reason"],
        })
    return rows


def markdown_table(records: list[dict], published: dict | None = None, source: str = "") -> str:
    rows = suite_rows(records, published)
    lines = ["| instance | verdict | time (s) | best published (s) | ratio | known outcome | reason |",
             "|---|---|---:|---:|---:|---|---|"]
    for r in rows:
        reason = r["reason"].replace("|", "/")
        best = "" if r["best_s"] is None else f"{r['best_s']:g} ({r['best_tool']})"
        ratio = "" if r["ratio"] is None else f"{r['ratio']:.2f}"
        lines.append(f"| {r['instance']} | {r['verdict']} | {r['time_s']:.2f} | {best} | {ratio} | {r['known']} | {reason[:160]} |")
    total = sum(r["time_s"] for r in rows)
    lines.append(f"\n{sum(r['verdict'] == 'proved' for r in rows)} proved, {sum(r['verdict'] == 'violated' for r in rows)} violated, "
                 f"{sum(r['verdict'] == 'unknown' for r in rows)} unknown; {total:.1f} s of compute in all")
    faster = [r["instance"] for r in rows if r["ratio"] is not None and r["ratio"] <= 1.0]
    if published:
        lines.append(f"faster than the best published time: {len(faster)} of {sum(r['ratio'] is not None for r in rows)}"
                     f"{' (' + ', '.join(faster) + ')' if faster else ''}; best published times: {source or 'as given'}")
    return "\n".join(lines) + "\n"


def write_tables(out_dir: str | Path, records: list[dict], published: dict | None = None, source: str = "") -> tuple[Path, Path]:
    """``suite.md`` and ``suite.csv`` in ``out_dir`` (with the best published times when given)."""
    return write_table(Path(out_dir) / "suite", markdown_table(records, published, source), COLUMNS,
                       suite_rows(records, published))
