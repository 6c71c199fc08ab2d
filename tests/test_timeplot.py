"""The time plot beside the phase plane and *Export figure* (issue 21): driven in-process through the
GUI handles, as tests/test_viewer.py does; assertions on the arrays the uPlots would send."""

import time
from types import SimpleNamespace

import numpy as np
import pytest
import viser
from conftest import free_port, limit

from engine.sets import Polytope
from scenes import get_scene
from vitl_viz.app import ViewerApp
from vitl_viz.timeplot import CHOSEN, EVERY, PROPERTY, caption, limits, states_for

IDLE_S = limit(120.0)


def open_app(scene: str):
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    app = ViewerApp(server, scene, animate_s=0.0)
    messages = []
    shown = app.on_message
    app.on_message = lambda st, title, body, kind: (messages.append((title, body, kind)), shown(st, title, body, kind))
    app.messages = messages
    return server, app


@pytest.fixture
def oscillator():
    server, app = open_app("oscillator")
    yield app
    app.close()
    server.stop()


def press(app, handle):
    handle.value = True
    time.sleep(0.05)
    assert app.wait_idle(IDLE_S)


def box_of(s):
    """Sound per-state bounds of a set, computed here from its points and hull allowance (not the module's code)."""
    if isinstance(s, Polytope):
        n = s.dim
        _, b = s.covering_halfspaces(np.vstack([np.eye(n), -np.eye(n)]))
        return -b[n:], b[:n]
    return s.lo, s.hi


def assert_plots_are_the_flowpipe(app, rec):
    """Every state's uPlot: its band is the boxes of ``rec``'s time-interval sets, period by period,
    and each box holds its set's points."""
    fp = rec.flowpipe
    T = app.worker.state.scene.problem.system.period
    for i, h in app.timeplot.plots.items():
        t, lo, hi = h.data[:3]
        assert np.allclose(t, np.repeat(np.arange(fp.horizon + 1), 2)[1:-1] * T)
        for k, s in enumerate(fp.time_interval_sets):
            a, b = box_of(s)
            assert lo[2 * k] == lo[2 * k + 1] == a[i] and hi[2 * k] == hi[2 * k + 1] == b[i], (i, k)
            assert np.all(s.points[:, i] >= a[i]) and np.all(s.points[:, i] <= b[i])


def test_the_time_plot_is_the_flowpipe_of_the_theta_shown(oscillator):
    app = oscillator
    st = app.worker.state
    assert sorted(app.timeplot.plots) == [0, 1] and "No flowpipe for this θ yet" in app.timeplot.gui_caption.content
    press(app, app.gui_verify)
    assert_plots_are_the_flowpipe(app, st.current)
    assert "**θ_0** of **oscillator**" in app.timeplot.gui_caption.content
    assert f"**{st.current.verdict.kind}**" in app.timeplot.gui_caption.content
    # the property on x1: X_u's extent [-0.3, -0.25] dashed over the horizon, the goal's [-0.05, 0.05] at every instant
    h = app.timeplot.plots[0]
    labels = [s["label"] for s in h.series]
    assert labels[:3] == ["t [s]", "lower", "upper"]
    assert "unsafe X_u ≥ -0.3" in labels and "unsafe X_u ≤ -0.25" in labels
    assert "goal X_g (instants 0–15) ≥ -0.05" in labels and "goal X_g (instants 0–15) ≤ 0.05" in labels
    unsafe_lo = h.data[labels.index("unsafe X_u ≥ -0.3")]
    assert np.all(unsafe_lo == -0.3)
    # learning: each step's record is drawn, and scrubbing back draws iteration 0's own boxes
    press(app, app.gui_step)
    press(app, app.gui_step)
    assert_plots_are_the_flowpipe(app, st.history[-1])
    assert f"**iteration {st.history[-1].index}**" in app.timeplot.gui_caption.content
    last = app.timeplot.plots[0].data[1].copy()
    app.gui_timeline.value = 0
    assert app.wait_idle(IDLE_S) and st.index == 0
    assert_plots_are_the_flowpipe(app, st.history[0])
    assert "**iteration 0**" in app.timeplot.gui_caption.content
    assert not np.array_equal(last, app.timeplot.plots[0].data[1])


