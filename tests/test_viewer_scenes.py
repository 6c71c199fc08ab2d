"""Every registered scene opens in the viewer and verifies (issue 21 item 1).

Driven through the GUI handles as in tests/test_viewer.py: choose the scene in the dropdown,
press Reset, then Verify; the verdict the status panel shows must be in the group of
``verify(scene.problem, controller, scene.verify_options)`` for the scene's shipped network
(the learner's first θ where it ships none).  Scenes whose verification takes more than ~10 s
on this machine are in :data:`SLOW` and run in a test marked ``slow``.
"""

import re
import time

import numpy as np
import pytest
import viser
from conftest import free_port

from engine.reach import verdict_group, verify
from scenes import REGISTRY, get_scene
from vitl_viz.app import ViewerApp

IDLE_S = 600.0  # a wait that ends as soon as the viewer is idle; the machine may be loaded

SLOW = {"arch-double-pendulum-more", "arch-nav-set", "arch-quad", "arch-airplane", "arch-docking"}
MANUAL = {"arch-double-pendulum-less", "arch-nav-point", "arch-cartpole"}
"""Scenes whose verification in the viewer takes many minutes (Double Pendulum less robust's split of
171 cells took over 15 min there on an idle machine, against 4.4 min for `vitl verify`): checked by
`make test-manual`, not by CI (their verdicts are `tests/test_arch.py`'s)."""
FAST = sorted(set(REGISTRY) - SLOW - MANUAL)


@pytest.fixture(scope="module")
def app():
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    app = ViewerApp(server, "acc", animate_s=0.0)
    messages = []
    shown = app.on_message
    app.on_message = lambda st, title, body, kind: (messages.append((title, body, kind)), shown(st, title, body, kind))
    app.messages = messages
    yield app
    app.close()
    server.stop()


def shown_verdict(app) -> str:
    m = re.search(r"\*\*Verdict\*\*: (\S+) —", app.gui_status.content)
    assert m, app.gui_status.content
    return m.group(1)


def open_and_verify(app, name: str) -> None:
    scene = get_scene(name)
    if app.worker.state.scene.name != name:
        app.gui_scene.value = name
        assert app.wait_idle(IDLE_S)
        app.gui_reset.value = True
        time.sleep(0.05)
        assert app.wait_idle(IDLE_S)
    st = app.worker.state
    assert st.scene.name == name and st.status == "idle" and not st.error, (name, st.status, st.error)
    assert app.gui_dims.value.split(" / ") == [scene.problem.system.state_names[k] for k in scene.projection]
    if st.cannot_learn:  # said before Start, and Start and Step are off
        assert app.gui_start.disabled and app.gui_step.disabled
        assert "Learning not available" in app.gui_status.content
    controller = scene.controller if scene.controller is not None else scene.template.build(app.worker.theta0)
    app.gui_verify.value = True
    time.sleep(0.05)
    assert app.wait_idle(IDLE_S), name
    assert st.status == "idle" and not st.error and st.current is not None and st.current.flowpipe is not None, name
    assert not any(m[0] == "Error" for m in app.messages), app.messages
    expected = verify(scene.problem, controller, scene.verify_options)
    assert verdict_group(shown_verdict(app)) == verdict_group(expected.verdict.kind), name
    assert np.array_equal(st.current.theta, np.asarray(scene.template.theta_of(controller), dtype=float))


@pytest.mark.parametrize("name", FAST)
def test_every_scene_opens_and_verifies(app, name):
    open_and_verify(app, name)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SLOW))
def test_every_slow_scene_opens_and_verifies(app, name):
    open_and_verify(app, name)


@pytest.mark.manual
@pytest.mark.timeout(7200)
@pytest.mark.parametrize("name", sorted(MANUAL))
def test_the_longest_scenes_open_and_verify(app, name):
    open_and_verify(app, name)


def test_a_shipped_network_scene_says_why_it_cannot_learn(app):
    open_and_verify(app, "reachnn-b6-relu")
    n = len(app.messages)
    app.worker.post("start")  # (the button is off; a command posted anyway is refused with the reason)
    assert app.wait_idle(IDLE_S)
    assert app.messages[n][0] == "Cannot learn" and "no unsafe set" in app.messages[n][1]
    assert app.worker.state.status == "idle" and not app.worker.state.history


