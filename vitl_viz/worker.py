"""The viewer's solver thread: commands in, records out.

GUI callbacks only :meth:`Worker.post` commands; the worker runs learning
iterations, X_I searches and simulations, and hands each result to the
:class:`Listener` (the app, which draws it).  All state changes happen under
``self.lock``, so several browser tabs see one consistent state.
"""

from __future__ import annotations

import dataclasses
import json
import queue
import threading
import time
import traceback
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from engine.controllers import ControllerError
from engine.learn import Iteration, Learner, LearnOptions, Partition, PartitionOptions, iter_initial_set
from engine.pipeline import LearnResult
from engine.reach import verify
from engine.scene import Scene, SceneError
from engine.simulate import SimulationResult, simulate
from scenes import REGISTRY, get_scene

IDLE, RUNNING, PAUSED, PROVED, STOPPED, ERROR = "idle", "running", "paused", "proved", "stopped", "error"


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
class State:
    """What the viewer shows; mutated by the worker under its lock."""

    scene: Scene
    options: LearnOptions
    horizon: int
    status: str = IDLE
    history: list[Iteration] = field(default_factory=list)
    partition: Partition | None = None
    simulation: SimulationResult | None = None
    error: str = ""
    pending: dict[str, Any] = field(default_factory=dict)
    shown: int = -1
    loaded_from: str = ""
    started_at: float = 0.0
    verify_options: Any = None

    def __post_init__(self):
        if self.verify_options is None:
            self.verify_options = self.scene.verify_options

    @property
    def problem(self):
        return self.scene.problem.with_horizon(self.horizon)

    @property
    def current(self) -> Iteration | None:
        if not self.history:
            return None
        return self.history[self.shown if 0 <= self.shown < len(self.history) else -1]


