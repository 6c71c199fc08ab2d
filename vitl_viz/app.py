"""The vitl viewer: a viser app that animates verification-in-the-loop learning live.

Layout follows viser's examples (docs/design.md, principle 10): a typed
:func:`main`, GUI handles named ``gui_*``, scene nodes named by path
(``/sets/unsafe``, ``/flowpipe/step_007``), callbacks that only post commands to
the :class:`~vitl_viz.worker.Worker`, scene updates batched in
``server.atomic()`` and handles mutated in place.  Everything drawn comes from the
engine's exports (:mod:`engine.geometry`, flowpipe records).

Drawing runs on its own thread (the *painter*): the worker only notes that
something changed, and the painter draws the newest state at most
``MAX_FPS`` times a second (``LIVE_FPS`` while learning runs) and for at most ``PAINT_SHARE`` of the time (it
sleeps in proportion to how long it drew), so learning with *Animation* 0 runs at
nearly the engine's speed however slowly the page is drawn.  After a person changes a
control while learning runs, live frames wait ``INPUT_QUIET_S``, so that the
acknowledgement is not queued behind a frame in the page.  With an animation, the
worker draws each iteration itself and reveals its periods over that time (the
animation paces learning, as its label says).

The app is a wiring of parts, each a module of its own:
:mod:`vitl_viz.layers` draws (sets, flowpipe, X_I cells, trajectories, legend),
:mod:`vitl_viz.repair_panel` shows a repair's distance from the shipped network and both verdicts,
:mod:`vitl_viz.navigation` chooses what is shown (projection, data window, camera,
the plot's clicks and drags), :mod:`vitl_viz.status` writes the status panel and the
metric curves, and :mod:`vitl_viz.worker` computes.  Whatever is drawn belongs to the
θ shown (:attr:`State.index`): its flowpipe, and the X_I cells and trajectories
computed for that θ, or nothing.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
import viser

from engine.learn import GRADIENTS, Iteration, Partition
from engine.metrics import METRICS
from engine.simulate import SimulationResult

from . import status
from .edits import Edits, Guard, number_text
from .layers import PlotLayers, legend, level_regions, slice_of, violation_projection
from .navigation import Navigation, projection_of, projection_options
from .timeplot import TimePlotPanel
from .repair_panel import RepairPanel
from .worker import OPTION_LABELS, RUNNING, State, Worker

MAX_FPS = 10.0
LIVE_FPS = 4.0  # while learning runs unanimated: every frame is a browser re-render that shares the cores with the solver
PAINT_SHARE = 0.2  # the painter sleeps 4x as long as it drew: drawing takes at most a fifth of the time
CELLS_EVERY_S = 0.5  # a running X_I search's cells are redrawn at most this often
MAX_PAUSE_S = 0.3  # ... but the page is never more than this (plus one frame) behind
DEBOUNCE_S = 1.0  # a finished number in a box applies this long after the last keystroke (Enter: at once)
INPUT_QUIET_S = 0.4  # after a control change, live frames wait this long: the page answers the person first


class ViewerApp:
    """One viser server's viewer: its GUI (``gui_*``), wired to the worker, the plot's
    :class:`~vitl_viz.layers.PlotLayers` (``layers``), its :class:`~vitl_viz.navigation.Navigation`
    (``nav``) and the painter thread that brings the page up to the worker's state."""

    def __init__(self, server: viser.ViserServer, scene_name: str = "acc", metric: str | None = None, animate_s: float = 0.3,
                 load: tuple[str, bytes] | None = None):
        from scenes import get_scene

        self.server = server
        self._draw_lock = threading.RLock()
        self.animate_s = animate_s
        self.slice_instant = 0  # the plot's Constraint slice: the instant whose set's centre fixes the states not shown
        self._setting_gui = Guard()  # this thread is setting GUI values: their callbacks do nothing
        self.last_ack = (0.0, "")
        scene = get_scene(scene_name)
        self.worker = Worker(scene, self, metric, source=scene_name)
        self.layers = PlotLayers(server)
        self.nav = Navigation(server, self.layers, lambda: self.worker.state, self._draw_lock, self._redraw_all,
                              lambda text: setattr(self.gui_pick, "content", text))
        self._drawn: dict[str, Any] = {}
        self._cex: tuple[Any, Any] = (None, None)  # (record, its counterexample's run)
        self.edits = Edits(self._setting_gui, self._ack, self._refuse, self._request, DEBOUNCE_S)
        self._requested = 0
        self._served = 0
        self._painting = False
        self._cells_drawn_at = 0.0
        self._wake = threading.Event()
        self._closed = threading.Event()
        self._build_gui()
        self.curves = status.MetricCurves(server, self.gui_status_folder)
        self.timeplot = TimePlotPanel(server, self, order=self.gui_status_folder.order + 0.5)  # after Status
        self.repair = RepairPanel(server, self.worker.post, self._request)  # a repair scene's distance report and both verdicts
        self.nav.setup()
        self.on_reset(self.worker.state)
        self._painter = threading.Thread(target=self._paint_loop, name="vitl-painter", daemon=True)
        self._painter.start()
        self.worker.start()
        if load is not None:  # `vitl viz --load FILE`: opened as Load result opens it
            self.worker.post("load", name=load[0], content=load[1])

    # ================================================================= GUI
    def _build_gui(self) -> None:
        g = self.server.gui
        st = self.worker.state
        g.configure_theme(control_width="large")
        forms = []
        with g.add_folder("Problem"), g.add_form(None) as form:  # a form: Enter in a box applies it
            forms.append(form)
            self.gui_scene = g.add_dropdown("Scene", tuple(sorted(self.worker.sources)), initial_value=st.scene.name)
            self.gui_horizon = g.add_slider("Horizon", min=1, max=self._horizon_max(st), step=1, initial_value=st.horizon)
            self.gui_dims = g.add_dropdown("Projection", projection_options(st), initial_value=projection_options(st)[0])
        with g.add_folder("Learning"), g.add_form(None) as form:
            forms.append(form)
            o = st.options
            self.gui_metric = g.add_dropdown("Metric", tuple(METRICS), initial_value=o.metric)
            self.gui_gradient = g.add_dropdown("Gradient", GRADIENTS, initial_value=o.gradient_kind,
                                               hint="fd: central differences; spsa: along ±r; autodiff: reverse mode through the flowpipe")
            # text boxes: they send what is typed ("0."), where a number box sends its parse (0)
            self.gui_alpha = g.add_text("Step α (safety)", number_text(o.alpha), hint="≥ 0; Enter applies")
            self.gui_beta = g.add_text("Step β (goal)", number_text(o.beta), hint="≥ 0; Enter applies")
            self.gui_lam = g.add_text("Weight λ", number_text(o.lam), hint="≥ 0; Enter applies")
            self.gui_pert = g.add_text("Perturbation range", number_text(np.max(o.perturbation)), hint="> 0; Enter applies")
            self.gui_max_step = g.add_text("Max step |Δθ|", number_text(o.max_step or 0.0), hint="0: no cap")
            self.gui_degree = g.add_slider("Bernstein degree", min=1, max=4, step=1, initial_value=2, hint="network controllers only")
            self.gui_max_iter = g.add_slider("Max iterations", min=1, max=1000, step=1, initial_value=st.options.max_iter)
            self.gui_seed = g.add_text("Seed", number_text(o.seed, integer=True), hint="applies at Reset")
        with g.add_folder("Run"):
            self.gui_start = g.add_button("Start", color="green")
            self.gui_pause = g.add_button("Pause", hint="also stops an X_I search")
            self.gui_step = g.add_button("Step")
            self.gui_verify = g.add_button("Verify", hint="verify the θ shown (before any iteration: the scene's shipped network) and show its flowpipe")
            self.gui_reset = g.add_button("Reset", color="red", hint="a new run with the settings shown")
            self.gui_defaults = g.add_button("Restore scene defaults", hint="Reset with the scene's own settings")
            with g.add_form(None) as form:
                forms.append(form)
                self.gui_animate = g.add_slider("Animation (s per iteration)", min=0.0, max=2.0, step=0.05, initial_value=self.animate_s)
            self.gui_timeline = g.add_slider("Iteration shown", min=0, max=1, step=1, initial_value=0, disabled=True)
        self.gui_status_folder = g.add_folder("Status")
        with self.gui_status_folder:
            self.gui_progress = g.add_progress_bar(0.0, animated=False)
            self.gui_status = g.add_markdown("")
            self.gui_theta = g.add_markdown("")
            self.gui_theta_all = g.add_checkbox("Show the whole θ", initial_value=False)
            self.gui_ack = g.add_markdown("")
        with g.add_folder("Plot"):
            self.gui_fit = g.add_button("Fit", hint="fit the window to the sets and the flowpipe")
            self.gui_zoom_x0 = g.add_button("Zoom to X_0", hint="every X_I cell visible")
            self.gui_show_interval = g.add_checkbox("Time-interval sets", initial_value=True)
            self.gui_show_point = g.add_checkbox("Time-point sets", initial_value=False)
            self.gui_show_traj = g.add_checkbox("Trajectories", initial_value=True)
            self.gui_show_cells = g.add_checkbox("X_I cells", initial_value=True)
            with g.add_form(None) as form:
                forms.append(form)
                self.gui_slice = g.add_slider("Constraint slice", min=0, max=max(1, st.horizon), step=1, initial_value=0,
                                              hint="the instant whose set's centre gives the states not shown (0: X_0's centre)")
            self.gui_slice_note = g.add_markdown("")
            self.gui_view = g.add_markdown("")
            self.gui_pick = g.add_markdown("*Click the plot to inspect a period or a cell.*")
            self.gui_legend = g.add_markdown("")
        with g.add_folder("X_I and simulation"):
            self.gui_depth = g.add_slider("X_I max depth", min=0, max=12, step=1, initial_value=st.scene.partition_options.max_depth)
            self.gui_search = g.add_button("Search X_I", hint="Pause stops it")
            self.gui_xi = g.add_markdown("")
            self.gui_sim_n = g.add_slider("Simulations", min=1, max=1000, step=1, initial_value=100)
            self.gui_simulate = g.add_button("Simulate")
            self.gui_sim = g.add_markdown("")
        self.gui_result_folder = g.add_folder("Result")
        with self.gui_result_folder:
            self.gui_export = g.add_button("Export JSON", hint="the θ shown, at once, with what exists for it (its X_I and simulations when computed)")
            self.gui_export_xi = g.add_button("Export with X_I", hint="the X_I search the export lacks, cell by cell; Cancel stops it")
            self.gui_cancel = g.add_button("Cancel", hint="stop the X_I search or verification under way")
            self.gui_export_note = g.add_markdown("")
        self.gui_load = self._add_upload()

        post = self.worker.post

        def run(command):  # an edit still being typed applies before the run it is meant for
            self.edits.finish()
            post(command)

        for form in forms:
            form.on_submit(lambda _: self.edits.finish())

        def searching(_):  # Pause stops the search: enabled now, not when the painter next draws
            self.gui_pause.disabled = False
            post("search_xi", max_depth=int(self.gui_depth.value))

        self.gui_start.on_click(lambda _: (setattr(self.gui_pause, "disabled", False), run("start")))
        self.gui_pause.on_click(lambda _: post("pause"))
        self.gui_step.on_click(lambda _: run("step"))
        self.gui_verify.on_click(lambda _: run("verify"))
        self.gui_reset.on_click(lambda _: run("reset"))
        self.gui_defaults.on_click(lambda _: (self.edits.discard(), post("defaults")))
        self.gui_search.on_click(searching)
        self.gui_simulate.on_click(lambda _: post("simulate", n=int(self.gui_sim_n.value)))
        self.gui_export.on_click(lambda ev: post("export", client=ev.client))
        self.gui_export_xi.on_click(lambda ev: (setattr(self.gui_cancel, "disabled", False), post("export_xi", client=ev.client)))
        self.gui_cancel.on_click(lambda _: post("cancel"))
        self.gui_fit.on_click(lambda _: self.nav.fit())
        self.gui_zoom_x0.on_click(lambda _: self.nav.zoom_to_x0())
        for box, what in ((self.gui_show_interval, "interval"), (self.gui_show_point, "point"),
                          (self.gui_show_traj, "trajectories"), (self.gui_show_cells, "cells")):
            box.on_update(lambda _, box=box, what=what: self._show_layer(what, box.value))
        self.gui_theta_all.on_update(lambda _: self._request())

        self.gui_scene.on_update(lambda _: self._setting_gui.active or post("problem", scene=self.gui_scene.value))
        self.gui_metric.on_update(self._on_metric)
        self.gui_gradient.on_update(self._on_gradient)
        add = self.edits.add
        add("horizon", self.gui_horizon, "Horizon", lambda v: self.worker.post("problem", horizon=v), integer=True)
        for key in ("alpha", "beta", "lam", "perturbation", "max_step", "max_iter", "seed"):
            add(key, getattr(self, "gui_" + {"perturbation": "pert"}.get(key, key)), OPTION_LABELS[key],
                lambda v, key=key: self._apply_option(key, v), integer=key in ("max_iter", "seed"))
        add("degree", self.gui_degree, "Bernstein degree", self._apply_degree, integer=True)
        add("animate", self.gui_animate, "Animation", lambda v: setattr(self, "animate_s", v))
        add("slice", self.gui_slice, "Constraint slice", lambda v: (setattr(self, "slice_instant", int(v)), self._request()), integer=True)
        self.gui_timeline.on_update(self._on_timeline)
        self.gui_dims.on_update(self._on_dims)

    def _add_upload(self):
        """The *Load result* button; re-made after each upload so that a new tab does not replay
        viser's upload notification (its acknowledgements stay in the message buffer)."""
        with self.gui_result_folder:
            h = self.server.gui.add_upload_button("Load result", hint="a vitl result or a controller file")

        def renew() -> None:
            if self._closed.is_set():
                return
            h.remove()
            self.gui_load = self._add_upload()

        @h.on_upload
        def _(ev) -> None:
            f = h.value
            self.worker.post("load", name=f.name, content=f.content)
            # later, so that the uploading tab's own notification completes first
            t = threading.Timer(1.5, renew)
            t.daemon = True
            t.start()

        return h

    def _refuse(self, label: str, text: str) -> None:
        self.on_message(self.worker.state, "Invalid setting", f"{label}: {text!r} is not a number.", "error")

    def _apply_option(self, key: str, v: float | int) -> None:
        """Post a finished number (the worker checks it against the other settings and says why it refuses one)."""
        if key == "max_step":
            v = v if v > 0 else None
        if key == "perturbation":
            current = float(np.max(self.worker.state.options.perturbation))
        else:
            current = getattr(self.worker.state.options, key)
        if v == current:
            return
        self.worker.post("options", **{key: v})
        when = "press Reset to apply" if key == "seed" else "applies at the next iteration"
        self._ack(f"{OPTION_LABELS[key]} = {v}: {when}")

    def _on_metric(self, _) -> None:
        if self._setting_gui.active or self.gui_metric.value == self.worker.state.options.metric:
            return
        self.worker.post("options", metric=self.gui_metric.value)
        self._ack(f"metric = {self.gui_metric.value} with the scene's step lengths for it: applies at the next iteration")

    def _on_gradient(self, _) -> None:
        if self._setting_gui.active or self.gui_gradient.value == self.worker.state.options.gradient_kind:
            return
        self.worker.post("options", gradient=self.gui_gradient.value)
        self._ack(f"gradient = {self.gui_gradient.value}: applies at the next iteration")

    def _apply_degree(self, d: int) -> None:
        if self.gui_degree.disabled:
            return  # a disabled control changes nothing; the painter puts the value back
        self.worker.post("verifier", network_degree=d)
        self._ack(f"Bernstein degree = {d}: applies at the next iteration")

    def _on_timeline(self, _) -> None:
        if not self._setting_gui.active:
            self.worker.post("show", index=int(self.gui_timeline.value))

    def _on_dims(self, _) -> None:
        if self._setting_gui.active:
            return
        self.worker.post("reset_view", dims=projection_of(self.worker.state, self.gui_dims.value))

    def _ack(self, text: str) -> None:
        """Immediate acknowledgement of a control change (the worker applies it)."""
        self.last_ack = (time.perf_counter(), text)
        self.gui_ack.content = f"*{text}*"

    @staticmethod
    def _horizon_max(st: State) -> int:
        """The horizon slider reaches 400 periods, or twice the scene's own (CartPole has 500)."""
        return max(400, 2 * st.scene.problem.horizon)

    def _show_layer(self, what: str, shown: bool) -> None:
        with self._draw_lock:
            self.layers.show(what, shown)
            if what in ("interval", "point"):
                self._drawn.pop("record", None)
                self._request()

    def _redraw_all(self) -> None:
        """Everything is drawn again (a new window or projection)."""
        with self._draw_lock:
            self._drawn.clear()
        self._request()

    # ========================================================== painter
    def _request(self) -> None:
        """Something changed: the painter redraws what differs from what is on screen."""
        self._requested += 1
        self._wake.set()

    def _paint_loop(self) -> None:
        while not self._closed.is_set():
            self._wake.wait(0.5)
            if self._closed.is_set():
                return
            if not self._wake.is_set():
                continue
            # a person just changed a control while learning runs: hold the live frames so that
            # the acknowledgement is not queued behind a frame and the browser is free to show it
            while self.worker.state.status == RUNNING and not self._closed.is_set():
                hold = self.last_ack[0] + INPUT_QUIET_S - time.perf_counter()
                if hold <= 0:
                    break
                time.sleep(min(hold, 0.05))
            self._wake.clear()
            target = self._requested
            self._painting = True
            t0 = time.perf_counter()
            try:
                self._sync()
            except Exception:  # drawing must never take the server down
                import traceback

                traceback.print_exc()
            finally:
                self._painting = False
                self._served = target
            # at most MAX_FPS frames (LIVE_FPS while learning runs), and at most PAINT_SHARE of the
            # time: the solver shares the GIL with this thread and the cores with the browser
            fps = LIVE_FPS if self.worker.state.status == RUNNING and self.animate_s == 0 else MAX_FPS
            time.sleep(min(MAX_PAUSE_S, max(1.0 / fps, (time.perf_counter() - t0) * (1 - PAINT_SHARE) / PAINT_SHARE)))

    def drawn(self) -> bool:
        """Everything requested so far is on screen."""
        return (self._served >= self._requested and not self._painting and not self._wake.is_set() and not self.edits.pending()
                and not self.repair.computing())

    def wait_idle(self, timeout: float = 60.0) -> bool:
        """The worker is idle and the painter has drawn its last state (tests, benchmarks)."""
        t0 = time.time()
        while time.time() - t0 < timeout:
            if self.worker.idle() and self.drawn():
                time.sleep(0.02)
                if self.worker.idle() and self.drawn():
                    return True
            time.sleep(0.01)
        return False

    def _sync(self, reveal: bool = False) -> None:
        """Bring the page up to the worker's state: only what changed is sent."""
        st = self.worker.state
        with self.worker.lock:
            rec = st.current
            search = st.search
            sim = st.simulation
            n = len(st.history)
            shown = st.index
            history = list(st.history)
        part = None if search is None else search.partition
        d = self._drawn
        layers = self.layers
        with self._draw_lock:
            window = self.nav.window_for(st)  # (on_reset then sets the dropdown)
            dims = self.nav.dims
            if d.get("static") is not st.scene or d.get("window") is not window:  # a new scene, window or projection
                layers.draw_static(st, dims, window)
                d.clear()
                d["static"], d["window"] = st.scene, window
            if d.get("record", 0) is not rec or reveal:
                run = self._counterexample_run(st, rec)
                layers.draw_counterexample(run, dims)
                note = layers.draw_flowpipe(rec, dims, hidden=reveal)
                if run is not None:
                    (i, j), why = violation_projection(st, run)
                    names = st.scene.problem.system.state_names
                    here = (i, j) == tuple(sorted(dims))
                    note = "  \n".join(x for x in (note, f"**Violation**: {why}" + ("" if here else f": choose *Projection* **{names[i]} / {names[j]}**.")) if x)
                self.gui_view.content = note
                if reveal and rec is not None and rec.flowpipe is not None:
                    layers.reveal(rec.flowpipe.horizon, self.animate_s, self.worker.has_pending,
                                  lambda k: self.timeplot.sync(st, rec, dims, upto=k))  # the time plot shows the same periods
                d["record"] = rec
            if d.get("partition", 0) is not part:
                now = time.perf_counter()
                if search is not None and search.state == "searching" and now - self._cells_drawn_at < CELLS_EVERY_S:
                    self._wake.set()  # a running search's cells at most every CELLS_EVERY_S: the page stays responsive
                else:
                    layers.draw_partition(part, dims)
                    d["partition"] = part
                    self._cells_drawn_at = now
            at, where = slice_of(st, rec, self.slice_instant)
            if d.get("levels") != (id(window), at.tobytes()):  # a constraint's violated set on the slice chosen
                layers.draw_levels(st, dims, at, where)
                d["levels"] = (id(window), at.tobytes())
                note = f"*Constraint slice*: {where}." if level_regions(st) else ""
                if self.gui_slice_note.content != note:
                    self.gui_slice_note.content = note
            if d.get("sim", 0) is not sim:
                layers.draw_simulation(sim, dims)
                d["sim"] = sim
            self.timeplot.sync(st, rec, dims)
            key = (n, id(history[-1]) if history else None)
            if d.get("curves") != key:
                self.curves.draw(st, history)
                d["curves"] = key
            with self._setting_gui():
                self.gui_timeline.max = max(1, n - 1)
                self.gui_timeline.value = min(shown, max(1, n - 1))
                self.gui_timeline.disabled = n < 2
                self._sync_controls(st)
            self._status(st, rec, search, sim, shown, n)

    def _counterexample_run(self, st: State, rec: Iteration | None) -> np.ndarray | None:
        """The simulated run (states, (T, n)) of ``rec``'s counterexample, or None; computed once per record."""
        x = None if rec is None or rec.reach is None else rec.verdict.counterexample
        if x is None:
            return None
        if self._cex[0] is not rec:
            from engine.simulate import rollout

            ctrl = st.scene.template.build(rec.theta)
            self._cex = (rec, rollout(st.scene.problem.system, ctrl, np.asarray(x, float)[None], st.horizon).states[0])
        return self._cex[1]

    def _sync_controls(self, st: State) -> None:
        """The boxes show the values in use (an edit being typed is left alone)."""
        o = st.options
        deg = getattr(getattr(st.verify_options, "abstraction", None), "degree", None)
        values = {"alpha": o.alpha, "beta": o.beta, "lam": o.lam, "perturbation": float(np.max(o.perturbation)),
                  "max_step": o.max_step or 0.0, "max_iter": o.max_iter, "seed": st.pending.get("seed", o.seed),
                  "degree": 2 if deg is None else int(np.max(deg))}
        if self.gui_metric.value != o.metric:
            self.gui_metric.value = o.metric
        if self.gui_gradient.value != o.gradient_kind:  # a refused gradient: the one in use again
            self.gui_gradient.value = o.gradient_kind
        network = bool(st.scene.template.is_network)
        if self.gui_degree.disabled == network:
            self.gui_degree.disabled = not network
        # while a posted value waits in the worker's queue the boxes are left alone: putting the
        # value still in use back would undo the user's edit (the worker's answer redraws them)
        if not self.worker.has_pending():
            for key, value in values.items():
                self.edits.show(key, value)

    # ======================================================= Listener API
    def on_reset(self, st: State) -> None:
        with self._draw_lock:
            new_scene = self.nav.open(st)
            with self._setting_gui():
                self.gui_scene.value = st.scene.name
                self.gui_horizon.max = max(self.gui_horizon.max, self._horizon_max(st))
                self.edits.show("horizon", st.horizon, force=True)
                if new_scene:
                    opts = projection_options(st)
                    self.gui_dims.options = opts
                    self.gui_dims.value = opts[0]
                    self.gui_dims.disabled = len(opts) == 1
                self.gui_depth.value = st.scene.partition_options.max_depth
                self.gui_slice.max = max(1, st.horizon)
                self.gui_slice.visible = self.gui_slice_note.visible = bool(level_regions(st))
            self.gui_legend.content = legend(st)
            self._drawn.clear()
            self._sync()

    def on_iteration(self, st: State, record: Iteration) -> None:
        if self.animate_s > 0:
            self._sync(reveal=True)  # the animation paces learning: drawn on the worker's thread
        else:
            self._request()

    def on_show(self, st: State, record: Iteration) -> None:
        self._request()

    def on_redraw(self, st: State, dims: tuple[int, int] | None = None) -> None:
        """Redraw everything (new projection ``dims``: the window goes back to the scene's)."""
        if dims is not None:
            self.nav.project(st, dims)
        self._redraw_all()

    def on_partition(self, st: State, part: Partition, final: bool) -> None:
        self._request()

    def on_simulation(self, st: State, sim: SimulationResult) -> None:
        self._request()

    def on_message(self, st: State, title: str, body: str, kind: str) -> None:
        colour = {"error": "red", "warning": "yellow", "success": "green"}.get(kind, "blue")
        for client in self.server.get_clients().values():
            client.add_notification(title, body, color=colour, auto_close_seconds=10.0 if kind == "error" else 6.0)
        self.last_message = (title, body, kind)

    def on_export(self, st: State, client: Any, payload: bytes) -> None:
        targets = [client] if client is not None else list(self.server.get_clients().values())
        for c in targets:
            c.send_file_download("vitl_result.json", payload, save_immediately=True)
        self.last_export = payload

    def on_status(self, st: State) -> None:
        self._request()

    # ============================================================ status
    def _status(self, st: State, rec, search, sim, shown: int, n: int) -> None:
        self.gui_status.content = status.status_text(st)
        self.gui_theta.content = status.theta_text(rec.theta if rec is not None else self.worker.theta0, self.gui_theta_all.value)
        label = f"iteration {rec.index}" if rec is not None else "θ_0"
        self.gui_xi.content = status.search_text(search, label)
        self.gui_sim.content = status.simulation_text(sim, label)
        self.gui_progress.value, self.gui_progress.animated = status.progress(st, search, int(self.gui_depth.value))
        self.gui_start.disabled = st.status == RUNNING or bool(st.cannot_learn)
        self.gui_step.disabled = bool(st.cannot_learn)
        self.gui_verify.disabled = st.status == RUNNING
        self.gui_pause.disabled = st.status != RUNNING and not status.busy(st, search)
        self.gui_cancel.disabled = not status.busy(st, search)
        self.gui_export_note.content = status.export_text(st, search, sim, label)
        self.gui_export_xi.disabled = not st.history or (search is not None and search.state == "done")
        self.repair.draw(st, rec)

    def close(self) -> None:
        self._closed.set()
        self._wake.set()
        self.edits.close()
        self.worker.stop()
        if self._painter.is_alive():
            self._painter.join(5.0)
