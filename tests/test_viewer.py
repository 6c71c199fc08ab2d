"""The viewer driven through its GUI handles (setting ``handle.value`` fires callbacks).

Assertions are on what the server would send to a browser: the scene nodes in
viser's persistent message buffer, the GUI contents, and the worker's state.
"""

import json
import re
import subprocess
import sys
import time
from pathlib import Path
from urllib.request import urlopen

import numpy as np
import pytest
import viser
from conftest import free_port, limit

from engine.abstraction import BernsteinAbstraction
from engine.metrics import METRICS
from engine.reach import REACH_AVOID, PolynomialPointMap
from vitl_viz.app import ViewerApp
from vitl_viz.status import theta_text

# How long a test waits for the worker to go idle: generous, since the wait ends as soon as it
# is idle; a loaded machine (the suite beside other work) makes a step many times slower.
IDLE_S = limit(120.0)

ROOT = Path(__file__).resolve().parents[1]


def _recording(app):
    """``app`` with the messages it shows kept in ``app.messages`` (title, body, kind)."""
    messages = []
    app.on_message_orig = app.on_message

    def record(st, title, body, kind):
        messages.append((title, body, kind))
        app.on_message_orig(st, title, body, kind)

    app.on_message = record
    app.messages = messages
    return app


@pytest.fixture
def viewer():
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    app = _recording(ViewerApp(server, "acc", animate_s=0.0))
    yield app
    app.close()
    server.stop()


def buffer(app):
    return app.server._websock_server._broadcast_buffer.message_from_id


def node_names(app) -> set[str]:
    """Scene nodes a newly connecting browser would receive."""
    return {m.name for m in buffer(app).values()
            if isinstance(getattr(m, "name", None), str) and not type(m).__name__.startswith("Remove")}


def click(handle):
    handle.value = True


def run_to_end(app, timeout=90):
    click(app.gui_start)
    time.sleep(0.05)
    assert app.wait_idle(limit(timeout)), "worker did not finish"


def test_static_scene(viewer):
    names = node_names(viewer)
    for n in ("/sets/unsafe", "/sets/goal", "/sets/x0", "/sets/unsafe_outline", "/axes/frame", "/axes/xlabel", "/axes/ylabel"):
        assert n in names, n
    texts = {m.props.text for m in buffer(viewer).values() if type(m).__name__ == "LabelMessage"}
    assert "s [m]" in texts and "v [m/s]" in texts
    assert {"120", "130", "140", "150"} <= texts  # tick labels in the scene's units
    assert viewer.gui_degree.disabled  # linear controller: no Bernstein degree
    assert viewer.gui_dims.disabled  # two states: one projection
    assert not viewer.gui_slice.visible and "/sets/constraint" not in names  # no nonlinear constraint: no slice to choose


def test_learning_to_a_proof_through_the_gui(viewer):
    run_to_end(viewer)
    st = viewer.worker.state
    assert st.status == "proved" and st.history[-1].verdict.kind == REACH_AVOID
    assert "reach-avoid" in viewer.gui_status.content and "**Iteration**" in viewer.gui_status.content
    flow = sorted(n for n in node_names(viewer) if n.startswith("/flowpipe/step_"))
    assert len(flow) == st.horizon == 120
    assert all(h.visible for h in viewer.layers.interval.handles)
    assert viewer.gui_timeline.max == len(st.history) - 1 and viewer.gui_timeline.value == len(st.history) - 1
    curves = viewer.curves.plots[("d_u", "d_g")]
    assert len(curves.data[0]) == len(st.history) and curves.visible
    assert [s["label"] for s in curves.series[1:]] == ["d_u (↑ better)", "d_g (↑ better)"]
    assert viewer.gui_progress.value == 100.0
    assert any(m[0] == "Proved" for m in viewer.messages)
    # the drawn polygons are the engine's time-interval sets, mapped to world units
    fp = st.history[-1].reach
    k = 37
    verts = viewer.layers.interval.handles[k].vertices[:, :2]
    back = verts / viewer.layers.frame.scale + viewer.layers.frame.lo + np.array([viewer.layers.frame.width, viewer.layers.frame.height]) / 2 / viewer.layers.frame.scale
    assert fp.flowpipe.time_interval_sets[k].contains_points(back, tol=1e-3).all()


def test_timeline_scrubs_history(viewer):
    run_to_end(viewer)
    first = viewer.layers.interval.handles[0].vertices.copy()
    viewer.gui_timeline.value = 0
    assert viewer.wait_idle(IDLE_S)
    assert viewer.worker.state.shown == 0
    assert not np.allclose(first, viewer.layers.interval.handles[0].vertices)
    assert "**Iteration** 0 (of" in viewer.gui_status.content


def test_step_pause_and_live_hyperparameters(viewer):
    click(viewer.gui_step)
    assert viewer.wait_idle(IDLE_S)
    assert len(viewer.worker.state.history) == 1 and viewer.worker.state.status == "paused"
    viewer.gui_alpha.value = "5e-5"
    viewer.gui_lam.value = "2.0"
    assert viewer.wait_idle(IDLE_S)
    assert "applies at the next iteration" in viewer.gui_ack.content
    click(viewer.gui_step)
    assert viewer.wait_idle(IDLE_S)
    assert viewer.worker.learner.options.alpha == 5e-5 and viewer.worker.learner.options.lam == 2.0
    assert len(viewer.worker.state.history) == 2
    viewer.gui_metric.value = "wasserstein"
    click(viewer.gui_step)
    assert viewer.wait_idle(IDLE_S)
    assert set(viewer.worker.state.history[-1].values) == {"W_u", "W_g"}


def test_problem_changes_wait_for_reset(viewer):
    viewer.gui_horizon.value = 100
    assert viewer.wait_idle(IDLE_S)
    assert "Reset to apply" in viewer.gui_status.content
    click(viewer.gui_start)
    assert viewer.wait_idle(IDLE_S)
    assert viewer.worker.state.status == "idle" and any(m[0] == "Reset needed" for m in viewer.messages)
    click(viewer.gui_reset)
    click(viewer.gui_step)
    assert viewer.wait_idle(IDLE_S)
    st = viewer.worker.state
    assert st.horizon == 100 and st.history[-1].flowpipe.horizon <= 100
    assert sum(h.visible for h in viewer.layers.interval.handles) == st.history[-1].flowpipe.horizon