class Worker(threading.Thread):
    """Runs the engine in the background; see the module docstring."""

    def __init__(self, scene: Scene, listener: Listener, metric: str | None = None, source: str | None = None):
        super().__init__(name="vitl-worker", daemon=True)
        # Scene name -> what get_scene() loads it from (a registry name or a user's file).
        self.sources: dict[str, str] = {name: name for name in REGISTRY}
        self.sources[scene.name] = source or scene.name
        self.lock = threading.RLock()
        self.listener = listener
        opts = scene.learn_options(metric)
        self.state = State(scene=scene, options=opts, horizon=scene.problem.horizon)
        self._queue: queue.Queue[tuple[str, dict]] = queue.Queue()
        self._learner: Learner | None = None
        self._quit = threading.Event()
        self.busy_since: float | None = None
        self._new_learner()

    # ------------------------------------------------------------- commands
    def post(self, command: str, **kwargs) -> None:
        """Queue a command; returns at once (GUI callbacks call only this)."""
        self._queue.put((command, kwargs))

    def has_pending(self) -> bool:
        """Whether a command waits in the queue (an animation stops early for it)."""
        return not self._queue.empty()

    def stop(self, timeout: float = 5.0) -> None:
        self._quit.set()
        self._queue.put(("quit", {}))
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
                cmd, kw = self._queue.get(block=not running, timeout=None)
            except queue.Empty:
                cmd, kw = None, {}
            self.busy_since = time.perf_counter()
            try:
                if cmd == "quit":
                    return
                if cmd is not None:
                    getattr(self, f"_cmd_{cmd}")(**kw)
                if cmd is None and self.state.status == RUNNING:
                    self._advance()
            except Exception as exc:  # shown to the user; the server keeps serving
                with self.lock:
                    self.state.status = ERROR
                    self.state.error = f"{type(exc).__name__}: {exc}"
                self.listener.on_message(self.state, "Error", f"{self.state.error}. Press Reset to recover.", "error")
                self.listener.on_status(self.state)
                traceback.print_exc()
            finally:
                self.busy_since = None

    # ------------------------------------------------------------- helpers
    def _new_learner(self) -> None:
        s = self.state
        self._learner = s.scene.make_learner(s.options, s.verify_options, s.problem)

    def _controller(self):
        cur = self.state.current
        theta = cur.theta if cur is not None else self._learner.theta
        return self.state.scene.template.build(theta)

    def _advance(self) -> None:
        s = self.state
        if self._learner is None or self._learner.done:
            with self.lock:
                s.status = PROVED if s.history and s.history[-1].proved else STOPPED
            self.listener.on_status(s)
            return
        record = self._learner.step()
        with self.lock:
            s.history.append(record)
            s.shown = -1
            if self._learner.done:
                s.status = PROVED if record.proved else STOPPED
        self.listener.on_iteration(s, record)
        if self._learner.done:
            if record.proved:
                self.listener.on_message(s, "Proved", f"reach-avoid proved after {record.index} iterations.", "success")
            else:
                self.listener.on_message(
                    s, "Stopped without a proof", f"{record.index} iterations: {record.verdict.reason}", "warning"
                )
        self.listener.on_status(s)

    # ------------------------------------------------------------ handlers
    def _refused(self, running_title: str, running_body: str) -> bool:
        """Tell the user why Start/Step cannot run now; True when refused."""
        s = self.state
        if s.status == RUNNING:
            self.listener.on_message(s, running_title, running_body, "info")
        elif s.status in (PROVED, STOPPED, ERROR):
            self.listener.on_message(s, "Finished", "This run has finished; press Reset for a new one.", "info")
        elif s.pending:
            self.listener.on_message(s, "Reset needed", f"Press Reset to apply: {', '.join(s.pending)}.", "warning")
        else:
            return False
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
        s = self.state
        if s.status == RUNNING:
            with self.lock:
                s.status = PAUSED
            self.listener.on_status(s)

    def _cmd_step(self) -> None:
        s = self.state
        if self._refused("Running", "Pause first to step one iteration at a time."):
            return
        with self.lock:
            s.status = PAUSED
        self._advance()
        if s.status == RUNNING:
            s.status = PAUSED

    def _cmd_reset(self) -> None:
        s = self.state
        with self.lock:
            if "scene" in s.pending:
                s.scene = get_scene(self.sources.get(s.pending["scene"], s.pending["scene"]))
                s.options = s.scene.learn_options(s.options.metric, seed=s.options.seed)
                s.horizon = s.scene.problem.horizon
                s.verify_options = s.scene.verify_options
            if "horizon" in s.pending:
                s.horizon = int(s.pending["horizon"])
            s.pending = {}
            s.history = []
            s.partition = None
            s.simulation = None
            s.error = ""
            s.status = IDLE
            s.shown = -1
            s.loaded_from = ""
            s.started_at = 0.0
            self._new_learner()
        self.listener.on_reset(s)
        self.listener.on_status(s)

    def _cmd_options(self, **changes) -> None:
        """New hyper-parameters; they take effect at the next iteration."""
        s = self.state
        base = s.options
        if "metric" in changes and changes["metric"] != s.options.metric:
            # Step lengths are tuned per metric: take the scene's for the new one.
            base = s.scene.learn_options(changes["metric"], seed=s.options.seed, max_iter=s.options.max_iter)
            changes = {k: v for k, v in changes.items() if k != "metric"}
        try:
            new = base.replace(**changes)
        except (TypeError, ValueError) as exc:
            self.listener.on_message(s, "Invalid setting", str(exc), "error")
            self.listener.on_status(s)
            return
        with self.lock:
            seed_changed = new.seed != s.options.seed
            s.options = new
            if self._learner is not None:
                self._learner.options = new
            if seed_changed:
                s.pending["seed"] = new.seed
        self.listener.on_status(s)

    def _cmd_verifier(self, **changes) -> None:
        """Verifier settings (the Bernstein degree); they take effect at the next iteration."""
        s = self.state
        try:
            new = dataclasses.replace(s.verify_options, **changes)
        except (TypeError, ValueError) as exc:
            self.listener.on_message(s, "Invalid setting", str(exc), "error")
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
        record = self._verified(index)
        with self.lock:
            s.shown = index
        self.listener.on_show(s, record)
        self.listener.on_status(s)

    def _verified(self, index: int) -> Iteration:
        """History record ``index`` with its verification: a record read from a file has none, so
        its theta is verified now (once; the record is replaced), and what is drawn is its own."""
        s = self.state
        record = s.history[index]
        if record.reach is None:
            res = verify(s.problem, s.scene.template.build(record.theta), s.verify_options)
            record = replace(record, reach=res)
            with self.lock:
                s.history[index] = record
        return record

    def _cmd_reset_view(self, dims: tuple[int, int] | None = None) -> None:
        self.listener.on_redraw(self.state, dims)

    def _cmd_search_xi(self, max_depth: int | None = None) -> None:
        s = self.state
        opts = PartitionOptions(max_depth=max_depth) if max_depth is not None else s.scene.partition_options
        ctrl = self._controller()
        last = None
        for part in iter_initial_set(s.problem, ctrl, opts, s.verify_options):
            last = part
            with self.lock:
                s.partition = part
            self.listener.on_partition(s, part, final=False)
        self.listener.on_partition(s, last, final=True)
        self.listener.on_status(s)

    def _cmd_simulate(self, n: int = 100) -> None:
        s = self.state
        sim = simulate(s.problem, self._controller(), n=int(n), seed=s.options.seed)
        with self.lock:
            s.simulation = sim
        self.listener.on_simulation(s, sim)
        self.listener.on_status(s)

    def _cmd_export(self, client: Any = None) -> None:
        s = self.state
        if not s.history:
            self.listener.on_message(s, "Nothing to export", "Run at least one iteration first.", "warning")
            return
        if s.partition is None:
            self._cmd_search_xi()
        if s.simulation is None or s.simulation.safe.size < 500:
            self._cmd_simulate(n=500)
        history = s.history[: (s.shown + 1) if s.shown >= 0 else len(s.history)]
        doc = LearnResult(s.scene, s.options, history, s.partition, s.simulation, _elapsed(s), s.horizon).to_json()
        self.listener.on_export(s, client, json.dumps(doc, indent=1).encode())

    def _cmd_load(self, name: str, content: bytes) -> None:
        """Show a saved ``vitl learn --out`` result: its history, the final controller re-verified on its scene."""
        s = self.state
        try:
            doc = json.loads(content.decode("utf-8"))
            if not isinstance(doc, dict):
                raise ValueError("not a JSON object")
            if "scene" not in doc:
                raise ValueError("missing keys ['scene']: not a vitl result file")
            scene = get_scene(self.sources.get(str(doc["scene"]), str(doc["scene"])))
            result = LearnResult.from_json(doc, scene)
        except (UnicodeDecodeError, json.JSONDecodeError, ValueError, KeyError, TypeError, SceneError, ControllerError) as exc:
            self.listener.on_message(s, "Cannot load result", f"{name}: {exc}", "error")
            return
        final = result.final
        with self.lock:
            s.scene, s.horizon = scene, result.horizon
            s.verify_options = scene.verify_options
            s.options = result.options
            s.history = list(result.history)
            s.partition = None
            s.simulation = None
            s.pending = {}
            s.shown = -1
            s.loaded_from = name
            s.status = PROVED if final.proved else STOPPED
            self._new_learner()
            self._learner.done = True
        self.listener.on_reset(s)
        self.listener.on_iteration(s, final)
        self.listener.on_message(
            s, "Loaded", f"{name}: {final.verdict.kind} ({final.verdict.reason})", "success" if final.proved else "info"
        )
        self.listener.on_status(s)


def _elapsed(s: State) -> float:
    return sum(r.time_s for r in s.history)
