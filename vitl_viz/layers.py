"""The plot's layers: what the viewer draws, in the data coordinates of one :class:`~vitl_viz.plot.PlotFrame`.

* the axes and the problem's sets (``/axes/...``, ``/sets/unsafe``, ``/sets/goal``, ``/sets/x0``), and
  where a nonlinear constraint is violated on a slice of the window (``/sets/constraint``: the cells of
  ``g > 0`` with the other states at X_0's centre or an instant's set's, :func:`slice_of`), in X_u's colour,
* the flowpipe of the θ shown: time-interval sets (``/flowpipe/step_k``) and time-point sets
  (``/flowpipe_points/step_k``), each a :class:`PolygonLayer` updated in place,
* the X_I cells by verdict (``/partition/<group>``) and simulated trajectories (``/simulation/...``),
* the legend that names every colour.

Everything is clipped to the window (the engine's :func:`engine.geometry.clip_polygons`, Liang-Barsky
for segments), so a diverging iterate never draws outside the frame.  :meth:`PlotLayers.describe`
says what is drawn under a data point (the plot's click).  The layers hold no GUI controls: the app
tells them what to show (docs/design.md, principle 10).
"""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np
import viser

from engine.geometry import clip_polygons, flowpipe_polygons, polygon
from engine.learn import Iteration, Partition
from engine.reach import verdict_group
from engine.simulate import SimulationResult

from .palette import CELL_COLOUR, GREY, LIGHT, REGION_STYLE, TRAJ_SAFE, VIOLATION
from .plot import PlotFrame, clip_segments, closed_edges, fan_faces, in_convex, rgb_css, time_colours
from .worker import PENDING, State


def regions(st: State) -> list[tuple[str, str, object, tuple[float, float] | None]]:
    """What the plot draws of the problem: ``(node name, label, set, time window)`` for X_0 and every
    region of the property's parts (:meth:`engine.properties.Part.regions`), in the parts' order."""
    return [r[:4] for r in region_parts(st)]


def region_parts(st: State) -> list[tuple[str, str, object, tuple[float, float] | None, object]]:
    """:func:`regions`, each with the part it comes from (None for X_0): its periods and instants."""
    out = []
    seen: dict[str, int] = {}
    for part in st.scene.problem.parts:
        for label, region, window in part.regions():
            kind = label.split()[0]
            k = seen[kind] = seen.get(kind, -1) + 1
            label = {"unsafe": "unsafe X_u", "goal": "goal X_g", "safe": "safe set (outline)"}.get(label, label)
            out.append((kind if k == 0 else f"{kind}_{k}", label, region, window, part))
    return out + [("x0", "initial X_0", st.scene.problem.x0, None, None)]


def level_regions(st: State) -> list[tuple[str, str, object]]:
    """What the property forbids that is no set (:meth:`engine.properties.Part.level_regions`: a
    nonlinear constraint's ``g > 0``): ``(node name, label, h)``, drawn on a slice (:func:`slice_of`)."""
    out = []
    for part in st.scene.problem.parts:
        for label, h in part.level_regions():
            k = len(out)
            out.append(("constraint" if k == 0 else f"constraint_{k}", label, h))
    return out


SLICE = "the other states at X_0's centre"


def slice_of(st: State, rec: Iteration | None = None, k: int = 0) -> tuple[np.ndarray, str]:
    """Where a level region is cut, every state, and how that is said: the centre of the bounding box
    of the time-point set ``k`` of ``rec``'s flowpipe (the plot's *Constraint slice*), or, for
    ``k = 0`` or where that set is not there, the centre of X_0's (:data:`SLICE`)."""
    from engine.geometry import set_bounds

    fp = None if rec is None else rec.flowpipe
    if k > 0 and fp is not None and k < len(fp.time_point_sets):
        lo, hi = set_bounds(fp.time_point_sets[k])
        at = 0.5 * (lo + hi)
        if np.all(np.isfinite(at)):
            return at, f"the other states at the centre of instant {k}'s set (t = {k * fp.period:.4g} s) of the θ shown"
    lo, hi = st.scene.problem.x0.bounds()
    return 0.5 * (np.asarray(lo, float) + np.asarray(hi, float)), SLICE


