"""PNG figures of a sweep, like the paper's: learning curves, final reachable sets, X_I; and the
viewer's *Export figure* (:func:`view_figure`: the phase plane and the time plot, PNG and SVG).

Everything is drawn from the run records of :mod:`engine.experiment` (the JSON files
a sweep writes), so figures can be redrawn from a finished folder without rerunning
anything.  matplotlib with the Agg backend: no display needed.  The colours are the
viewer's (:mod:`vitl_viz.palette`, Okabe-Ito: one colour per meaning; the flowpipe by time).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from engine.experiment import METHODS
from engine.geometry import polygon, scene_window

from .palette import (CURVE_COLOUR, FLOWPIPE_BAND, GOAL_COLOUR, GROUP_COLOUR, REGION_STYLE, TRAJ_SAFE, UNSAFE_COLOUR, X0_COLOUR,
                      hex_colour)
from .plot import time_colours

__all__ = ["write_figures", "learning_curves", "reachable_sets", "partitions", "suite_figure", "view_figure"]

CURVE = hex_colour(CURVE_COLOUR)  # every method's curve (each has its own panel, titled)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _signed_log(y: np.ndarray) -> np.ndarray:
    return np.sign(y) * np.log10(1.0 + np.abs(y))


def _padded(series: list[list[float]]) -> np.ndarray:
    """Runs of different lengths, each held at its last value (a finished run stays finished)."""
    n = max(len(s) for s in series)
    return np.array([list(s) + [s[-1]] * (n - len(s)) for s in series], dtype=float)


def learning_curves(records: list[dict], path: Path) -> Path | None:
    """One panel per (method, series): mean over seeds with ± one standard deviation shaded."""
    groups: dict[tuple[str, str], list[list[float]]] = {}
    xlabel = {}
    for r in records:
        if not r.get("curve"):
            continue
        for name, values in r["curve"]["series"].items():
            if values:
                groups.setdefault((r["method"], name), []).append(values)
                xlabel[r["method"]] = r["curve"]["x"]
    if not groups:
        return None
    plt = _plt()
    fig, axes = plt.subplots(1, len(groups), figsize=(4.2 * len(groups), 3.4), squeeze=False)
    for ax, ((method, name), series) in zip(axes[0], groups.items()):
        y = _padded(series)
        # metrics span many decades (1e-6 near a proof, 1e2 when unstable): sign * log10(1 + |y|)
        log = method != "ddpg" and np.nanmax(np.abs(y)) > 10 * max(np.nanmin(np.abs(y[y != 0])) if np.any(y != 0) else 1, 1e-12)
        z = _signed_log(y) if log else y
        mean, std = z.mean(axis=0), z.std(axis=0)
        x = np.arange(len(mean))
        c = CURVE
        ax.plot(x, mean, color=c, lw=1.5)
        ax.fill_between(x, mean - std, mean + std, color=c, alpha=0.25, lw=0)
        ax.axhline(0.0, color="0.6", lw=0.8, ls="--")
        ax.set_title(f"{METHODS.get(method, method)}: {name} ({len(series)} runs)")
        ax.set_xlabel(xlabel[method])
        ax.set_ylabel(f"sign·log10(1+|{name}|)" if log else name)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return path


def _draw_sets(ax, scene, window) -> None:
    p = scene.problem
    for s, colour, label in ((p.unsafe, hex_colour(UNSAFE_COLOUR), "unsafe"), (p.goal, hex_colour(GOAL_COLOUR), "goal"),
                             (p.x0, hex_colour(X0_COLOUR), "X_0")):
        poly = polygon(s, window=window)
        if len(poly):
            ax.fill(poly[:, 0], poly[:, 1], color=colour, alpha=0.45, lw=1.2, ec=colour, label=label, zorder=3)


def _window(scene, record: dict, grow: float = 3.0):
    """The scene's sets and ``record``'s final sets, but at most ``grow`` times the
    scene's own window: a diverging flowpipe must not shrink the others to a dot."""
    lo, hi = scene_window([scene.problem.x0, scene.problem.goal] + ([] if scene.problem.unsafe_bounded is None else [scene.problem.unsafe_bounded]))
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    pts = [np.asarray(poly) for poly in record.get("final_sets", []) if len(poly)]
    if pts:
        allp = np.concatenate(pts)
        allp = allp[np.all(np.isfinite(allp), axis=1)]
        if len(allp):
            lo, hi = np.minimum(lo, allp.min(axis=0)), np.maximum(hi, allp.max(axis=0))
            pad = 0.05 * (hi - lo)
            lo, hi = np.maximum(lo - pad, centre - grow * half), np.minimum(hi + pad, centre + grow * half)
    return lo, hi