class _SlowAbstraction:
    """The scene's own network abstraction, ``delay`` s slower a period (a large network's pace)."""

    def __init__(self, base, delay: float):
        self.base, self.delay = base, delay

    def abstract(self, controller, x):
        time.sleep(self.delay)
        return self.base.abstract(controller, x)


def test_the_time_plot_grows_with_the_periods_of_a_verification_under_way(oscillator):
    """Verify of a θ whose periods take 0.2 s each: the band shows the periods done so far (they are the
    final flowpipe's first boxes, of the same θ), the caption says so, and the whole flowpipe at the end."""
    import dataclasses

    from engine.geometry import flowpipe_bounds

    app = oscillator
    st = app.worker.state
    st.verify_options = dataclasses.replace(st.verify_options, abstraction=_SlowAbstraction(st.verify_options.abstraction, 0.2))
    seen = []
    app.gui_verify.value = True
    t0 = time.time()
    while st.current is None or st.current.flowpipe is None or not app.worker.idle():
        assert time.time() - t0 < IDLE_S, "the verification did not end"
        b, text = app.timeplot.bands, app.timeplot.gui_caption.content
        if b is not None and b.enclosed and not b.verdict:
            seen.append((b.enclosed, b.lo.copy(), b.hi.copy(), text))
        time.sleep(0.02)
    assert app.wait_idle(IDLE_S)
    H = st.horizon
    counts = [e for e, _, _, _ in seen]
    assert len(set(counts)) >= 2 and counts == sorted(counts) and max(counts) < H, counts
    lo, hi = flowpipe_bounds(st.current.flowpipe)
    for e, blo, bhi, text in seen:
        assert np.array_equal(blo, lo[:e]) and np.array_equal(bhi, hi[:e])
    assert any(f"Verifying this θ: its first {e} of {H} periods" in text for e, _, _, text in seen)
    assert_plots_are_the_flowpipe(app, st.current)
    assert not st.partial and f"**{st.current.verdict.kind}**" in app.timeplot.gui_caption.content


def _recording_bands(app):
    """Every TimeBands the time plot draws, with its caption (wraps the panel's _draw)."""
    seen, draw = [], app.timeplot._draw

    def recording(bands, shown):
        draw(bands, shown)
        seen.append((bands, caption(app.worker.state, bands, shown)))

    app.timeplot._draw = recording
    return seen


def _assert_each_is_its_own_thetas(app, seen):
    """Every band drawn is named by the iteration whose flowpipe it is (its first periods or all of them)."""
    from engine.geometry import flowpipe_bounds

    by_label = {f"iteration {r.index}": r for r in app.worker.state.history}
    for bands, _ in seen:
        if not bands.enclosed:
            continue
        lo, hi = flowpipe_bounds(by_label[bands.theta].flowpipe)
        e = bands.enclosed
        assert np.array_equal(bands.lo, lo[:e]) and np.array_equal(bands.hi, hi[:e]), bands.theta
        assert bands.revealing == (e < len(lo)) and bands.horizon == app.worker.state.horizon


