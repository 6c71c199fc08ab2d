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

Whatever is drawn belongs to the θ shown (:attr:`State.index`): its flowpipe,
and the X_I cells and trajectories computed for that θ, or nothing.

The plot is 2-D: a drag draws a box to zoom to (the camera does not rotate),
shift+click zooms in at the cursor, ctrl+click zooms out, a click reports the
flowpipe periods and the X_I cell under the cursor, *Fit* fits the window to
the sets and the flowpipe, *Zoom to X_0* shows the X_I cells.
"""

from __future__ import annotations

import contextlib
import io
import signal
import threading
import time
from itertools import combinations
from typing import Any

import numpy as np
import viser
import viser.uplot

from engine.geometry import clip_polygons, flowpipe_polygons, polygon, scene_window
from engine.learn import Iteration, Partition
from engine.metrics import METRICS, make_metric
from engine.reach import verdict_group
from engine.simulate import SimulationResult

from .plot import PlotFrame, clip_segments, closed_edges, fan_faces, in_convex, rgb_css, screen_to_plane, time_colours
from .worker import ERROR, OPTION_LABELS, PENDING, PROVED, RUNNING, State, Worker

RED, GREEN, BLUE = (220, 50, 47), (40, 170, 80), (38, 110, 220)
ORANGE, GREY, LIGHT = (240, 150, 30), (150, 150, 150), (205, 205, 215)
TRAJ_SAFE = (70, 70, 90)
CELL_COLOUR = {"proved": GREEN, "violated": ORANGE, "unknown": GREY, "pending": LIGHT}
UNIT_QUAD = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]], dtype=np.float32)
AMBIENT = float(np.pi)  # flat, unshaded colours under three.js' Lambert 1/pi
QUAD_FACES = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)
MAX_FPS = 10.0
LIVE_FPS = 4.0  # while learning runs unanimated: every frame is a browser re-render that shares the cores with the solver
PAINT_SHARE = 0.2  # the painter sleeps 4x as long as it drew: drawing takes at most a fifth of the time
CELLS_EVERY_S = 0.5  # a running X_I search's cells are redrawn at most this often
MAX_PAUSE_S = 0.3  # ... but the page is never more than this (plus one frame) behind
DEBOUNCE_S = 0.4  # a number box applies this long after the last keystroke
INPUT_QUIET_S = 0.4  # after a control change, live frames wait this long: the page answers the person first
CAMERA = ((0.3, -0.05, 3.3), (0.3, -0.05, 0.0))  # position, look-at: the whole plot, panel on the right
INTERVAL, POINT = "time-interval sets", "time-point sets"


def _symlog(x: np.ndarray) -> np.ndarray:
    return np.sign(x) * np.log10(1.0 + np.abs(x))


def _cell_group(verdict: str) -> str:
    """A cell's colour group from its verdict word, whatever the property kind (``reached`` and
    ``proved`` are green as ``reach-avoid`` is)."""
    return "pending" if verdict == PENDING else verdict_group(verdict)


class _PolygonLayer:
    """Polygons drawn as one mesh each (``/name/step_k``) plus one outline node, updated in place.

    Every polygon is padded to one vertex count so that an update is a single ``vertices``
    message per polygon (plus ``color``/``visible`` when they change).
    """

    def __init__(self, server: viser.ViserServer, name: str, opacity: float, z: float):
        self.server, self.name, self.opacity, self.z = server, name, opacity, z
        self.handles: list[Any] = []
        self.outline = None
        self.pad = 16
        self.polys: list[np.ndarray] = []  # what is drawn, in data coordinates (for picking)
        self.shown = True

    def draw(self, fr: PlotFrame, polys: list[np.ndarray], colours: np.ndarray, visible: bool) -> None:
        scene = self.server.scene
        H = len(polys)
        self.polys = polys
        polys = [p if len(p) else np.repeat(fr.lo[None], 3, axis=0) for p in polys]  # empty: a degenerate point
        K = max([self.pad] + [len(p) for p in polys])
        if K > self.pad:
            self.pad = int(8 * np.ceil(K / 8))
        K = self.pad
        faces = fan_faces(K)
        padded = np.stack([np.vstack([p, np.repeat(p[-1:], K - len(p), axis=0)]) for p in polys]) if H else np.zeros((0, K, 2))
        world = fr.world(padded.reshape(-1, 2)).reshape(H, K, 3)
        world[:, :, 2] = (self.z + 1e-6 * np.arange(H))[:, None]
        visible = visible and self.shown
        for k in range(H):
            colour = tuple(int(c) for c in colours[k])
            if k < len(self.handles):
                h = self.handles[k]
                if h.faces.shape != faces.shape:
                    h.faces = faces
                h.vertices = world[k]
                if tuple(h.color) != colour:
                    h.color = colour
                if h.visible != visible:
                    h.visible = visible
            else:
                self.handles.append(scene.add_mesh_simple(
                    f"/{self.name}/step_{k:03d}", world[k], faces, color=colour, opacity=self.opacity, side="double", visible=visible))
        for h in self.handles[H:]:
            if h.visible:
                h.visible = False
        if H:
            edges = np.stack([world, np.roll(world, -1, axis=1)], axis=2).reshape(-1, 2, 3)
            edges[:, :, 2] = self.z + 0.001
            seg_colours = np.repeat(np.repeat(colours[:H], K, axis=0)[:, None, :], 2, axis=1).astype(np.uint8)
        else:
            edges, seg_colours = np.zeros((1, 2, 3), np.float32), np.zeros((1, 2, 3), np.uint8)
        if self.outline is None:
            self.outline = scene.add_line_segments(f"/{self.name}_outline", edges, seg_colours, thickness=1, thickness_units="screen")
        else:
            self.outline.points = edges
            self.outline.colors = seg_colours
        if self.outline.visible != self.shown:
            self.outline.visible = self.shown

    def reveal(self, upto: int) -> None:
        for h in self.handles[:upto]:
            if not h.visible:
                h.visible = True

    def clear(self) -> None:
        self.polys = []
        for h in self.handles:
            if h.visible:
                h.visible = False
        if self.outline is not None:
            self.outline.points = np.zeros((1, 2, 3), np.float32)
            self.outline.colors = np.zeros((1, 2, 3), np.uint8)

    def set_shown(self, shown: bool) -> None:
        self.shown = shown
        for h in self.handles[: len(self.polys)]:
            h.visible = shown
        if self.outline is not None:
            self.outline.visible = shown


class ViewerApp:
    """GUI, scene drawing and the worker for one viser server."""

    def __init__(self, server: viser.ViserServer, scene_name: str = "acc", metric: str | None = None, animate_s: float = 0.3):
        from scenes import get_scene

        self.server = server
        self._draw_lock = threading.RLock()
        self.animate_s = animate_s
        self.draw_times: list[float] = []
        self._local = threading.local()  # .programmatic: this thread is setting GUI values
        self.last_ack = (0.0, "")
        scene = get_scene(scene_name)
        self.worker = Worker(scene, self, metric, source=scene_name)
        self.interval_layer = _PolygonLayer(server, "flowpipe", 0.45, 0.003)
        self.point_layer = _PolygonLayer(server, "flowpipe_points", 0.25, 0.005)
        self.point_layer.shown = False
        self._static_nodes: list[Any] = []
        self.cell_nodes: dict[str, Any] = {}
        self.trajectory_nodes: dict[str, Any] = {}
        self.dims = tuple(scene.projection)
        self._dims_scene: str | None = None  # the scene whose projection self.dims started from
        self.window: tuple[np.ndarray, np.ndarray] | None = None  # None: the scene's window
        self._drawn: dict[str, Any] = {}
        self._debounce: dict[str, threading.Timer] = {}
        self._requested = 0
        self._served = 0
        self._painting = False
        self._cells_drawn_at = 0.0
        self._wake = threading.Event()
        self._closed = threading.Event()
        self._directions: dict[str, int] = {}
        self.curves: dict[tuple[str, ...], Any] = {}
        self._build_gui()
        self._setup_camera()
        self.on_reset(self.worker.state)
        self._painter = threading.Thread(target=self._paint_loop, name="vitl-painter", daemon=True)
        self._painter.start()
        self.worker.start()

    # ================================================================= GUI
    def _build_gui(self) -> None:
        g = self.server.gui
        st = self.worker.state
        g.configure_theme(control_width="large")
        with g.add_folder("Problem"):
            self.gui_scene = g.add_dropdown("Scene", tuple(sorted(self.worker.sources)), initial_value=st.scene.name)
            self.gui_horizon = g.add_slider("Horizon", min=1, max=self._horizon_max(st), step=1, initial_value=st.horizon)
            self.gui_dims = g.add_dropdown("Projection", self._dim_options(st), initial_value=self._dim_options(st)[0])
        with g.add_folder("Learning"):
            self.gui_metric = g.add_dropdown("Metric", tuple(METRICS), initial_value=st.options.metric)
            self.gui_alpha = g.add_number("Step α (safety)", initial_value=st.options.alpha, min=0.0, step=1e-5)
            self.gui_beta = g.add_number("Step β (goal)", initial_value=st.options.beta, min=0.0, step=1e-5)
            self.gui_lam = g.add_number("Weight λ", initial_value=st.options.lam, min=0.0, step=0.1)
            self.gui_pert = g.add_number("Perturbation range", initial_value=float(np.max(st.options.perturbation)), min=1e-6, step=0.05)
            self.gui_max_step = g.add_number("Max step |Δθ|", initial_value=st.options.max_step or 0.0, min=0.0, step=0.05, hint="0: no cap")
            self.gui_degree = g.add_slider("Bernstein degree", min=1, max=4, step=1, initial_value=2, hint="network controllers only")
            self.gui_max_iter = g.add_slider("Max iterations", min=1, max=1000, step=1, initial_value=st.options.max_iter)
            self.gui_seed = g.add_number("Seed", initial_value=st.options.seed, min=0, step=1, hint="applies at Reset")
        with g.add_folder("Run"):
            self.gui_start = g.add_button("Start", color="green")
            self.gui_pause = g.add_button("Pause", hint="also stops an X_I search")
            self.gui_step = g.add_button("Step")
            self.gui_reset = g.add_button("Reset", color="red", hint="a new run with the settings shown")
            self.gui_defaults = g.add_button("Restore scene defaults", hint="Reset with the scene's own settings")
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
            self.gui_export = g.add_button("Export JSON", hint="the θ shown, with its X_I and 500 simulations")
        self.gui_load = self._add_upload()

        post = self.worker.post

        def run(command):  # an edit still being typed applies before the run it is meant for
            self.flush_edits()
            post(command)

        def searching(_):  # Pause stops the search: enabled now, not when the painter next draws
            self.gui_pause.disabled = False
            post("search_xi", max_depth=int(self.gui_depth.value))

        self.gui_start.on_click(lambda _: (setattr(self.gui_pause, "disabled", False), run("start")))
        self.gui_pause.on_click(lambda _: post("pause"))
        self.gui_step.on_click(lambda _: run("step"))
        self.gui_reset.on_click(lambda _: post("reset"))
        self.gui_defaults.on_click(lambda _: post("defaults"))
        self.gui_search.on_click(searching)
        self.gui_simulate.on_click(lambda _: post("simulate", n=int(self.gui_sim_n.value)))
        self.gui_export.on_click(lambda ev: post("export", client=ev.client))
        self.gui_fit.on_click(lambda _: self.fit())
        self.gui_zoom_x0.on_click(lambda _: self.zoom_to_x0())
        for box, layer in ((self.gui_show_interval, self.interval_layer), (self.gui_show_point, self.point_layer)):
            box.on_update(lambda _, box=box, layer=layer: self._toggle_layer(layer, box.value))
        self.gui_show_traj.on_update(lambda _: self._toggle_nodes(self.trajectory_nodes, self.gui_show_traj.value))
        self.gui_show_cells.on_update(lambda _: self._toggle_nodes(self.cell_nodes, self.gui_show_cells.value))
        self.gui_theta_all.on_update(lambda _: self._request())

        self.gui_scene.on_update(lambda _: self._programmatic or post("problem", scene=self.gui_scene.value))
        self.gui_horizon.on_update(lambda _: self._programmatic or post("problem", horizon=int(self.gui_horizon.value)))
        self.gui_metric.on_update(self._on_metric)
        self._number_boxes = {
            "alpha": self.gui_alpha, "beta": self.gui_beta, "lam": self.gui_lam, "perturbation": self.gui_pert,
            "max_step": self.gui_max_step, "max_iter": self.gui_max_iter, "seed": self.gui_seed,
        }
        # what each box last showed that is dealt with (written by us, or applied): a box showing
        # anything else is being edited, and the painter leaves it alone
        self._settled = {key: h.value for key, h in self._number_boxes.items()}
        for key, handle in self._number_boxes.items():
            handle.on_update(lambda _, key=key: self._on_number(key))
        self.gui_degree.on_update(self._on_degree)
        self.gui_animate.on_update(lambda _: setattr(self, "animate_s", float(self.gui_animate.value)))
        self.gui_timeline.on_update(self._on_timeline)
        self.gui_dims.on_update(self._on_dims)

        @self.server.scene.on_click()
        def _(ev) -> None:
            self._on_scene_click(ev, 1.0)

        @self.server.scene.on_click(modifier="shift")
        def _(ev) -> None:
            self._on_scene_click(ev, 0.5)

        @self.server.scene.on_click(modifier="cmd/ctrl")
        def _(ev) -> None:
            self._on_scene_click(ev, 2.0)

        @self.server.scene.on_rect_select()
        def _(ev) -> None:
            a = self._data_at(ev.client, *ev.screen_min)
            b = self._data_at(ev.client, *ev.screen_max)
            if a is not None and b is not None:
                self.zoom_to(np.minimum(a, b), np.maximum(a, b))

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

    @property
    def _programmatic(self) -> bool:
        return getattr(self._local, "programmatic", False)

    @contextlib.contextmanager
    def _setting_gui(self):
        old = self._programmatic
        self._local.programmatic = True
        try:
            yield
        finally:
            self._local.programmatic = old

    def _on_number(self, key: str) -> None:
        """A number box changed: acknowledge now, apply once the edit has rested ``DEBOUNCE_S``."""
        if self._programmatic:
            return
        old = self._debounce.pop(key, None)
        if old is not None:
            old.cancel()
        label = OPTION_LABELS[key]
        self._ack(f"{label} = {self._number_boxes[key].value} (applying when you stop typing)")
        t = threading.Timer(DEBOUNCE_S, self._apply_number, args=(key,))
        t.daemon = True
        self._debounce[key] = t
        t.start()

    def flush_edits(self) -> None:
        """Apply the number boxes still inside their debounce now."""
        for key, t in list(self._debounce.items()):
            t.cancel()
            self._apply_value(key)
            if self._debounce.get(key) is t:
                del self._debounce[key]

    def _apply_number(self, key: str) -> None:
        try:
            self._apply_value(key)
        finally:
            if self._debounce.get(key) is threading.current_thread():
                del self._debounce[key]
            self._request()

    def _apply_value(self, key: str) -> None:
        """Validate the box's value and post it (the worker checks it against the other settings)."""
        v = self._number_boxes[key].value
        self._settled[key] = v
        try:
            if key in ("max_iter", "seed"):
                v = int(round(float(v)))
            elif key == "max_step":
                v = float(v) if v and float(v) > 0 else None
            else:
                v = float(v)
        except (TypeError, ValueError):
            self.on_message(self.worker.state, "Invalid setting", f"{OPTION_LABELS[key]}: {v!r} is not a number.", "error")
            return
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
        if self._programmatic or self.gui_metric.value == self.worker.state.options.metric:
            return
        self.worker.post("options", metric=self.gui_metric.value)
        self._ack(f"metric = {self.gui_metric.value} with the scene's step lengths for it: applies at the next iteration")

    def _on_degree(self, _) -> None:
        if self._programmatic:
            return
        if self.gui_degree.disabled:
            self._request()  # a disabled control changes nothing; the painter puts the value back
            return
        d = int(self.gui_degree.value)
        self.worker.post("verifier", network_degree=d)
        self._ack(f"Bernstein degree = {d}: applies at the next iteration")

    def _on_timeline(self, _) -> None:
        if not self._programmatic:
            self.worker.post("show", index=int(self.gui_timeline.value))

    def _on_dims(self, _) -> None:
        if self._programmatic:
            return
        names = self.worker.state.scene.problem.system.state_names
        pick = self.gui_dims.value.split(" / ")
        self.worker.post("reset_view", dims=(names.index(pick[0]), names.index(pick[1])))

    def _ack(self, text: str) -> None:
        """Immediate acknowledgement of a control change (the worker applies it)."""
        self.last_ack = (time.perf_counter(), text)
        self.gui_ack.content = f"*{text}*"

    @staticmethod
    def _horizon_max(st: State) -> int:
        """The horizon slider reaches 400 periods, or twice the scene's own (CartPole has 500)."""
        return max(400, 2 * st.scene.problem.horizon)

    @staticmethod
    def _dim_options(st: State) -> tuple[str, ...]:
        """Every pair of states, the scene's own projection first (the one its field plots)."""
        names = st.scene.problem.system.state_names
        i, j = st.scene.projection
        first = f"{names[i]} / {names[j]}"
        return (first,) + tuple(o for o in (f"{a} / {b}" for a, b in combinations(names, 2)) if o != first)

    def _setup_camera(self) -> None:
        # A flat plot needs no image-based lighting; without it the first frame in a
        # software-rendered browser comes ~4 s sooner (no environment-map prefiltering).
        self.server.scene.configure_environment_map(hdri=None)
        self.server.scene.configure_default_lights(enabled=False)
        self.server.scene.add_light_ambient("/light", color=(255, 255, 255), intensity=AMBIENT)
        cam = self.server.initial_camera
        cam.position, cam.look_at = CAMERA
        cam.up = (0.0, 1.0, 0.0)
        cam.fov = 0.7

        @self.server.on_client_connect
        def _(client: viser.ClientHandle) -> None:
            self._home_camera(client)

            @client.camera.on_update
            def _(cam) -> None:
                self._keep_flat(cam)

    @staticmethod
    def _home_camera(client) -> None:
        client.camera.position, client.camera.look_at = CAMERA
        client.camera.up_direction = (0.0, 1.0, 0.0)

    @staticmethod
    def _keep_flat(cam) -> None:
        """The plot is 2-D: a camera turned off the straight-down view (viser's arrow keys
        rotate it) is put back above the point it looks at, at the same distance."""
        w, x, y, z = (float(c) for c in cam.wxyz)
        forward_z = 1 - 2 * (x * x + y * y)  # z component of the camera's +z axis in the world
        if forward_z < -0.99999:
            return
        look = np.asarray(cam.look_at, dtype=float)
        dist = max(float(np.linalg.norm(np.asarray(cam.position) - look)), 1e-3)
        cam.position = (look[0], look[1], dist)
        cam.look_at = (look[0], look[1], 0.0)
        cam.up_direction = (0.0, 1.0, 0.0)

    # ======================================================== navigation
    def _data_at(self, client, u: float, v: float) -> np.ndarray | None:
        cam = client.camera
        try:
            aspect = cam.image_width / max(cam.image_height, 1) if cam.image_height else 1400 / 900
            w = screen_to_plane(u, v, cam.position, cam.wxyz, cam.fov, aspect)
        except AssertionError:  # no camera state from this client yet
            return None
        return None if w is None else self.frame.data(w)[0]

    def _on_scene_click(self, ev, zoom: float) -> None:
        p = self._data_at(ev.client, *ev.screen_pos)
        if p is None:
            return
        if zoom == 1.0:
            self.gui_pick.content = self.pick(p)
        else:
            lo, hi = self.frame.lo, self.frame.hi
            half = 0.5 * (hi - lo) * zoom
            self.zoom_to(p - half, p + half)

    def zoom_to(self, lo, hi) -> None:
        """Show the data window ``[lo, hi]`` (in the projection's two coordinates)."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi - lo > 1e-12)):
            return
        with self._draw_lock:
            self.window = (lo, hi)
            self._drawn.clear()
        self._request()

    def fit(self) -> None:
        """Window = the sets and the shown flowpipe (its finite part, at most 20x the scene's window)."""
        st = self.worker.state
        lo, hi = self._scene_window(st)
        rec = st.current
        if rec is not None and rec.flowpipe is not None:
            pts = np.concatenate([p for p in flowpipe_polygons(rec.flowpipe, "interval", self.dims) if len(p)] or [lo[None]])
            pts = pts[np.all(np.isfinite(pts), axis=1)]
            ext = hi - lo
            pts = np.clip(pts, lo - 10 * ext, hi + 10 * ext)
            lo, hi = np.minimum(lo, pts.min(axis=0)), np.maximum(hi, pts.max(axis=0))
            pad = 0.04 * (hi - lo)
            lo, hi = lo - pad, hi + pad
        for client in self.server.get_clients().values():
            self._home_camera(client)
        self.zoom_to(lo, hi)

    def zoom_to_x0(self) -> None:
        lo, hi = self.worker.state.problem.x0.bounds()
        i, j = self.dims
        lo, hi = lo[[i, j]], hi[[i, j]]
        pad = 0.08 * np.maximum(hi - lo, 1e-9)
        for client in self.server.get_clients().values():
            self._home_camera(client)
        self.zoom_to(lo - pad, hi + pad)

    def pick(self, p) -> str:
        """What lies under the data point ``p``: flowpipe periods (of the θ shown) and the X_I cell."""
        st = self.worker.state
        rec = st.current
        lines = [f"**At** ({p[0]:.4g}, {p[1]:.4g})"]
        if rec is not None and rec.flowpipe is not None:
            fp = rec.flowpipe
            for layer, what in ((self.interval_layer, "period"), (self.point_layer, "step")):
                if not layer.shown or not layer.polys:
                    continue
                hits = [k for k, poly in enumerate(layer.polys) if in_convex(poly, p)]
                if not hits:
                    continue
                k = hits[0]
                more = f" ({len(hits)} sets here: {hits[0]}–{hits[-1]})" if len(hits) > 1 else ""
                if what == "period":
                    meets = bool(fp.meets_unsafe[k]) if fp.meets_unsafe is not None else None
                    lines.append(f"**Period {k}**: t ∈ [{k * fp.period:.4g}, {(k + 1) * fp.period:.4g}]"
                                 f"{'' if meets is None else ', meets X_u: ' + ('**yes**' if meets else 'no')}{more}")
                else:
                    lines.append(f"**Time-point set {k}**: t = {k * fp.period:.4g}{more}")
        part = st.partition
        if part is not None and self.gui_show_cells.value:
            i, j = self.dims
            for c in part.cells:
                if np.all(c.box.lo[[i, j]] <= p) and np.all(p <= c.box.hi[[i, j]]):
                    box = " × ".join(f"[{a:.4g}, {b:.4g}]" for a, b in zip(c.box.lo, c.box.hi))
                    lines.append(f"**X_I cell** {box}: **{c.verdict}** (depth {c.depth})")
                    break
        if len(lines) == 1:
            lines.append("nothing drawn here")
        return "  \n".join(lines)

    def _toggle_layer(self, layer: _PolygonLayer, shown: bool) -> None:
        with self._draw_lock:
            layer.set_shown(shown)
            self._drawn.pop("record", None)
        self._request()

    def _toggle_nodes(self, nodes: dict, shown: bool) -> None:
        with self._draw_lock:
            for h in nodes.values():
                h.visible = shown

    # ============================================================ drawing
    def _scene_window(self, st: State) -> tuple[np.ndarray, np.ndarray]:
        p = st.scene.problem
        sets = [s for s in (p.x0, p.goal, p.unsafe_bounded) if s is not None]
        return scene_window(sets, self.dims)

    def _draw_static(self, st: State) -> None:
        """Axes, tick labels, axis names and the unsafe / goal / initial sets, clipped to the window."""
        scene = self.server.scene
        for h in self._static_nodes:
            h.remove()
        self._static_nodes = []
        lo, hi = self.window if self.window is not None else self._scene_window(st)
        self.frame = fr = PlotFrame(lo, hi)
        p = st.scene.problem
        window = (fr.lo, fr.hi)
        segs, labels = fr.axes()
        self._static_nodes.append(scene.add_line_segments("/axes/frame", fr.world_segments(segs, 0.002), (60, 60, 60), thickness=2, thickness_units="screen"))
        for k, (text, pos, anchor) in enumerate(labels):
            self._static_nodes.append(scene.add_label(f"/axes/ticks/t{k:02d}", text, position=fr.world(pos)[0], anchor=anchor, font_screen_scale=0.8))
        names = p.system.labels
        i, j = self.dims
        mid = 0.5 * (fr.lo + fr.hi)
        below = fr.lo[1] - 0.08 * (fr.hi[1] - fr.lo[1])
        left = fr.lo[0] - 0.09 * (fr.hi[0] - fr.lo[0])
        self._static_nodes.append(scene.add_label("/axes/xlabel", names[i], position=fr.world([mid[0], below])[0], anchor="top-center"))
        self._static_nodes.append(scene.add_label("/axes/ylabel", names[j], position=fr.world([left, mid[1]])[0], anchor="center-right"))
        for name, s, colour, z in (("unsafe", p.unsafe, RED, 0.001), ("goal", p.goal, GREEN, 0.0012), ("x0", p.x0, BLUE, 0.0014)):
            if s is None:
                continue
            poly = clip_polygons([polygon(s, self.dims, window)], window)[0]
            if len(poly) < 3:
                continue
            self._static_nodes.append(
                scene.add_mesh_simple(f"/sets/{name}", fr.world(poly, z), fan_faces(len(poly)), color=colour, opacity=0.25, side="double")
            )
            self._static_nodes.append(
                scene.add_line_segments(f"/sets/{name}_outline", fr.world_segments(closed_edges(poly), z + 1e-4), colour, thickness=2, thickness_units="screen")
            )

    def _draw_flowpipe(self, rec: Iteration | None, reveal: bool = False) -> None:
        """The flowpipe of ``rec`` (both layers), clipped to the plot; hidden when ``rec`` has none."""
        t0 = time.perf_counter()
        fr = self.frame
        if rec is None or rec.flowpipe is None:
            self.interval_layer.clear()
            self.point_layer.clear()
            self.gui_view.content = ""
            return
        fp = rec.flowpipe
        H = fp.horizon
        window = (fr.lo, fr.hi)
        colours = time_colours(max(H + 1, 1))
        flags = fp.meets_unsafe if fp.meets_unsafe is not None else np.zeros(H, bool)
        with self.server.atomic():
            raw = flowpipe_polygons(fp, "interval", self.dims)
            polys = clip_polygons(raw, window)
            per_set = np.where(flags[:, None], np.array(RED), colours[:H]).astype(np.uint8)
            self.interval_layer.draw(fr, polys, per_set, visible=not reveal)
            if self.point_layer.shown:
                pts = clip_polygons(flowpipe_polygons(fp, "point", self.dims), window)
                self.point_layer.draw(fr, pts, colours[: H + 1], visible=not reveal)
            else:
                self.point_layer.clear()
        outside = sum(1 for r, c in zip(raw, polys) if len(r) and (len(c) == 0 or not np.allclose(r.min(0), c.min(0)) or not np.allclose(r.max(0), c.max(0))))
        self.gui_view.content = (f"**{outside} of {H} periods leave the window**: press *Fit* to see all of the flowpipe."
                                 if outside else "")
        self.draw_times.append(time.perf_counter() - t0)
        del self.draw_times[:-1000]
        if reveal:
            self._reveal(H)

    def _reveal(self, H: int) -> None:
        """Show the periods in time order over ``animate_s`` seconds (stops early for new commands)."""
        chunks = int(min(H, max(2, self.animate_s * 30)))
        bounds = np.linspace(0, H, chunks + 1).astype(int)
        layers = [self.interval_layer] + ([self.point_layer] if self.point_layer.shown else [])
        for b in bounds[1:]:
            with self.server.atomic():
                for layer in layers:
                    layer.reveal(b)
            if self.worker.has_pending():
                break
            time.sleep(self.animate_s / chunks)
        with self.server.atomic():
            for layer in layers:
                layer.reveal(len(layer.polys))

    def _draw_partition(self, part: Partition | None) -> None:
        """X_I cells by verdict (pending cells of a running search light grey), clipped to the plot."""
        fr = self.frame
        scene = self.server.scene
        i, j = self.dims
        groups: dict[str, list] = {k: [] for k in CELL_COLOUR}
        for c in part.cells if part is not None else []:
            groups[_cell_group(c.verdict)].append(c.box)
        with self.server.atomic():
            for key, boxes in groups.items():
                old = self.cell_nodes.pop(key, None)
                if old is not None:
                    old.remove()
                if not boxes:
                    continue
                lo = np.maximum(np.array([b.lo[[i, j]] for b in boxes]), fr.lo)
                hi = np.minimum(np.array([b.hi[[i, j]] for b in boxes]), fr.hi)
                inside = np.all(hi > lo, axis=1)
                if not inside.any():
                    continue
                lo, hi = lo[inside], hi[inside]
                centre = fr.world(0.5 * (lo + hi), 0.006)
                size = (hi - lo) * fr.scale * 0.97
                scales = np.column_stack([size, np.ones(len(size))]).astype(np.float32)
                n = len(lo)
                self.cell_nodes[key] = scene.add_batched_meshes_simple(
                    f"/partition/{key}",
                    UNIT_QUAD,
                    QUAD_FACES,
                    batched_wxyzs=np.tile([1.0, 0, 0, 0], (n, 1)),
                    batched_positions=centre,
                    batched_scales=scales,
                    batched_colors=np.tile(np.array(CELL_COLOUR[key], np.uint8), (n, 1)),
                    opacity=0.6,
                    side="double",
                    lod="off",
                    visible=self.gui_show_cells.value,
                )

    def _draw_simulation(self, sim: SimulationResult | None) -> None:
        """Trajectories (unsafe ones red), clipped to the plot like the flowpipe."""
        fr = self.frame
        i, j = self.dims
        with self.server.atomic():
            for key in ("safe", "unsafe"):
                old = self.trajectory_nodes.pop(key, None)
                if old is not None:
                    old.remove()
            if sim is None:
                return
            samples = sim.trajectories.states[:, :: max(1, sim.trajectories.substeps // 4)][:, :, [i, j]]
            for key, mask, colour in (("safe", sim.safe, TRAJ_SAFE), ("unsafe", ~sim.safe, RED)):
                if not mask.any():
                    continue
                tr = samples[mask]
                seg = clip_segments(np.stack([tr[:, :-1], tr[:, 1:]], axis=2).reshape(-1, 2, 2), fr.lo, fr.hi)
                if not len(seg):
                    continue
                self.trajectory_nodes[key] = self.server.scene.add_line_segments(
                    f"/simulation/{key}", fr.world_segments(seg, 0.008), colour, thickness=1, thickness_units="screen",
                    visible=self.gui_show_traj.value,
                )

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
        return self._served >= self._requested and not self._painting and not self._wake.is_set() and not self._debounce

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
        with self._draw_lock:
            if max(self.dims) >= st.scene.problem.system.n:
                # the worker has switched scenes and on_reset has not run yet: never index a
                # 2-state scene's sets at a 4-state one's x3 / x4 (on_reset then sets the dropdown)
                self.dims = tuple(st.scene.projection)
                self.window = None
            if d.get("static") is not st.scene or "frame" not in d:
                self._draw_static(st)
                d.clear()
                d["static"], d["frame"] = st.scene, True
            if d.get("record", 0) is not rec or reveal:
                self._draw_flowpipe(rec, reveal)
                d["record"] = rec
            if d.get("partition", 0) is not part:
                now = time.perf_counter()
                if search is not None and search.state == "searching" and now - self._cells_drawn_at < CELLS_EVERY_S:
                    self._wake.set()  # a running search's cells at most every CELLS_EVERY_S: the page stays responsive
                else:
                    self._draw_partition(part)
                    d["partition"] = part
                    self._cells_drawn_at = now
            if d.get("sim", 0) is not sim:
                self._draw_simulation(sim)
                d["sim"] = sim
            key = (n, id(history[-1]) if history else None)
            if d.get("curves") != key:
                self._draw_curves(history)
                d["curves"] = key
            with self._setting_gui():
                self.gui_timeline.max = max(1, n - 1)
                self.gui_timeline.value = min(shown, max(1, n - 1))
                self.gui_timeline.disabled = n < 2
                self._sync_controls(st)
            self._status(st, rec, search, sim, shown, n)

    def _sync_controls(self, st: State) -> None:
        """The boxes show the values in use (an edit being typed is left alone)."""
        o = st.options
        values = {"alpha": o.alpha, "beta": o.beta, "lam": o.lam, "perturbation": float(np.max(o.perturbation)),
                  "max_step": o.max_step or 0.0, "max_iter": o.max_iter, "seed": st.pending.get("seed", o.seed)}
        # while a posted value waits in the worker's queue the boxes are left alone: putting the
        # value still in use back would undo the user's edit (the worker's answer redraws them)
        waiting = self.worker.has_pending()
        for key, handle in self._number_boxes.items():
            if not waiting and key not in self._debounce and handle.value != values[key] and handle.value == self._settled[key]:
                handle.value = values[key]
                self._settled[key] = handle.value
        if self.gui_metric.value != o.metric:
            self.gui_metric.value = o.metric
        network = bool(st.scene.template.is_network)
        if self.gui_degree.disabled == network:
            self.gui_degree.disabled = not network
        deg = getattr(getattr(st.verify_options, "abstraction", None), "degree", None)
        deg = 2 if deg is None else int(np.max(deg))
        if self.gui_degree.value != deg:
            self.gui_degree.value = deg

    # ======================================================= Listener API
    def on_reset(self, st: State) -> None:
        with self._draw_lock:
            new_scene = st.scene.name != self._dims_scene
            if new_scene:  # a new scene opens at its projection; a Reset keeps the one chosen
                self.dims, self._dims_scene = tuple(st.scene.projection), st.scene.name
            self.window = None
            with self._setting_gui():
                self.gui_scene.value = st.scene.name
                self.gui_horizon.max = max(self.gui_horizon.max, self._horizon_max(st))
                self.gui_horizon.value = st.horizon
                if new_scene:
                    opts = self._dim_options(st)
                    self.gui_dims.options = opts
                    self.gui_dims.value = opts[0]
                    self.gui_dims.disabled = len(opts) == 1
                self.gui_depth.value = st.scene.partition_options.max_depth
            self.gui_legend.content = self._legend(st)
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
        with self._draw_lock:
            if dims is not None and dims != self.dims and max(dims) < st.scene.problem.system.n:
                self.dims = dims  # (a projection posted for the scene before a switch is dropped)
                self.window = None
            self._drawn.clear()
        self._request()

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
        self.gui_status.content = self.status_text(st)
        self.gui_theta.content = self.theta_text(rec.theta if rec is not None else self.worker.learner.theta, self.gui_theta_all.value)
        label = f"iteration {rec.index}" if rec is not None else "θ_0"
        if search is None:
            self.gui_xi.content = f"*No X_I search for {label} yet.*"
        else:
            part = search.partition
            counts = ", ".join(f"{v} {k}" for k, v in sorted(part.counts().items()))
            what = {"searching": f"searching… round {part.depth}: {search.cells_done}/{search.cells_round} cells",
                    "cancelled": f"cancelled after round {part.depth}", "done": f"depth {part.depth}"}[search.state]
            self.gui_xi.content = (f"**X_I for {label}**: proved fraction **{part.proved_fraction:.3f}** "
                                   f"({len(part.cells)} cells: {counts}) — {what}")
        if sim is None:
            self.gui_sim.content = f"*No simulations of {label} yet.*"
        else:
            self.gui_sim.content = (f"**Simulations of {label}** ({sim.safe.size} runs): safe rate **{100 * sim.safe_rate:.1f} %**, "
                                    f"goal rate **{100 * sim.goal_rate:.1f} %**")
        if search is not None and search.state == "searching":
            done = search.cells_done / max(search.cells_round, 1)
            self.gui_progress.value = 100.0 * min(1.0, (search.partition.depth + done) / (self.gui_depth.value + 1))
        elif st.history:
            frac = (st.history[-1].index + 1) / (st.options.max_iter + 1)
            self.gui_progress.value = 100.0 if st.status == PROVED else 100.0 * min(1.0, frac)
        else:
            self.gui_progress.value = 0.0
        busy = bool(st.busy) or (search is not None and search.state == "searching")
        self.gui_progress.animated = st.status == RUNNING or busy
        self.gui_start.disabled = st.status == RUNNING
        self.gui_pause.disabled = st.status != RUNNING and not busy

    @staticmethod
    def theta_text(theta, whole: bool = False) -> str:
        """θ summarised: its size, norm and first entries (all of them when ``whole``)."""
        t = np.asarray(theta, dtype=float).reshape(-1)
        if whole or t.size <= 6:
            return f"**θ** ({t.size}) = [{', '.join(f'{x:.4g}' for x in t)}]"
        head = ", ".join(f"{x:.4g}" for x in t[:4])
        return f"**θ**: {t.size} entries, ‖θ‖ = {np.linalg.norm(t):.4g}, [{head}, …, {t[-1]:.4g}]"

    @staticmethod
    def status_text(st: State) -> str:
        lines = [f"**Status**: {st.status}" + (f" — {st.error}" if st.status == ERROR else "")
                 + (f" — phase: {st.phase}" if st.phase else "")]
        if st.busy:
            lines.append(f"**Busy**: {st.busy}")
        if st.pending:
            lines.append(f"**Reset to apply**: {', '.join(f'{k} = {v}' for k, v in st.pending.items())}")
        if st.loaded_from:
            lines.append(f"**Loaded** from {st.loaded_from}")
        cur = st.current
        if cur is None:
            lines.append(f"Scene **{st.scene.name}**, horizon {st.horizon}, metric {st.options.metric}: press Start or Step.")
            return "  \n".join(lines)
        metrics = ", ".join(f"{k} = {v:.4g}" for k, v in cur.values.items())
        lines.append(f"**Iteration** {cur.index}" + ("" if st.shown < 0 else f" (of {st.history[-1].index})"))
        if metrics:
            lines.append(f"**Metrics**: {metrics}")
        if cur.flowpipe is None:
            lines.append("**Verdict**: verifying this θ…")
        else:
            lines.append(f"**Verdict**: {cur.verdict.kind} — {cur.verdict.reason}")
            lines.append(f"**Time per iteration**: {1e3 * cur.time_s:.1f} ms")
        return "  \n".join(lines)

    def _direction(self, st: State, key: str) -> int:
        """+1 when a larger value of ``key`` is better, -1 when smaller is (from the metric's scores)."""
        if not self._directions:
            for name in METRICS:
                try:
                    m = make_metric(name, st.scene.problem)
                except ValueError:
                    continue
                for k in m.keys:
                    probe = {kk: 0.0 for kk in m.keys} | {k: 1.0}
                    self._directions[k] = 1 if sum(m.scores(probe)) > 0 else -1
        return self._directions.get(key, 1)

    def _draw_curves(self, history: list[Iteration]) -> None:
        """One plot per set of metric values recorded (a hybrid run's phases record different ones)."""
        st = self.worker.state
        groups: dict[tuple[str, ...], list[Iteration]] = {}
        for r in history:
            if r.values:
                groups.setdefault(tuple(r.values), []).append(r)
        for keys, h in self.curves.items():
            if keys not in groups and h.visible:
                h.visible = False
        for keys, recs in groups.items():
            x = np.array([r.index for r in recs], dtype=float)
            ys = [_symlog(np.array([r.values[k] for r in recs], dtype=float)) for k in keys]
            h = self.curves.get(keys)
            if h is None:
                with self.gui_status_folder:
                    colours = ("red", "green", "blue", "orange")
                    series = [viser.uplot.Series(label="iteration")] + [
                        viser.uplot.Series(label=f"{k} ({'↑' if self._direction(st, k) > 0 else '↓'} better)", stroke=colours[i % 4], width=2)
                        for i, k in enumerate(keys)
                    ]
                    h = self.server.gui.add_uplot(
                        data=(x, *ys), series=tuple(series),
                        title=f"{', '.join(keys)}: sign · log10(1 + |x|)",
                        scales={"x": viser.uplot.Scale(time=False)}, aspect=1.6,
                    )
                self.curves[keys] = h
            else:
                h.data = (x, *ys)
                if not h.visible:
                    h.visible = True

    def _legend(self, st: State) -> str:
        """Colour key of the plot, with the flowpipe's time scale as a colour bar."""
        H = st.horizon
        period = st.scene.problem.system.period
        stops = ", ".join(f"{rgb_css(c)} {100 * k / 16:.2f}%" for k, c in enumerate(time_colours(17)))  # linear in time

        def chip(c, text):
            return f'<span style="display:inline-block;width:0.9em;height:0.9em;background:{rgb_css(c)};opacity:0.8"></span> {text}'

        rows = [
            " &nbsp; ".join([chip(RED, "unsafe X_u"), chip(GREEN, "goal X_g"), chip(BLUE, "initial X_0")]),
            " &nbsp; ".join([chip(CELL_COLOUR["proved"], "X_I cell proved"), chip(ORANGE, "violated"),
                             chip(GREY, "unknown"), chip(LIGHT, "not yet verified")]),
            " &nbsp; ".join([chip(TRAJ_SAFE, "trajectory"), chip(RED, "unsafe trajectory / period meeting X_u")]),
            f'flowpipe period (time): <div style="height:0.8em;background:linear-gradient(to right, {stops})"></div>'
            f'<div style="display:flex;justify-content:space-between;font-size:0.8em"><span>0 (0 s)</span>'
            f'<span>{H // 2} ({H // 2 * period:.3g} s)</span><span>{H} ({H * period:.3g} s)</span></div>',
            "*Drag: zoom to a box · shift+click: zoom in · ctrl+click: zoom out · right-drag: pan · wheel: zoom · click: inspect*",
        ]
        return "  \n".join(rows)

    def close(self) -> None:
        self._closed.set()
        self._wake.set()
        for t in list(self._debounce.values()):
            t.cancel()
        self.worker.stop()
        if self._painter.is_alive():
            self._painter.join(5.0)
