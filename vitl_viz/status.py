"""The status panel's texts and the metric curves: what the run is doing, in sentences.

Pure functions of the worker's :class:`~vitl_viz.worker.State` (the app puts them into
its ``gui_*`` handles), plus :class:`MetricCurves`, one uPlot per set of metric values.
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np
import viser
import viser.uplot

from engine.learn import Iteration
from engine.metrics import METRICS, make_metric

from .palette import METRIC_COLOURS, METRIC_DASHES, rgba_css
from .worker import ERROR, PROVED, RUNNING, State, XiSearch


PERIOD = re.compile(r"period (\d+) of (\d+)")  # in State.where: the verification's period under way


def _symlog(x: np.ndarray) -> np.ndarray:
    return np.sign(x) * np.log10(1.0 + np.abs(x))


def theta_text(theta, whole: bool = False) -> str:
    """θ summarised: its size, norm and first entries (all of them when ``whole``)."""
    t = np.asarray(theta, dtype=float).reshape(-1)
    if whole or t.size <= 6:
        return f"**θ** ({t.size}) = [{', '.join(f'{x:.4g}' for x in t)}]"
    head = ", ".join(f"{x:.4g}" for x in t[:4])
    return f"**θ**: {t.size} entries, ‖θ‖ = {np.linalg.norm(t):.4g}, [{head}, …, {t[-1]:.4g}]"


def status_text(st: State) -> str:
    """Status, what is busy, settings waiting for Reset, and the verdict of the θ shown."""
    lines = [f"**Status**: {st.status}" + (f" — {st.error}" if st.status == ERROR else "")
             + (f" — phase: {st.phase}" if st.phase else "")]
    if st.busy:
        lines.append(f"**Busy**: {st.busy}" + (f" — {st.where}" if st.where else ""))
    elif st.where:
        lines.append(f"**Verifying**: {st.where}")
    if st.cannot_learn:
        lines.append(f"**Learning not available**: {st.cannot_learn.split('; ')[0]}. *Verify* checks the network shown.")
    if st.pending:
        lines.append(f"**Reset to apply**: {', '.join(f'{k} = {v}' for k, v in st.pending.items())}")
    if st.loaded_from:
        lines.append(f"**Loaded** from {st.loaded_from}")
    cur = st.current
    if cur is None:
        what = "press Verify" if st.cannot_learn else "press Start or Step (Verify: check θ_0 without learning)"
        lines.append(f"Scene **{st.scene.name}**, horizon {st.horizon}, metric {st.options.metric}"
                     + ("" if st.cannot_learn else f", {st.options.gradient_kind} gradients") + f": {what}.")
        return "  \n".join(lines)
    metrics = ", ".join(f"{k} = {v:.4g}" for k, v in cur.values.items())
    if st.history:
        lines.append(f"**Iteration** {cur.index}" + ("" if st.shown < 0 else f" (of {st.history[-1].index})"))
    else:
        lines.append(f"**θ_0** of scene **{st.scene.name}**" + (" (its shipped network)" if st.scene.controller is not None else "")
                     + f", horizon {st.horizon}")
    if metrics:
        lines.append(f"**Metrics**: {metrics}")
    if cur.gradient:  # the gradients taken at the θ shown, and the method the next iteration uses
        names = {"u": "safety", "g": "goal"}
        norms = ", ".join(f"|∇ {names.get(k, k)}| = {float(np.linalg.norm(g)):.3g}" for k, g in cur.gradient.items())
        lines.append(f"**Gradient** at this θ: {norms} (next iteration: {st.options.gradient_kind})")
    if cur.flowpipe is None:
        lines.append("**Verdict**: verifying this θ…")
    else:
        lines.append(f"**Verdict**: {cur.verdict.kind} — {cur.verdict.reason}")
        lines.append(f"**{'Time per iteration' if st.history else 'Verification'}**: {1e3 * cur.time_s:.1f} ms")
    return "  \n".join(lines)


def search_text(search: XiSearch | None, label: str) -> str:
    """The X_I search of the θ shown (``label``): proved fraction, cells by verdict, how far it got."""
    if search is None:
        return f"*No X_I search for {label} yet.*"
    part = search.partition
    counts = ", ".join(f"{v} {k}" for k, v in sorted(part.counts().items()))
    what = {"searching": f"searching… round {part.depth}: {search.cells_done}/{search.cells_round} cells",
            "cancelled": f"cancelled after round {part.depth}", "done": f"depth {part.depth}"}[search.state]
    return (f"**X_I for {label}**: proved fraction **{part.proved_fraction:.3f}** "
            f"({len(part.cells)} cells: {counts}) — {what}")


def export_text(st: State, search: XiSearch | None, sim, label: str) -> str:
    """What *Export JSON* writes for the θ shown (``label``) at once, and how far a search for it is."""
    if not st.history:
        return "*Export JSON writes the θ shown once an iteration has run (or a result is loaded).*"
    if search is None:
        xi = "none yet (*Export with X_I* adds it)"
    elif search.state == "searching":
        xi = f"searching… round {search.partition.depth}: {search.cells_done}/{search.cells_round} cells"
    elif search.state == "cancelled":
        xi = "none (the search was cancelled; *Export with X_I* starts it again)"
    else:
        xi = f"proved fraction {search.partition.proved_fraction:.3f}"
    runs = "none" if sim is None else f"{sim.safe.size} runs"
    return f"**Export of {label}**: X_I {xi}; simulations {runs}"


def simulation_text(sim, label: str) -> str:
    if sim is None:
        return f"*No simulations of {label} yet.*"
    return (f"**Simulations of {label}** ({sim.safe.size} runs): safe rate **{100 * sim.safe_rate:.1f} %**, "
            f"goal rate **{100 * sim.goal_rate:.1f} %**")


def progress(st: State, search: XiSearch | None, max_depth: int) -> tuple[float, bool]:
    """The progress bar (percent) and whether it moves: a running X_I search's rounds of
    ``max_depth + 1``, a verification's periods, else iterations of ``max_iter + 1`` (full once proved)."""
    periods = PERIOD.findall(st.where)
    if search is not None and search.state == "searching":
        done = search.cells_done / max(search.cells_round, 1)
        value = 100.0 * min(1.0, (search.partition.depth + done) / (max_depth + 1))
    elif periods and st.status != RUNNING:  # a verification: its periods done
        k, H = (int(x) for x in periods[-1])
        value = 100.0 * (k - 1) / max(H, 1)
    elif st.history:
        frac = (st.history[-1].index + 1) / (st.options.max_iter + 1)
        value = 100.0 if st.status == PROVED else 100.0 * min(1.0, frac)
    else:
        value = 0.0
    return value, st.status == RUNNING or busy(st, search)


