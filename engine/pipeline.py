"""The whole job: learn (Algorithm 1), search X_I (Algorithm 2), simulate; one result record.

The CLI, the experiment sweeps and the viewer all run :func:`run_learning` and write
the same document, :meth:`LearnResult.to_json` (``vitl learn --out``), and read it
back with :meth:`LearnResult.from_json`.  The scene decides how it is learned
(:meth:`engine.scene.Scene.make_learner`: Algorithm 1, or both phases of a hybrid
scene); the X_I search and the simulations then use the learned controller over the
whole horizon.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, fields
from typing import Callable

import numpy as np

from .learn import Cell, Iteration, LearnOptions, Partition, iter_initial_set
from .reach import VERDICTS, verify
from .scene import Scene
from .sets import Box
from .simulate import SimulationResult, SimulationSummary, simulate

__all__ = ["LearnResult", "ResultError", "run_learning", "partial_result", "repair_entry", "write_document"]


class ResultError(ValueError):
    """A result document is malformed or belongs to another scene."""


@dataclass(frozen=True, eq=False)
class LearnResult:
    """Outcome of :func:`run_learning`, or a result document read back (:meth:`from_json`).

    ``history`` holds one :class:`Iteration` per step; records read from a document
    carry no flowpipe (``reach`` is None) except the last one when it was re-verified.
    ``extra`` holds what the learner adds to the document (a hybrid run's phases);
    ``learner`` is the stepper that ran (None for a document read back).
    """

    scene: Scene
    options: LearnOptions
    history: list[Iteration]
    partition: Partition | None
    simulation: SimulationResult | SimulationSummary | None
    time_s: float
    horizon: int | None = None
    extra: dict = field(default_factory=dict)
    learner: object | None = None

    @property
    def final(self) -> Iteration:
        return self.history[-1]

    @property
    def controller(self):
        """The controller of the final record's ``theta``."""
        return self.scene.template.build(self.final.theta)

    def to_json(self) -> dict:
        """The ``vitl learn --out`` document.

        Keys: ``scene, metric, seed, horizon, iterations, verdict, reason, theta,
        controller, x_i, x_i_fraction, partition, x_i_verifications, safe_rate,
        goal_rate, simulations, history, flowpipe, options, time_s, gradient, template`` (``gradient``:
        the gradient followed, ``autodiff``, ``fd`` or ``spsa``; ``template``: the layer sizes of a
        network learned from scratch, ``"4-32-32-1"``, else None) (and the learner's
        ``extra``: ``hybrid`` for a hybrid scene; ``repair`` when learning started from the
        scene's network, :func:`engine.repair.repair_report`: how far it moved from it).  ``flowpipe`` is the final record's verification
        (:meth:`engine.reach.ReachResult.to_json`).
        """
        final = self.final
        part, sim = self.partition, self.simulation
        out = {
            "scene": self.scene.name,
            "metric": self.options.metric,
            "seed": self.options.seed,
            "horizon": self.horizon if self.horizon is not None else self.scene.problem.horizon,
            "iterations": final.index,
            "verdict": final.verdict_kind,
            "reason": final.verdict.reason if final.reach is not None else "",
            "theta": final.theta.tolist(),
            "controller": self.controller.to_json(),
            "x_i": None if part is None else [[b.lo.tolist(), b.hi.tolist()] for b in part.proved],
            "x_i_fraction": None if part is None else part.proved_fraction,
            "partition": None if part is None else [c.to_json() for c in part.cells],
            "x_i_verifications": None if part is None else part.verifications,
            "safe_rate": None if sim is None else sim.safe_rate,
            "goal_rate": None if sim is None else sim.goal_rate,
            "simulations": None if sim is None else sim.n,
            "history": [it.to_json() for it in self.history],
            "flowpipe": None if final.reach is None else final.reach.to_json(),
            "options": _plain(vars(self.options)),
            "time_s": self.time_s,
            "gradient": self.options.gradient_kind,
            "template": self.scene.template_spec,
        }
        out.update(self.extra)
        return out

    @classmethod
    def from_json(cls, doc: object, scene: Scene, reverify: bool = True) -> "LearnResult":
        """Read a :meth:`to_json` document of ``scene`` back.

        The controller must be the one the final ``theta`` builds on the scene's template;
        with ``reverify`` the final record gets a fresh verification (on the document's
        horizon) instead of the recorded verdict.  Raises :class:`ResultError` on a
        malformed document or one written for another scene.
        """
        from .controllers import ControllerError, controller_from_json

        if not isinstance(doc, dict):
            raise ResultError("a result document is a JSON object")
        missing = [k for k in ("scene", "controller", "history") if k not in doc]
        if missing:
            raise ResultError(f"missing keys {missing}: not a vitl result document")
        if doc["scene"] != scene.name:
            raise ResultError(f"the result was learned on scene {doc['scene']!r}, not {scene.name!r}")
        try:
            ctrl = controller_from_json(doc["controller"])
        except ControllerError as exc:
            raise ResultError(f"its controller: {exc}") from exc
        n, m = scene.problem.system.n, scene.problem.system.m
        if (ctrl.n, ctrl.m) != (n, m):
            raise ResultError(f"its controller maps {ctrl.n} states to {ctrl.m} inputs; scene {scene.name!r} has {n} states and {m} inputs")
        horizon = _int(doc.get("horizon", scene.problem.horizon), "horizon", 1)
        known = {f.name for f in fields(LearnOptions)}
        opts = {k: tuple(v) if isinstance(v, list) else v for k, v in (doc.get("options") or {}).items() if k in known}
        try:
            options = LearnOptions(**opts) if opts else scene.learn_options(doc.get("metric"))
        except (TypeError, ValueError) as exc:
            raise ResultError(f"its options: {exc}") from exc
        if not isinstance(doc["history"], list):
            raise ResultError("'history' must be a list of iteration records")
        history = [_iteration(h, k) for k, h in enumerate(doc["history"])]
        theta = np.asarray(doc.get("theta") if doc.get("theta") is not None else scene.template.theta_of(ctrl), dtype=float)
        if not history:
            history = [Iteration(0, theta, {}, None, 0.0, verdict_name=doc.get("verdict"))]
        if theta.shape != history[-1].theta.shape or not np.allclose(theta, history[-1].theta, rtol=0, atol=0):
            raise ResultError("'theta' differs from the last history record's")
        try:
            built = scene.template.build(theta)
        except ValueError as exc:
            raise ResultError(f"'theta' does not fit the scene's controller template: {exc}") from exc
        if built.to_json() != ctrl.to_json():
            raise ResultError("'controller' is not the controller that 'theta' builds on the scene's template")
        if reverify:
            res = verify(scene.problem.with_horizon(horizon), built, scene.learning_verifier)
            last = history[-1]
            values = last.values or options.make_metric(scene.problem.with_horizon(horizon)).evaluate(res)
            history[-1] = Iteration(last.index, last.theta, values, res, last.time_s, restarted=last.restarted)
        partition = None
        if isinstance(doc.get("partition"), list):
            cells = [_cell(c) for c in doc["partition"]]
            depth = max((c.depth for c in cells), default=0)
            partition = Partition(cells, scene.problem.x0.volume, depth, doc.get("x_i_verifications"))
        simulation = None
        if doc.get("safe_rate") is not None and doc.get("goal_rate") is not None:
            simulation = SimulationSummary(float(doc["safe_rate"]), float(doc["goal_rate"]), _int(doc.get("simulations", 0), "simulations", 0))
        extra = {k: doc[k] for k in ("hybrid", "repair") if k in doc}
        if "repair" in extra and not isinstance(extra["repair"], dict):
            raise ResultError("'repair' must be an object")
        return cls(scene, options, history, partition, simulation, float(doc.get("time_s", 0.0)), horizon, extra)


def run_learning(
    scene: Scene,
    options: LearnOptions,
    on_iteration: Callable[[Iteration], None] | None = None,
    on_partition: Callable[[Partition], None] | None = None,
    n_simulations: int = 500,
) -> LearnResult:
    """The scene's learner to a proof or ``max_iter``, then Algorithm 2 and ``n_simulations`` runs.

    For a hybrid scene ``options`` are phase 2's settings (and ``options.seed`` seeds both
    phases); the history is every step of both phases plus the end-to-end record.
    A network scene that starts from its own weights (``initial_theta``, e.g. a shipped
    network) gets the ``repair`` report of how far learning moved it.
    """
    t0 = time.perf_counter()
    learner = scene.make_learner(options)
    history: list[Iteration] = []
    while not learner.done:
        it = learner.step()
        history.append(it)
        if on_iteration is not None:
            on_iteration(it)
    learn_s = time.perf_counter() - t0
    extra = dict(learner.report())
    if scene.repairs_shipped:
        extra["repair"] = repair_entry(scene, options, history[-1], learn_s)
    controller = scene.template.build(history[-1].theta)
    partition = None
    last = history[-1]
    # the last iteration verified this controller on X_0 with these settings: Algorithm 2's first round is that verdict
    root = (last.verdict.kind, last.verdict.reason) if last.verdict is not None else None
    for partition in iter_initial_set(scene.problem, controller, scene.partition_options, learner.verify_options, root=root):
        if on_partition is not None:
            on_partition(partition)
    assert partition is not None
    sim = simulate(scene.problem, controller, n=n_simulations, seed=options.seed)
    return LearnResult(
        scene, options, history, partition, sim, time.perf_counter() - t0, scene.problem.horizon, extra, learner
    )


def repair_entry(scene: Scene, options: LearnOptions, record: Iteration, time_s: float | None = None) -> dict:
    """The ``repair`` entry of a repair scene's document (:attr:`engine.scene.Scene.repairs_shipped`) for
    ``record``'s θ: :func:`engine.repair.repair_report` from the scene's θ_0 (its shipped weights) with
    the parameters ``options`` train; ``proved`` from the record's verdict (None when it has none)."""
    from .repair import repair_report

    proved = record.proved if record.verdict_kind is not None else None
    return repair_report(scene.template, np.asarray(scene.initial_theta), record.theta, scene.problem.x0,
                         iterations=record.index, time_s=time_s, layers=options.train_layers, proved=proved,
                         biases_only=options.train_biases)


def partial_result(scene: Scene, options: LearnOptions, history: list[Iteration], stopped_by: BaseException) -> dict:
    """The result document of a run that stopped early (an error, Ctrl-C, SIGTERM) after the
    iterations ``history``: :meth:`LearnResult.to_json` with no X_I search and no simulations,
    the last theta's controller (so that ``vitl verify --controller`` takes the file), time
    the sum of the iterations', and ``complete: false`` with ``error``: why it stopped
    (``"interrupted"`` for a keyboard interrupt, else the exception's type and message)."""
    if not history:
        raise ValueError("a partial result needs at least one iteration")
    doc = LearnResult(scene, options, list(history), None, None, sum(it.time_s for it in history), scene.problem.horizon).to_json()
    doc["complete"] = False
    doc["error"] = "interrupted" if isinstance(stopped_by, KeyboardInterrupt) else f"{type(stopped_by).__name__}: {stopped_by}"
    return doc


def write_document(path: str, obj: dict) -> tuple[str, str | None]:
    """Write ``obj`` as JSON to ``path`` (whole or not at all, :mod:`engine.atomic`); when that
    fails, to a fresh file next to it or in the temporary folder, so that a finished run is
    never lost.  Returns where it went and, when that is not ``path``, why ``path`` failed;
    raises :class:`OSError` (saying both) when it could be written nowhere."""
    import json
    import os
    import tempfile
    from pathlib import Path

    from .atomic import write_text

    text = json.dumps(obj, indent=1)
    try:
        write_text(path, text)
        return path, None
    except OSError as exc:
        why = exc.strerror or str(exc)
    stem = Path(path).name or "result"
    for folder in (Path(path).resolve().parent, Path(tempfile.gettempdir())):
        try:
            fd, name = tempfile.mkstemp(prefix=f"{stem}.", suffix=".json", dir=folder)
            with os.fdopen(fd, "w") as fh:
                fh.write(text)
            return name, why
        except OSError:
            continue
    raise OSError(f"cannot write {path} ({why}), nor a file next to it or in {tempfile.gettempdir()}")


def _plain(d: dict) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}