def test_the_time_plot_reveals_the_periods_the_animation_reveals():
    """Animation 0.3 s per iteration: while the phase plane reveals an iteration's periods, the time plot
    shows the same ones (its first k, k growing to all), named by that iteration, then the whole."""
    from engine.geometry import flowpipe_bounds

    server, app = open_app("oscillator")
    try:
        app.animate_s = 0.3
        revealed = []
        reveal = app.layers.interval.reveal
        app.layers.interval.reveal = lambda upto: (revealed.append(upto), reveal(upto))
        seen = _recording_bands(app)
        for _ in range(2):
            revealed.clear()
            press(app, app.gui_step)
            rec = app.worker.state.current
            H = rec.flowpipe.horizon
            mine = [(b, text) for b, text in seen if b.theta == f"iteration {rec.index}"]
            counts = [b.enclosed for b, _ in mine]
            # the phase plane's reveals, chunk by chunk, are the time plot's periods, then the whole
            assert counts == sorted(counts) and counts[-1] == H and len(set(counts)) >= 3, counts
            assert [k for k in revealed if k < H] == [k for k in counts if k < H], (revealed, counts)
            assert all("Animation: its first" in text for b, text in mine if b.revealing)
            # the scale stays the whole flowpipe's while its periods come
            lo, hi = flowpipe_bounds(rec.flowpipe)
            assert all(np.array_equal(b.whole[0], lo.min(axis=0)) and np.array_equal(b.whole[1], hi.max(axis=0))
                       for b, _ in mine if b.revealing)
            assert_plots_are_the_flowpipe(app, rec)
        _assert_each_is_its_own_thetas(app, seen)
    finally:
        app.close()
        server.stop()


def test_while_learning_runs_the_time_plot_follows_each_iteration_of_the_theta_shown(oscillator):
    """Start without animation: each band the time plot draws is the flowpipe of the iteration it names
    (never the next iterate's sets under verification), and it ends on the last iteration's."""
    app = oscillator
    st = app.worker.state
    app.worker.post("options", max_iter=3)
    assert app.wait_idle(IDLE_S) and st.options.max_iter == 3
    seen = _recording_bands(app)
    press(app, app.gui_start)
    t0 = time.time()
    while st.status == "running":
        assert time.time() - t0 < IDLE_S
        time.sleep(0.05)
    assert app.wait_idle(IDLE_S) and len(st.history) >= 2
    drawn = {b.theta for b, _ in seen if b.enclosed}
    assert len(drawn) >= 2 and f"iteration {st.history[-1].index}" in drawn, drawn
    _assert_each_is_its_own_thetas(app, seen)
    assert_plots_are_the_flowpipe(app, st.current)
    assert f"**iteration {st.current.index}** of **oscillator**" in app.timeplot.gui_caption.content


def test_a_reset_to_another_scene_clears_the_time_plot_and_names_the_scene(oscillator):
    app = oscillator
    press(app, app.gui_verify)
    app.gui_scene.value = "arch-tora"
    assert app.wait_idle(IDLE_S)
    press(app, app.gui_reset)
    st = app.worker.state
    assert st.scene.name == "arch-tora" and st.current is None
    assert sorted(app.timeplot.plots) == [0, 1, 2, 3]  # four states: every one shown
    assert "**θ_0 (the shipped network)** of **arch-tora**" in app.timeplot.gui_caption.content and "No flowpipe" in app.timeplot.gui_caption.content
    for h in app.timeplot.plots.values():  # no band (nothing of the oscillator's), the safe box [-2, 2] on each state
        assert np.all(np.isnan(h.data[1])) and np.all(np.isnan(h.data[2]))
        labels = [s["label"] for s in h.series]
        assert "safe set ≥ -2" in labels and "safe set ≤ 2" in labels, labels
        assert len(h.data[0]) == 2 * st.horizon