def level_geometry(st: State, h, dims: tuple[int, int], window, at: np.ndarray | None = None) -> tuple[list[np.ndarray], np.ndarray]:
    """The region ``h > 0`` in the projection ``dims`` over ``window``, the other states at ``at`` (X_0's
    centre by default, :func:`slice_of`): convex polygons and boundary segments
    (:func:`engine.geometry.level_polygons` of a grid of the window)."""
    from engine.geometry import level_polygons, slice_grid

    try:
        xs, ys, values = slice_grid(h, dims, window, slice_of(st)[0] if at is None else at)
    except (ArithmeticError, ValueError):  # g undefined on this slice (a domain error raised, not a NaN)
        return [], np.zeros((0, 2, 2))
    return level_polygons(values, xs, ys)


FREE = 1e5  # a region this wide in a coordinate leaves it free (arch-quad's goal is +-1e6 in eleven states)


def property_states(st: State) -> list[int]:
    """The states the property's regions bound (narrower than :data:`FREE` there, or one side of
    a half-space on that state alone), in index order: the time plot's and the projection
    chooser's first states."""
    from engine.geometry import set_bounds

    n = st.scene.problem.system.n
    bound = np.zeros(n, bool)
    for name, _, region, _ in regions(st):
        if name == "x0":
            continue
        lo, hi = set_bounds(region)
        a, b = np.isfinite(lo), np.isfinite(hi)
        bound |= (a & b & ((hi - lo) < FREE)) | (a ^ b)
    return [int(i) for i in np.flatnonzero(bound)]
UNIT_QUAD = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]], dtype=np.float32)
QUAD_FACES = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)


def cell_group(verdict: str) -> str:
    """A cell's colour group from its verdict word, whatever the property kind (``reached`` and
    ``proved`` are green as ``reach-avoid`` is)."""
    return "pending" if verdict == PENDING else verdict_group(verdict)


def problem_window(st: State, dims: tuple[int, int], rec: Iteration | None = None, pad: float = 0.06) -> tuple[np.ndarray, np.ndarray]:
    """The data window in the projection ``dims`` that fits X_0, the property's bounded regions (every
    part's: goal, unsafe, safe, conditions; the bounded stand-in of an unbounded unsafe set) and the
    flowpipe of ``rec`` (when it has one).

    A set far wider than what moves (X_0 and the flowpipe) in a coordinate, such as a goal left
    unbounded there (arch-quad's ±1e6), spans the view in that coordinate: it is clipped to that
    extent instead of widening the window.  The flowpipe is clipped to 10 extents of the sets
    around them, so that one diverging period does not shrink everything else to a dot."""
    i, j = dims
    p = st.scene.problem
    lo, hi = (b[[i, j]] for b in p.x0.bounds())
    fp_lo = fp_hi = None
    if rec is not None and rec.flowpipe is not None:
        pts = [q for q in flowpipe_polygons(rec.flowpipe, "interval", dims) if len(q)]
        pts = np.concatenate(pts) if pts else np.zeros((0, 2))
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts):
            fp_lo, fp_hi = pts.min(axis=0), pts.max(axis=0)
    ref_lo, ref_hi = (lo, hi) if fp_lo is None else (np.minimum(lo, fp_lo), np.maximum(hi, fp_hi))
    ref_ext = np.maximum(ref_hi - ref_lo, 1e-9)
    sets = [region for part in p.parts for _, region, _ in part.regions()] + [p.unsafe_bounded]
    for s in sets:
        if s is None or not s.bounded:
            continue
        a, b = (x[[i, j]] for x in s.bounds())
        wide = (b - a) > 10 * ref_ext
        a, b = np.where(wide, np.clip(a, ref_lo, ref_hi), a), np.where(wide, np.clip(b, ref_lo, ref_hi), b)
        lo, hi = np.minimum(lo, a), np.maximum(hi, b)
    if fp_lo is not None:
        ext = np.maximum(hi - lo, 1e-9)
        lo, hi = np.minimum(lo, np.maximum(fp_lo, lo - 10 * ext)), np.maximum(hi, np.minimum(fp_hi, hi + 10 * ext))
    ext = hi - lo
    widest = ext.max() if ext.max() > 1e-9 else 1.0
    flat = np.where(ext > 1e-6 * widest, 0.0, 0.5 * widest)  # a coordinate X_0 fixes gets the other's extent
    lo, hi = lo - flat, hi + flat
    ext = hi - lo
    return lo - pad * ext, hi + pad * ext


