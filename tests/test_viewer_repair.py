"""The viewer on repairs, results and exports (issue 21 items 1, 2 and 8), driven in-process.

* the repair panel: a scene learned from its shipped network (arch-single-pendulum-wide) shows
  the distance report ``vitl learn`` prints for the θ shown, and the shipped network's verdict
  beside the θ shown's; a loaded repaired result too (`vitl viz --load FILE`);
* a scene that cannot be learned (arch-quad's flat X_0) says why when it opens, Start off;
* Export JSON writes at once what exists; *Export with X_I* is the separate search, counted
  cell by cell and cancelled by *Cancel*.
"""

import json
import re
import time

import numpy as np
import pytest
import viser
from conftest import free_port, limit

from engine.pipeline import LearnResult, repair_entry
from engine.reach import verify
from engine.repair import repair_report, report_lines
from scenes import get_scene
from vitl_viz.app import ViewerApp
from vitl_viz.cli import main as cli

IDLE_S = limit(120.0)
REPAIR = "arch-single-pendulum-wide"  # its shipped network is violated; a few steps move it (seconds each)


def _recording(app):
    messages = []
    show = app.on_message
    app.on_message = lambda st, title, body, kind: (messages.append((title, body, kind)), show(st, title, body, kind))
    app.messages = messages
    return app


@pytest.fixture
def opened(request):
    apps = []

    def make(scene: str, **kw):
        server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
        app = _recording(ViewerApp(server, scene, animate_s=0.0, **kw))
        apps.append((app, server))
        return app

    yield make
    for app, server in apps:
        app.close()
        server.stop()


def click(handle):
    handle.value = True
    time.sleep(0.05)


def _wait(condition, what: str, timeout: float = 120.0) -> None:
    t0 = time.time()
    while not condition():
        assert time.time() - t0 < limit(timeout), what
        time.sleep(0.02)


def _report_of(scene, options, theta) -> dict:
    """The distance report computed here, from the engine, for ``theta``."""
    return repair_report(scene.template, np.asarray(scene.initial_theta), theta, scene.problem.x0,
                         layers=options.train_layers, biases_only=options.train_biases)


def _assert_distance_shown(app, rep: dict) -> None:
    text = app.repair.gui_distance.content
    head = report_lines(rep)[0].split(": ", 1)[1]
    assert head in text, (head, text)
    for line in report_lines(rep)[1:]:
        assert line.strip() in text, (line, text)


# ------------------------------------------------------------------ the repair panel


def test_a_repair_shows_the_distance_report_of_the_theta_shown_and_both_verdicts(opened):
    app = opened(REPAIR)
    scene = get_scene(REPAIR)
    st = app.worker.state
    assert app.repair.folder.visible
    assert "Shipped network** (θ_0, the scene's own weights): not verified yet" in app.repair.gui_verdicts.content
    for _ in range(2):  # (one update repairs it: iteration 1 is proved)
        click(app.gui_step)
        assert app.wait_idle(IDLE_S)
    assert len(st.history) == 2 and not np.array_equal(st.history[-1].theta, scene.initial_theta)
    # the shipped network's verdict is iteration 0's verification (θ_0 is its weights): what `vitl verify` says
    shipped = verify(scene.problem, scene.controller, scene.verify_options)
    assert shipped.verdict.kind == "violated"
    assert st.shipped_result is st.history[0].reach
    rec = st.history[-1]
    verdicts = app.repair.gui_verdicts.content
    assert f"**Shipped network** (θ_0, the scene's own weights): **{shipped.verdict.kind}** — {shipped.verdict.reason}" in verdicts
    assert f"**Repaired network** (θ of iteration {rec.index}): **{rec.verdict.kind}** — {rec.verdict.reason}" in verdicts
    rep = _report_of(scene, st.options, rec.theta)
    assert rep["theta_relative_change"] > 0
    assert f"**Distance of the θ of iteration {rec.index} from the shipped network**" in app.repair.gui_distance.content
    _assert_distance_shown(app, rep)
    # scrubbing: the report follows the θ shown; at iteration 0 nothing is repaired
    app.gui_timeline.value = 0
    assert app.wait_idle(IDLE_S)
    assert "(iteration 0) is the shipped network" in app.repair.gui_verdicts.content
    app.gui_timeline.value = 1
    assert app.wait_idle(IDLE_S)
    _assert_distance_shown(app, rep)
    # its export carries the report of the θ exported, as `vitl learn --out` does
    click(app.gui_export)
    assert app.wait_idle(IDLE_S)
    doc = json.loads(app.last_export)
    assert doc["iterations"] == 1 and doc["repair"] == json.loads(json.dumps(repair_entry(scene, st.options, rec)))
    assert doc["repair"]["proved"] is rec.proved
    assert LearnResult.from_json(doc, scene, reverify=False).extra["repair"] == doc["repair"]