def test_the_first_draw_after_a_verification_fits_the_flowpipe(app):
    """Issue 21 item 7: an ARCH scene opened zoomed on X_0 with the flowpipe out of the window."""
    open_and_verify(app, "arch-tora")
    fp = app.worker.state.current.flowpipe
    lo, hi = app.nav.window
    assert app.gui_view.content == "", app.gui_view.content  # no period leaves the window
    i, j = app.nav.dims
    for s in fp.time_interval_sets:
        a, b = s.bounds()
        assert np.all(a[[i, j]] >= lo) and np.all(b[[i, j]] <= hi)
    assert tuple(app.layers.frame.lo) == tuple(lo)  # drawn in that window
    window = app.nav.window
    app.gui_verify.value = True  # a later flowpipe draws in the same window
    time.sleep(0.05)
    assert app.wait_idle(IDLE_S)
    assert app.nav.window is window
    app.gui_zoom_x0.value = True
    assert app.wait_idle(IDLE_S)
    assert "leave the window" in app.gui_view.content
    app.gui_fit.value = True  # Fit fits the sets and the flowpipe again
    assert app.wait_idle(IDLE_S)
    assert app.gui_view.content == "" and np.allclose(app.nav.window, window)


def test_a_goal_unbounded_in_a_coordinate_does_not_blow_the_window_up():
    """arch-quad's goal is ±1e6 in the coordinates it leaves free: the window follows X_0 there."""
    from types import SimpleNamespace

    from vitl_viz.layers import problem_window

    scene = get_scene("arch-quad")
    st = SimpleNamespace(scene=scene)
    glo, ghi = scene.problem.goal.bounds()
    free = [k for k in range(scene.problem.system.n) if ghi[k] - glo[k] > 1e5]
    assert free, "arch-quad's goal is expected to leave some coordinate unbounded"
    x0lo, x0hi = scene.problem.x0.bounds()
    flat = [k for k in free if x0hi[k] == x0lo[k]]
    assert flat, "arch-quad's X_0 is expected to fix some coordinate"
    for k in (free[0], flat[0]):
        lo, hi = problem_window(st, (k, 2))
        assert np.all(hi - lo < 10) and np.all(hi - lo > 0.1), (k, lo, hi)  # the goal's x3 is [0.94, 1.06]
        assert lo[0] <= x0lo[k] and x0hi[k] <= hi[0] and lo[1] <= glo[2] and ghi[2] <= hi[1]


def test_a_verification_shows_its_period_in_the_status(app, monkeypatch):
    """Issue 21 item 9: while a verification runs the status says "period k of H" (from the
    engine's checkpoints, drawn by the painter) and the progress bar follows the periods."""
    open_and_verify(app, "reachnn-b1-relu")
    report = app.worker._report

    def slowly(where):  # each checkpoint a little slower, so that the painter draws several of them
        time.sleep(0.02)
        report(where)

    monkeypatch.setattr(app.worker, "_report", slowly)
    seen, bars = set(), []
    app.gui_verify.value = True
    deadline = time.time() + IDLE_S
    while time.time() < deadline:
        seen.update(re.findall(r"period (\d+) of 35", app.gui_status.content))
        bars.append(app.gui_progress.value)
        if app.worker.idle() and seen:
            break
        time.sleep(0.01)
    assert app.wait_idle(IDLE_S)
    assert len(seen) >= 2, seen  # more than one period shown, in the status panel itself
    assert not re.search(r"period \d+ of", app.gui_status.content)  # gone once the verification is done
    assert 0 < max(b for b in bars if b < 100) < 100


def _nodes(app) -> set[str]:
    return {h.name for h in app.layers.static_nodes if hasattr(h, "name")}