def reachable_sets(scene, records: list[dict], path: Path) -> Path:
    """One panel per method: the final flowpipe of its first seed against X_u, X_g, X_0."""
    plt = _plt()
    methods = list(dict.fromkeys(r["method"] for r in records))
    fig, axes = plt.subplots(1, len(methods), figsize=(4.2 * len(methods), 3.8), squeeze=False)
    names = scene.problem.system.labels
    for ax, method in zip(axes[0], methods):
        r = next(r for r in records if r["method"] == method)
        window = _window(scene, r)
        _draw_sets(ax, scene, window)
        final = r.get("final_sets", [])
        for poly, c in zip(final, time_colours(max(len(final), 1))):  # coloured by time, as in the viewer
            poly = np.asarray(poly)
            if len(poly) >= 3:
                ax.fill(poly[:, 0], poly[:, 1], color=hex_colour(c), alpha=0.3, lw=0.4, ec=hex_colour(c))
        ax.set_xlim(window[0][0], window[1][0])
        ax.set_ylim(window[0][1], window[1][1])
        ax.set_title(f"{METHODS.get(method, method)}, seed {r['seed']}: {r['verdict']}")
        ax.set_xlabel(names[0])
        ax.set_ylabel(names[1])
    axes[0][0].legend(loc="best", fontsize=8)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return path


GROUP_COLOURS = {group: hex_colour(c) for group, c in GROUP_COLOUR.items()}


def _verdict_colour(kind: str) -> str:
    """Green for every proved word (``reach-avoid``, ``reached``, ``proved``), orange for the violated ones."""
    from engine.reach.result import verdict_group

    return GROUP_COLOURS[verdict_group(kind)]


def partitions(scene, records: list[dict], path: Path) -> Path:
    """One panel per method: the X_I partition of its first seed (sky blue: proved, as in the viewer)."""
    plt = _plt()
    methods = list(dict.fromkeys(r["method"] for r in records))
    fig, axes = plt.subplots(1, len(methods), figsize=(3.6 * len(methods), 3.4), squeeze=False)
    x0 = scene.problem.x0
    for ax, method in zip(axes[0], methods):
        r = next(r for r in records if r["method"] == method)
        for c in r["partition"]:
            (x, y), (X, Y) = c["lo"][:2], c["hi"][:2]
            ax.add_patch(plt.Rectangle((x, y), X - x, Y - y, fc=_verdict_colour(c["verdict"]), ec="k", lw=0.5))
        ax.set_xlim(x0.lo[0], x0.hi[0])
        ax.set_ylim(x0.lo[1], x0.hi[1])
        ax.set_title(f"{METHODS.get(method, method)}: X_I {r['x_i_fraction']:.3f}")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return path


def write_figures(scene, records: list[dict], out_dir: str | Path) -> list[Path]:
    """``learning_curves.png`` (if anything was learned), ``reachable_sets.png``, ``x_i.png``."""
    out = Path(out_dir)
    paths = [learning_curves(records, out / "learning_curves.png")]
    if scene.problem.system.n >= 2:
        paths.append(reachable_sets(scene, records, out / "reachable_sets.png"))
        paths.append(partitions(scene, records, out / "x_i.png"))
    return [p for p in paths if p is not None]