def busy(st: State, search: XiSearch | None) -> bool:
    """The worker computes something Pause can stop."""
    return bool(st.busy) or (search is not None and search.state == "searching")


def curve_style(i: int) -> dict:
    """The ``i``-th term's stroke (and dash) of a metric curve, from :data:`vitl_viz.palette.METRIC_COLOURS`."""
    k = i % len(METRIC_COLOURS)
    dash = METRIC_DASHES[k]
    return {"stroke": rgba_css(METRIC_COLOURS[k])} | ({} if dash is None else {"dash": dash})


class MetricCurves:
    """One plot per set of metric values recorded (a hybrid run's phases record different ones),
    each on a sign · log10(1 + |x|) scale, labelled with which way is better, in the palette's metric
    colours (:func:`curve_style`)."""

    def __init__(self, server: viser.ViserServer, folder: Any):
        self.server, self.folder = server, folder
        self.plots: dict[tuple[str, ...], Any] = {}
        self._directions: dict[str, int] = {}

    def direction(self, st: State, key: str) -> int:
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

    def draw(self, st: State, history: list[Iteration]) -> None:
        groups: dict[tuple[str, ...], list[Iteration]] = {}
        for r in history:
            if r.values:
                groups.setdefault(tuple(r.values), []).append(r)
        for keys, h in self.plots.items():
            if keys not in groups and h.visible:
                h.visible = False
        for keys, recs in groups.items():
            x = np.array([r.index for r in recs], dtype=float)
            ys = [_symlog(np.array([r.values[k] for r in recs], dtype=float)) for k in keys]
            h = self.plots.get(keys)
            if h is None:
                with self.folder:
                    series = [viser.uplot.Series(label="iteration")] + [
                        viser.uplot.Series(label=f"{k} ({'↑' if self.direction(st, k) > 0 else '↓'} better)", width=2,
                                           **curve_style(i))
                        for i, k in enumerate(keys)
                    ]
                    h = self.server.gui.add_uplot(
                        data=(x, *ys), series=tuple(series),
                        title=f"{', '.join(keys)}: sign · log10(1 + |x|)",
                        scales={"x": viser.uplot.Scale(time=False)}, aspect=1.6,
                    )
                self.plots[keys] = h
            else:
                h.data = (x, *ys)
                if not h.visible:
                    h.visible = True