def _int(v, what: str, least: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < least:
        raise ResultError(f"'{what}' must be an integer >= {least}, got {v!r}")
    return v


def _iteration(h: object, k: int) -> Iteration:
    if not isinstance(h, dict) or "theta" not in h:
        raise ResultError(f"history record {k} must be an object with 'theta'")
    verdict = h.get("verdict")
    if verdict is not None and verdict not in VERDICTS:
        raise ResultError(f"history record {k}: unknown verdict {verdict!r}")
    metrics = h.get("metrics") or {}
    if not isinstance(metrics, dict):
        raise ResultError(f"history record {k}: 'metrics' must be an object")
    try:
        theta = np.asarray(h["theta"], dtype=float).reshape(-1)
        values = {str(a): float(b) for a, b in metrics.items()}
    except (TypeError, ValueError) as exc:
        raise ResultError(f"history record {k}: {exc}") from exc
    return Iteration(
        _int(h.get("iteration", k), "iteration", 0), theta, values, None, float(h.get("time_s", 0.0)),
        restarted=bool(h.get("restarted", False)), verdict_name=verdict,
        horizon=None if h.get("horizon") is None else _int(h["horizon"], "horizon", 1),
        backtracked=bool(h.get("backtracked", False)),
    )


def _cell(c: object) -> Cell:
    if not isinstance(c, dict) or not {"lo", "hi", "verdict"} <= set(c) or c["verdict"] not in VERDICTS:
        raise ResultError("each partition cell needs 'lo', 'hi' and a verdict")
    try:
        return Cell(Box(c["lo"], c["hi"]), c["verdict"], _int(c.get("depth", 0), "depth", 0))
    except ValueError as exc:
        raise ResultError(f"partition cell: {exc}") from exc