def test_a_run_under_way_goes_on_while_changes_wait_for_reset(viewer):
    """Issue 21 item 6: after a change that waits for Reset, Pause then Step or Start continues the
    run with its settings (they refused with 'Reset needed'); Start on a finished run leaves Pause dark."""
    click(viewer.gui_step)
    assert viewer.wait_idle(IDLE_S)
    viewer.gui_horizon.value = 100
    assert viewer.wait_idle(IDLE_S)
    assert "Reset to apply" in viewer.gui_status.content
    click(viewer.gui_step)
    assert viewer.wait_idle(IDLE_S)
    st = viewer.worker.state
    assert len(st.history) == 2 and st.status == "paused" and st.horizon == 120 and st.pending == {"horizon": 100}
    click(viewer.gui_start)
    click(viewer.gui_pause)
    assert viewer.wait_idle(IDLE_S)
    run_to_end(viewer)  # Start goes on to the proof, with the run's horizon
    assert st.status == "proved" and st.history[-1].flowpipe.horizon == 120 and len(st.history) > 2
    assert not any(m[0] == "Reset needed" for m in viewer.messages)
    click(viewer.gui_start)  # a finished run: refused, and Pause is not left lit
    assert viewer.wait_idle(IDLE_S)
    assert viewer.messages[-1][0] == "Finished" and viewer.gui_pause.disabled and st.status == "proved"
    click(viewer.gui_reset)
    assert viewer.wait_idle(IDLE_S)
    assert st.horizon == 100 and not st.pending


def test_partition_cells_coloured_by_verdict(viewer, tmp_path):
    doc = {"scene": "acc", "controller": {"type": "linear", "K": [[0.4658, -1.5]], "b": [0.0]}, "history": []}
    viewer.worker.post("load", name="late-braking.json", content=json.dumps(doc).encode())
    assert viewer.wait_idle(IDLE_S)
    viewer.gui_depth.value = 6
    click(viewer.gui_search)
    assert viewer.wait_idle(IDLE_S)
    part = viewer.worker.state.partition
    counts = part.counts()
    assert counts["reach-avoid"] > 0 and counts.get("unsafe", 0) > 0
    for key, verdict in (("proved", "reach-avoid"), ("violated", "unsafe")):
        node = viewer.layers.cell_nodes[key]
        assert len(node.batched_positions) == counts[verdict]
    from vitl_viz.layers import CELL_COLOUR
    from vitl_viz.palette import GOAL_COLOUR

    assert tuple(viewer.layers.cell_nodes["proved"].batched_colors[0]) == CELL_COLOUR["proved"] != GOAL_COLOUR
    assert f"{part.proved_fraction:.3f}" in viewer.gui_xi.content and "X_I for iteration 0" in viewer.gui_xi.content
    assert 0 < part.proved_fraction < 1


def test_cells_are_coloured_by_the_verdict_type_whatever_the_word():
    """The ARCH-COMP and ReachNN problems' proofs say ``reached`` or ``proved``: green as a
    reach-avoid proof is (they were drawn grey as unknown); both violation words orange."""
    from vitl_viz.layers import CELL_COLOUR, cell_group
    from vitl_viz.figures import GROUP_COLOURS, _verdict_colour

    for word, group in (("reach-avoid", "proved"), ("reached", "proved"), ("proved", "proved"),
                        ("unsafe", "violated"), ("violated", "violated"), ("unknown", "unknown")):
        assert cell_group(word) == group and group in CELL_COLOUR
        assert _verdict_colour(word) == GROUP_COLOURS[group]
    assert cell_group("pending") == "pending"


def test_simulate_draws_trajectories(viewer):
    run_to_end(viewer)
    viewer.gui_sim_n.value = 40
    click(viewer.gui_simulate)
    assert viewer.wait_idle(IDLE_S)
    sim = viewer.worker.state.simulation
    assert sim.safe_rate == 1.0 and "safe rate **100.0 %**" in viewer.gui_sim.content
    seg = viewer.layers.trajectory_nodes["safe"].points
    steps = sim.trajectories.states[:, :: sim.trajectories.substeps // 4].shape[1]
    assert seg.shape == (40 * (steps - 1), 2, 3)
    assert "unsafe" not in viewer.layers.trajectory_nodes


def test_export_and_load_round_trip(viewer, tmp_path):
    run_to_end(viewer)
    viewer.gui_sim_n.value = 500
    click(viewer.gui_simulate)
    click(viewer.gui_export_xi)  # (Export JSON alone writes what exists: tests/test_viewer_repair.py)
    assert viewer.wait_idle(IDLE_S)
    doc = json.loads(viewer.last_export)
    for key in ("scene", "metric", "seed", "iterations", "verdict", "theta", "controller", "x_i", "x_i_fraction",
                "safe_rate", "goal_rate", "history", "time_s", "flowpipe"):
        assert key in doc, key
    assert doc["verdict"] == "reach-avoid" and doc["x_i_fraction"] == 1.0 and doc["safe_rate"] == 1.0
    # the exported file is what `vitl verify --controller` reads
    f = tmp_path / "r.json"
    f.write_bytes(viewer.last_export)
    from vitl_viz.cli import main

    assert main(["verify", "acc", "--controller", str(f)]) == 0
    click(viewer.gui_reset)
    viewer.worker.post("load", name="r.json", content=viewer.last_export)
    assert viewer.wait_idle(IDLE_S)
    st = viewer.worker.state
    assert st.loaded_from == "r.json" and st.status == "proved"
    assert len(st.history) == len(doc["history"])
    assert "Loaded" in viewer.gui_status.content


@pytest.mark.parametrize(
    "content,needle",
    [
        (b"\xff\xfe not utf8", "utf-8"),
        (b"{not json", "Expecting"),
        (b"[1, 2]", "not a JSON object"),
        (b'{"scene": "acc"}', "missing keys"),
        (b'{"scene": "nope", "controller": {}, "history": []}', "unknown scene"),
        (b'{"scene": "acc", "controller": {"type": "linear", "K": [[1]]}, "history": []}', "2 states"),
    ],
)
def test_corrupt_result_files(viewer, content, needle):
    before = list(viewer.worker.state.history)
    viewer.worker.post("load", name="bad.json", content=content)
    assert viewer.wait_idle(IDLE_S)
    title, body, kind = viewer.messages[-1]
    assert title == "Cannot load result" and kind == "error" and needle in body
    assert viewer.worker.state.history == before and viewer.worker.state.status == "idle"


def test_bad_controls_give_messages_not_crashes(viewer):
    viewer.gui_pert.value = "0.0"  # p ~ U[-0, 0]: finite differences undefined
    assert viewer.wait_idle(IDLE_S)
    assert viewer.messages[-1][0] == "Invalid setting"
    assert float(np.max(viewer.worker.state.options.perturbation)) > 0
    viewer.gui_alpha.value = "-1.0"
    assert viewer.wait_idle(IDLE_S)
    assert viewer.messages[-1][0] == "Invalid setting" and viewer.worker.state.options.alpha > 0
    # Start twice, Reset while running
    viewer.gui_max_iter.value = 400
    viewer.gui_alpha.value = "0.0"
    viewer.gui_beta.value = "0.0"  # theta never moves: learning runs to max_iter
    assert viewer.wait_idle(IDLE_S)
    click(viewer.gui_start)
    click(viewer.gui_start)
    time.sleep(0.3)
    assert viewer.worker.state.status == "running"
    assert any(m[0] == "Already running" for m in viewer.messages)
    click(viewer.gui_reset)
    assert viewer.wait_idle(IDLE_S)
    assert viewer.worker.state.status == "idle" and viewer.worker.state.history == []
    # Export with nothing to export
    click(viewer.gui_export)
    assert viewer.wait_idle(IDLE_S)
    assert viewer.messages[-1][0] == "Nothing to export"


def test_worker_exception_is_shown_and_reset_recovers(viewer, monkeypatch):
    def boom():
        raise RuntimeError("solver exploded")

    monkeypatch.setattr(viewer.worker.learner, "step", boom)
    click(viewer.gui_step)
    assert viewer.wait_idle(IDLE_S)
    st = viewer.worker.state
    # a sentence on the page, the exception itself only in the server's log
    assert st.status == "error" and "something went wrong in 'step'" in viewer.gui_status.content
    assert viewer.messages[-1][0] == "Error" and "exploded" not in viewer.messages[-1][1]
    assert "exploded" not in viewer.gui_status.content and "RuntimeError" not in viewer.gui_status.content
    assert viewer.worker.is_alive()
    click(viewer.gui_reset)
    click(viewer.gui_step)
    assert viewer.wait_idle(IDLE_S)
    assert viewer.worker.state.status == "paused" and len(viewer.worker.state.history) == 1


@pytest.mark.slow  # 300 learning iterations (~25 s idle): the second stage
def test_memory_stays_flat_over_300_iterations(viewer):
    viewer.gui_alpha.value = "0.0"
    viewer.gui_beta.value = "0.0"
    viewer.gui_max_iter.value = 300
    assert viewer.wait_idle(IDLE_S)
    for _ in range(10):
        click(viewer.gui_step)
    assert viewer.wait_idle(IDLE_S)
    after_10 = len(buffer(viewer))
    nodes_10 = len(node_names(viewer))
    click(viewer.gui_start)
    time.sleep(0.1)
    assert viewer.wait_idle(limit(240))
    st = viewer.worker.state
    assert len(st.history) == 301 and st.status == "stopped"
    assert len(node_names(viewer)) == nodes_10
    assert len(buffer(viewer)) <= after_10 + 5
    assert len(viewer.layers.interval.handles) == 120


def _interrupt(proc, timeout=20):
    """Ctrl-C, then the process's output; a process that does not stop fails with what it printed."""
    proc.send_signal(2)
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"the viewer did not stop within {timeout} s of Ctrl-C; stdout: {out!r}; stderr: {err[-2000:]!r}")