def test_arch_tora_relu_tanh_goal_at_the_last_instant_and_the_states_chooser():
    server, app = open_app("arch-tora-relu-tanh")
    try:
        st = app.worker.state
        press(app, app.gui_verify)
        assert st.current.flowpipe is not None and not any(m[0] == "Error" for m in app.messages)
        assert_plots_are_the_flowpipe(app, st.current)
        T, H = st.scene.problem.system.period, st.horizon
        # the goal x1 in [-0.1, 0.2], x2 in [-0.9, -0.6] at the last instant only (its x3, x4 are free: not drawn)
        for i, (a, b) in ((0, (-0.1, 0.2)), (1, (-0.9, -0.6))):
            h = app.timeplot.plots[i]
            labels = [s["label"] for s in h.series]
            lo = h.data[labels.index(f"goal X_g (instant {H}) ≥ {a:.4g}")]
            assert np.all(np.isnan(lo[:-1])) and lo[-1] == a and h.data[0][-1] == H * T
            assert h.series[labels.index(f"goal X_g (instant {H}) ≤ {b:.4g}")]["points"]["show"]
        assert all(len(app.timeplot.plots[i].series) == 3 for i in (2, 3))
        # the chooser: the property's states (x1, x2, the projection's), then one state ticked
        app.timeplot.gui_states.value = PROPERTY
        assert app.wait_idle(IDLE_S) and sorted(app.timeplot.plots) == [0, 1]
        for i, box in enumerate(app.timeplot.boxes):
            box.value = i == 3
        assert app.wait_idle(IDLE_S)
        assert app.timeplot.gui_states.value == CHOSEN and sorted(app.timeplot.plots) == [3]
        assert_plots_are_the_flowpipe(app, st.current)
        assert "1 of 4 states" in app.timeplot.gui_caption.content
    finally:
        app.close()
        server.stop()


def test_twelve_states_open_on_the_property_and_the_projection_lists_its_states_first():
    """arch-quad: the goal bounds x3 alone (the others are +-1e6): the time plot opens on x3 and the
    projection's states, and the projections with x3 come right after the scene's own."""
    from vitl_viz.navigation import projection_options

    st = SimpleNamespace(scene=get_scene("arch-quad"))
    st.problem = st.scene.problem
    assert states_for(st, PROPERTY, st.scene.projection, []) == sorted({2} | set(st.scene.projection))
    assert states_for(st, EVERY, st.scene.projection, []) == list(range(12))
    assert [(lim.state, lim.lo, lim.hi) for lim in limits(st)] == [(2, 0.94, 1.06)]
    opts = projection_options(st)
    assert opts[0] == "x3 / x6" and len(opts) == 66
    with_x3 = [k for k, o in enumerate(opts) if "x3" in o.split(" / ")]
    assert with_x3 == list(range(len(with_x3)))  # every pair with x3 before every pair without


def test_export_figure_gives_a_png_and_an_svg_titled_with_scene_iteration_and_verdict(oscillator):
    app = oscillator
    press(app, app.gui_step)
    st = app.worker.state
    rec = st.current
    app.timeplot.export(None).join(limit(60))
    files = app.timeplot.last_figure
    assert set(files) == {"png", "svg"}
    png_name, png = files["png"]
    svg_name, svg = files["svg"]
    assert png_name == "vitl_oscillator_iteration_0.png" and svg_name == "vitl_oscillator_iteration_0.svg"
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    title = f"oscillator — iteration {rec.index} — {rec.verdict.kind}"
    assert svg.lstrip().startswith(b"<?xml") and f">{title}<".encode() in svg  # the title, as text
    from io import BytesIO

    from PIL import Image

    img = Image.open(BytesIO(png))
    assert img.info.get("Title") == title and img.size[0] > 800 and img.size[1] > 400
    assert any(m[0] == "Figure exported" and title in m[1] for m in app.messages), app.messages


def test_the_palette_gives_one_colour_per_meaning_to_the_viewer_and_the_figures():
    from vitl_viz import figures, layers, palette

    colours = ([c for c, _, _ in palette.REGION_STYLE.values()] + list(palette.CELL_COLOUR.values())
               + [palette.TRAJ_SAFE, palette.FLOWPIPE_BAND, palette.CURVE_COLOUR, *palette.METRIC_COLOURS])
    assert len(set(colours)) == len(colours), colours
    assert layers.REGION_STYLE is palette.REGION_STYLE and layers.CELL_COLOUR is palette.CELL_COLOUR
    assert figures.GROUP_COLOURS == {g: palette.hex_colour(c) for g, c in palette.GROUP_COLOUR.items()}
    assert palette.GROUP_COLOUR["proved"] == palette.CELL_COLOUR["proved"]


