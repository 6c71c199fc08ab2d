"""Sweeps: every method for every seed on one scene, and the paper's results table.

A sweep is a list of :class:`RunSpec` (scene, method, seed, budget).  :func:`run_one`
turns one spec into a JSON-ready record; it loads the scene by name inside the worker
and seeds everything from the spec, so a record is the same whichever executor
(:mod:`engine.executors`) computed it.  :func:`run_sweep` writes each record to
``DIR/runs/<method>-seed<k>.json`` as soon as it finishes (write to a temporary
file, then rename), so an interrupted sweep loses at most the runs in flight and
``resume=True`` skips the finished ones.  :func:`summarize` reads the records back
into the paper's Table 1 (convergence iterations as mean ± sample std, safe control
and goal-reaching rates from the simulations, the verified result) and
:func:`write_tables` writes it as Markdown and CSV.

Methods: ``ours-g`` / ``ours-w`` (Algorithm 1 with the geometric / Wasserstein
metric, then Algorithm 2), ``ddpg`` (:mod:`engine.baselines.ddpg`, then our verifier
on the trained actor) and ``lqr`` (:mod:`engine.baselines.lqr`; nothing is learned,
so it has no convergence iterations).  Baselines get an X_I search of depth
``Budget.baseline_depth`` (4 by default: at most 31 verifications) since their
controllers are rarely proved on all of ``X_0`` and a full-depth search of an
unproved network controller costs hundreds of verifications.
"""

from __future__ import annotations

import csv
import time
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Callable

import numpy as np

from .atomic import replacing, write_text
from .executors import Executor
from .jobs import JobError, instance_of, load_records, number, one_of, record_problem, run_jobs  # noqa: F401 (load_records: the API)

__all__ = [
    "METHODS",
    "Budget",
    "RunSpec",
    "ExperimentError",
    "plan",
    "run_one",
    "Evaluation",
    "evaluate_controller",
    "run_sweep",
    "load_records",
    "summarize",
    "write_table",
    "write_tables",
]

METHODS = {
    "ours-g": "ours, geometric",
    "ours-w": "ours, Wasserstein",
    "ddpg": "DDPG",
    "lqr": "LQR",
}
"""Method key -> the name the table prints."""

TABLE_COLUMNS = (
    "method",
    "runs",
    "iterations_mean",
    "iterations_std",
    "converged",
    "safe_rate",
    "goal_rate",
    "verified",
    "verified_runs",
    "x_i_fraction",
)


ExperimentError = JobError
"""A sweep cannot run as asked (bad methods, an output folder that holds other results)."""