def suite_figure(record: dict, path: Path) -> Path:
    """One suite instance (a record of :func:`engine.suite.run_instance`): the flowpipe's
    time-interval sets projected on the scene's projection, with the simulated runs."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.2, 4.4))
    sets = record.get("interval_sets", [])
    for poly, c in zip(sets, time_colours(max(len(sets), 1))):  # coloured by time, as in the viewer
        p = np.asarray(poly)
        if len(p) >= 3:
            ax.fill(p[:, 0], p[:, 1], color=hex_colour(c), alpha=0.35, lw=0.4, ec=hex_colour(c))
        else:
            ax.plot(p[:, 0], p[:, 1], color=hex_colour(c), lw=0.8)
    for name, poly in record.get("regions", []):
        p = np.asarray(poly)
        colour, opacity, _ = REGION_STYLE.get(name.split(" ")[0], REGION_STYLE["condition"])
        alpha = 0.0 if opacity is None else opacity
        ax.fill(p[:, 0], p[:, 1], color=hex_colour(colour), alpha=alpha, lw=1.2, ec=hex_colour(colour), ls="--" if alpha == 0 else "-")
    for run in record.get("runs", []):
        r = np.asarray(run, dtype=float)
        ax.plot(r[:, 0], r[:, 1], color=hex_colour(TRAJ_SAFE), lw=0.6, alpha=0.7)
    if record.get("runs"):
        starts = np.asarray([r[0] for r in record["runs"]], dtype=float)
        ax.plot(starts[:, 0], starts[:, 1], ".", color=hex_colour(X0_COLOUR), ms=3, label="X_0 samples")
    labels = record.get("labels") or ["", ""]
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    colour = _verdict_colour(record["verdict"])
    ax.set_title(f"{record['scene']}: {record['verdict']} ({record['time_s']:.1f} s)", color=colour, fontsize=10)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return path


def view_figure(title: str, phase: dict, bands, states: list[int], formats=("png", "svg")) -> dict[str, bytes]:
    """The viewer's current view as files ``{format: bytes}``: the phase plane ``phase``
    (:func:`vitl_viz.timeplot.phase_view`: its regions, flowpipe polygons, X_I cells and runs in
    the window shown) beside the time plot ``bands`` (:class:`vitl_viz.timeplot.TimeBands`) of
    ``states``, one panel each, under ``title`` (scene, iteration, verdict).

    Drawn on a matplotlib ``Figure`` of its own (no pyplot state: safe beside other threads)."""
    from io import BytesIO

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    k = max(len(states), 1)
    cols = 1 if k <= 4 else 2 if k <= 8 else 3
    rows = -(-k // cols)
    fig = Figure(figsize=(5.2 + 3.6 * cols, max(4.6, 1.7 * rows + 0.9)))
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(rows, 1 + cols, width_ratios=[1.45] + [1.0] * cols)
    _phase_plane(fig.add_subplot(grid[:, 0]), phase)
    t = bands.times()
    for n, i in enumerate(states):
        ax = fig.add_subplot(grid[n // cols, 1 + n % cols])
        _time_panel(ax, bands, i, t)
        if n + cols >= len(states):  # the lowest panel of its column
            ax.set_xlabel("t [s]")
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    import matplotlib

    out = {}
    with matplotlib.rc_context({"svg.fonttype": "none"}):  # the SVG's text stays text (a paper's editor can change it)
        for fmt in formats:
            buf = BytesIO()
            fig.savefig(buf, format=fmt, dpi=130, metadata={"Title": title})
            out[fmt] = buf.getvalue()
    return out


def _phase_plane(ax, phase: dict) -> None:
    lo, hi = phase["window"]
    for kind, label, poly in phase["regions"]:
        colour, opacity, _ = REGION_STYLE[kind]
        c = hex_colour(colour)
        if opacity is None:
            ax.fill(poly[:, 0], poly[:, 1], fill=False, ec=c, lw=2.0, label=label, zorder=2)
        else:
            ax.fill(poly[:, 0], poly[:, 1], color=c, alpha=opacity, ec=c, lw=1.2, label=label, zorder=2)
    colour, opacity, _ = REGION_STYLE["unsafe"]  # a constraint's violated set: X_u's style (as the viewer draws it)
    for label, cells, boundary in phase.get("levels", []):
        from matplotlib.collections import LineCollection, PolyCollection

        c = hex_colour(colour)
        ax.add_collection(PolyCollection(cells, facecolors=c, alpha=opacity, linewidths=0, zorder=2))
        ax.add_collection(LineCollection(boundary, colors=c, linewidths=1.2, zorder=2, label=label))
    polys = [(poly, colour, alpha) for poly, colour, alpha in phase["flowpipe"] if len(poly) >= 3]
    if polys:  # one collection: a figure of hundreds of periods draws in a fraction of the time of one patch each
        from matplotlib.collections import PolyCollection

        rgba = [tuple(c / 255.0 for c in colour) + (alpha,) for _, colour, alpha in polys]
        ax.add_collection(PolyCollection([p for p, _, _ in polys], facecolors=rgba,
                                         edgecolors=[c[:3] + (min(1.0, 2 * c[3]),) for c in rgba], linewidths=0.4, zorder=3))
    for clo, chi, colour in phase["cells"]:
        ax.add_patch(_rectangle(clo, chi, hex_colour(colour)))
    for run, colour, width in phase["runs"]:
        ax.plot(run[:, 0], run[:, 1], color=hex_colour(colour), lw=width, alpha=0.8 if width < 1 else 1.0, zorder=5)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_xlabel(phase["labels"][0])
    ax.set_ylabel(phase["labels"][1])
    if phase["regions"] or phase.get("levels"):
        ax.legend(loc="upper right", fontsize=7, framealpha=0.85)  # ("best" weighs every artist: seconds)


def _rectangle(lo, hi, colour):
    from matplotlib.patches import Rectangle

    return Rectangle((lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1], fc=colour, ec="k", lw=0.4, alpha=0.6, zorder=4)


def _time_panel(ax, bands, i: int, t: np.ndarray) -> None:
    """State ``i`` against time: the flowpipe's per-period boxes as a band, the property's bounds dashed."""
    lo, hi = bands.band(i)
    band = hex_colour(FLOWPIPE_BAND)
    if np.isfinite(lo).any():
        ax.fill_between(t, lo, hi, color=band, alpha=0.45, lw=0.6, ec=band, label="flowpipe")
    for lim in bands.limits_of(i):
        colour, opacity, _ = REGION_STYLE[lim.kind]
        c = hex_colour(colour)
        for side, v in lim.sides:
            y = bands.limit_line(lim, v)
            ax.plot(t, y, color=c, lw=1.6, ls="--", marker="o" if lim.few_instants(bands.period) else None, ms=4, label=lim.text(side, v, bands.period))
        if len(lim.sides) == 2 and opacity is not None:
            if lim.t1 > lim.t0:
                ax.fill_between(t, bands.limit_line(lim, lim.lo), bands.limit_line(lim, lim.hi), color=c, alpha=opacity * 0.6, lw=0)
            else:  # one instant (a goal at the last step): the interval there
                ax.vlines(lim.t0, lim.lo, lim.hi, color=c, lw=4, alpha=0.6)
    ax.set_xlim(t[0], t[-1] + 0.02 * (t[-1] - t[0]))
    ax.set_ylabel(bands.names[i])
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=6)


def _save(fig, path) -> None:
    """``fig`` to ``path`` whole or not at all (the format from the suffix, which the temporary file keeps)."""
    from engine.atomic import replacing

    with replacing(path) as tmp:
        fig.savefig(tmp, dpi=110)
