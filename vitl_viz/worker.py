"""The viewer's solver thread: commands in, records out.

GUI callbacks only :meth:`Worker.post` commands; the worker runs learning
iterations, X_I searches and simulations, and hands each result to the
:class:`Listener` (the app, which draws it).  All state changes happen under
``self.lock``, so several browser tabs see one consistent state.

Everything the viewer shows belongs to one θ, the *shown* one (``State.index``,
a position in the history).  X_I partitions and simulations are stored per
history position, so they are drawn only with the θ they were computed for; a
loaded result's iterations are re-verified when first shown (``reach`` is None
until then), never drawn with another iteration's flowpipe, and its X_I and rates
(claims about the file's run) are recomputed on request rather than shown.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import queue
import tempfile
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from engine.cancel import checks, observing, reporting
from engine.controllers import ControllerError
from engine.formats import read_controller
from engine.learn import Cell, Iteration, Learner, LearnOptions, Partition, PartitionOptions, iter_initial_set
from engine.pipeline import LearnResult, repair_entry
from engine.reach import PROVED_VERDICTS, verify
from engine.scene import Scene, SceneError
from engine.simulate import SimulationResult, simulate
from scenes import REGISTRY, get_scene

IDLE, RUNNING, PAUSED, PROVED, STOPPED, ERROR = "idle", "running", "paused", "proved", "stopped", "error"
PENDING = "pending"  # an X_I cell of the round being searched, not verified yet

# Commands that stop an X_I search or a lazy verification in progress (they change what
# is shown or ask the worker to stop); option changes and redraws do not.
INTERRUPTING = {"pause", "reset", "defaults", "step", "start", "show", "load", "search_xi", "verify", "cancel", "export_xi",
                "verify_shipped"}

SHIPPED_BUSY = "verifying the shipped network"  # State.busy while a repair scene's shipped network is verified

PROGRESS_EVERY_S = 0.25  # where a long verification is (``period 3 of 20``) is told the page at most this often

# Settings a user edits in a number box, with the sentence shown when one is refused.
OPTION_LABELS = {
    "alpha": "Step α",
    "beta": "Step β",
    "lam": "Weight λ",
    "perturbation": "Perturbation range",
    "max_step": "Max step |Δθ|",
    "max_iter": "Max iterations",
    "seed": "Seed",
    "gradient": "Gradient",
}


class Cancelled(Exception):
    """A long computation stopped because the user asked for something else."""


class Listener(Protocol):
    def on_reset(self, state: "State") -> None: ...
    def on_iteration(self, state: "State", record: Iteration) -> None: ...
    def on_show(self, state: "State", record: Iteration) -> None: ...
    def on_redraw(self, state: "State", dims: tuple[int, int] | None) -> None: ...
    def on_partition(self, state: "State", partition: Partition, final: bool) -> None: ...
    def on_simulation(self, state: "State", sim: SimulationResult) -> None: ...
    def on_message(self, state: "State", title: str, body: str, kind: str) -> None: ...
    def on_status(self, state: "State") -> None: ...
    def on_export(self, state: "State", client: Any, payload: bytes) -> None: ...


@dataclass
class XiSearch:
    """An X_I search of one θ: the latest partition (partial while it runs) and how far it got."""

    partition: Partition
    state: str = "searching"  # "searching", "done" or "cancelled"
    cells_done: int = 0
    cells_round: int = 1


@dataclass
class State:
    """What the viewer shows; mutated by the worker under its lock."""

    scene: Scene
    options: LearnOptions
    horizon: int
    status: str = IDLE
    history: list[Iteration] = field(default_factory=list)
    searches: dict[int, XiSearch] = field(default_factory=dict)
    simulations: dict[int, SimulationResult] = field(default_factory=dict)
    error: str = ""
    pending: dict[str, Any] = field(default_factory=dict)
    shown: int = -1
    loaded_from: str = ""
    started_at: float = 0.0
    verify_options: Any = None
    busy: str = ""  # what the worker is computing now ("" when nothing), shown in the status
    phase: str = ""  # the learner's phase, for learners that have phases (hybrid scenes)
    where: str = ""  # where the verification under way is (``cell 2 of 4 · period 3 of 20``), "" when none
    cannot_learn: str = ""  # why this scene cannot be learned ("" when it can): Start and Step are off, Verify works
    checked: Iteration | None = None  # θ_0 verified by Verify before any iteration (shown while the history is empty)
    partial: list = field(default_factory=list)  # a verification of the θ shown under way: its periods' time-interval sets so far
    partial_at: str = ""  # ... and the stage they belong to ("cell 2 of 4 · ", "" for the whole X_0)
    shipped: tuple | None = None  # a repair scene's shipped network verified: (scene, horizon, verifier settings, ReachResult)
    shipped_declined: bool = False  # Pause or Cancel stopped that verification: it waits to be asked again

    def __post_init__(self):
        if self.verify_options is None:
            self.verify_options = self.scene.learning_verifier

    @property
    def problem(self):
        return self.scene.problem.with_horizon(self.horizon)

    @property
    def index(self) -> int:
        """History position of the θ shown (0 before the first iteration: θ_0's record-to-be)."""
        if not self.history:
            return 0
        return self.shown if 0 <= self.shown < len(self.history) else len(self.history) - 1

    @property
    def current(self) -> Iteration | None:
        """The record of the θ shown: a history entry, or θ_0's verification by Verify before any iteration."""
        return self.history[self.index] if self.history else self.checked

    @property
    def shipped_result(self):
        """The shipped network's verification with the horizon and verifier settings in use (a repair
        scene's, :attr:`engine.scene.Scene.repairs_shipped`), or None while it is not known."""
        if self.shipped is None:
            return None
        scene, horizon, options, res = self.shipped
        return res if scene is self.scene and horizon == self.horizon and options is self.verify_options else None

    @property
    def search(self) -> XiSearch | None:
        """The X_I search of the θ shown, if one was run."""
        return self.searches.get(self.index)

    @property
    def partition(self) -> Partition | None:
        s = self.search
        return None if s is None else s.partition

    @property
    def simulation(self) -> SimulationResult | None:
        return self.simulations.get(self.index)


class _CellRunner:
    """An executor for :func:`engine.learn.iter_initial_set` that runs cells one by one in
    this thread, reports each finished cell, and stops (:class:`Cancelled`) between cells
    when the worker is interrupted (and inside a cell: see :meth:`Worker._search`)."""

    def __init__(self, worker: "Worker", on_cell):
        self.worker = worker
        self.on_cell = on_cell

    def imap_unordered(self, fn, items):
        items = list(items)
        for done, item in enumerate(items):
            self.worker._check_interrupt()
            result = fn(item)
            self.on_cell(items, done + 1, item, result)
            yield item, result


def scene_options(scene: Scene, metric: str | None = None, **overrides) -> tuple[LearnOptions, str]:
    """The scene's learning options and "", or, for a scene that cannot be learned (a shipped
    network without an unsafe set; a flat X_0, :meth:`engine.scene.Scene.why_not_learnable`, the
    check ``vitl learn`` makes), plain options and the sentence saying why."""
    try:
        options = scene.learn_options(metric, **overrides)
    except SceneError as exc:
        return LearnOptions(metric=metric or scene.default_metric, **overrides), str(exc)
    return options, scene.why_not_learnable() or ""


class Worker(threading.Thread):
    """Runs the engine in the background; see the module docstring."""

    def __init__(self, scene: Scene, listener: Listener, metric: str | None = None, source: str | None = None):
        super().__init__(name="vitl-worker", daemon=True)
        # Scene name -> what get_scene() loads it from (a registry name or a user's file).
        self.sources: dict[str, str] = {name: name for name in REGISTRY}
        self.sources[scene.name] = source or scene.name
        self.lock = threading.RLock()
        self.listener = listener
        opts, why = scene_options(scene, metric)
        self.state = State(scene=scene, options=opts, horizon=scene.problem.horizon, cannot_learn=why)
        self._queue: queue.Queue[tuple[str, dict, int]] = queue.Queue()
        self._interrupt = threading.Event()
        self._interrupts = 0  # interrupting commands posted so far
        self._post_lock = threading.Lock()
        self.posted_at: dict[str, float] = {}  # command -> when it was last posted (benchmarks)
        self._learner: Learner | None = None
        self._shipped_cut = False  # the shipped network's verification was stopped by the command that comes next
        self._exports: queue.Queue[dict] = queue.Queue()  # Export JSON requests not served yet
        self._quit = threading.Event()
        self.busy_since: float | None = None
        self._new_learner()

    # ------------------------------------------------------------- commands
    def post(self, command: str, **kwargs) -> None:
        """Queue a command; returns at once (GUI callbacks call only this).

        Commands in :data:`INTERRUPTING` also stop an X_I search in progress (within one
        cell's verification).  An ``export`` is also served at the next checkpoint of a
        verification under way (it computes nothing: it does not wait for that work)."""
        self.posted_at[command] = time.perf_counter()
        if command == "export":
            self._exports.put(kwargs)
            command, kwargs = "exports", {}  # (the queue's entry only wakes the worker)
        with self._post_lock:
            if command in INTERRUPTING:
                self._interrupts += 1
                self._interrupt.set()
            self._queue.put((command, kwargs, self._interrupts))

    def has_pending(self) -> bool:
        """Whether commands wait in the queue (an animation stops early for them)."""
        return not self._queue.empty()

    @property
    def learner(self):
        """The stepper driving the current run (read-only use: tests, benchmarks)."""
        return self._learner

    def stop(self, timeout: float = 5.0) -> None:
        self._quit.set()
        self._interrupt.set()
        self._queue.put(("quit", {}, -1))
        if self.is_alive():
            self.join(timeout)

    def idle(self) -> bool:
        """No queued commands and not running (for tests and benchmarks)."""
        return self._queue.empty() and self.busy_since is None and self.state.status != RUNNING

    def wait_idle(self, timeout: float = 60.0) -> bool:
        t0 = time.time()
        while time.time() - t0 < timeout:
            if self.idle():
                return True
            time.sleep(0.01)
        return False

    def run(self) -> None:
        while not self._quit.is_set():
            running = self.state.status == RUNNING
            try:
                cmd, kw, seq = self._queue.get(block=not running and not self._unverified() and not self._shipped_missing(), timeout=None)
            except queue.Empty:
                cmd, kw, seq = None, {}, -1
            self.busy_since = time.perf_counter()
            with self._post_lock:
                if cmd in INTERRUPTING and seq == self._interrupts:
                    self._interrupt.clear()  # no interrupting command came after this one: it runs to the end
            if cmd is not None:
                if cmd in ("pause", "cancel") and self._shipped_cut:  # the person stopped it: not started again unasked
                    with self.lock:
                        self.state.shipped_declined = True
                self._shipped_cut = False
            try:
                if cmd == "quit":
                    return
                if cmd is not None:
                    getattr(self, f"_cmd_{cmd}")(**kw)
                elif self._unverified():
                    self._fill_current()
                elif self._shipped_missing():
                    self._verify_shipped()
                elif self.state.status == RUNNING:
                    self._advance()
            except Cancelled:
                pass
            except Exception:  # shown to the user as a sentence; the details go to the log
                traceback.print_exc()
                with self.lock:
                    self.state.status = ERROR
                    self.state.busy = ""
                    self.state.error = f"something went wrong in '{cmd or 'learning'}' (details in the server's log)"
                self.listener.on_message(self.state, "Error", f"Internal error: {self.state.error}. Press Reset to recover.", "error")
                self.listener.on_status(self.state)
            finally:
                self.busy_since = None

    # ------------------------------------------------------------- helpers
    def _check_interrupt(self) -> None:
        if self._interrupt.is_set() or self._quit.is_set():
            raise Cancelled()

    def _set_busy(self, text: str) -> None:
        with self.lock:
            self.state.busy = text
        self.listener.on_status(self.state)

    def _new_learner(self) -> None:
        s = self.state
        s.checked = None
        self._learner = None if s.cannot_learn else s.scene.make_learner(s.options, s.verify_options, s.problem)
        s.phase = getattr(self._learner, "phase", "")

    @property
    def theta0(self) -> np.ndarray:
        """θ before the first iteration: the learner's, or the shipped network's for a scene that cannot be learned."""
        if self._learner is not None:
            return np.asarray(self._learner.theta, dtype=float)
        sc = self.state.scene
        if sc.controller is not None:
            return np.asarray(sc.template.theta_of(sc.controller), dtype=float)
        if sc.initial_theta is not None:
            return np.asarray(sc.initial_theta, dtype=float)
        return np.random.default_rng(self.state.options.seed).uniform(0.0, 1.0, sc.template.size)  # the learner's draw

    def _controller(self):
        """The controller of the θ shown (θ_0 before the first iteration: the scene's shipped
        network itself where θ_0 is its θ, so that the verdict is the one `vitl verify SCENE` prints)."""
        s = self.state
        cur = s.current
        theta = cur.theta if cur is not None else self.theta0
        shipped = s.scene.controller
        if not s.history and shipped is not None and np.array_equal(theta, np.asarray(s.scene.template.theta_of(shipped), dtype=float)):
            return shipped
        return s.scene.template.build(theta)

    def _report(self, where: str) -> None:
        """A checkpoint of the verification under way (engine.cancel): the status says where it is, and
        an Export JSON posted meanwhile is written now."""
        if not self._exports.empty():
            self._cmd_exports()
        s = self.state
        now = time.perf_counter()
        if now - getattr(self, "_reported_at", 0.0) < PROGRESS_EVERY_S and s.where:
            s.where = where  # shown with the next status drawn
            return
        self._reported_at = now
        s.where = where
        self.listener.on_status(s)

    def _long(self, cancel: bool = True, shown: bool = False):
        """Run a verification with the status saying where it is; ``cancel``: stopped (:class:`Cancelled`)
        by the next interrupting command within one control period; ``shown``: a verification of the θ
        shown, whose periods are kept in ``State.partial`` as they come (the time plot grows)."""
        stack = contextlib.ExitStack()
        if cancel:
            stack.enter_context(checks(self._check_interrupt))
        stack.enter_context(reporting(self._report))
        stack.callback(lambda: setattr(self.state, "where", ""))
        if shown:
            stack.enter_context(observing(self._period_done))
            stack.callback(self._period_done, "", None)
        return stack

    def _period_done(self, where: str, piece) -> None:
        """A period of the verification of the θ shown is done (``where``: ``… period k of H``); None: it ended."""
        s = self.state
        at, _, k = where.rpartition("period ")
        with self.lock:
            if piece is None or k.startswith("1 of") or at != s.partial_at:
                s.partial, s.partial_at = [], at  # a new flowpipe (of the next cell, or none)
            if piece is not None:
                s.partial = s.partial + [piece.interval]

    def _unverified(self) -> bool:
        cur = self.state.current
        return cur is not None and cur.reach is None

    def _verified(self, k: int) -> Iteration:
        """History record ``k`` with its flowpipe: a loaded record is verified on first use."""
        s = self.state
        rec = s.history[k]
        if rec.reach is None:
            t0 = time.perf_counter()
            with self._long(shown=k == s.index):  # scrubbing on: this θ's verification can wait
                res = verify(s.problem, s.scene.template.build(rec.theta), s.verify_options)
            values = rec.values or self._metric_values(res)
            rec = dataclasses.replace(rec, reach=res, values=values, time_s=rec.time_s or time.perf_counter() - t0)
            with self.lock:
                s.history[k] = rec
            self._note_shipped(rec.theta, res)
        return rec

    def _fill_current(self) -> None:
        """Verify the θ shown when it has no flowpipe yet (a loaded result's iteration)."""
        s = self.state
        k = s.index
        self._set_busy(f"verifying θ of iteration {s.history[k].index}…")
        try:
            rec = self._verified(k)
        finally:
            with self.lock:
                s.busy = ""
        self.listener.on_show(s, rec)
        self.listener.on_status(s)

    # --------------------------------------------- a repair: the shipped network's verdict
    def _is_shipped(self, theta) -> bool:
        """``theta`` is a repair scene's θ_0, its shipped network's weights."""
        sc = self.state.scene
        return (sc.repairs_shipped and sc.controller is not None
                and np.array_equal(np.asarray(theta, dtype=float), np.asarray(sc.initial_theta, dtype=float)))

    def _note_shipped(self, theta, res) -> None:
        """A verification of θ_0 (Verify before Start, iteration 0, a loaded record) is the shipped
        network's: kept for the repair panel, so that it is not verified twice."""
        s = self.state
        if res is not None and self._is_shipped(theta):
            with self.lock:
                s.shipped = (s.scene, s.horizon, s.verify_options, res)

    def _shipped_missing(self) -> bool:
        """A repair scene has moved from its shipped network (a history) whose verdict with the settings
        in use is not known: the worker verifies it when it has nothing else to do."""
        s = self.state
        return (bool(s.history) and s.status != RUNNING and not s.shipped_declined and s.scene.repairs_shipped
                and s.scene.controller is not None and s.shipped_result is None)

    def _verify_shipped(self) -> None:
        """The shipped network verified as `vitl verify SCENE` does (the horizon and settings in use), for
        the repair panel beside the θ shown; stopped (:class:`Cancelled`) by the next interrupting command."""
        s = self.state
        self._set_busy(f"{SHIPPED_BUSY} (repair panel)…")
        try:
            with self._long():
                res = verify(s.problem, s.scene.controller, s.verify_options)
        except Cancelled:
            self._shipped_cut = True
            raise
        except Exception:
            with self.lock:
                s.shipped_declined = True  # not retried in a loop; the error is shown by the run loop
            raise
        finally:
            with self.lock:
                s.busy = ""
        with self.lock:
            s.shipped = (s.scene, s.horizon, s.verify_options, res)
        self.listener.on_status(s)

    def _cmd_verify_shipped(self) -> None:
        """The repair panel's button: verify the shipped network now (after Pause or Cancel stopped it)."""
        s = self.state
        with self.lock:
            s.shipped_declined = False
        if s.scene.repairs_shipped and s.scene.controller is not None and s.shipped_result is None:
            self._verify_shipped()
        self.listener.on_status(s)

    def _advance(self) -> None:
        s = self.state
        if self._learner is None or self._learner.done:
            with self.lock:
                s.status = PROVED if s.history and s.history[-1].proved else STOPPED
            self.listener.on_status(s)
            return
        with self._long(cancel=False):  # an iteration runs to its end (Pause stops after it)
            record = self._learner.step()
        with self.lock:
            if not s.history and s.checked is not None:  # Verify's θ_0: its X_I and runs stay if it is this θ
                if not np.array_equal(s.checked.theta, record.theta):
                    s.searches.pop(0, None)
                    s.simulations.pop(0, None)
                s.checked = None
            s.history.append(record)
            self._note_shipped(record.theta, record.reach)
            s.shown = -1
            s.phase = getattr(self._learner, "phase", "")
            if self._learner.done:
                s.status = PROVED if record.proved else STOPPED
        self.listener.on_iteration(s, record)
        if self._learner.done:
            if record.proved:
                kind = getattr(getattr(self._learner, "problem", None), "kind", "")
                what = "reach-avoid" if record.verdict_kind == "reach-avoid" else f"the property ({kind or record.verdict_kind})"
                self.listener.on_message(s, "Proved", f"{what} proved after {record.index} iterations.", "success")
            else:
                self.listener.on_message(
                    s, "Stopped without a proof", f"{record.index} iterations: {record.verdict.reason}", "warning"
                )
        self.listener.on_status(s)

    # ------------------------------------------------------------ handlers
    def _refused(self, running_title: str, running_body: str) -> bool:
        """Tell the user why Start/Step cannot run now; True when refused (the page is redrawn: a
        control lit in anticipation goes back).  A run under way goes on with its settings while
        changes wait for Reset; only a run not begun yet waits for them."""
        s = self.state
        if s.cannot_learn:
            self.listener.on_message(s, "Cannot learn", f"{s.cannot_learn}. Verify checks the network shown.", "warning")
        elif s.status == RUNNING:
            self.listener.on_message(s, running_title, running_body, "info")
        elif s.status in (PROVED, STOPPED, ERROR):
            self.listener.on_message(s, "Finished", "This run has finished; press Reset for a new one.", "info")
        elif s.pending and not s.history:
            self.listener.on_message(s, "Reset needed", f"Press Reset to apply: {', '.join(s.pending)}.", "warning")
        else:
            return False
        self.listener.on_status(s)
        return True

    def _cmd_start(self) -> None:
        s = self.state
        if self._refused("Already running", "Learning is already running; Pause stops it."):
            return
        with self.lock:
            s.status = RUNNING
            s.started_at = s.started_at or time.perf_counter()
        self.listener.on_status(s)

    def _cmd_pause(self) -> None:
        """Pause learning (an X_I search in progress was already stopped by posting this)."""
        s = self.state
        if s.status == RUNNING:
            with self.lock:
                s.status = PAUSED
        self.listener.on_status(s)

    def _cmd_verify(self) -> None:
        """Verify the θ shown with the verifier settings and horizon in use and show its flowpipe and
        verdict.  Before any iteration that is θ_0: the scene's shipped network where it has one (the
        verdict `vitl verify SCENE` prints), else the learner's first θ; no learning step is taken."""
        s = self.state
        if s.status == RUNNING:
            self.listener.on_message(s, "Running", "Pause first: each iteration verifies its θ.", "info")
            self.listener.on_status(s)
            return
        if s.pending and not s.history:
            self.listener.on_message(s, "Reset needed", f"Press Reset to apply: {', '.join(s.pending)}.", "warning")
            self.listener.on_status(s)
            return
        k = s.index
        what = f"θ of iteration {s.history[k].index}" if s.history else (
            "the shipped network" if s.scene.controller is not None and self._controller() is s.scene.controller else "θ_0")
        ctrl = self._controller()
        theta = s.history[k].theta if s.history else self.theta0
        self._set_busy(f"verifying {what}…")
        t0 = time.perf_counter()
        try:
            with self._long(shown=True):
                res = verify(s.problem, ctrl, s.verify_options)
        finally:
            with self.lock:
                s.busy = ""
        elapsed = time.perf_counter() - t0
        with self.lock:
            if s.history:
                rec = dataclasses.replace(s.history[k], reach=res)
                s.history[k] = rec
            else:
                rec = s.checked = Iteration(0, theta, {}, res, elapsed)  # (no metric: learning computes it; on a 6-D scene it takes long)
        self._note_shipped(theta, res)
        self.listener.on_show(s, rec)
        v = res.verdict
        self.listener.on_message(s, "Verified", f"{what}: {v.kind} ({v.reason})", "success" if v.proved else "info")
        self.listener.on_status(s)

    def _metric_values(self, res) -> dict[str, float]:
        """The run's metric of a flowpipe, or none where the problem has no terms for it."""
        try:
            return self.state.options.make_metric(self.state.problem).evaluate(res)
        except (ValueError, TypeError):
            return {}

    def _cmd_cancel(self) -> None:
        self.listener.on_status(self.state)

    def _cmd_step(self) -> None:
        s = self.state
        if self._refused("Running", "Pause first to step one iteration at a time."):
            return
        with self.lock:
            s.status = PAUSED
        self._advance()
        if s.status == RUNNING:
            s.status = PAUSED

    def _cmd_reset(self, defaults: bool = False) -> None:
        """A new run; ``defaults`` also restores the scene's settings (metric, steps, horizon, verifier)."""
        s = self.state
        scene_name = s.pending.get("scene")
        if scene_name is not None and scene_name != s.scene.name:
            self._set_busy(f"loading scene {scene_name}…")
        if scene_name is not None:
            try:  # loaded whole before anything changes: a scene that cannot open leaves the one shown as it was
                scene = get_scene(self.sources.get(scene_name, scene_name))
                options, why = scene_options(scene, s.options.metric, seed=s.options.seed)
            except SceneError as exc:
                with self.lock:
                    s.pending.pop("scene", None)
                    s.busy = ""
                self.listener.on_message(s, "Scene cannot open", f"{scene_name}: {exc}", "warning")
                self.listener.on_reset(s)  # the dropdown goes back to the scene shown
                self.listener.on_status(s)
                return
        with self.lock:
            try:
                if scene_name is not None:
                    s.scene, s.options, s.cannot_learn = scene, options, why
                    s.horizon = s.scene.problem.horizon
                    s.verify_options = s.scene.learning_verifier
                if "horizon" in s.pending:
                    s.horizon = int(s.pending["horizon"])
                if defaults:
                    s.options, s.cannot_learn = scene_options(s.scene)
                    s.horizon = s.scene.problem.horizon
                    s.verify_options = s.scene.learning_verifier
            finally:
                s.busy = ""
            s.pending = {}
            s.history = []
            s.searches = {}
            s.simulations = {}
            s.error = ""
            s.status = IDLE
            s.shown = -1
            s.loaded_from = ""
            s.started_at = 0.0
            s.shipped_declined = False
        if scene_name is not None:
            self._set_busy(f"preparing {s.scene.name}…")
        try:
            with self.lock:
                self._new_learner()
        finally:
            with self.lock:
                s.busy = ""
        self.listener.on_reset(s)
        self.listener.on_status(s)

    def _cmd_defaults(self) -> None:
        self._cmd_reset(defaults=True)

    def _cmd_options(self, **changes) -> None:
        """New hyper-parameters; they take effect at the next iteration (a seed at Reset)."""
        s = self.state
        base = s.options
        if s.cannot_learn:
            self.listener.on_message(s, "Cannot learn", f"{s.cannot_learn}: learning settings do not apply.", "warning")
            self.listener.on_status(s)
            return
        if "metric" in changes and changes["metric"] != s.options.metric:
            # Step lengths are tuned per metric: take the scene's for the new one (the boxes follow).
            base = s.scene.learn_options(changes["metric"], seed=s.options.seed, max_iter=s.options.max_iter)
            changes = {k: v for k, v in changes.items() if k != "metric"}
        refused = None
        with self.lock:
            try:
                new = base.replace(**changes)
                if self._learner is not None:
                    try:  # the learner checks what the options ask of this problem (autodiff gradients)
                        self._learner.options = new
                    except ValueError:
                        self._learner.options = s.options  # the options in use, whole again
                        raise
            except (TypeError, ValueError) as exc:
                refused = exc
            else:
                if new.seed != s.options.seed:
                    s.pending["seed"] = new.seed
                s.options = new
        if refused is not None:
            names = ", ".join(OPTION_LABELS.get(k, k) for k in changes)
            self.listener.on_message(s, "Invalid setting", f"{names} not changed: {refused}.", "error")
        self.listener.on_status(s)

    def _cmd_verifier(self, **changes) -> None:
        """Verifier settings (the Bernstein degree); they take effect at the next iteration."""
        s = self.state
        degree = changes.pop("network_degree") if "network_degree" in changes and hasattr(s.verify_options, "with_degree") else None
        known = {f.name for f in dataclasses.fields(s.verify_options)}
        unknown = [k for k in changes if k not in known]
        if unknown:
            self.listener.on_message(
                s, "Not available", f"The {s.scene.name} scene's verifier has no {', '.join(unknown)} setting "
                "(the Bernstein degree is for network controllers).", "warning")
            self.listener.on_status(s)
            return
        try:
            new = s.verify_options if degree is None else s.verify_options.with_degree(degree)
            new = dataclasses.replace(new, **changes)
        except (TypeError, ValueError) as exc:
            self.listener.on_message(s, "Invalid setting", f"Verifier setting not changed: {exc}.", "error")
            self.listener.on_status(s)
            return
        with self.lock:
            s.verify_options = new
            if self._learner is not None:
                self._learner.verify_options = new
        self.listener.on_status(s)

    def _cmd_problem(self, **changes) -> None:
        """Scene or horizon: they change the problem, so they wait for Reset."""
        s = self.state
        with self.lock:
            for k, v in changes.items():
                current = s.scene.name if k == "scene" else s.horizon
                if v == current:
                    s.pending.pop(k, None)
                else:
                    s.pending[k] = v
        if s.pending:
            self.listener.on_message(s, "Reset to apply", f"Changed: {', '.join(s.pending)}. Press Reset to apply.", "info")
        self.listener.on_status(s)

    def _cmd_show(self, index: int) -> None:
        s = self.state
        if not s.history:
            return
        index = int(np.clip(index, 0, len(s.history) - 1))
        with self.lock:
            s.shown = index
        rec = s.history[index]
        self.listener.on_show(s, rec)  # hides the old flowpipe at once when rec has none yet
        self.listener.on_status(s)
        if rec.flowpipe is not None or self.has_pending():
            return  # a newer command (more scrubbing) comes first; the run loop verifies when idle
        self._fill_current()

    def _cmd_reset_view(self, dims: tuple[int, int] | None = None) -> None:
        self.listener.on_redraw(self.state, dims)

    def _search(self, k: int, opts: PartitionOptions) -> XiSearch:
        """Algorithm 2 for the θ of history position ``k``, drawn cell by cell; cancellable."""
        s = self.state
        ctrl = self._controller()
        problem = s.problem
        search = XiSearch(Partition([Cell(problem.x0, PENDING, 0)], problem.x0.volume, 0, 0), cells_round=1)
        with self.lock:
            s.searches[k] = search
        last: Partition | None = None

        round_cells: list[Cell] = []

        def on_cell(items, done, item, result):
            # the cells proved in earlier rounds, this round's verified cells, the rest pending
            depth = (last.depth + 1) if last else 0
            if done == 1:
                round_cells[:] = [c for c in (last.cells if last else []) if c.verdict in PROVED_VERDICTS]
                first = len(round_cells)
                round_cells.extend(Cell(job[2], PENDING, depth) for _, job in items)
                offsets[0] = first
            round_cells[offsets[0] + done - 1] = Cell(item[1][2], result[0], depth, result[1])
            part = Partition(list(round_cells), problem.x0.volume, depth, (last.verifications if last else 0) + done)
            with self.lock:
                search.partition, search.cells_done, search.cells_round = part, done, len(items)
            self.listener.on_partition(s, part, final=False)

        offsets = [0]
        runner = _CellRunner(self, on_cell)
        try:
            # an interrupt also stops a cell's verification at its next control period
            # (engine.cancel): one cell of a large network can take seconds
            with self._long():
                for part in iter_initial_set(problem, ctrl, opts, s.verify_options, executor=runner):
                    self._check_interrupt()
                    last = part
                    with self.lock:
                        search.partition, search.cells_done = part, len(part.cells)
                    self.listener.on_partition(s, part, final=False)
        except Cancelled:
            with self.lock:
                if last is None:
                    s.searches.pop(k, None)
                else:
                    search.partition, search.state = last, "cancelled"
            if last is not None:
                self.listener.on_partition(s, last, final=True)
            self.listener.on_status(s)
            raise
        with self.lock:
            search.partition, search.state = last, "done"
        self.listener.on_partition(s, last, final=True)
        self.listener.on_status(s)
        return search

    def _cmd_search_xi(self, max_depth: int | None = None) -> None:
        s = self.state
        opts = PartitionOptions(max_depth=max_depth) if max_depth is not None else s.scene.partition_options
        if s.history:
            self._verified(s.index)
        self._search(s.index, opts)

    def _cmd_simulate(self, n: int = 100) -> None:
        s = self.state
        k = s.index
        sim = simulate(s.problem, self._controller(), n=int(n), seed=s.options.seed)
        with self.lock:
            s.simulations[k] = sim
        self.listener.on_simulation(s, sim)
        self.listener.on_status(s)

    def export_document(self, k: int) -> tuple[dict, list[str]]:
        """The ``vitl learn --out`` document of history position ``k`` with what the viewer has for that
        θ, computing nothing: its X_I when a search of it finished, its simulations when it has any,
        its flowpipe when it is verified (a loaded record keeps the file's verdict), and a repair
        scene's distance report (:func:`engine.repair.repair_report`); and what it lacks
        (``"X_I"``, ``"simulations"``, ``"flowpipe"``)."""
        s = self.state
        with self.lock:
            history = s.history[: k + 1]
            search = s.searches.get(k)
            sim = s.simulations.get(k)
            scene, options, horizon = s.scene, s.options, s.horizon
        part = search.partition if search is not None and search.state == "done" else None
        extra = {}
        if scene.repairs_shipped:
            extra["repair"] = repair_entry(scene, options, history[-1])
        doc = LearnResult(scene, options, history, part, sim, _elapsed(history), horizon, extra).to_json()
        missing = [what for what, have in (("X_I", part), ("simulations", sim), ("flowpipe", history[-1].reach)) if have is None]
        return doc, missing

    def _cmd_exports(self) -> None:
        """Serve the Export JSON requests posted so far (from the run loop, or a verification's checkpoint)."""
        while True:
            try:
                kw = self._exports.get_nowait()
            except queue.Empty:
                return
            self._cmd_export(**kw)

    def _cmd_export(self, client: Any = None) -> None:
        """Export JSON: the document of the θ shown, at once, with what exists (:meth:`export_document`);
        *Export with X_I* (``export_xi``) adds a missing X_I search."""
        s = self.state
        if not s.history:
            self.listener.on_message(s, "Nothing to export", "Run at least one iteration first.", "warning")
            return
        k = s.index
        doc, missing = self.export_document(k)
        self.listener.on_export(s, client, json.dumps(doc, indent=1).encode())
        what = f"iteration {s.history[k].index}"
        if "X_I" in missing:
            self.listener.on_message(s, "Exported", f"{what} without its X_I (not searched for this θ): "
                                     "*Export with X_I* adds it.", "info")
        else:
            self.listener.on_message(s, "Exported", f"{what} with its X_I.", "success")
        self.listener.on_status(s)

    def _cmd_export_xi(self, client: Any = None) -> None:
        """The X_I search an export lacks, for the θ shown (the scene's depth), drawn and counted cell by
        cell (the status says the round's cells done of its total), stopped by Cancel or Pause; the
        document is exported again with it when the search ends."""
        s = self.state
        if not s.history:
            self.listener.on_message(s, "Nothing to export", "Run at least one iteration first.", "warning")
            return
        k = s.index
        what = f"iteration {s.history[k].index}"
        search = s.searches.get(k)
        if search is None or search.state != "done":
            try:
                self._verified(k)
                self._set_busy(f"X_I search for the export of {what} (Cancel stops it)")
                self._search(k, s.scene.partition_options)
            except Cancelled:
                self.listener.on_message(s, "X_I search cancelled", f"The export of {what} was not written again "
                                         "(an earlier Export JSON stands).", "info")
                raise
            finally:
                with self.lock:
                    s.busy = ""
        self._cmd_export(client)

    def _cmd_load(self, name: str, content: bytes) -> None:
        """Show a saved ``vitl learn --out`` result, or a bare controller file (verified on the
        current scene).  The shown θ is verified now; the others when first shown."""
        s = self.state
        self._set_busy(f"loading {name}…")
        try:
            loaded = self._parse_upload(name, content)
        except (UnicodeDecodeError, json.JSONDecodeError, ValueError, KeyError, TypeError, SceneError, ControllerError) as exc:
            with self.lock:
                s.busy = ""
            self.listener.on_message(s, "Cannot load result", f"{name}: {exc}", "error")
            self.listener.on_status(s)
            return
        scene, horizon, options, hist = loaded
        with self.lock:
            s.scene, s.horizon = scene, horizon
            s.verify_options = scene.learning_verifier
            s.options = options
            s.cannot_learn = scene_options(scene)[1]
            s.history = hist
            s.searches = {}
            s.simulations = {}
            s.pending = {}
            s.shown = -1
            s.loaded_from = name
            s.shipped_declined = False
            self._new_learner()
        try:
            self._set_busy(f"verifying θ of iteration {hist[-1].index}…")
            final = self._verified(len(hist) - 1)
        finally:
            with self.lock:
                s.busy = ""
        with self.lock:
            s.status = PROVED if final.proved else STOPPED
            if self._learner is not None:
                self._learner.done = True
        self.listener.on_reset(s)
        self.listener.on_iteration(s, final)
        v = final.verdict
        self.listener.on_message(s, "Loaded", f"{name}: {v.kind} ({v.reason})", "success" if final.proved else "info")
        self.listener.on_status(s)

    def _parse_upload(self, name: str, content: bytes):
        """(scene, horizon, options, history) of an uploaded result or controller file."""
        s = self.state
        text = content.decode("utf-8") if name.lower().endswith(".json") else None
        try:
            doc = json.loads(text if text is not None else content.decode("utf-8"))
        except json.JSONDecodeError as exc:
            if text is not None:
                raise ValueError(f"not valid JSON: {exc.msg} (line {exc.lineno})") from exc
            doc = None  # another controller format: read_controller knows it by the file's name
        except UnicodeDecodeError:
            doc = None
        if doc is not None and not isinstance(doc, dict):
            raise ValueError("not a JSON object")
        if isinstance(doc, dict) and ("history" in doc or "scene" in doc):
            if "scene" not in doc:
                raise ValueError("missing keys ['scene']: not a vitl result document")
            scene = get_scene(self.sources.get(str(doc["scene"]), str(doc["scene"])))
            # the shown (last) θ is verified by the caller, with the status saying so; the
            # document's X_I and rates are claims about the file's run: recomputed on request
            result = LearnResult.from_json(doc, scene, reverify=False)
            hist = [dataclasses.replace(r, reach=None) for r in result.history]
            return scene, result.horizon, result.options, hist
        ctrl = self._controller_file(name, content)
        theta = _theta_in(s.scene, ctrl)
        res = verify(s.problem, s.scene.template.build(theta), s.verify_options)
        values = self._metric_values(res)
        return s.scene, s.horizon, s.options, [Iteration(0, theta, values, res, 0.0)]

    @staticmethod
    def _controller_file(name: str, content: bytes):
        """A controller from an uploaded file, read as the CLI's ``--controller`` reads it."""
        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / (Path(name).name or "controller.json")
            p.write_bytes(content)
            try:
                return read_controller(p)
            except ControllerError as exc:
                raise ControllerError(str(exc).replace(str(p), name)) from exc


def _theta_in(scene: Scene, ctrl) -> np.ndarray:
    """θ of ``ctrl`` in the scene's template; refuses a controller the template cannot rebuild exactly."""
    try:
        theta = np.asarray(scene.template.theta_of(ctrl), dtype=float)
        rebuilt = scene.template.build(theta)
    except (AttributeError, TypeError, ValueError) as exc:
        raise ControllerError(f"the controller does not fit scene {scene.name}'s template ({exc})") from exc
    if json.dumps(rebuilt.to_json()) != json.dumps(ctrl.to_json()):
        raise ControllerError(f"the controller does not fit scene {scene.name}'s template")
    return theta


def _elapsed(history: list[Iteration]) -> float:
    return sum(r.time_s for r in history)