@dataclass(frozen=True)
class Budget:
    """How much work one run may do; ``None`` keeps the scene's own default."""

    max_iter: int | None = None
    ddpg_episodes: int | None = None
    n_simulations: int = 500
    baseline_depth: int = 4

    def __post_init__(self):
        for name in ("max_iter", "ddpg_episodes"):
            v = getattr(self, name)
            if v is not None and v < 0:
                raise ExperimentError(f"{name} must be >= 0, got {v}")
        if self.n_simulations < 1:
            raise ExperimentError(f"n_simulations must be >= 1, got {self.n_simulations}")
        if not 0 <= self.baseline_depth <= 12:
            raise ExperimentError(f"baseline_depth must be in 0..12, got {self.baseline_depth}")


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep."""

    scene: str
    method: str
    seed: int
    budget: Budget = Budget()

    @property
    def key(self) -> str:
        return f"{self.method}-seed{self.seed}"

    def to_json(self) -> dict:
        return {"scene": self.scene, "method": self.method, "seed": self.seed, "budget": asdict(self.budget)}


def plan(scene: str, methods, seeds: int, budget: Budget = Budget()) -> list[RunSpec]:
    """The runs of a sweep, in table order (method, then seed)."""
    methods = list(methods)
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ExperimentError(f"unknown method(s) {', '.join(unknown)} (choose from {', '.join(METHODS)})")
    if not methods:
        raise ExperimentError("no methods given")
    if len(set(methods)) != len(methods):
        raise ExperimentError("a method is listed twice")
    if seeds < 1:
        raise ExperimentError(f"seeds must be >= 1, got {seeds}")
    return [RunSpec(scene, m, s, budget) for m in methods for s in range(seeds)]


# ------------------------------------------------------------------ one run


def _polygons(fp) -> list[list[list[float]]]:
    from .geometry import flowpipe_polygons

    return [p.tolist() for p in flowpipe_polygons(fp, "interval")]


@dataclass(frozen=True, eq=False)
class Evaluation:
    """What a controller that was not learned here gets (the baselines' columns, ``vitl lqr``):
    its verification on all of X_0 (``reach``), the X_I search (``partition``, Algorithm 2) and
    the simulations (``simulation``: safe and goal rates)."""

    reach: object
    partition: object
    simulation: object

    def to_record(self) -> dict:
        """The record's columns: verdict, reason, X_I fraction and cells, rates, final sets."""
        res, part, sim = self.reach, self.partition, self.simulation
        return {
            "verdict": res.verdict.kind,
            "reason": res.verdict.reason,
            "x_i_fraction": part.proved_fraction,
            "partition": [c.to_json() for c in part.cells],
            "safe_rate": sim.safe_rate,
            "goal_rate": sim.goal_rate,
            "simulations": int(sim.safe.size),
            "final_sets": _polygons(res.flowpipe),
        }


def evaluate_controller(scene, controller, seed: int, n_simulations: int = 500, depth: int | None = None) -> Evaluation:
    """Verify ``controller`` on all of X_0 with the scene's settings, search X_I to ``depth``
    rounds (default: the scene's ``partition_options.max_depth``) and run ``n_simulations``
    simulations seeded by ``seed``."""
    from dataclasses import replace

    from .learn import search_initial_set
    from .reach import verify
    from .simulate import simulate

    options = scene.partition_options if depth is None else replace(scene.partition_options, max_depth=depth)
    res = verify(scene.problem, controller, scene.learning_verifier)
    part = search_initial_set(scene.problem, controller, options, scene.learning_verifier)
    sim = simulate(scene.problem, controller, n=n_simulations, seed=seed)
    return Evaluation(res, part, sim)


def _evaluate(scene, controller, spec: RunSpec) -> dict:
    """A baseline's columns at the spec's budget (its X_I search to ``baseline_depth``)."""
    return evaluate_controller(scene, controller, spec.seed, spec.budget.n_simulations, spec.budget.baseline_depth).to_record()


def _run_ours(scene, spec: RunSpec) -> dict:
    from .pipeline import run_learning

    metric = "geometric" if spec.method == "ours-g" else "wasserstein"
    overrides = {"seed": spec.seed}
    if spec.budget.max_iter is not None:
        overrides["max_iter"] = spec.budget.max_iter
    options = scene.learn_options(metric, **overrides)
    r = run_learning(scene, options, n_simulations=spec.budget.n_simulations)
    keys = list(dict.fromkeys(k for it in r.history for k in it.values))  # a hybrid run's phases differ
    return {
        **r.to_json(),
        "converged": r.final.proved,
        "final_sets": _polygons(r.final.flowpipe),
        "curve": {"x": "iteration", "series": {k: [it.values.get(k, np.nan) for it in r.history] for k in keys}},
    }


def _run_ddpg(scene, spec: RunSpec) -> dict:
    from .baselines.ddpg import DDPGOptions, train_ddpg

    kwargs = {"seed": spec.seed}
    if spec.budget.ddpg_episodes is not None:
        kwargs["episodes"] = spec.budget.ddpg_episodes
    res = train_ddpg(scene, DDPGOptions(**kwargs))
    out = {
        "iterations": res.episodes,
        "updates": res.updates,
        "converged": res.converged,
        "controller": res.controller.to_json(),
        "curve": {"x": "episode", "series": {"reward": list(res.episode_rewards)}},
    }
    out.update(_evaluate(scene, res.controller, spec))
    return out


def _run_lqr(scene, spec: RunSpec) -> dict:
    from .baselines.lqr import lqr_controller

    ctrl = lqr_controller(scene.problem)
    out = {"iterations": None, "converged": None, "controller": ctrl.to_json(), "curve": None}
    out.update(_evaluate(scene, ctrl, spec))
    return out


_RUNNERS = {"ours-g": _run_ours, "ours-w": _run_ours, "ddpg": _run_ddpg, "lqr": _run_lqr}


def run_one(spec: RunSpec, load_scene: Callable[[str], object]) -> dict:
    """Run ``spec`` on the scene ``load_scene(spec.scene)`` and return its record (JSON-ready).

    Safe to call in any process: ``load_scene`` (e.g. :func:`scenes.get_scene`) is a
    module-level function, so it travels to a worker by name."""
    scene = load_scene(spec.scene)
    t0 = time.perf_counter()
    record = _RUNNERS[spec.method](scene, spec)
    return {"spec": spec.to_json(), "scene": scene.name, "method": spec.method, "seed": spec.seed, **record,
            "time_s": time.perf_counter() - t0}


# ------------------------------------------------------------------ sweeps


def check_run(doc: dict) -> str | None:
    """Why a sweep's run file cannot be reused by ``--resume`` (what the tables and figures read), or None."""
    from .reach.result import VERDICTS

    return record_problem(doc, {
        "method": one_of(*METHODS),
        "seed": instance_of(int, "an integer"),
        "verdict": one_of(*VERDICTS),
        "iterations": instance_of(int, "an integer or null", none=True),
        "converged": instance_of(bool, "true, false or null", none=True),
        "safe_rate": number(0.0, 1.0),
        "goal_rate": number(0.0, 1.0),
        "x_i_fraction": number(0.0, 1.0),
        "time_s": number(0.0),
    })


def run_sweep(
    specs: list[RunSpec],
    out_dir: str | Path,
    load_scene: Callable[[str], object],
    executor: Executor | None = None,
    resume: bool = False,
    on_event: Callable[[str, RunSpec, dict | None], None] | None = None,
) -> list[dict]:
    """Run ``specs`` (skipping finished ones when ``resume``), write each record as it
    finishes, then the tables; return the records in ``specs`` order.  ``load_scene``
    turns a spec's scene name into a scene (in whichever process runs it).

    ``on_event(kind, spec, record)`` reports ``"skipped"`` (already done), ``"done"`` and
    ``"invalid"`` (a run file that is not a record, to be run again: the record is
    ``{"path": ..., "why": ...}``).
    """
    out = Path(out_dir)
    records = run_jobs(specs, out, partial(run_one, load_scene=load_scene), check_run, executor, resume, on_event, "sweep")
    write_tables(out, summarize(records))
    return records


# ------------------------------------------------------------------ the table


def _mean_std(values: list[float]) -> tuple[float, float]:
    a = np.asarray(values, dtype=float)
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else 0.0


def summarize(records: list[dict]) -> list[dict]:
    """One row per method (in first-seen order): the paper's Table 1 columns."""
    rows = []
    for method in dict.fromkeys(r["method"] for r in records):
        rs = [r for r in records if r["method"] == method]
        iters = [r["iterations"] for r in rs if r["iterations"] is not None]
        it_mean, it_std = _mean_std(iters) if iters else (None, None)
        verdicts = [r["verdict"] for r in rs]
        top = max(dict.fromkeys(verdicts), key=verdicts.count)
        rows.append(
            {
                "method": METHODS[method],
                "runs": len(rs),
                "iterations_mean": it_mean,
                "iterations_std": it_std,
                "converged": None if rs[0]["converged"] is None else sum(bool(r["converged"]) for r in rs),
                "safe_rate": float(np.mean([r["safe_rate"] for r in rs])),
                "goal_rate": float(np.mean([r["goal_rate"] for r in rs])),
                "verified": top,
                "verified_runs": verdicts.count(top),
                "x_i_fraction": float(np.mean([r["x_i_fraction"] for r in rs])),
            }
        )
    return rows


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def markdown_table(rows: list[dict]) -> str:
    """The rows as the paper prints them."""
    head = "| Method | Convergence iterations | Safe control rate | Goal-reaching rate | Verified result | X_I fraction |"
    lines = [head, "|---|---|---|---|---|---|"]
    for r in rows:
        if r["iterations_mean"] is None:
            its = "—"
        else:
            its = f"{r['iterations_mean']:.1f} (± {r['iterations_std']:.1f})"
            if r["converged"] is not None and r["converged"] < r["runs"]:
                its += f", {r['converged']}/{r['runs']} converged"
        verified = r["verified"] if r["verified_runs"] == r["runs"] else f"{r['verified']} ({r['verified_runs']}/{r['runs']})"
        lines.append(
            f"| {r['method']} | {its} | {_pct(r['safe_rate'])} | {_pct(r['goal_rate'])} | {verified} | {r['x_i_fraction']:.3f} |"
        )
    return "\n".join(lines) + "\n"


def write_table(stem: str | Path, markdown: str, columns, rows: list[dict]) -> tuple[Path, Path]:
    """A table as ``stem.md`` (the given Markdown) and ``stem.csv`` (``rows`` over ``columns``;
    None and missing entries empty, other keys left out).  Sweeps, the suite and the benches use it."""
    stem = Path(stem)
    md, csv_path = stem.with_name(stem.name + ".md"), stem.with_name(stem.name + ".csv")
    write_text(md, markdown)
    with replacing(csv_path) as tmp, tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(columns), extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    return md, csv_path


def write_tables(out_dir: str | Path, rows: list[dict]) -> tuple[Path, Path]:
    """``results.md`` and ``results.csv`` in ``out_dir``."""
    return write_table(Path(out_dir) / "results", markdown_table(rows), TABLE_COLUMNS, rows)