def test_the_metric_curves_take_their_colours_from_the_palette(oscillator):
    """The status panel's curves: each term's stroke is the palette's metric colour (none of the
    plot's), the second one dashed, after one Step of the oscillator."""
    from vitl_viz import palette

    app = oscillator
    press(app, app.gui_step)
    h = app.curves.plots[("d_u", "d_g")]
    strokes = [s["stroke"] for s in h.series[1:]]
    assert strokes == [palette.rgba_css(c) for c in palette.METRIC_COLOURS]
    assert "dash" not in h.series[1] and tuple(h.series[2]["dash"]) == palette.METRIC_DASHES[1]
    others = {palette.rgba_css(c) for c, _, _ in palette.REGION_STYLE.values()} | {
        palette.rgba_css(c) for c in (*palette.CELL_COLOUR.values(), palette.VIOLATION, palette.TRAJ_SAFE, palette.FLOWPIPE_BAND)}
    assert not set(strokes) & others and len(set(strokes)) == 2


def test_the_verifier_hands_out_each_period_as_it_is_done_and_set_bounds_hold_the_sets():
    """engine.cancel.observing gets every period's record of a Taylor verification, in order, each the
    flowpipe's own; set_bounds holds every point of a polytope and bounds a half-space on one state only."""
    from engine.cancel import observing
    from engine.geometry import set_bounds
    from engine.reach import verify
    from engine.sets import HalfSpace

    scene = get_scene("oscillator")
    got = []
    with observing(lambda where, piece: got.append((where, piece))):
        theta = scene.make_learner(scene.learn_options(), scene.verify_options, scene.problem).theta
        res = verify(scene.problem, scene.template.build(np.asarray(theta, float)), scene.verify_options)
    fp, H = res.flowpipe, scene.problem.horizon
    assert [w for w, _ in got] == [f"period {k + 1} of {H}" for k in range(fp.horizon)]
    assert all(piece.interval is s for (_, piece), s in zip(got, fp.time_interval_sets))
    for s in fp.time_interval_sets:
        lo, hi = set_bounds(s)
        assert np.all(s.points >= lo) and np.all(s.points <= hi)  # (the hull's vertices may lie a rounding allowance out)
    assert [list(b) for b in set_bounds(HalfSpace([0.0, -2.0], 1.0))] == [[-np.inf, -0.5], [np.inf, np.inf]]
    assert [list(b) for b in set_bounds(HalfSpace([1.0, 1.0], 1.0))] == [[-np.inf, -np.inf], [np.inf, np.inf]]


def test_a_windowed_condition_is_drawn_over_the_periods_it_constrains():
    """arch-single-pendulum: x1 in [0, 1] for t in [0.5, 1] (period 0.05): periods 10-19, the part's own."""
    from vitl_viz.timeplot import TimeBands

    sc = get_scene("arch-single-pendulum")
    st = SimpleNamespace(scene=sc, problem=sc.problem)
    (lim,) = limits(st)
    part = sc.problem.parts[0]
    assert part.periods(sc.problem) == list(range(10, 20))
    assert (lim.kind, lim.state, lim.lo, lim.hi) == ("condition", 0, 0.0, 1.0)
    assert lim.text("≥", lim.lo, 0.05) == "condition 0 (periods 10–19) ≥ 0"
    bands = TimeBands("s", "θ_0", "", ("x1", "x2"), 0.05, 20, np.zeros((0, 2)), np.zeros((0, 2)), (lim,))
    line = bands.limit_line(lim, lim.hi)
    t = bands.times()
    assert np.array_equal(np.isfinite(line), (t >= 0.5 - 1e-12) & (t <= 1.0 + 1e-12)) and np.all(line[np.isfinite(line)] == 1.0)