def test_the_property_is_drawn_from_its_parts_with_the_counterexample(app):
    """Issue 21 item 10: every region of the property's parts is drawn (a windowed condition with its
    window in the legend), and a violated verdict's counterexample run is drawn in its own style."""
    from engine.simulate import rollout

    open_and_verify(app, "arch-single-pendulum")  # a condition: x1 in [0, 1] for t in [0.5, 1]
    st = app.worker.state
    assert {"/sets/condition", "/sets/condition_outline", "/sets/x0"} <= _nodes(app)
    assert "condition 0 (inside, t in [0.5, 1])" in app.gui_legend.content
    assert not app.layers.counterexample_nodes  # proved: no counterexample
    open_and_verify(app, "acc")  # θ_0 enters X_u
    v = st.current.verdict
    assert v.violated and v.counterexample is not None
    names = [h.name for h in app.layers.counterexample_nodes]
    assert "/counterexample/run" in names
    # the line drawn is the simulated run from the counterexample's initial state
    run = rollout(st.scene.problem.system, st.scene.template.build(st.current.theta), np.asarray(v.counterexample)[None], st.horizon).states[0]
    fr = app.layers.frame
    drawn = app.layers.counterexample_nodes[0].points[:, 0, :2].astype(float)
    back = drawn / fr.scale + fr.lo + np.array([fr.width, fr.height]) / 2 / fr.scale
    i, j = app.nav.dims
    inside = np.all((run[:-1, [i, j]] >= fr.lo) & (run[:-1, [i, j]] <= fr.hi), axis=1)
    assert np.allclose(back[: inside.sum()], run[:-1][inside][:, [i, j]], atol=1e-3 * (fr.hi - fr.lo).max())
    assert "**Violation**" in app.gui_view.content
    open_and_verify(app, "arch-tora")  # a safe set: drawn as an outline only
    assert "/sets/safe_outline" in _nodes(app) and "/sets/safe" not in _nodes(app)
    assert "safe set (outline)" in app.gui_legend.content and not app.layers.counterexample_nodes


def test_the_first_period_failing_a_stay_inside_part_is_drawn_as_failing(app):
    """A property without X_u (a safe set to stay inside) colours the first period whose set leaves
    the safe set as a period meeting X_u is coloured: arch-tora's network on a safe box cut to
    x1 >= -0.9, verified (no search) over 6 periods, its verdict's unsafe_step drawn in the
    violation colour and no other period."""
    from dataclasses import replace

    from engine.learn import Iteration
    from engine.reach import TaylorReachOptions, verify
    from engine.sets import Box
    from vitl_viz.palette import VIOLATION

    open_and_verify(app, "arch-tora")
    sc = get_scene("arch-tora")
    lo, hi = np.asarray(sc.problem.safe.lo, float).copy(), np.asarray(sc.problem.safe.hi, float)
    lo[0] = -0.9
    p = replace(sc.problem, safe=Box(lo, hi), horizon=6)
    res = verify(p, sc.controller, TaylorReachOptions(order=4, substeps=4, counterexample=False))
    k = res.verdict.unsafe_step
    assert not res.proved and k is not None and 0 <= k < res.flowpipe.horizon, res.verdict.reason
    lo_k, hi_k = res.flowpipe.time_interval_sets[k].bounds()
    assert lo_k[0] < -0.9  # that period's set does reach past the cut
    rec = Iteration(0, np.asarray(sc.template.theta_of(sc.controller), float), {}, res, 0.0)
    app.layers.draw_flowpipe(rec, (0, 1))
    colours = [tuple(h.color) for h in app.layers.interval.handles[: res.flowpipe.horizon]]
    assert [j for j, c in enumerate(colours) if c == tuple(VIOLATION)] == [k]
    app.layers.draw_flowpipe(app.worker.state.current, app.nav.dims)  # the scene's own flowpipe again


def test_no_two_meanings_share_a_colour():
    from vitl_viz.layers import CELL_COLOUR, REGION_STYLE, TRAJ_SAFE

    colours = [c for c, _, _ in REGION_STYLE.values()] + list(CELL_COLOUR.values()) + [TRAJ_SAFE]
    assert len(set(colours)) == len(colours), colours


def test_the_projection_proposed_is_where_the_run_leaves_the_region_most():
    """A run that leaves arch-tora's safe box [-2, 2]^4 far in x3 and a little in x1 is shown at x1 / x3."""
    from types import SimpleNamespace

    from vitl_viz.layers import violation_projection

    st = SimpleNamespace(scene=get_scene("arch-tora"))
    run = np.zeros((50, 4))
    run[:, 2] = np.linspace(0, 3.5, 50)  # 1.5 outside in x3
    run[:, 0] = np.linspace(0, 2.2, 50)  # 0.2 outside in x1
    run[:, 3] = 1.9  # inside
    (i, j), why = violation_projection(st, run)
    assert (i, j) == (0, 2) and why.index("x3") < why.index("x1")