def test_no_repair_panel_on_a_scene_without_a_shipped_network(opened):
    app = opened("acc")
    assert not app.repair.folder.visible
    click(app.gui_step)
    assert app.wait_idle(IDLE_S)
    click(app.gui_export)
    assert app.wait_idle(IDLE_S)
    assert "repair" not in json.loads(app.last_export)


def _repaired_document(tmp_path, name: str = REPAIR, steps: int = 2):
    """A result document of ``steps`` real learning steps of ``name`` from its shipped network, written
    as `vitl learn --out` writes it (its repair entry by the engine), without the X_I search."""
    scene = get_scene(name)
    options = scene.learn_options()
    learner = scene.make_learner(options)
    history = [learner.step() for _ in range(steps)]
    doc = LearnResult(scene, options, history, None, None, 1.0, scene.problem.horizon,
                      {"repair": repair_entry(scene, options, history[-1])}).to_json()
    f = tmp_path / "repaired.json"
    f.write_text(json.dumps(doc))
    return scene, doc, f


def test_a_loaded_repair_verifies_the_shipped_network_and_shows_the_files_distance(opened, tmp_path):
    scene, doc, f = _repaired_document(tmp_path)
    app = opened("acc", load=(f.name, f.read_bytes()))  # as `vitl viz --load FILE` opens it
    st = app.worker.state
    _wait(lambda: st.loaded_from == f.name and st.shipped_result is not None and app.wait_idle(1.0),
          "the shipped network of the loaded repair was not verified")
    assert st.scene.name == REPAIR and st.history[0].reach is None  # verified for the panel, not as iteration 0
    shipped = verify(scene.problem, scene.controller, scene.verify_options)
    assert st.shipped_result.verdict.kind == shipped.verdict.kind == "violated"
    assert f"**{shipped.verdict.kind}** — {shipped.verdict.reason}" in app.repair.gui_verdicts.content
    final = st.history[-1]
    assert f"**Repaired network** (θ of iteration {final.index}): **{final.verdict.kind}**" in app.repair.gui_verdicts.content
    _assert_distance_shown(app, doc["repair"])  # the file's report: the one computed for the θ shown
    # a verification the person stopped is not started again unasked; the panel's button does
    with app.worker.lock:
        st.shipped = None
    app.worker.post("show", index=0)  # (an interrupting command: the worker wakes and starts it)
    _wait(lambda: st.busy.startswith("verifying the shipped network") or st.shipped_result is not None, "not restarted")
    app.worker.post("cancel")
    assert app.wait_idle(IDLE_S)
    if st.shipped_result is None:  # (it may have ended before the Cancel arrived)
        assert st.shipped_declined and app.repair.gui_verify_shipped.visible
        assert "not verified (stopped)" in app.repair.gui_verdicts.content
        click(app.repair.gui_verify_shipped)
        assert app.wait_idle(IDLE_S)
    assert st.shipped_result.verdict.kind == "violated" and not app.repair.gui_verify_shipped.visible