class PolygonLayer:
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


class PlotLayers:
    """Every scene node of the plot, drawn for a projection ``dims`` inside a data window."""

    def __init__(self, server: viser.ViserServer):
        self.server = server
        self.interval = PolygonLayer(server, "flowpipe", 0.45, 0.003)
        self.point = PolygonLayer(server, "flowpipe_points", 0.25, 0.005)
        self.point.shown = False
        self.static_nodes: list[Any] = []
        self.cell_nodes: dict[str, Any] = {}
        self.trajectory_nodes: dict[str, Any] = {}
        self.counterexample_nodes: list[Any] = []
        self.show_cells = True
        self.show_trajectories = True
        self.frame: PlotFrame | None = None
        self.levels: dict[str, tuple[list[np.ndarray], np.ndarray]] = {}  # level regions drawn: polygons, boundary
        self._level_probes: list[tuple[str, Callable, np.ndarray, str]] = []  # (label, h, slice point, its text): describe
        self.level_nodes: list[Any] = []
        self.slice: tuple[np.ndarray, str] | None = None  # the slice the level regions are drawn on
        self.draw_times: list[float] = []  # seconds per flowpipe drawn (benchmarks)

    def draw_static(self, st: State, dims: tuple[int, int], window: tuple[np.ndarray, np.ndarray]) -> None:
        """Axes, tick labels, axis names and the unsafe / goal / initial sets, clipped to ``window``
        (which becomes :attr:`frame`)."""
        scene = self.server.scene
        for h in self.static_nodes:
            h.remove()
        self.static_nodes = nodes = []
        self.frame = fr = PlotFrame(*window)
        p = st.scene.problem
        window = (fr.lo, fr.hi)
        segs, labels = fr.axes()
        nodes.append(scene.add_line_segments("/axes/frame", fr.world_segments(segs, 0.002), (60, 60, 60), thickness=2, thickness_units="screen"))
        for k, (text, pos, anchor) in enumerate(labels):
            nodes.append(scene.add_label(f"/axes/ticks/t{k:02d}", text, position=fr.world(pos)[0], anchor=anchor, font_screen_scale=0.8))
        names = p.system.labels
        i, j = dims
        mid = 0.5 * (fr.lo + fr.hi)
        below = fr.lo[1] - 0.08 * (fr.hi[1] - fr.lo[1])
        left = fr.lo[0] - 0.09 * (fr.hi[0] - fr.lo[0])
        nodes.append(scene.add_label("/axes/xlabel", names[i], position=fr.world([mid[0], below])[0], anchor="top-center"))
        nodes.append(scene.add_label("/axes/ylabel", names[j], position=fr.world([left, mid[1]])[0], anchor="center-right"))
        for name, _, s, _ in regions(st):
            colour, opacity, z = REGION_STYLE[name.split("_")[0]]
            poly = clip_polygons([polygon(s, dims, window)], window)[0]
            if len(poly) < 3:
                continue
            if opacity is not None:
                nodes.append(scene.add_mesh_simple(f"/sets/{name}", fr.world(poly, z), fan_faces(len(poly)), color=colour, opacity=opacity, side="double"))
            nodes.append(scene.add_line_segments(f"/sets/{name}_outline", fr.world_segments(closed_edges(poly), z + 1e-4), colour,
                                                 thickness=2 if opacity is not None else 3, thickness_units="screen"))

        self._draw_key(st, fr)

    # world units of the legend row above the plot: a label's character at the home camera (about
    # 5 px of a 2-unit-wide frame drawn 730 px wide), a chip's side, the gap between entries
    _KEY_CHAR, _KEY_CHIP, _KEY_GAP = 0.0135, 0.035, 0.05

    def _draw_key(self, st: State, fr: PlotFrame) -> None:
        """The colour key on the plot itself, in rows above the frame (matplotlib's legend "outside,
        upper"): a chip and a label for X_0 and every region drawn, the flowpipe's colours from
        period 0 to H, and the violation colour; the panel's legend has the rest (X_I cells, runs)."""
        scene = self.server.scene
        H = st.horizon
        entries = [(REGION_STYLE[name.split("_")[0]][0], label) for name, label, _, _ in regions(st)]
        entries += [(REGION_STYLE["unsafe"][0], f"{label} violated") for _, label, _ in level_regions(st)]
        colours = time_colours(max(H + 1, 2))
        entries += [(tuple(int(c) for c in colours[0]), "flowpipe, period 0"), (tuple(int(c) for c in colours[-1]), f"period {H}"),
                    (VIOLATION, "failing period / run")]
        left, right = -fr.width / 2, fr.width / 2
        x, y = left, fr.height / 2 + 0.05
        c = self._KEY_CHIP
        for k, (colour, label) in enumerate(entries):
            w = c + 0.015 + self._KEY_CHAR * len(label)
            if x > left and x + w > right:  # a new row above
                x, y = left, y + 1.6 * c
            quad = np.array([[x, y - c / 2, 0.0], [x + c, y - c / 2, 0.0], [x + c, y + c / 2, 0.0], [x, y + c / 2, 0.0]], np.float32)
            self.static_nodes.append(scene.add_mesh_simple(f"/key/chip_{k:02d}", quad, fan_faces(4), color=tuple(int(v) for v in colour),
                                                           opacity=0.8, side="double"))
            self.static_nodes.append(scene.add_label(f"/key/label_{k:02d}", label, position=(x + c + 0.015, y, 0.0), anchor="center-left",
                                                     font_screen_scale=0.8))
            x += w + self._KEY_GAP

    def draw_levels(self, st: State, dims: tuple[int, int], at: np.ndarray, text: str) -> None:
        """Where a nonlinear constraint is violated (:func:`level_regions`) in the window of :attr:`frame`,
        the other states at ``at`` (said by ``text``, :func:`slice_of`), in X_u's style (what violates
        the property); replaces the ones drawn before."""
        scene, fr = self.server.scene, self.frame
        for h in self.level_nodes:
            h.remove()
        self.level_nodes = nodes = []
        self.levels, self.slice = {}, (np.array(at, dtype=float), text)
        self._level_probes = [(label, h, self.slice[0], text) for _, label, h in level_regions(st)]
        colour, opacity, z = REGION_STYLE["unsafe"]
        for name, _, h in level_regions(st):
            polys, segs = self.levels[name] = level_geometry(st, h, dims, (fr.lo, fr.hi), self.slice[0])
            if polys:
                sizes = [len(q) for q in polys]
                starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
                faces = np.concatenate([fan_faces(k) + np.uint32(a) for a, k in zip(starts, sizes)])
                nodes.append(scene.add_mesh_simple(f"/sets/{name}", fr.world(np.concatenate(polys), z), faces, color=colour,
                                                   opacity=opacity, side="double"))
            if len(segs):
                nodes.append(scene.add_line_segments(f"/sets/{name}_outline", fr.world_segments(segs, z + 1e-4), colour,
                                                     thickness=2, thickness_units="screen"))

    def draw_flowpipe(self, rec: Iteration | None, dims: tuple[int, int], hidden: bool = False) -> str:
        """The flowpipe of ``rec`` (both layers), clipped to the plot; cleared when ``rec`` has none.

        ``hidden``: drawn invisible, for :meth:`reveal`.  Returns the note for the plot panel
        (how many periods leave the window, or "")."""
        t0 = time.perf_counter()
        fr = self.frame
        if rec is None or rec.flowpipe is None:
            self.interval.clear()
            self.point.clear()
            return ""
        fp = rec.flowpipe
        H = fp.horizon
        window = (fr.lo, fr.hi)
        colours = time_colours(max(H + 1, 1))
        flags = np.zeros(H, bool) if fp.meets_unsafe is None else np.array(fp.meets_unsafe[:H], bool)
        # and, for every property kind, the first period whose set fails a safety part (a stay-inside
        # box left, a constraint not shown to hold; for X_u the first period meeting it)
        first = getattr(rec.verdict, "unsafe_step", None)
        if first is not None and 0 <= first < H:
            flags[first] = True
        with self.server.atomic():
            raw = flowpipe_polygons(fp, "interval", dims)
            polys = clip_polygons(raw, window)
            per_set = np.where(flags[:, None], np.array(VIOLATION), colours[:H]).astype(np.uint8)
            self.interval.draw(fr, polys, per_set, visible=not hidden)
            if self.point.shown:
                pts = clip_polygons(flowpipe_polygons(fp, "point", dims), window)
                self.point.draw(fr, pts, colours[: H + 1], visible=not hidden)
            else:
                self.point.clear()
        outside = sum(1 for r, c in zip(raw, polys) if len(r) and (len(c) == 0 or not np.allclose(r.min(0), c.min(0)) or not np.allclose(r.max(0), c.max(0))))
        self.draw_times.append(time.perf_counter() - t0)
        del self.draw_times[:-1000]
        return f"**{outside} of {H} periods leave the window**: press *Fit* to see all of the flowpipe." if outside else ""

    def reveal(self, H: int, seconds: float, stop: Callable[[], bool], shown: Callable[[int], None] | None = None) -> None:
        """Show the ``H`` periods drawn hidden in time order over ``seconds`` (all at once when ``stop()``);
        ``shown(k)`` is told each time the first ``k`` periods are on screen (the time plot follows)."""
        chunks = int(min(H, max(2, seconds * 30)))
        bounds = np.linspace(0, H, chunks + 1).astype(int)
        layers = [self.interval] + ([self.point] if self.point.shown else [])
        for b in bounds[1:]:
            with self.server.atomic():
                for layer in layers:
                    layer.reveal(b)
            if shown is not None:
                shown(int(b))
            if stop():
                break
            time.sleep(seconds / chunks)
        with self.server.atomic():
            for layer in layers:
                layer.reveal(len(layer.polys))
        if shown is not None:
            shown(H)

    def draw_partition(self, part: Partition | None, dims: tuple[int, int]) -> None:
        """X_I cells by verdict (pending cells of a running search light grey), clipped to the plot."""
        fr = self.frame
        i, j = dims
        groups: dict[str, list] = {k: [] for k in CELL_COLOUR}
        for c in part.cells if part is not None else []:
            groups[cell_group(c.verdict)].append(c.box)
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
                self.cell_nodes[key] = self.server.scene.add_batched_meshes_simple(
                    f"/partition/{key}", UNIT_QUAD, QUAD_FACES,
                    batched_wxyzs=np.tile([1.0, 0, 0, 0], (n, 1)), batched_positions=centre, batched_scales=scales,
                    batched_colors=np.tile(np.array(CELL_COLOUR[key], np.uint8), (n, 1)),
                    opacity=0.6, side="double", lod="off", visible=self.show_cells,
                )

    def draw_simulation(self, sim: SimulationResult | None, dims: tuple[int, int]) -> None:
        """Trajectories (unsafe ones red), clipped to the plot like the flowpipe."""
        fr = self.frame
        i, j = dims
        with self.server.atomic():
            for key in ("safe", "unsafe"):
                old = self.trajectory_nodes.pop(key, None)
                if old is not None:
                    old.remove()
            if sim is None:
                return
            samples = sim.trajectories.states[:, :: max(1, sim.trajectories.substeps // 4)][:, :, [i, j]]
            for key, mask, colour in (("safe", sim.safe, TRAJ_SAFE), ("unsafe", ~sim.safe, VIOLATION)):
                if not mask.any():
                    continue
                tr = samples[mask]
                seg = clip_segments(np.stack([tr[:, :-1], tr[:, 1:]], axis=2).reshape(-1, 2, 2), fr.lo, fr.hi)
                if not len(seg):
                    continue
                self.trajectory_nodes[key] = self.server.scene.add_line_segments(
                    f"/simulation/{key}", fr.world_segments(seg, 0.008), colour, thickness=1, thickness_units="screen",
                    visible=self.show_trajectories,
                )

    def draw_counterexample(self, run: np.ndarray | None, dims: tuple[int, int]) -> None:
        """The verdict's counterexample: its simulated run ``run`` (states, (T, n)) as a thick line in
        the violation's colour, its start labelled, clipped to the plot; removed when ``run`` is None."""
        fr = self.frame
        with self.server.atomic():
            for h in self.counterexample_nodes:
                h.remove()
            self.counterexample_nodes = []
            if run is None:
                return
            xy = run[:, list(dims)]
            seg = clip_segments(np.stack([xy[:-1], xy[1:]], axis=1), fr.lo, fr.hi)
            if len(seg):
                self.counterexample_nodes.append(self.server.scene.add_line_segments(
                    "/counterexample/run", fr.world_segments(seg, 0.009), VIOLATION, thickness=3, thickness_units="screen"))
            if np.all((fr.lo <= xy[0]) & (xy[0] <= fr.hi)):
                self.counterexample_nodes.append(self.server.scene.add_label(
                    "/counterexample/start", "counterexample", position=fr.world(xy[0], 0.009)[0], anchor="bottom-left", font_screen_scale=0.8))

    def show(self, what: str, shown: bool) -> None:
        """Show or hide a layer: ``"interval"``, ``"point"`` (redrawn by the caller), ``"cells"``, ``"trajectories"``."""
        if what in ("interval", "point"):
            getattr(self, what).set_shown(shown)
            return
        setattr(self, f"show_{what}", shown)
        for h in (self.cell_nodes if what == "cells" else self.trajectory_nodes).values():
            h.visible = shown

    def describe(self, p, rec: Iteration | None, part: Partition | None, dims: tuple[int, int]) -> str:
        """What lies under the data point ``p``: the flowpipe periods drawn (of ``rec``) and the X_I cell."""
        lines = [f"**At** ({p[0]:.4g}, {p[1]:.4g})"]
        if rec is not None and rec.flowpipe is not None:
            fp = rec.flowpipe
            for layer, what in ((self.interval, "period"), (self.point, "step")):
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
        if part is not None and self.show_cells:
            i, j = dims
            for c in part.cells:
                if np.all(c.box.lo[[i, j]] <= p) and np.all(p <= c.box.hi[[i, j]]):
                    box = " × ".join(f"[{a:.4g}, {b:.4g}]" for a, b in zip(c.box.lo, c.box.hi))
                    lines.append(f"**X_I cell** {box}: **{c.verdict}** (depth {c.depth})")
                    break
        for label, h, at, where in self._level_probes:  # a constraint's g at the point, on the slice drawn
            x = np.array(at, dtype=float)
            x[list(dims)] = p
            with np.errstate(all="ignore"):
                g = float(np.asarray(h(x[None]), dtype=float)[0])
            what = "violated" if g > 0 else "holds" if g <= 0 else "undefined"
            lines.append(f"**{label.rsplit(' violated', 1)[0]}**: g = {g:.4g} here, {where} ({what})")
        if len(lines) == 1:
            lines.append("nothing drawn here")
        return "  \n".join(lines)


def violation_projection(st: State, run: np.ndarray) -> tuple[tuple[int, int], str]:
    """The projection where a counterexample run's violation shows, and a sentence saying why.

    Each coordinate is scored by how far the run goes outside a region it must stay in (the safe
    set, the goal at the end, an *inside* condition), relative to the region's width there, and,
    for a region to avoid, by how narrow that region is in the coordinates where the run enters
    its bounds; the two coordinates scored highest are proposed."""
    n = run.shape[1]
    score = np.zeros(n)
    for name, label, region, _ in regions(st):
        kind = name.split("_")[0]
        if kind == "x0" or not region.bounded:
            continue
        lo, hi = region.bounds()
        width = np.maximum(hi - lo, 1e-9)
        if kind == "unsafe" or (kind == "condition" and "outside" in label):
            entered = ((run >= lo) & (run <= hi)).any(axis=0) & (width < FREE)
            score += np.where(entered, width.min() / width, 0.0)
        else:
            states = run[-1:] if kind == "goal" else run
            out = np.maximum(lo - states, 0) + np.maximum(states - hi, 0)
            score += out.max(axis=0) / width
    order = [int(k) for k in np.argsort(-score, kind="stable")]
    i, j = sorted(order[:2])
    names = st.scene.problem.system.state_names
    return (i, j), f"the counterexample's violation shows most in {names[order[0]]} (then {names[order[1]]})"


def legend(st: State) -> str:
    """Colour key of the plot, with the flowpipe's time scale as a colour bar."""
    H = st.horizon
    period = st.scene.problem.system.period
    stops = ", ".join(f"{rgb_css(c)} {100 * k / 16:.2f}%" for k, c in enumerate(time_colours(17)))  # linear in time

    def chip(c, text):
        return f'<span style="display:inline-block;width:0.9em;height:0.9em;background:{rgb_css(c)};opacity:0.8"></span> {text}'

    rows = [
        " &nbsp; ".join([chip(REGION_STYLE[name.split("_")[0]][0], label) for name, label, _, _ in regions(st)]
                        + [chip(REGION_STYLE["unsafe"][0], f"{label}, on the *Constraint slice*") for _, label, _ in level_regions(st)]),
        " &nbsp; ".join([chip(CELL_COLOUR["proved"], "X_I cell proved"), chip(VIOLATION, "violated"),
                         chip(GREY, "unknown"), chip(LIGHT, "not yet verified")]),
        " &nbsp; ".join([chip(TRAJ_SAFE, "trajectory"), chip(VIOLATION, "failing run / period meeting X_u (or the first failing a safety part)"),
                         f'<span style="display:inline-block;width:1.2em;border-top:3px solid {rgb_css(VIOLATION)}"></span> counterexample run']),
        f'flowpipe period (time): <div style="height:0.8em;background:linear-gradient(to right, {stops})"></div>'
        f'<div style="display:flex;justify-content:space-between;font-size:0.8em"><span>0 (0 s)</span>'
        f'<span>{H // 2} ({H // 2 * period:.3g} s)</span><span>{H} ({H * period:.3g} s)</span></div>',
        "*Drag: zoom to a box · shift+click: zoom in · ctrl+click: zoom out · right-drag: pan · wheel: zoom · click: inspect*",
    ]
    return "  \n".join(rows)