def test_cli_viz_binds_loopback_and_stops_on_ctrl_c():
    port = free_port()
    p = subprocess.Popen([sys.executable, "-m", "vitl_viz", "viz", "--port", str(port)], cwd=ROOT, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        line = p.stdout.readline()
        assert f"http://127.0.0.1:{port}" in line
        html = urlopen(f"http://127.0.0.1:{port}", timeout=10).read()
        assert b"<html" in html.lower() or b"<!doctype" in html.lower()
        # a second viewer on the same port says where it really went
        q = subprocess.Popen([sys.executable, "-m", "vitl_viz", "viz", "--port", str(port)], cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            line2 = q.stdout.readline()
            m = re.search(r"http://127\.0\.0\.1:(\d+)", line2)
            assert m and int(m.group(1)) != port
            assert "was busy" in q.stdout.readline()
        finally:
            _, q_err = _interrupt(q)  # Ctrl-C right after start-up
        assert q.returncode == 0, q_err
    finally:
        out, err = _interrupt(p)
    assert p.returncode == 0, err
    assert "stopping the viewer" in out and "Traceback" not in err


@pytest.mark.parametrize("sig", [2, 15])
def test_cli_viz_stops_on_sigint_even_when_started_ignoring_it_and_on_sigterm(sig):
    """A background job of a script starts with SIGINT ignored; the viewer still stops on it."""
    import signal

    port = free_port()
    p = subprocess.Popen([sys.executable, "-m", "vitl_viz", "viz", "--port", str(port)], cwd=ROOT, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        assert f"http://127.0.0.1:{port}" in p.stdout.readline()
    finally:
        p.send_signal(sig)
        try:
            out, err = p.communicate(timeout=limit(20))
        except subprocess.TimeoutExpired:
            p.kill()
            pytest.fail("the viewer ignored the signal")
    assert p.returncode == 0, err
    assert "stopping the viewer" in out


def test_cli_viz_bad_scene():
    p = subprocess.run([sys.executable, "-m", "vitl_viz", "viz", "--scene", "nope"], cwd=ROOT, capture_output=True, text=True)
    assert p.returncode == 2 and "unknown scene" in p.stderr


THREE_D_SCENE = '''
import numpy as np
from engine.controllers import AffineTemplate
from engine.problem import ReachAvoidProblem
from engine.scene import Scene
from engine.sets import Box, HalfSpace
from engine.system import AffineForm, System

def make_scene():
    # ACC with a third, decoupled state w' = -w (a plant the viewer has never seen)
    system = System(3, 1, 0.1, lambda x, u, ops: np.stack([40 - x[..., 1], -0.2 * x[..., 1] + u[..., 0], -x[..., 2]], -1),
                    AffineForm([[0, -1, 0], [0, -0.2, 0], [0, 0, -1]], [[0], [1], [0]], [40, 0, 0]),
                    ("s", "v", "w"), ("m", "m/s", ""))
    problem = ReachAvoidProblem(system, Box([122, 48, 0.5], [124, 52, 1.0]), HalfSpace([1, 0, 0], 120),
                                Box([145, 39.5, -1], [155, 40.5, 1]), 120, Box([118, 25, -1], [120, 55, 1]))
    return Scene(name="acc3", title="ACC with an extra state", problem=problem, template=AffineTemplate(3))
'''


def test_a_new_three_dimensional_scene_needs_no_change_to_the_app(tmp_path):
    f = tmp_path / "acc3.py"
    f.write_text(THREE_D_SCENE)
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    app = ViewerApp(server, str(f), animate_s=0.0)
    try:
        assert app.gui_scene.value == "acc3" and "acc" in app.gui_scene.options
        assert app.gui_dims.options == ("s / v", "s / w", "v / w") and not app.gui_dims.disabled
        click(app.gui_step)
        assert app.wait_idle(IDLE_S)
        assert sum(h.visible for h in app.layers.interval.handles) == app.worker.state.history[-1].flowpipe.horizon
        before = app.layers.interval.handles[1].vertices.copy()
        app.gui_dims.value = "v / w"
        assert app.wait_idle(IDLE_S)
        assert app.nav.dims == (1, 2)
        assert not np.allclose(before, app.layers.interval.handles[1].vertices)
        texts = {m.props.text for m in buffer(app).values() if type(m).__name__ == "LabelMessage"}
        assert "v [m/s]" in texts and "w" in texts
        # switching scenes waits for Reset, then loads the registered one
        app.gui_scene.value = "acc"
        click(app.gui_reset)
        assert app.wait_idle(IDLE_S)
        assert app.worker.state.scene.name == "acc" and app.nav.dims == (0, 1)
    finally:
        app.close()
        server.stop()


def test_a_scene_opens_at_its_own_projection_and_reset_keeps_the_chosen_one():
    """ARCH-COMP scenes state the projection the competition plots (CartPole: x / theta)."""
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    app = ViewerApp(server, "arch-cartpole", animate_s=0.0)
    try:
        assert app.wait_idle(IDLE_S)
        scene = app.worker.state.scene
        names = scene.problem.system.state_names
        i, j = scene.projection
        assert (i, j) == (0, 2) and app.nav.dims == (0, 2)
        assert app.gui_dims.value == f"{names[i]} / {names[j]}" == app.gui_dims.options[0]
        assert len(app.gui_dims.options) == 6 and len(set(app.gui_dims.options)) == 6  # every pair once
        other = app.gui_dims.options[1]
        app.gui_dims.value = other
        assert app.wait_idle(IDLE_S)
        a, b = other.split(" / ")
        assert app.nav.dims == (names.index(a), names.index(b))
        click(app.gui_reset)
        assert app.wait_idle(IDLE_S)
        assert app.nav.dims == (names.index(a), names.index(b)) and app.gui_dims.value == other
    finally:
        app.close()
        server.stop()


def test_switching_from_x3_x4_of_a_4_state_scene_to_a_2_state_one_draws_without_error():
    """The painter may draw the new scene before on_reset runs: a projection the scene does not
    have (x3 / x4 on the oscillator) falls back to the scene's own, never an IndexError."""
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    app = _recording(ViewerApp(server, "arch-cartpole", animate_s=0.0))
    try:
        assert app.wait_idle(IDLE_S)
        app.gui_dims.value = "x3 / x4"  # (the options list the property's states first: not the last one)
        assert app.wait_idle(IDLE_S) and app.nav.dims == (2, 3)
        app.gui_scene.value = "oscillator"
        click(app.gui_reset)
        assert app.wait_idle(IDLE_S)
        assert app.worker.state.scene.name == "oscillator" and app.nav.dims == (0, 1)
        assert app.gui_dims.value == app.gui_dims.options[0] and len(app.gui_dims.options) == 1
        app.nav.dims = (2, 3)  # as the painter finds it when it runs first
        app._drawn.clear()
        app._sync()
        assert app.nav.dims == (0, 1)
        assert not [m for m in app.messages if m[2] == "error"]
    finally:
        app.close()
        server.stop()


def test_a_scene_that_cannot_open_leaves_the_one_shown_as_it_was(viewer, tmp_path):
    """A scene file that fails to load: Reset to it says so and keeps the scene, its run and its
    drawing (a failed switch used to keep the old flowpipe under new axes).  (The ReachNN scenes,
    which cannot be learned, open: tests/test_viewer_scenes.py.)"""
    click(viewer.gui_step)
    assert viewer.wait_idle(IDLE_S)
    before = viewer.worker.state.history[-1]
    broken = tmp_path / "broken_scene.py"
    broken.write_text("def make_scene(:\n")
    viewer.worker.post("problem", scene=str(broken))
    click(viewer.gui_reset)
    assert viewer.wait_idle(IDLE_S)
    st = viewer.worker.state
    title, body, kind = viewer.messages[-1]
    assert title == "Scene cannot open" and str(broken) in body and "SyntaxError" in body and kind == "warning"
    assert st.scene.name == "acc" and st.history[-1] is before and st.status != "error" and "scene" not in st.pending
    assert viewer.gui_scene.value == "acc"
    click(viewer.gui_step)  # and the run goes on
    assert viewer.wait_idle(IDLE_S) and len(viewer.worker.state.history) == 2


def test_every_arch_comp_scene_opens_in_the_viewer_at_its_projection(viewer):
    """Switching to each ARCH-COMP scene (Scene, then Reset) draws its sets at its projection, with no error."""
    from scenes import ARCH_NAMES, REGISTRY

    arch = sorted(n for n in REGISTRY if n.startswith("arch-"))  # the 15 instances and their variants
    assert {f"arch-{n}" for n in ARCH_NAMES} <= set(arch) and len(ARCH_NAMES) == 15
    for name in arch:
        viewer.gui_scene.value = name
        click(viewer.gui_reset)
        assert viewer.wait_idle(limit(60)), name
        st = viewer.worker.state
        assert st.scene.name == name and st.status == "idle", name
        assert viewer.nav.dims == tuple(st.scene.projection), name
        assert viewer.gui_horizon.value == st.scene.problem.horizon <= viewer.gui_horizon.max, name
        assert viewer.layers.static_nodes, name  # the problem's sets are drawn
    assert not [m for m in viewer.messages if m[2] == "error"]


def test_network_scene_enables_the_bernstein_degree():
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    app = ViewerApp(server, "oscillator", animate_s=0.0)
    try:
        assert not app.gui_degree.disabled and app.gui_degree.value == 2
        app.gui_degree.value = 1
        click(app.gui_step)
        assert app.wait_idle(limit(60))
        assert app.worker.learner.verify_options.abstraction == BernsteinAbstraction(degree=1, grid=32)
        rec = app.worker.state.history[-1]
        assert isinstance(rec.reach.point_map, PolynomialPointMap)  # drawn from a Taylor-model flowpipe
        assert sum(h.visible for h in app.layers.interval.handles) == rec.flowpipe.horizon
        texts = {m.props.text for m in buffer(app).values() if type(m).__name__ == "LabelMessage"}
        assert "x1" in texts and "x2" in texts
    finally:
        app.close()
        server.stop()


def test_diverging_flowpipes_are_clipped_to_the_plot(viewer):
    """A diverging iterate's huge sets stay inside the plot frame."""
    doc = {"scene": "acc", "controller": {"type": "linear", "K": [[0.637, 0.27]], "b": [0.0]}, "history": []}
    viewer.worker.post("load", name="unstable.json", content=json.dumps(doc).encode())
    assert viewer.wait_idle(IDLE_S)
    fr = viewer.layers.frame
    for h in viewer.layers.interval.handles:
        if h.visible:
            v = h.vertices[:, :2]
            assert np.all(v >= -np.array([fr.width, fr.height]) / 2 - 1e-5)
            assert np.all(v <= np.array([fr.width, fr.height]) / 2 + 1e-5)


def test_hybrid_scene_learns_to_an_end_to_end_proof_in_the_viewer():
    """acc-hybrid in the viewer, Wasserstein metric: both phases run through the same Start button,
    and the curves show what each phase records (phase 1 d_u/d_g, phase 2 W_u/W_g), labelled."""
    from engine.controllers import SwitchedController

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    app = ViewerApp(server, "acc-hybrid", metric="wasserstein", animate_s=0.0)
    try:
        phases = []
        on_status = app.on_status
        app.on_status = lambda st: (phases.append(st.phase), on_status(st))
        run_to_end(app, timeout=120)
        st = app.worker.state
        last = st.history[-1]
        assert last.verdict.kind == REACH_AVOID and last.flowpipe.horizon == 120  # the concatenated flowpipe
        assert isinstance(st.scene.template.build(last.theta), SwitchedController)  # the θ shown is a switched controller
        assert any(rec.flowpipe.horizon == 6 for rec in st.history)  # phase 1 drew its 6-period flowpipes
        assert sum(h.visible for h in app.layers.interval.handles) == 120
        assert {"first", "second"} <= set(phases) and "phase: done" in app.gui_status.content
        groups = {keys: h for keys, h in app.curves.plots.items() if h.visible}
        recorded = {tuple(r.values) for r in st.history}
        assert set(groups) == recorded and ("W_u", "W_g") in groups
        for keys, h in groups.items():
            assert len(h.data) == 1 + len(keys) and len(h.data[0]) == sum(tuple(r.values) == keys for r in st.history)
            assert all(np.isfinite(y).all() for y in h.data[1:])
        assert [s["label"] for s in groups[("W_u", "W_g")].series[1:]] == ["W_u (↑ better)", "W_g (↓ better)"]
    finally:
        app.close()
        server.stop()


# ---------------------------------------------------------------- issue 10: the θ shown


def _learn_result(tmp_path) -> Path:
    from vitl_viz.cli import main

    out = tmp_path / "r.json"
    assert main(["learn", "acc", "--quiet", "--out", str(out)]) == 0
    return out


def _upload(app, path: Path, name: str | None = None):
    app.worker.post("load", name=name or path.name, content=path.read_bytes())
    assert app.wait_idle(limit(60))


def _drawn_back(app, k):
    """Data coordinates of the drawn polygon of period ``k``."""
    return app.layers.frame.data(app.layers.interval.handles[k].vertices[:, :2])


def test_a_loaded_result_shows_the_verdict_and_flowpipe_of_the_iteration_shown(viewer, tmp_path):
    from engine.reach import verify

    _upload(viewer, _learn_result(tmp_path))
    st = viewer.worker.state
    assert st.status == "proved" and "reach-avoid" in viewer.gui_status.content
    # only the iteration shown was verified: the file is drawn at once, not replayed
    assert [r.flowpipe is not None for r in st.history].count(True) == 1
    viewer.gui_timeline.value = 10
    assert viewer.wait_idle(IDLE_S)
    theta = st.history[10].theta
    fresh = verify(st.problem, st.scene.template.build(theta), st.verify_options)
    assert fresh.verdict.kind != REACH_AVOID
    assert f"**Verdict**: {fresh.verdict.kind} — {fresh.verdict.reason}" in viewer.gui_status.content
    assert "reach-avoid" not in viewer.gui_status.content
    drawn = [k for k in range(fresh.flowpipe.horizon) if np.ptp(_drawn_back(viewer, k), axis=0).max() > 0]  # in the window
    assert drawn
    for k in drawn:
        assert fresh.flowpipe.time_interval_sets[k].contains_points(_drawn_back(viewer, k), tol=1e-3).all()
    assert sum(h.visible for h in viewer.layers.interval.handles) == fresh.flowpipe.horizon


def test_x_i_cells_and_trajectories_belong_to_their_theta_and_export_computes_its_own(viewer):
    from engine.learn import search_initial_set

    for _ in range(2):
        click(viewer.gui_step)
    assert viewer.wait_idle(IDLE_S)
    viewer.gui_depth.value = 3
    click(viewer.gui_search)
    viewer.gui_sim_n.value = 20
    click(viewer.gui_simulate)
    assert viewer.wait_idle(IDLE_S)
    assert viewer.layers.cell_nodes and viewer.layers.trajectory_nodes
    assert "X_I for iteration 1" in viewer.gui_xi.content and "Simulations of iteration 1" in viewer.gui_sim.content
    click(viewer.gui_step)  # a new θ: its overlays are not the old ones
    assert viewer.wait_idle(IDLE_S)
    assert not viewer.layers.cell_nodes and not viewer.layers.trajectory_nodes
    assert not any(n.startswith(("/partition/", "/simulation/")) for n in node_names(viewer))
    assert "No X_I search for iteration 2" in viewer.gui_xi.content
    viewer.gui_timeline.value = 1  # back to the θ they were computed for
    assert viewer.wait_idle(IDLE_S)
    assert viewer.layers.cell_nodes and viewer.layers.trajectory_nodes and "X_I for iteration 1" in viewer.gui_xi.content
    viewer.gui_timeline.value = 2
    assert viewer.wait_idle(IDLE_S)
    click(viewer.gui_export)  # exports iteration 2 at once: not iteration 1's X_I and runs
    assert viewer.wait_idle(limit(60))
    doc = json.loads(viewer.last_export)
    st = viewer.worker.state
    assert doc["iterations"] == 2 and doc["theta"] == st.history[2].theta.tolist()
    assert doc["x_i"] is None and doc["partition"] is None and doc["simulations"] is None
    click(viewer.gui_export_xi)  # its own X_I, searched now
    assert viewer.wait_idle(limit(60))
    doc = json.loads(viewer.last_export)
    part = search_initial_set(st.problem, st.scene.template.build(st.history[2].theta), st.scene.partition_options, st.verify_options)
    assert doc["x_i_fraction"] == part.proved_fraction and len(doc["partition"]) == len(part.cells)
    assert doc["simulations"] is None


def test_trajectories_are_clipped_to_the_plot(viewer):
    doc = {"type": "linear", "K": [[0.637, 0.27]], "b": [0.0]}  # a bare controller file: diverges
    viewer.worker.post("load", name="unstable.json", content=json.dumps(doc).encode())
    assert viewer.wait_idle(IDLE_S)
    viewer.gui_sim_n.value = 30
    click(viewer.gui_simulate)
    assert viewer.wait_idle(IDLE_S)
    fr = viewer.layers.frame
    half = np.array([fr.width, fr.height]) / 2 + 1e-5
    nodes = list(viewer.layers.trajectory_nodes.values())
    assert nodes and sum(len(n.points) for n in nodes) > 0
    for n in nodes:
        assert np.all(np.abs(n.points[:, :, :2]) <= half)


def test_load_a_bare_controller_file_verifies_it_on_the_current_scene():
    from engine.reach import verify
    from scenes import get_scene
    from scenes.reachnn1 import WEIGHTS, shipped_controller

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    app = ViewerApp(server, "reachnn1", animate_s=0.0)
    try:
        _upload(app, WEIGHTS)
        sc = get_scene("reachnn1")
        fp = verify(sc.problem, shipped_controller(), sc.verify_options)
        st = app.worker.state
        assert st.loaded_from == WEIGHTS.name and st.history[-1].verdict.kind == fp.verdict.kind
        assert f"**Verdict**: {fp.verdict.kind}" in app.gui_status.content
        # learning starts from the scene's initial θ, the shipped network, and proves it at once
        click(app.gui_reset)
        click(app.gui_step)
        assert app.wait_idle(limit(60))
        first = app.worker.state.history[0]
        assert np.array_equal(first.theta, sc.template.theta_of(shipped_controller()))
        assert first.verdict.kind == fp.verdict.kind == REACH_AVOID and app.worker.state.status == "proved"
    finally:
        app.close()
        server.stop()


def test_number_boxes_apply_when_the_edit_is_finished(viewer):
    posted = []
    post = viewer.worker.post
    viewer.worker.post = lambda cmd, **kw: (posted.append((cmd, kw)), post(cmd, **kw))
    for text in ("0", "0.", "0.5"):  # typing 0.5: the box sends each text
        viewer.gui_pert.value = text
    for text in ("0", "0.0", "0.00", "0.001"):
        viewer.gui_alpha.value = text
    assert "applying when you stop typing" in viewer.gui_ack.content  # acknowledged at once
    assert viewer.wait_idle(IDLE_S)
    # one post a box, with the finished value (the two boxes' timers end within microseconds: either order)
    assert sorted(posted, key=str) == [("options", {"alpha": 0.001}), ("options", {"perturbation": 0.5})]
    assert not any(m[0] == "Invalid setting" for m in viewer.messages)
    o = viewer.worker.learner.options
    assert o.perturbation == 0.5 and o.alpha == 0.001
    # a value that stays invalid is refused with a sentence, and the box shows the value in use
    viewer.gui_pert.value = "0.0"
    assert viewer.wait_idle(IDLE_S)
    title, body, _ = viewer.messages[-1]
    assert title == "Invalid setting" and body.startswith("Perturbation range not changed: perturbation must be > 0")
    assert viewer.gui_pert.value == "0.5"


def test_disabled_bernstein_degree_changes_nothing_and_errors_are_sentences(viewer):
    assert viewer.gui_degree.disabled
    viewer.gui_degree.value = 3  # what typing into the greyed-out box does
    assert viewer.wait_idle(IDLE_S)
    assert viewer.gui_degree.value == 2 and not viewer.messages
    viewer.worker.post("verifier", bernstein_degree=3)  # even if a command got through
    assert viewer.wait_idle(IDLE_S)
    title, body, _ = viewer.messages[-1]
    assert title == "Not available" and "bernstein_degree" in body and "unexpected keyword" not in body


def test_switching_metric_shows_the_new_step_lengths(viewer):
    w = viewer.worker.state.scene.learn_options("wasserstein")
    viewer.gui_metric.value = "wasserstein"
    assert viewer.wait_idle(IDLE_S)
    assert tuple(float(h.value) for h in (viewer.gui_alpha, viewer.gui_beta, viewer.gui_lam)) == (w.alpha, w.beta, w.lam)
    assert viewer.worker.learner.options.alpha == w.alpha
    assert viewer.gui_metric.options == tuple(METRICS)


def test_seed_says_reset_and_reset_can_restore_the_scene_defaults(viewer):
    viewer.gui_seed.value = "3"
    assert viewer.wait_idle(IDLE_S)
    assert "Seed = 3: press Reset to apply" in viewer.gui_ack.content
    viewer.gui_lam.value = "7.0"
    assert viewer.wait_idle(IDLE_S)
    assert "**Reset to apply**: seed = 3" in viewer.gui_status.content
    click(viewer.gui_reset)
    assert viewer.wait_idle(IDLE_S)
    assert viewer.worker.state.options.seed == 3 and viewer.worker.state.options.lam == 7.0
    click(viewer.gui_defaults)
    assert viewer.wait_idle(IDLE_S)
    d = viewer.worker.state.scene.learn_options()
    assert viewer.worker.state.options == d and float(viewer.gui_lam.value) == d.lam and viewer.gui_seed.value == str(d.seed)


def test_x_i_search_is_cancelled_by_pause_and_drawn_cell_by_cell(viewer):
    doc = {"type": "linear", "K": [[0.4658, -1.5]], "b": [0.0]}  # late braking: mixed cells, a long search
    viewer.worker.post("load", name="late-braking.json", content=json.dumps(doc).encode())
    assert viewer.wait_idle(IDLE_S)
    viewer.gui_depth.value = 12
    click(viewer.gui_search)
    seen_pending = False
    t0 = time.time()
    while time.time() - t0 < limit(20):
        s = viewer.worker.state.search
        seen_pending |= "pending" in viewer.layers.cell_nodes
        if s is not None and s.partition.depth >= 5 and seen_pending:
            break
        time.sleep(0.02)
    assert seen_pending and "searching…" in viewer.gui_xi.content and not viewer.gui_pause.disabled
    done_at_pause = viewer.worker.state.search.cells_done
    click(viewer.gui_pause)
    assert viewer.wait_idle(IDLE_S)
    s = viewer.worker.state.search
    # stopped inside the cell being verified: at most that one finished after the click
    assert s.state == "cancelled" and s.partition.depth < 12 and s.cells_done - done_at_pause <= 1, (done_at_pause, s.cells_done)
    assert "cancelled after round" in viewer.gui_xi.content and "pending" not in viewer.layers.cell_nodes


def test_busy_feedback_while_switching_scene(viewer):
    seen = []
    on_status = viewer.on_status
    viewer.on_status = lambda st: (seen.append(st.busy), on_status(st))
    viewer.gui_scene.value = "reachnn1"
    click(viewer.gui_reset)
    assert viewer.wait_idle(limit(60))
    assert "loading scene reachnn1…" in seen
    assert viewer.worker.state.scene.name == "reachnn1" and "**Busy**" not in viewer.gui_status.content


# ---------------------------------------------------------------- issue 10: a plot people read


def test_legend_names_every_colour_and_the_time_scale(viewer):
    text = viewer.gui_legend.content
    for item in ("unsafe X_u", "goal X_g", "initial X_0", "X_I cell proved", "unknown", "trajectory", "linear-gradient", "120 (12 s)"):
        assert item in text, item


def test_click_reports_the_period_and_the_cell_under_the_cursor(viewer):
    run_to_end(viewer)
    click(viewer.gui_search)
    assert viewer.wait_idle(IDLE_S)
    fp = viewer.worker.state.history[-1].flowpipe
    k = 3
    centre = fp.time_interval_sets[k].points.mean(axis=0)
    text = viewer.nav.pick(centre)
    assert f"**Period {k}**" in text or "sets here" in text
    assert f"[{k * fp.period:.4g}," in text or "sets here" in text and "meets X_u: no" in text
    x0 = viewer.worker.state.problem.x0
    text = viewer.nav.pick(x0.lo + 0.25 * (x0.hi - x0.lo))
    assert "**X_I cell**" in text and "reach-avoid" in text
    assert "nothing drawn here" in viewer.nav.pick(viewer.layers.frame.hi - 1e-3 * (viewer.layers.frame.hi - viewer.layers.frame.lo))


def test_navigation_zoom_fit_and_zoom_to_x0(viewer):
    from vitl_viz.plot import screen_to_plane

    # the screen's centre is the point the camera looks at (viser's camera: +z forward, +y down)
    w = screen_to_plane(0.5, 0.5, (0.3, -0.05, 3.3), (0.0, 1.0, 0.0, 0.0), 0.7, 1.5)
    assert np.allclose(w, [0.3, -0.05])
    top = screen_to_plane(0.5, 0.0, (0.3, -0.05, 3.3), (0.0, 1.0, 0.0, 0.0), 0.7, 1.5)
    assert top[1] > 0.5  # up on the screen is +y in the plot
    doc = {"type": "linear", "K": [[0.637, 0.27]], "b": [0.0]}  # diverges far out of the window
    viewer.worker.post("load", name="unstable.json", content=json.dumps(doc).encode())
    assert viewer.wait_idle(IDLE_S)
    fitted = viewer.layers.frame.lo.copy()  # the first flowpipe drawn fits the window (up to 10 extents of the sets)
    click(viewer.gui_zoom_x0)
    assert viewer.wait_idle(IDLE_S)
    assert "leave the window" in viewer.gui_view.content
    lo0 = viewer.layers.frame.lo.copy()
    click(viewer.gui_fit)
    assert viewer.wait_idle(IDLE_S)
    assert np.all(viewer.layers.frame.lo <= lo0) and np.any(viewer.layers.frame.lo < lo0)
    assert np.allclose(viewer.layers.frame.lo, fitted)
    viewer.nav.zoom_to([125, 40], [135, 50])
    assert viewer.wait_idle(IDLE_S)
    texts = {m.props.text for m in buffer(viewer).values() if type(m).__name__ == "LabelMessage"}
    assert {"126", "130", "134"} <= texts  # new ticks for the new window
    click(viewer.gui_zoom_x0)
    assert viewer.wait_idle(IDLE_S)
    x0 = viewer.worker.state.problem.x0
    assert np.all(viewer.layers.frame.lo < x0.lo) and np.all(x0.hi < viewer.layers.frame.hi)
    assert np.all((x0.hi - x0.lo) / (viewer.layers.frame.hi - viewer.layers.frame.lo) > 0.8)  # X_0 fills the plot
    kinds = {type(m).__name__ for m in buffer(viewer).values()}
    assert "ScenePointerEnableMessage" in kinds  # drags select a box instead of rotating the camera


def test_layer_toggles_and_time_point_sets(viewer):
    click(viewer.gui_step)
    assert viewer.wait_idle(IDLE_S)
    H = viewer.worker.state.history[-1].flowpipe.horizon
    assert sum(h.visible for h in viewer.layers.point.handles) == 0
    viewer.gui_show_point.value = True
    assert viewer.wait_idle(IDLE_S)
    assert sum(h.visible for h in viewer.layers.point.handles) == H + 1
    viewer.gui_show_interval.value = False
    assert viewer.wait_idle(IDLE_S)
    assert sum(h.visible for h in viewer.layers.interval.handles) == 0
    viewer.gui_show_interval.value = True
    viewer.gui_sim_n.value = 5
    click(viewer.gui_simulate)
    assert viewer.wait_idle(IDLE_S)
    viewer.gui_show_traj.value = False
    assert all(not h.visible for h in viewer.layers.trajectory_nodes.values())
    assert sum(h.visible for h in viewer.layers.interval.handles) == H


def test_status_panel_summarises_theta_and_separates_results(viewer):
    text = theta_text(np.arange(33.0))
    assert "33 entries" in text and f"{np.linalg.norm(np.arange(33.0)):.4g}" in text and "32" in text and "17" not in text
    assert "17" in theta_text(np.arange(33.0), whole=True)
    click(viewer.gui_step)
    assert viewer.wait_idle(IDLE_S)
    viewer.gui_theta_all.value = True
    assert viewer.wait_idle(IDLE_S)
    assert "**θ** (2)" in viewer.gui_theta.content
    assert "No X_I search" in viewer.gui_xi.content and "No simulations" in viewer.gui_sim.content


def test_cli_viz_port_0_and_help_defaults():
    p = subprocess.Popen([sys.executable, "-m", "vitl_viz", "viz", "--port", "0"], cwd=ROOT, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        assert re.search(r"http://127\.0\.0\.1:\d+", p.stdout.readline())
    finally:
        out, err = _interrupt(p)
    assert "was busy" not in out
    h = subprocess.run([sys.executable, "-m", "vitl_viz", "viz", "--help"], cwd=ROOT, capture_output=True, text=True)
    assert "default: 8080" in h.stdout and "default: acc" in h.stdout


def test_time_colours_run_on_a_square_root_scale_from_viridis_start_to_end():
    """A quarter of the horizon is already half-way through the colour map (the early sets are the large ones)."""
    from vitl_viz.plot import VIRIDIS, time_colour, time_colours

    cols = time_colours(121).astype(int)
    assert (cols[0] == VIRIDIS[0]).all() and (cols[-1] == VIRIDIS[-1]).all()
    assert (cols[30] == VIRIDIS[2]).all()  # k/H = 1/4 -> sqrt = 1/2: the middle anchor
    assert (time_colour([1 / 16]).astype(int)[0] == VIRIDIS[1]).all()  # sqrt(1/16) = 1/4
    steps = np.abs(np.diff(cols, axis=0)).sum(axis=1)
    assert steps[:10].sum() > 3 * steps[-10:].sum()  # more colour change early than late
    assert len({tuple(c) for c in cols[:12]}) == 12  # the first periods are told apart


def test_live_frames_wait_after_a_control_change_so_the_page_answers_first(viewer, monkeypatch):
    import vitl_viz.app as app_module

    monkeypatch.setattr(app_module, "INPUT_QUIET_S", 2.0)
    viewer.worker.post("options", alpha=0.0, beta=0.0, max_iter=100000)  # learning that keeps running
    click(viewer.gui_start)
    t0 = time.time()
    while viewer._served < 3:
        assert time.time() - t0 < limit(30), "the painter drew nothing while learning ran"
        time.sleep(0.05)
    viewer.gui_lam.value = "1.5"  # a person types into a box
    assert "Weight λ = 1.5" in viewer.gui_ack.content  # acknowledged at once
    time.sleep(0.3)  # a frame that had started may finish
    served, iterations = viewer._served, len(viewer.worker.state.history)
    time.sleep(1.0)
    assert viewer.worker.state.status == "running"
    assert len(viewer.worker.state.history) > iterations  # learning went on ...
    assert viewer._served == served  # ... and no live frame was drawn meanwhile
    t0 = time.time()
    while viewer._served == served:
        assert time.time() - t0 < limit(10), "live frames did not resume after the quiet time"
        time.sleep(0.05)
    click(viewer.gui_pause)
    assert viewer.wait_idle(IDLE_S)


class _SlowAbstraction:
    """The scene's own network abstraction, 0.25 s slower a period (a cell as slow as a large network's),
    counting its calls: one a period verified."""

    def __init__(self, base):
        self.base = base
        self.calls = 0

    def abstract(self, controller, x):
        self.calls += 1
        time.sleep(0.25)
        return self.base.abstract(controller, x)


def test_pause_stops_an_x_i_search_inside_a_cell_at_its_next_period():
    import dataclasses

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    app = ViewerApp(server, "oscillator", animate_s=0.0)
    try:
        app.worker.post("step")
        assert app.wait_idle(limit(60))
        st = app.worker.state
        slow = _SlowAbstraction(st.verify_options.abstraction)
        st.verify_options = dataclasses.replace(st.verify_options, abstraction=slow)
        click(app.gui_search)  # the first cell alone: 15 periods, over 3.7 s
        t0 = time.time()
        while slow.calls < 2:  # inside the first cell
            assert time.time() - t0 < limit(10), "the search did not start"
            time.sleep(0.01)
        assert st.search.state == "searching" and st.search.cells_done == 0
        click(app.gui_pause)
        at_pause = slow.calls
        assert app.wait_idle(limit(5)), "Pause did not stop the search"
        # the period being abstracted when Pause landed, and at most the one it had just begun: not the cell's 15
        assert slow.calls - at_pause <= 1, (at_pause, slow.calls)
        assert app.wait_idle(IDLE_S)
        assert st.search is None or st.search.state == "cancelled"  # no cell finished: nothing is kept
        assert "pending" not in app.layers.cell_nodes
    finally:
        app.close()
        server.stop()


def test_the_gradient_chosen_in_the_viewer_is_the_one_learning_follows(viewer):
    """The Gradient dropdown sets how learning's gradients are had: after choosing autodiff, the
    record of θ_0 carries the engine's reverse-mode gradient at θ_0 (the same numbers) and the status
    names it; a gradient this problem cannot have (autodiff with the Wasserstein metric) is refused
    with a sentence, and the dropdown goes back to the one in use."""
    from engine.gradient import autodiff_scores

    st = viewer.worker.state
    viewer.worker.post("problem", horizon=20)  # a shorter flowpipe to differentiate
    viewer.worker.post("reset")
    assert viewer.wait_idle(limit(30)) and st.horizon == 20
    assert viewer.gui_gradient.value == st.options.gradient_kind == "fd"
    viewer.gui_gradient.value = "autodiff"
    assert viewer.wait_idle(limit(30))
    assert st.options.gradient_kind == "autodiff" and viewer.worker.learner.options.gradient_kind == "autodiff"
    click(viewer.gui_step)
    time.sleep(0.05)
    assert viewer.wait_idle(limit(60))
    rec = st.history[0]
    _, g_u, g_g = autodiff_scores(st.problem, st.scene.template, st.scene.learning_verifier,
                                  st.options.make_metric(st.problem), rec.theta)
    assert np.array_equal(rec.gradient["u"], g_u) and np.array_equal(rec.gradient["g"], g_g)
    assert np.any(g_u) or np.any(g_g)
    shown = viewer.gui_status.content
    assert f"|∇ goal| = {float(np.linalg.norm(g_g)):.3g}" in shown and "next iteration: autodiff" in shown
    # the Wasserstein metric: its own step lengths and fd; autodiff then is refused
    viewer.gui_metric.value = "wasserstein"
    assert viewer.wait_idle(limit(30)) and st.options.metric == "wasserstein"
    kind = st.options.gradient_kind
    assert kind != "autodiff"
    viewer.gui_gradient.value = "autodiff"
    assert viewer.wait_idle(limit(30))
    assert st.options.gradient_kind == kind and viewer.worker.learner.options.gradient_kind == kind
    assert any(t == "Invalid setting" and "Gradient not changed" in b and "Wasserstein" in b for t, b, _ in viewer.messages)
    deadline = time.time() + limit(10)
    while viewer.gui_gradient.value != kind:  # the painter shows the gradient in use again
        assert time.time() < deadline, viewer.gui_gradient.value
        time.sleep(0.05)


def test_the_colour_key_is_on_the_plot_above_its_frame(viewer):
    """The legend is on the plot (not only in the panel below the fold): a chip and a label for X_0 and
    every region drawn, the flowpipe's first and last period colours and the violation colour, each
    chip in the colour the plot draws it with, every entry above the frame's top edge and inside
    its width."""
    from vitl_viz.layers import REGION_STYLE, regions
    from vitl_viz.palette import VIOLATION
    from vitl_viz.plot import time_colours

    st = viewer.worker.state
    nodes = {h.name: h for h in viewer.layers.static_nodes if hasattr(h, "name")}
    labels = [nodes[k].text for k in sorted(k for k in nodes if k.startswith("/key/label_"))]
    chips = [nodes[k] for k in sorted(k for k in nodes if k.startswith("/key/chip_"))]
    want = [label for _, label, _, _ in regions(st)] + ["flowpipe, period 0", f"period {st.horizon}", "failing period / run"]
    assert labels == want and len(chips) == len(want)
    colours = [REGION_STYLE[name.split("_")[0]][0] for name, _, _, _ in regions(st)]
    first, last = time_colours(st.horizon + 1)[[0, -1]]
    colours += [tuple(int(c) for c in first), tuple(int(c) for c in last), VIOLATION]
    assert [tuple(int(c) for c in h.color) for h in chips] == [tuple(int(v) for v in c) for c in colours]
    fr = viewer.layers.frame
    for h in chips:
        assert h.vertices[:, 1].min() > fr.height / 2 and np.all(np.abs(h.vertices[:, 0]) <= fr.width / 2 + 1e-6)