# ------------------------------------------------------------------ vitl viz --load


def test_cli_viz_load_opens_the_files_scene(tmp_path, monkeypatch):
    _, doc, f = _repaired_document(tmp_path, steps=1)
    seen = {}
    monkeypatch.setattr("vitl_viz.serve.main", lambda **kw: seen.update(kw))
    assert cli(["viz", "--load", str(f), "--port", "0"]) == 0
    assert seen["scene"] == REPAIR and seen["load"] == (f.name, f.read_bytes())
    assert cli(["viz", "--scene", REPAIR, "--load", str(f), "--port", "0"]) == 0


@pytest.mark.parametrize("content,scene,needle", [
    (None, None, "cannot read it"),
    (b"\xff\xfe", None, "not a text file"),
    (b"{not json", None, "not valid JSON: Expecting"),
    (b"[1, 2]", None, "not a vitl result document"),
    (b'{"scene": "nope", "controller": {}, "history": []}', None, "learned on scene 'nope', which is not registered"),
    ("doc", "acc", f"the result was learned on scene '{REPAIR}', not 'acc'"),
    ("doc", "nope", "unknown scene"),
    ("truncated", None, "missing keys ['history']"),
])
def test_cli_viz_load_refuses_a_bad_file_in_one_line(tmp_path, capsys, monkeypatch, content, scene, needle):
    monkeypatch.setattr("vitl_viz.serve.main", lambda **kw: pytest.fail("the viewer started"))
    f = tmp_path / "r.json"
    if content in ("doc", "truncated"):
        _, doc, f = _repaired_document(tmp_path, steps=1)
        if content == "truncated":
            del doc["history"]
            f.write_text(json.dumps(doc))
    elif content is not None:
        f.write_bytes(content)
    capsys.readouterr()
    argv = ["viz", "--load", str(f), "--port", "0"] + (["--scene", scene] if scene else [])
    assert cli(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err and (scene == "nope" or str(f) in err), err


# ------------------------------------------------------------------ a scene that cannot be learned


def test_a_flat_x0_says_why_it_cannot_learn_when_the_scene_opens(opened):
    """arch-quad's X_0 fixes six velocities: `vitl learn` refuses it, and the viewer says the same
    sentence at once, with Start and Step off (it used to run 112 s, then show an internal error)."""
    scene = get_scene("arch-quad")
    why = scene.why_not_learnable()
    assert why.startswith("X_0 is flat (zero volume), of zero width in x7, x8, x9, x10, x11, x12")
    assert get_scene("arch-single-pendulum").why_not_learnable() is None
    app = opened("arch-quad")
    st = app.worker.state
    assert st.cannot_learn == why and app.worker.learner is None
    assert app.gui_start.disabled and app.gui_step.disabled and not app.gui_verify.disabled
    assert f"**Learning not available**: {why.split('; ')[0]}" in app.gui_status.content
    app.worker.post("start")  # (the button is off; a command posted anyway is refused with the reason)
    assert app.wait_idle(IDLE_S)
    assert app.messages[-1][0] == "Cannot learn" and why in app.messages[-1][1]
    assert st.status == "idle" and not st.history and not st.error


def test_the_cli_and_the_viewer_refuse_with_one_sentence(capsys):
    assert cli(["learn", "arch-quad", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.strip() == f"vitl: error: scene 'arch-quad': {get_scene('arch-quad').why_not_learnable()}"


# ------------------------------------------------------------------ Export at once; the X_I search apart


def test_export_writes_at_once_and_the_x_i_search_is_a_separate_cancellable_action(opened):
    """Issue 21 item 8: Export JSON of an unproved oscillator θ ran a 209 s X_I search before the
    file came.  Now it writes what exists at once; *Export with X_I* searches, counting the
    round's cells, and *Cancel* stops it (nothing more is written); run to its end it exports again."""
    app = opened("oscillator")
    st = app.worker.state
    click(app.gui_step)
    assert app.wait_idle(IDLE_S)
    assert not st.history[0].proved  # an unproved θ: its X_I search is the long one
    assert app.gui_export.disabled is False and app.gui_export_xi.disabled is False
    assert "X_I none yet" in app.gui_export_note.content
    click(app.gui_export)
    assert app.wait_idle(IDLE_S)
    first = app.last_export
    doc = json.loads(first)
    assert doc["iterations"] == 0 and doc["x_i"] is None and doc["partition"] is None and doc["simulations"] is None
    assert doc["verdict"] == st.history[0].verdict.kind and doc["flowpipe"] is not None
    assert not st.searches  # nothing was searched for it
    assert app.messages[-1][0] == "Exported" and "without its X_I" in app.messages[-1][1]
    # the separate search: its progress is the round's cells done of the round's total, then Cancel
    click(app.gui_export_xi)
    counts = set()

    def progressing():
        m = re.search(r"searching… round (\d+): (\d+)/(\d+) cells", app.gui_export_note.content)
        if m:
            counts.add(m.groups())
        return len(counts) >= 2

    _wait(progressing, f"no cell count shown: {app.gui_export_note.content!r}")
    assert not app.gui_cancel.disabled and "Cancel stops it" in app.gui_status.content
    click(app.gui_cancel)
    assert app.wait_idle(IDLE_S)
    assert st.searches[0].state == "cancelled" and app.last_export is first
    assert app.messages[-1][0] == "X_I search cancelled"
    assert "the search was cancelled" in app.gui_export_note.content and app.gui_cancel.disabled


def test_the_x_i_search_for_an_export_run_to_its_end_exports_with_it(opened):
    from engine.learn import search_initial_set

    app = opened("acc")
    st = app.worker.state
    for _ in range(2):
        click(app.gui_step)
    assert app.wait_idle(IDLE_S)
    app.gui_sim_n.value = 20
    click(app.gui_simulate)
    assert app.wait_idle(IDLE_S)
    click(app.gui_export_xi)
    assert app.wait_idle(IDLE_S)
    doc = json.loads(app.last_export)
    part = search_initial_set(st.problem, st.scene.template.build(st.history[1].theta), st.scene.partition_options, st.verify_options)
    assert doc["iterations"] == 1 and doc["x_i_fraction"] == part.proved_fraction and len(doc["partition"]) == len(part.cells)
    assert doc["simulations"] == 20 and app.messages[-1][:2] == ("Exported", "iteration 1 with its X_I.")
    assert app.gui_export_xi.disabled and "proved fraction" in app.gui_export_note.content


def test_export_is_written_during_a_verification_under_way(opened, monkeypatch):
    """The shipped network's verification runs in the background (a Double Pendulum's takes minutes):
    Export JSON does not wait for it, it is written at the verification's next checkpoint."""
    app = opened(REPAIR)
    st = app.worker.state
    for _ in range(2):
        click(app.gui_step)
        assert app.wait_idle(IDLE_S)
    report = app.worker._report

    def slowly(where):  # each checkpoint slower until the export is written: it is asked for mid-verification
        if not busy_at_export:
            time.sleep(0.3)
        report(where)

    monkeypatch.setattr(app.worker, "_report", slowly)
    busy_at_export = []
    export = app.on_export
    app.on_export = lambda s, client, payload: (busy_at_export.append(s.busy), export(s, client, payload))
    with app.worker.lock:
        st.shipped = None
    app.worker.post("show", index=1)  # wakes the worker: it verifies the shipped network again
    _wait(lambda: st.busy.startswith("verifying the shipped network") and st.where, "the verification did not start")
    click(app.gui_export)
    _wait(lambda: busy_at_export, "the export was not written")
    assert busy_at_export[0].startswith("verifying the shipped network")  # written while it ran
    assert json.loads(app.last_export)["iterations"] == 1
    assert app.wait_idle(IDLE_S) and st.shipped_result is not None
