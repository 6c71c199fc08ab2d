"""The time plot: each state's bounds against time, beside the phase plane, and *Export figure*.

The field's usual plot of a flowpipe (CORA's ``plotOverTime``, JuliaReach's ``vars=(0, i)``, NNV's
``plot_over_time``): for a state ``x_i``, period ``k``'s time-interval set gives the box
``[lo_ki, hi_ki] x [k T, (k + 1) T]`` (:func:`engine.geometry.flowpipe_bounds`: sound bounds of
each set); the boxes drawn side by side are a band that holds every state of every run over the
horizon.  The property is drawn on it, per state, from its parts' regions
(:func:`~vitl_viz.layers.regions`): the unsafe set's and the goal's extent in that state
(:func:`engine.geometry.set_bounds`: a state inside the band is unsafe only when the others are
inside theirs too), the safe set's bounds, a windowed condition over the periods its window
covers, the goal at the instants it may be met.  Everything belongs to the θ shown (the record
the phase plane draws, :attr:`~vitl_viz.worker.State.current`); the caption names it and its
verdict.  While the θ shown is being verified the band grows with the periods the verifier has
finished (:attr:`~vitl_viz.worker.State.partial`, handed out through :func:`engine.cancel.observing`:
enclosures of those periods, of the cell's part of X_0 in a split, labelled as such); a verification
of the next iterate while learning runs is named in the caption, not drawn.

Drawn with viser's uPlot (``server.gui.add_uplot``), one small plot per state in the *Time plot*
folder beside the phase plane (small multiples: arch-quad's twelve states stay readable, and the
*States* chooser shows every state, the property's, the projection's or those ticked): it needs
no dependency beyond viser (plotly is not one of vitl's), an update is a few arrays per state, and
uPlot gives axes, a legend with the values under the cursor and zoom for free.  A second panel in
the 3-D scene would have needed its own axes, ticks and picking, and would have shared the
phase plane's camera and navigation.

*Export figure* (*Result* folder) renders the current view, the phase plane in its projection
and window and the time plot of the states shown, with a title naming the scene, the iteration
and the verdict, as PNG and SVG (:func:`vitl_viz.figures.view_figure`, matplotlib headless) and
sends both to the browser as downloads.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser
import viser.uplot

from engine.geometry import clip_polygons, flowpipe_bounds, flowpipe_polygons, polygon, set_bounds, sets_bounds
from engine.learn import Iteration

from .layers import FREE, cell_group, level_geometry, level_regions, property_states, region_parts, regions, slice_of
from .palette import CELL_COLOUR, FLOWPIPE_BAND as BAND, REGION_STYLE, TRAJ_SAFE, VIOLATION, rgba_css
from .plot import time_colours
from .status import PERIOD
from .worker import State

EVERY, PROPERTY, PROJECTION, CHOSEN = "every state", "the property's states", "the projection's states", "chosen below"
CHOICES = (EVERY, PROPERTY, PROJECTION, CHOSEN)
EVERY_UP_TO = 4  # a scene with at most this many states opens with every state shown, a larger one with the property's
PLOT_HEIGHT = 170  # pixels per state


@dataclass(frozen=True)
class Limit:
    """One region of the property on one state: ``lo <= x_state <= hi`` (a side at +-inf is free)
    over ``[t0, t1]`` seconds; ``instants``: only at the sampling instants there (the goal's)."""

    kind: str  # the region's kind: unsafe, safe, condition, goal (its colour: palette.REGION_STYLE)
    label: str
    state: int
    lo: float
    hi: float
    t0: float
    t1: float
    instants: bool = False

    @property
    def sides(self) -> list[tuple[str, float]]:
        return [(side, v) for side, v in (("≥", self.lo), ("≤", self.hi)) if np.isfinite(v)]

    def few_instants(self, period: float) -> bool:
        """At a few sampling instants (at most 3): drawn as points, where a line would not show."""
        return self.instants and round((self.t1 - self.t0) / period) < 3

    def text(self, side: str, value: float, period: float) -> str:
        """A side's legend entry: ``goal X_g ≤ 0.2``, a condition with the periods it covers."""
        what = self.label.split(" (")[0]
        if self.kind == "condition":
            k0, k1 = round(self.t0 / period), round(self.t1 / period)
            what += f" (instant {k0})" if self.instants else f" (periods {k0}–{k1 - 1})"
        elif self.kind == "goal":
            k0, k1 = round(self.t0 / period), round(self.t1 / period)
            what += f" (instant {k0})" if k0 == k1 else f" (instants {k0}–{k1})"
        return f"{what} {side} {value:.4g}"


@dataclass(frozen=True)
class TimeBands:
    """What the time plot shows of one record: the per-period boxes of every state and the limits.

    ``lo[k, i], hi[k, i]`` bound state ``i`` over period ``k`` (``k < ``:attr:`enclosed`, the periods
    the flowpipe encloses, or those the animation has revealed so far when :attr:`revealing`; none
    without a flowpipe); ``horizon`` is the problem's."""

    scene: str
    theta: str  # "iteration 7", "θ_0"
    verdict: str  # the verdict's word, or "" without a flowpipe
    names: tuple[str, ...]
    period: float
    horizon: int
    lo: np.ndarray
    hi: np.ndarray
    limits: tuple[Limit, ...]
    revealing: bool = False  # the animation shows the record's first periods only (lo, hi are those)
    whole: tuple[np.ndarray, np.ndarray] | None = None  # while revealing: every state's extent over all the periods

    @property
    def title(self) -> str:
        return f"{self.scene} — {self.theta} — {self.verdict or 'not verified'}"

    @property
    def enclosed(self) -> int:
        return len(self.lo)

    def times(self) -> np.ndarray:
        """The time grid of a step plot: ``[0, T, T, 2T, 2T, ..., H T]`` (each period's two ends)."""
        k = np.arange(self.horizon)
        return np.column_stack([k, k + 1]).reshape(-1) * self.period

    def band(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """State ``i``'s lower and upper bounds on :meth:`times` (NaN where no period is enclosed)."""
        lo, hi = np.full(self.horizon, np.nan), np.full(self.horizon, np.nan)
        m = min(self.enclosed, self.horizon)
        lo[:m], hi[:m] = self.lo[:m, i], self.hi[:m, i]
        bad = ~(np.isfinite(lo) & np.isfinite(hi))
        lo[bad] = hi[bad] = np.nan
        return np.repeat(lo, 2), np.repeat(hi, 2)

    def limits_of(self, i: int) -> list[Limit]:
        return [lim for lim in self.limits if lim.state == i]

    def limit_line(self, lim: Limit, value: float) -> np.ndarray:
        """``value`` on :meth:`times` over the limit's time span, NaN elsewhere (one stretch)."""
        t = self.times()
        tol = 1e-9 * self.period
        return np.where((t >= lim.t0 - tol) & (t <= lim.t1 + tol), value, np.nan)


def theta_label(st: State, rec: Iteration | None) -> str:
    """Which θ a record is: ``iteration k``, or ``θ_0`` before any iteration."""
    if st.history and rec is not None:
        return f"iteration {rec.index}"
    return "θ_0" + (" (the shipped network)" if st.scene.controller is not None else "")


def limits(st: State) -> list[Limit]:
    """The property's regions per state (:func:`~vitl_viz.layers.regions`, X_0 left out: the band
    starts in it), each over its time span: the horizon, a condition's covered periods, the goal's
    instants (``problem.goal_steps()``).  A side wider than :data:`~vitl_viz.layers.FREE` is free."""
    p = st.problem
    T, H = p.system.period, p.horizon
    out = []
    for name, label, region, window, part in region_parts(st):
        kind = name.split("_")[0]
        if kind == "x0":
            continue
        instants = False
        t0, t1 = 0.0, H * T
        if kind == "goal":
            steps = p.goal_steps()
            if len(steps) == 0:
                continue
            t0, t1, instants = steps.start * T, (steps.stop - 1) * T, True
        elif window is not None:  # the periods the part constrains (engine.properties.Condition.periods)
            covered, at = part.periods(p), part.instants(p)
            if covered:
                t0, t1 = covered[0] * T, (covered[-1] + 1) * T
            elif at:  # a window of sampling instants only
                t0, t1, instants = at[0] * T, at[-1] * T, True
            else:
                continue  # a window past the horizon
        lo, hi = set_bounds(region)
        for i in range(p.system.n):
            a, b = float(lo[i]), float(hi[i])
            if np.isfinite(a) and np.isfinite(b) and b - a >= FREE:
                continue
            a, b = (a if abs(a) < FREE else -np.inf), (b if abs(b) < FREE else np.inf)
            if np.isfinite(a) or np.isfinite(b):
                out.append(Limit(kind, label, i, a, b, t0, t1, instants))
    return out


def time_bands(st: State, rec: Iteration | None, partial: list | None = None, upto: int | None = None) -> TimeBands:
    """The time plot's data of the record ``rec`` (the θ shown) on ``st``'s problem; with ``partial``
    (the time-interval sets so far of a verification of that θ under way, ``State.partial``) of those;
    with ``upto`` (the animation's periods revealed on the phase plane) of its first ``upto`` periods."""
    p = st.problem
    n = p.system.n
    fp = None if rec is None else rec.flowpipe
    if partial:
        (lo, hi), verdict = sets_bounds(partial, n), ""
    elif fp is not None:
        (lo, hi), verdict = flowpipe_bounds(fp), rec.verdict.kind
    else:
        (lo, hi), verdict = sets_bounds([], n), ""
    revealing = not partial and fp is not None and upto is not None and upto < len(lo)
    whole = None
    if revealing:  # the plots keep the scale of the whole flowpipe while its periods come
        whole = (np.where(np.isfinite(lo), lo, np.inf).min(axis=0), np.where(np.isfinite(hi), hi, -np.inf).max(axis=0))
        lo, hi = lo[:upto], hi[:upto]
    return TimeBands(st.scene.name, theta_label(st, rec), verdict, tuple(p.system.labels), p.system.period,
                     max(p.horizon, fp.horizon if fp is not None else 0, lo.shape[0], 1), lo, hi, tuple(limits(st)),
                     revealing, whole)


def states_for(st: State, choice: str, dims: tuple[int, int], ticked: list[bool]) -> list[int]:
    """The states a chooser's ``choice`` shows (index order); the projection's when nothing else is left."""
    n = st.scene.problem.system.n
    if choice == EVERY:
        return list(range(n))
    if choice == PROPERTY:
        chosen = set(property_states(st)) | set(dims)
    elif choice == CHOSEN:
        chosen = {i for i, t in enumerate(ticked[:n]) if t}
    else:
        chosen = set(dims)
    return sorted(chosen) or sorted(set(dims))


def caption(st: State, bands: TimeBands, shown: list[int]) -> str:
    """The sentence above the plots: the θ drawn and its verdict, a verification under way, what is left out."""
    lines = [f"**{bands.theta}** of **{bands.scene}**" + (f": **{bands.verdict}**" if bands.verdict else "")]
    growing = not bands.verdict and bands.enclosed > 0
    if bands.revealing:
        lines.append(f"*Animation: its first {bands.enclosed} of {bands.horizon} periods, as the phase plane reveals them.*")
    elif growing:
        part = f" ({st.partial_at.rstrip(' ·')}: the runs from its part of X_0)" if st.partial_at else ""
        lines.append(f"*Verifying this θ: its first {bands.enclosed} of {st.horizon} periods{part}, as they come.*")
    elif not bands.verdict:
        lines.append("*No flowpipe for this θ yet* (Verify, Step or Start computes it).")
    elif bands.enclosed < st.horizon:
        lines.append(f"The flowpipe stops after period {bands.enclosed} of {st.horizon}.")
    periods = PERIOD.findall(st.where)
    if periods and not growing:  # a verification whose periods are not this plot's
        k, H = periods[-1]
        if st.search is not None and st.search.state == "searching":
            what = "Searching X_I (each cell its part of X_0, not drawn here)"
        elif st.busy:
            what = st.busy.rstrip("…").capitalize()
        else:
            what = "Verifying the next iterate (drawn when it is done)"
        lines.append(f"*{what}: period {k} of {H}.*")
    n = st.scene.problem.system.n
    if len(shown) < n:
        lines.append(f"{len(shown)} of {n} states (*States* chooses).")
    lines.append("Band: the flowpipe's bounds on the state, per period. Dashed: the property's bounds on it"
                 + (" (a run is in X_u only where it is inside X_u's bounds on every state at once)."
                    if any(lim.kind == "unsafe" for lim in bands.limits) else "."))
    return "  \n".join(lines)


def phase_view(st: State, rec: Iteration | None, dims: tuple[int, int], window, shown: dict[str, bool],
               run: np.ndarray | None, level_slice: tuple[np.ndarray, str] | None = None) -> dict:
    """What the phase plane shows, as data for :func:`vitl_viz.figures.view_figure`: regions, level
    regions (a constraint's violated set on the slice ``level_slice``, ``(point, text)``, X_0's centre
    by default: label, convex polygons, boundary),
    flowpipe polygons (time colours; a period meeting X_u in the violation's), X_I cells,
    trajectories and the counterexample's run ``run``, clipped to ``window`` in the projection ``dims``."""
    lo, hi = (np.asarray(w, float) for w in window)
    win = (lo, hi)
    out: dict[str, Any] = {"labels": tuple(st.scene.problem.system.labels[k] for k in dims), "window": win,
                           "regions": [], "flowpipe": [], "cells": [], "runs": []}
    for name, label, s, _ in regions(st):
        poly = clip_polygons([polygon(s, dims, win)], win)[0]
        if len(poly) >= 3:
            out["regions"].append((name.split("_")[0], label, poly))
    at, where = slice_of(st) if level_slice is None else level_slice
    out["levels"] = [(f"{label}, {where}", *level_geometry(st, h, dims, win, at)) for _, label, h in level_regions(st)]
    fp = None if rec is None else rec.flowpipe
    if fp is not None:
        colours = time_colours(max(fp.horizon + 1, 1))
        meets = fp.meets_unsafe if fp.meets_unsafe is not None else np.zeros(fp.horizon, bool)
        for what in ("interval", "point"):
            if shown.get(what):
                polys = clip_polygons(flowpipe_polygons(fp, what, dims), win)
                for k, poly in enumerate(polys):
                    c = VIOLATION if what == "interval" and k < len(meets) and meets[k] else colours[min(k, len(colours) - 1)]
                    out["flowpipe"].append((poly, tuple(int(x) for x in c), 0.45 if what == "interval" else 0.25))
    part = st.partition
    if shown.get("cells") and part is not None:
        i, j = dims
        out["cells"] = [(c.box.lo[[i, j]], c.box.hi[[i, j]], CELL_COLOUR[cell_group(c.verdict)]) for c in part.cells]
    sim = st.simulation
    if shown.get("trajectories") and sim is not None:  # one polyline per group, runs apart by a NaN row
        states = sim.trajectories.states[:, :, list(dims)]
        for mask, colour in ((sim.safe, TRAJ_SAFE), (~sim.safe, VIOLATION)):
            if mask.any():
                runs = states[mask]
                gaps = np.full((len(runs), 1, 2), np.nan)
                out["runs"].append((np.concatenate([runs, gaps], axis=1).reshape(-1, 2), colour, 0.6))
    if run is not None:
        out["runs"].append((run[:, list(dims)], VIOLATION, 2.0))
    return out


class TimePlotPanel:
    """The *Time plot* folder (caption, *States* chooser, one uPlot per state shown) and the
    *Export figure* button, drawn by the app's painter (:meth:`sync`) for the θ shown."""

    def __init__(self, server: viser.ViserServer, app: Any, order: float):
        self.server, self.app = server, app
        g = server.gui
        self._setting = False
        self._key: tuple | None = None
        self.plots: dict[int, Any] = {}  # state -> its uPlot
        self._plot_keys: dict[int, tuple] = {}
        self.bands: TimeBands | None = None
        self.shown: list[int] = []
        self.last_figure: dict[str, tuple[str, bytes]] = {}  # format -> (file name, content) of the last export
        self._scene: str | None = None
        self.folder = g.add_folder("Time plot", order=order)
        with self.folder:
            self.gui_caption = g.add_markdown("")
            self.gui_states = g.add_dropdown("States", CHOICES, initial_value=EVERY)
            self.gui_chosen = g.add_folder("Chosen states", expand_by_default=False)
            self.plot_folder = g.add_folder(None)
        self.boxes: list[Any] = []
        self.gui_states.on_update(lambda _: self._setting or app._request())
        with app.gui_result_folder:
            self.gui_export = g.add_button("Export figure", hint="the phase plane and the time plot shown, as PNG and SVG")
        self.gui_export.on_click(lambda ev: self.export(ev.client))

    # -------------------------------------------------------------- chooser
    def _new_scene(self, st: State, dims: tuple[int, int]) -> None:
        """Checkboxes for the scene's states; the chooser at every state (at most EVERY_UP_TO) or the property's."""
        g = self.server.gui
        for b in self.boxes:
            b.remove()
        n = st.scene.problem.system.n
        default = set(states_for(st, PROPERTY, dims, []))
        with self.gui_chosen:
            self.boxes = [g.add_checkbox(name, initial_value=i in default) for i, name in enumerate(st.scene.problem.system.state_names)]
        for b in self.boxes:
            b.on_update(self._ticked)
        self._setting = True
        try:
            self.gui_states.value = EVERY if n <= EVERY_UP_TO else PROPERTY
        finally:
            self._setting = False
        self._scene = st.scene.name

    def _ticked(self, _) -> None:
        if self._setting:
            return
        if self.gui_states.value != CHOSEN:
            self._setting = True
            try:
                self.gui_states.value = CHOSEN
            finally:
                self._setting = False
        self.app._request()

    # ---------------------------------------------------------------- draw
    def sync(self, st: State, rec: Iteration | None, dims: tuple[int, int], upto: int | None = None) -> None:
        """Bring the time plot up to the θ shown (called by the painter; only what changed is sent);
        ``upto``: the periods of ``rec`` the animation has revealed so far (:meth:`vitl_viz.layers.PlotLayers.reveal`)."""
        if st.scene.name != self._scene or len(self.boxes) != st.scene.problem.system.n:
            self._new_scene(st, dims)
        shown = states_for(st, self.gui_states.value, dims, [bool(b.value) for b in self.boxes])
        partial = st.partial  # (replaced, never appended to, by the worker: this list stays as it is)
        if upto is not None and (rec is None or rec.flowpipe is None or upto >= rec.flowpipe.horizon):
            upto = None  # all of it
        key = (id(st.scene), id(rec), rec is not None and rec.flowpipe is not None, st.horizon, tuple(shown),
               len(partial), st.partial_at, id(partial[-1]) if partial else None, upto)
        if key != self._key:
            self._key = key
            self.bands = bands = time_bands(st, rec, partial, upto)
            self.shown = shown
            self._draw(bands, shown)
        text = caption(st, self.bands, self.shown)
        if self.gui_caption.content != text:
            self.gui_caption.content = text

    def _draw(self, bands: TimeBands, shown: list[int]) -> None:
        g = self.server.gui
        t = bands.times()
        for i in list(self.plots):
            if i not in shown or self._plot_keys[i][0] != bands.scene:
                self.plots.pop(i).remove()
                del self._plot_keys[i]
        for i in shown:
            data, series, bands_cfg = self._plot_data(bands, i, t)
            values = np.concatenate(data[1:] + (() if bands.whole is None else (bands.whole[0][i:i + 1], bands.whole[1][i:i + 1])))
            values = values[np.isfinite(values)]
            visible = bool(len(values))
            if not visible:  # nothing to scale the plot by: hidden until a flowpipe comes
                values = np.zeros(1)
            # the y range is given, not uPlot's: its auto-range over NaN (a limit outside its time
            # span, periods the flowpipe did not reach) gives no scale at all
            a, b = float(values.min()), float(values.max())
            pad = 0.06 * (b - a) if b > a else max(abs(a), 1.0) * 0.1
            scales = {"x": viser.uplot.Scale(time=False), "y": viser.uplot.Scale(auto=False, range=(a - pad, b + pad))}
            labels = tuple(s["label"] for s in series)
            key = (bands.scene, labels, len(t))
            h = self.plots.get(i)
            if h is not None and self._plot_keys[i] == key:
                h.data = data
                if h.scales != scales:
                    h.scales = scales
                if h.visible != visible:
                    h.visible = visible
                continue
            if h is not None:
                h.remove()
            with self.plot_folder:
                h = g.add_uplot(data=data, series=series, bands=bands_cfg, title=bands.names[i], height=PLOT_HEIGHT,
                                scales=scales, legend=viser.uplot.Legend(live=True), order=float(i), visible=visible)
            self.plots[i], self._plot_keys[i] = h, key

    @staticmethod
    def _plot_data(bands: TimeBands, i: int, t: np.ndarray):
        """uPlot's arrays, series and bands for state ``i``: the flowpipe's band, then each limit's sides."""
        lo, hi = bands.band(i)
        data = [t, lo, hi]
        series = [viser.uplot.Series(label="t [s]"),
                  viser.uplot.Series(label="lower", stroke=rgba_css(BAND), width=1, points={"show": False}),
                  viser.uplot.Series(label="upper", stroke=rgba_css(BAND), width=1, points={"show": False})]
        fills = [viser.uplot.Band(series=(2, 1), fill=rgba_css(BAND, 0.35))]
        for lim in bands.limits_of(i):
            colour = REGION_STYLE[lim.kind][0]
            first = len(data)
            for side, v in lim.sides:
                data.append(bands.limit_line(lim, v))
                series.append(viser.uplot.Series(
                    label=lim.text(side, v, bands.period), stroke=rgba_css(colour), width=2, dash=(6, 4),
                    points={"show": lim.few_instants(bands.period), "size": 7, "fill": rgba_css(colour)}))
            opacity = REGION_STYLE[lim.kind][1]
            if len(lim.sides) == 2 and opacity is not None:
                fills.append(viser.uplot.Band(series=(first + 1, first), fill=rgba_css(colour, opacity * 0.6)))
        return tuple(data), tuple(series), tuple(fills)

    # -------------------------------------------------------------- export
    def export(self, client: Any = None) -> threading.Thread:
        """Render the current view as PNG and SVG on a thread of its own and send both to ``client``
        (every client when None); the figure's files are kept in :attr:`last_figure`."""
        app = self.app
        with app._draw_lock:
            st = app.worker.state
            with app.worker.lock:
                rec = st.current
            dims, frame = app.nav.dims, app.layers.frame
            shown_layers = {"interval": app.layers.interval.shown, "point": app.layers.point.shown,
                            "cells": app.layers.show_cells, "trajectories": app.layers.show_trajectories}
            shown = list(self.shown) or states_for(st, self.gui_states.value, dims, [bool(b.value) for b in self.boxes])
            run = app._counterexample_run(st, rec)
            bands = time_bands(st, rec)
            phase = phase_view(st, rec, dims, (frame.lo.copy(), frame.hi.copy()), shown_layers, run, app.layers.slice)

        def work() -> None:  # matplotlib's drawing: off the GUI's and the painter's threads
            from .figures import view_figure

            try:
                files = view_figure(bands.title, phase, bands, shown)
                stem = f"vitl_{bands.scene}_{bands.theta.split(' (')[0].replace(' ', '_').replace('θ', 'theta')}"
                self.last_figure = {fmt: (f"{stem}.{fmt}", content) for fmt, content in files.items()}
                targets = [client] if client is not None else list(self.server.get_clients().values())
                for c in targets:
                    for name, content in self.last_figure.values():
                        c.send_file_download(name, content, save_immediately=True)
                app.on_message(st, "Figure exported", f"{bands.title}: {', '.join(n for n, _ in self.last_figure.values())}", "success")
            except Exception:  # a figure must never take the server down
                import traceback

                traceback.print_exc()
                app.on_message(st, "Export failed", "The figure could not be drawn (details in the server's log).", "error")

        th = threading.Thread(target=work, name="vitl-figure", daemon=True)
        th.start()
        return th


__all__ = ["TimePlotPanel", "TimeBands", "Limit", "time_bands", "limits", "states_for", "phase_view", "theta_label",
           "CHOICES", "EVERY", "PROPERTY", "PROJECTION", "CHOSEN"]
