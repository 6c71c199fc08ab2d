"""The vitl viewer: a viser app that animates verification-in-the-loop learning live.

Layout follows viser's examples (docs/design.md, principle 10): a typed :func:`main`, GUI
handles named ``gui_*``, scene nodes named by path (``/sets/unsafe``,
``/flowpipe/step_007``), callbacks that only post commands to the
:class:`~vitl_viz.worker.Worker`, scene updates batched in ``server.atomic()`` and
handles mutated in place.  Everything drawn comes from the engine's exports
(:mod:`engine.geometry`, flowpipe records); the app holds no math of its own.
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
from engine.metrics import METRICS
from engine.reach import REACH_AVOID, UNSAFE
from engine.simulate import SimulationResult

from .plot import PlotFrame, closed_edges, fan_faces, time_colours
from .worker import ERROR, PROVED, RUNNING, State, Worker

RED, GREEN, BLUE = (220, 50, 47), (40, 170, 80), (38, 110, 220)
ORANGE, GREY = (240, 150, 30), (150, 150, 150)
VERDICT_COLOUR = {REACH_AVOID: GREEN, UNSAFE: ORANGE}
UNIT_QUAD = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]], dtype=np.float32)
AMBIENT = float(np.pi)  # flat, unshaded colours under three.js' Lambert 1/pi
QUAD_FACES = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)


def _symlog(x: np.ndarray) -> np.ndarray:
    return np.sign(x) * np.log10(1.0 + np.abs(x))


class ViewerApp:
    """GUI, scene drawing and the worker for one viser server."""

    def __init__(self, server: viser.ViserServer, scene_name: str = "acc", metric: str | None = None, animate_s: float = 0.3):
        from scenes import get_scene

        self.server = server
        self._draw_lock = threading.RLock()
        self.animate_s = animate_s
        self.draw_times: list[float] = []
        self._programmatic = False
        scene = get_scene(scene_name)
        self.worker = Worker(scene, self, metric, source=scene_name)
        self._flow_handles: list[Any] = []
        self._flow_outline = None
        self._pad = 16
        self._static_nodes: list[Any] = []
        self._partition_nodes: dict[str, Any] = {}
        self._sim_nodes: dict[str, Any] = {}
        self.dims = (0, 1)
        self._build_gui()
        self._setup_camera()
        self.on_reset(self.worker.state)
        self.on_status(self.worker.state)
        self.worker.start()

    # ================================================================= GUI
    def _build_gui(self) -> None:
        g = self.server.gui
        st = self.worker.state
        g.configure_theme(control_width="large")
        with g.add_folder("Problem"):
            self.gui_scene = g.add_dropdown("Scene", tuple(sorted(self.worker.sources)), initial_value=st.scene.name)
            self.gui_horizon = g.add_slider("Horizon", min=1, max=400, step=1, initial_value=st.horizon)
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
            self.gui_seed = g.add_number("Seed", initial_value=st.options.seed, min=0, step=1)
        with g.add_folder("Run"):
            self.gui_start = g.add_button("Start", color="green")
            self.gui_pause = g.add_button("Pause")
            self.gui_step = g.add_button("Step")
            self.gui_reset = g.add_button("Reset", color="red")
            self.gui_animate = g.add_slider("Animation (s per iteration)", min=0.0, max=2.0, step=0.05, initial_value=self.animate_s)
            self.gui_timeline = g.add_slider("Iteration shown", min=0, max=1, step=1, initial_value=0, disabled=True)
        with g.add_folder("Status"):
            self.gui_progress = g.add_progress_bar(0.0, animated=False)
            self.gui_status = g.add_markdown("")
            self.gui_curves = g.add_uplot(
                data=(np.zeros(1), np.zeros(1), np.zeros(1)),
                series=(
                    viser.uplot.Series(label="iteration"),
                    viser.uplot.Series(label="safety", stroke="red", width=2),
                    viser.uplot.Series(label="goal", stroke="green", width=2),
                ),
                title="metrics (sign · log10(1 + |x|))",
                scales={"x": viser.uplot.Scale(time=False)},
                aspect=1.6,
            )
        with g.add_folder("X_I and simulation"):
            self.gui_depth = g.add_slider("X_I max depth", min=0, max=12, step=1, initial_value=self.worker.state.scene.partition_options.max_depth)
            self.gui_search = g.add_button("Search X_I")
            self.gui_sim_n = g.add_slider("Simulations", min=1, max=1000, step=1, initial_value=100)
            self.gui_simulate = g.add_button("Simulate")
            self.gui_xi_status = g.add_markdown("")
        with g.add_folder("Result"):
            self.gui_export = g.add_button("Export JSON")
            self.gui_load = g.add_upload_button("Load result", mime_type="application/json")

        post = self.worker.post
        self.gui_start.on_click(lambda _: post("start"))
        self.gui_pause.on_click(lambda _: post("pause"))
        self.gui_step.on_click(lambda _: post("step"))
        self.gui_reset.on_click(lambda _: post("reset"))
        self.gui_search.on_click(lambda _: post("search_xi", max_depth=int(self.gui_depth.value)))
        self.gui_simulate.on_click(lambda _: post("simulate", n=int(self.gui_sim_n.value)))
        self.gui_export.on_click(lambda ev: post("export", client=ev.client))

        @self.gui_load.on_upload
        def _(ev) -> None:
            f = self.gui_load.value
            post("load", name=f.name, content=f.content)

        self.gui_scene.on_update(lambda _: self._programmatic or post("problem", scene=self.gui_scene.value))
        self.gui_horizon.on_update(lambda _: self._programmatic or post("problem", horizon=int(self.gui_horizon.value)))
        self.gui_metric.on_update(self._on_metric)
        for handle, key in (
            (self.gui_alpha, "alpha"),
            (self.gui_beta, "beta"),
            (self.gui_lam, "lam"),
            (self.gui_pert, "perturbation"),
            (self.gui_max_step, "max_step"),
            (self.gui_max_iter, "max_iter"),
            (self.gui_seed, "seed"),
        ):
            handle.on_update(self._option_callback(handle, key))
        self.gui_degree.on_update(self._on_degree)
        self.gui_animate.on_update(lambda _: setattr(self, "animate_s", float(self.gui_animate.value)))
        self.gui_timeline.on_update(self._on_timeline)
        self.gui_dims.on_update(self._on_dims)

    def _option_callback(self, handle, key: str):
        def cb(_):
            if self._programmatic:
                return
            v = handle.value
            if key in ("max_iter", "seed"):
                v = int(v)
            elif key == "max_step":
                v = float(v) if v and v > 0 else None
            else:
                v = float(v)
            self.worker.post("options", **{key: v})
            self._ack(f"{handle.label} = {v}: applies at the next iteration")

        return cb

    def _on_metric(self, _) -> None:
        if self._programmatic:
            return
        self.worker.post("options", metric=self.gui_metric.value)
        self._ack(f"metric = {self.gui_metric.value}: applies at the next iteration")

    def _on_degree(self, _) -> None:
        if self._programmatic:
            return
        d = int(self.gui_degree.value)
        self.worker.post("verifier", bernstein_degree=d)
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
        self.gui_xi_status.content = f"*{text}*"

    @staticmethod
    def _dim_options(st: State) -> tuple[str, ...]:
        names = st.scene.problem.system.state_names
        return tuple(f"{a} / {b}" for a, b in combinations(names, 2))

    def _setup_camera(self) -> None:
        # A flat plot needs no image-based lighting; without it the first frame in a
        # software-rendered browser comes ~4 s sooner (no environment-map prefiltering).
        self.server.scene.configure_environment_map(hdri=None)
        self.server.scene.configure_default_lights(enabled=False)
        self.server.scene.add_light_ambient("/light", color=(255, 255, 255), intensity=AMBIENT)
        cam = self.server.initial_camera
        cam.position = (0.3, -0.05, 3.3)
        cam.look_at = (0.3, -0.05, 0.0)
        cam.up = (0.0, 1.0, 0.0)
        cam.fov = 0.7

        @self.server.on_client_connect
        def _(client: viser.ClientHandle) -> None:
            client.camera.position = (0.3, -0.05, 3.3)
            client.camera.look_at = (0.3, -0.05, 0.0)
            client.camera.up_direction = (0.0, 1.0, 0.0)

    # ============================================================ drawing
    def _frame(self, st: State) -> PlotFrame:
        p = st.scene.problem
        sets = [s for s in (p.x0, p.goal, p.unsafe_bounded) if s is not None]
        lo, hi = scene_window(sets, self.dims)
        return PlotFrame(lo, hi)

    def _draw_static(self, st: State) -> None:
        """Axes, tick labels, axis names and the unsafe / goal / initial sets."""
        scene = self.server.scene
        for h in self._static_nodes:
            h.remove()
        self._static_nodes = []
        self.frame = fr = self._frame(st)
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
            poly = polygon(s, self.dims, window) if s is not None else ()
            if len(poly) < 3:
                continue
            self._static_nodes.append(
                scene.add_mesh_simple(f"/sets/{name}", fr.world(poly, z), fan_faces(len(poly)), color=colour, opacity=0.25, side="double")
            )
            self._static_nodes.append(
                scene.add_line_segments(f"/sets/{name}_outline", fr.world_segments(closed_edges(poly), z + 1e-4), colour, thickness=2, thickness_units="screen")
            )

    def _draw_flowpipe(self, record: Iteration) -> None:
        """Update the per-period meshes in place; reveal them step by step.

        Every polygon is padded to one vertex count so that an update is a single
        ``vertices`` message per period (plus ``color``/``visible`` when they change).
        """
        t0 = time.perf_counter()
        fp = record.flowpipe
        fr = self.frame
        H = fp.horizon
        # Clipped to the plot: a diverging flowpipe must not paint over the whole view.
        polys = clip_polygons(flowpipe_polygons(fp, "interval", self.dims), (fr.lo, fr.hi))
        polys = [p if len(p) else np.repeat(fr.lo[None], 3, axis=0) for p in polys]  # empty: a degenerate point
        colours = time_colours(max(H, 1))
        flags = fp.meets_unsafe if fp.meets_unsafe is not None else np.zeros(H, bool)
        scene = self.server.scene
        reveal = self.animate_s > 0 and H > 1
        K = max([self._pad] + [len(p) for p in polys])
        if K > self._pad:
            self._pad = int(8 * np.ceil(K / 8))
        K = self._pad
        faces = fan_faces(K)
        padded = np.stack([np.vstack([p, np.repeat(p[-1:], K - len(p), axis=0)]) for p in polys]) if H else np.zeros((0, K, 2))
        world = fr.world(padded.reshape(-1, 2)).reshape(H, K, 3)
        world[:, :, 2] = (0.003 + 1e-6 * np.arange(H))[:, None]
        per_set = np.where(flags[:, None], np.array(RED), colours[:H]).astype(np.uint8)
        with self.server.atomic():
            for k in range(H):
                verts = world[k]
                colour = tuple(int(c) for c in per_set[k])
                if k < len(self._flow_handles):
                    h = self._flow_handles[k]
                    if h.faces.shape != faces.shape:
                        h.faces = faces
                    h.vertices = verts
                    if tuple(h.color) != colour:
                        h.color = colour
                    if h.visible != (not reveal):
                        h.visible = not reveal
                else:
                    self._flow_handles.append(
                        scene.add_mesh_simple(f"/flowpipe/step_{k:03d}", verts, faces, color=colour, opacity=0.45, side="double", visible=not reveal)
                    )
            for h in self._flow_handles[H:]:
                if h.visible:
                    h.visible = False
            if H:
                edges = np.stack([world, np.roll(world, -1, axis=1)], axis=2).reshape(-1, 2, 3)
                edges[:, :, 2] = 0.004
                seg_colours = np.repeat(np.repeat(per_set, K, axis=0)[:, None, :], 2, axis=1)
            else:
                edges, seg_colours = np.zeros((1, 2, 3), np.float32), np.zeros((1, 2, 3), np.uint8)
            if self._flow_outline is None:
                self._flow_outline = scene.add_line_segments("/flowpipe_outline", edges, seg_colours, thickness=1, thickness_units="screen")
            else:
                self._flow_outline.points = edges
                self._flow_outline.colors = seg_colours
        self.draw_times.append(time.perf_counter() - t0)
        del self.draw_times[:-1000]
        if reveal:
            self._reveal(H)

    def _reveal(self, H: int) -> None:
        """Show the periods in time order over ``animate_s`` seconds (stops early for new commands)."""
        chunks = int(min(H, max(2, self.animate_s * 30)))
        bounds = np.linspace(0, H, chunks + 1).astype(int)
        for a, b in zip(bounds[:-1], bounds[1:]):
            with self.server.atomic():
                for h in self._flow_handles[a:b]:
                    h.visible = True
            if self.worker.has_pending():
                with self.server.atomic():
                    for h in self._flow_handles[b:H]:
                        h.visible = True
                return
            time.sleep(self.animate_s / chunks)

    def _draw_partition(self, part: Partition) -> None:
        fr = self.frame
        scene = self.server.scene
        i, j = self.dims
        groups: dict[str, list] = {"proved": [], "unsafe": [], "unknown": []}
        for c in part.cells:
            key = "proved" if c.verdict == REACH_AVOID else ("unsafe" if c.verdict == UNSAFE else "unknown")
            groups[key].append(c.box)
        colour = {"proved": GREEN, "unsafe": ORANGE, "unknown": GREY}
        with self.server.atomic():
            for key, boxes in groups.items():
                old = self._partition_nodes.pop(key, None)
                if old is not None:
                    old.remove()
                if not boxes:
                    continue
                lo = np.array([b.lo[[i, j]] for b in boxes])
                hi = np.array([b.hi[[i, j]] for b in boxes])
                centre = fr.world(0.5 * (lo + hi), 0.006)
                size = (hi - lo) * fr.scale * 0.97
                scales = np.column_stack([size, np.ones(len(size))]).astype(np.float32)
                n = len(boxes)
                self._partition_nodes[key] = scene.add_batched_meshes_simple(
                    f"/partition/{key}",
                    UNIT_QUAD,
                    QUAD_FACES,
                    batched_wxyzs=np.tile([1.0, 0, 0, 0], (n, 1)),
                    batched_positions=centre,
                    batched_scales=scales,
                    batched_colors=np.tile(np.array(colour[key], np.uint8), (n, 1)),
                    opacity=0.6,
                    side="double",
                    lod="off",
                )

    def _draw_simulation(self, sim: SimulationResult) -> None:
        fr = self.frame
        i, j = self.dims
        samples = sim.trajectories.states[:, :: max(1, sim.trajectories.substeps // 4)][:, :, [i, j]]
        with self.server.atomic():
            for key, mask, colour in (("safe", sim.safe, (70, 70, 90)), ("unsafe", ~sim.safe, RED)):
                old = self._sim_nodes.pop(key, None)
                if old is not None:
                    old.remove()
                if not mask.any():
                    continue
                tr = samples[mask]
                seg = np.stack([tr[:, :-1], tr[:, 1:]], axis=2).reshape(-1, 2, 2)
                seg = seg[np.all(np.isfinite(seg), axis=(1, 2))]
                self._sim_nodes[key] = self.server.scene.add_line_segments(
                    f"/simulation/{key}", fr.world_segments(seg, 0.008), colour, thickness=1, thickness_units="screen"
                )

    def _clear_dynamic(self) -> None:
        with self.server.atomic():
            for h in self._flow_handles:
                h.visible = False
            if self._flow_outline is not None:
                self._flow_outline.points = np.zeros((1, 2, 3), np.float32)
                self._flow_outline.colors = np.zeros((1, 2, 3), np.uint8)
            for d in (self._partition_nodes, self._sim_nodes):
                for h in d.values():
                    h.remove()
                d.clear()

    # ======================================================= Listener API
    def on_reset(self, st: State) -> None:
        with self._draw_lock:
            if max(self.dims) >= st.scene.problem.system.n:
                self.dims = (0, 1)
            self._programmatic = True
            try:
                self.gui_scene.value = st.scene.name
                self.gui_horizon.value = st.horizon
                o = st.options
                self.gui_metric.value = o.metric
                self.gui_alpha.value = o.alpha
                self.gui_beta.value = o.beta
                self.gui_lam.value = o.lam
                self.gui_pert.value = float(np.max(o.perturbation))
                self.gui_max_step.value = o.max_step or 0.0
                self.gui_max_iter.value = o.max_iter
                self.gui_seed.value = o.seed
                network = st.scene.template.is_network
                self.gui_degree.disabled = not network
                if network:
                    deg = getattr(st.verify_options, "bernstein_degree", 2)
                    self.gui_degree.value = int(np.max(deg))
                opts = self._dim_options(st)
                self.gui_dims.options = opts
                self.gui_dims.disabled = len(opts) == 1
                self.gui_timeline.max = 1
                self.gui_timeline.value = 0
                self.gui_timeline.disabled = True
            finally:
                self._programmatic = False
            self._draw_static(st)
            self._clear_dynamic()
            self._curves(st)

    def on_iteration(self, st: State, record: Iteration) -> None:
        with self._draw_lock:
            self._draw_flowpipe(record)
            self._curves(st)
            self._programmatic = True
            try:
                n = len(st.history)
                self.gui_timeline.max = max(1, n - 1)
                self.gui_timeline.value = n - 1
                self.gui_timeline.disabled = n < 2
            finally:
                self._programmatic = False

    def on_show(self, st: State, record: Iteration) -> None:
        with self._draw_lock:
            self._draw_flowpipe(record)

    def on_redraw(self, st: State, dims: tuple[int, int] | None = None) -> None:
        """Redraw everything (new projection ``dims``)."""
        with self._draw_lock:
            if dims is not None:
                self.dims = dims
            self._draw_static(st)
            self._clear_dynamic()
            if st.current is not None:
                self._draw_flowpipe(st.current)
            if st.partition is not None:
                self._draw_partition(st.partition)
            if st.simulation is not None:
                self._draw_simulation(st.simulation)

    def on_partition(self, st: State, part: Partition, final: bool) -> None:
        with self._draw_lock:
            self._draw_partition(part)
            counts = ", ".join(f"{v} {k}" for k, v in sorted(part.counts().items()))
            done = "" if final else " (searching…)"
            self.gui_xi_status.content = f"**X_I**: proved fraction **{part.proved_fraction:.3f}** — depth {part.depth}, {len(part.cells)} cells ({counts}){done}"
            self.gui_progress.value = 100.0 * (part.depth + 1) / (self.gui_depth.value + 1) if not final else 100.0

    def on_simulation(self, st: State, sim: SimulationResult) -> None:
        with self._draw_lock:
            self._draw_simulation(sim)
            self.gui_xi_status.content = f"**Simulation** ({sim.safe.size} runs): safe rate **{100 * sim.safe_rate:.1f} %**, goal rate **{100 * sim.goal_rate:.1f} %**"

    def on_message(self, st: State, title: str, body: str, kind: str) -> None:
        colour = {"error": "red", "warning": "yellow", "success": "green"}.get(kind, "blue")
        for client in self.server.get_clients().values():
            client.add_notification(title, body, color=colour, auto_close_seconds=None if kind == "error" else 6.0)
        self.last_message = (title, body, kind)

    def on_export(self, st: State, client: Any, payload: bytes) -> None:
        targets = [client] if client is not None else list(self.server.get_clients().values())
        for c in targets:
            c.send_file_download("vitl_result.json", payload, save_immediately=True)
        self.last_export = payload

    def on_status(self, st: State) -> None:
        with self._draw_lock:
            self.gui_status.content = self.status_text(st)
            if st.history:
                frac = (st.history[-1].index + 1) / (st.options.max_iter + 1)
                self.gui_progress.value = 100.0 if st.status == PROVED else 100.0 * min(1.0, frac)
            else:
                self.gui_progress.value = 0.0
            self.gui_progress.animated = st.status == RUNNING
            self.gui_start.disabled = st.status == RUNNING
            self.gui_pause.disabled = st.status != RUNNING

    # ============================================================ helpers
    @staticmethod
    def status_text(st: State) -> str:
        lines = [f"**Status**: {st.status}" + (f" — {st.error}" if st.status == ERROR else "")]
        if st.pending:
            lines.append(f"**Reset to apply**: {', '.join(f'{k} = {v}' for k, v in st.pending.items())}")
        if st.loaded_from:
            lines.append(f"**Loaded** from {st.loaded_from}")
        cur = st.current
        if cur is None:
            lines.append(f"Scene **{st.scene.name}**, horizon {st.horizon}, metric {st.options.metric}: press Start or Step.")
            return "  \n".join(lines)
        theta = ", ".join(f"{t:.4g}" for t in cur.theta)
        metrics = ", ".join(f"{k} = {v:.4g}" for k, v in cur.values.items())
        lines += [
            f"**Iteration** {cur.index}" + ("" if st.shown < 0 else f" (of {len(st.history) - 1})"),
            f"**θ** = [{theta}]",
            f"**Metrics**: {metrics}",
            f"**Verdict**: {cur.verdict.kind} — {cur.verdict.reason}",
            f"**Time per iteration**: {1e3 * cur.time_s:.1f} ms",
        ]
        return "  \n".join(lines)

    def _curves(self, st: State) -> None:
        keys = list(st.history[-1].values) if st.history else []
        if not keys:
            self.gui_curves.data = (np.zeros(1), np.zeros(1), np.zeros(1))
            return
        x = np.array([r.index for r in st.history], dtype=float)
        y1 = _symlog(np.array([r.values.get(keys[0], np.nan) for r in st.history], dtype=float))
        y2 = _symlog(np.array([r.values.get(keys[-1], np.nan) for r in st.history], dtype=float))
        self.gui_curves.data = (x, y1, y2)

    def close(self) -> None:
        self.worker.stop()


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def main(scene: str = "acc", host: str = "127.0.0.1", port: int = 8080, metric: str | None = None) -> None:
    """Start the viewer, print its URL, serve until Ctrl-C (SIGINT) or SIGTERM."""
    # Python leaves SIGINT ignored when the viewer was started from a shell that ignores
    # it (a background job of a script): stop on it anyway, and on SIGTERM too.
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _interrupt)
    with contextlib.redirect_stdout(io.StringIO()):  # viser's banner; we print the URL ourselves
        server = viser.ViserServer(host=host, port=port, label="vitl", verbose=False)
    app = None
    try:  # Ctrl-C may come at any point from here on, even before the URL is printed
        app = ViewerApp(server, scene, metric)
        real_port = server.get_port()
        shown_host = "127.0.0.1" if host in ("0.0.0.0", "") else host
        print(f"vitl viewer for scene {scene!r}: http://{shown_host}:{real_port}", flush=True)
        if real_port != port:
            print(f"(port {port} was busy; using {real_port})", flush=True)
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        print("stopping the viewer", flush=True)
    finally:
        if app is not None:
            app.close()
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()
