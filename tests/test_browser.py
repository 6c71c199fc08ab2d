"""End to end in a real browser: Debian's headless Chromium driven by Playwright.

Opens the viewer, clicks Start, waits for the proved verdict in the status panel,
checks that the flowpipe reached the browser (its colours are on the canvas) and
that a second tab sees the same state, and saves screenshots to ``artifacts/``.
"""

import contextlib
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
import viser
from conftest import free_port, limit


def ms(seconds: float) -> int:
    """Playwright's limits are in milliseconds: a safety-net limit of ``seconds`` on an idle machine, scaled."""
    return int(limit(seconds) * 1000)

from vitl_viz.app import ViewerApp
from vitl_viz.plot import time_colours

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "artifacts"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]


@pytest.fixture
def served():
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    app = ViewerApp(server, "acc", animate_s=0.0)
    yield app, server.get_port()
    app.close()
    server.stop()


@contextlib.contextmanager
def opened(port: int):
    """Chromium with the viewer open in one tab, its controls drawn: ``(browser, page)``."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(f"http://127.0.0.1:{port}")
            page.get_by_role("button", name="Start").wait_for(timeout=ms(30))
            yield browser, page
        finally:
            browser.close()


def flowpipe_pixels(png: bytes) -> int:
    """Canvas pixels close to one of the flowpipe's time colours (blended at 45 % over white)."""
    from io import BytesIO

    from PIL import Image

    img = np.asarray(Image.open(BytesIO(png)).convert("RGB"), dtype=np.float32)[::2, :900:2].reshape(-1, 3)
    cols = time_colours(121).astype(np.float32)  # the periods of the 120-period horizon
    ref = np.vstack([cols, 0.45 * cols + 0.55 * 255.0])  # opaque, and blended at 45 % over white
    d2 = (img**2).sum(1)[:, None] - 2 * img @ ref.T + (ref**2).sum(1)[None, :]
    return int(np.count_nonzero(d2.min(axis=1) < 12.0**2)) * 4  # 2x2 subsampling


def test_start_to_proof_in_a_real_browser(served):
    if CHROMIUM is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is missing: `make test` installs Debian's chromium")
        pytest.skip("Debian's chromium is not installed (`make test` installs it)")
    from playwright.sync_api import sync_playwright

    app, port = served
    ARTIFACTS.mkdir(exist_ok=True)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            t0 = time.perf_counter()
            page.goto(f"http://127.0.0.1:{port}")
            page.get_by_role("button", name="Start").wait_for(timeout=ms(30))
            page.wait_for_timeout(1500)  # let the first frame render
            before = flowpipe_pixels(page.screenshot())
            page.get_by_role("button", name="Start").click()
            page.get_by_text("reach-avoid —").first.wait_for(timeout=ms(120))
            elapsed = time.perf_counter() - t0
            page.wait_for_timeout(1500)
            shot = page.screenshot(path=str(ARTIFACTS / "viewer_proved.png"))
            after = flowpipe_pixels(shot)
            assert app.worker.state.status == "proved"
            assert len(app.server.get_clients()) >= 1
            assert after > before + 2000, f"flowpipe not visible in the browser ({before} -> {after} pixels)"
            # a second tab sees the same state
            other = browser.new_page(viewport={"width": 1400, "height": 900})
            other.goto(f"http://127.0.0.1:{port}")
            other.get_by_text("reach-avoid —").first.wait_for(timeout=ms(30))
            other.get_by_text(f"**Iteration** {app.worker.state.history[-1].index}".replace("**", "")).first.wait_for(timeout=ms(10))
            # X_I search from the browser
            page.get_by_role("button", name="Search X_I").click()
            page.get_by_text("proved fraction").first.wait_for(timeout=ms(30))
            page.screenshot(path=str(ARTIFACTS / "viewer_xi.png"))
            print(f"start to proof in the browser: {elapsed:.1f} s; flowpipe pixels {before} -> {after}")
        finally:
            browser.close()


def test_load_scrub_and_the_verdict_shown_is_a_fresh_verification(served, tmp_path, capsys):
    """Load result -> scrub to an early iteration -> the page's verdict is `vitl verify` of that θ;
    a second tab does not replay the upload's notification; a drag zooms the plot, never rotates it."""
    if CHROMIUM is None:
        pytest.skip("Debian's chromium is not installed (`make test` installs it)")
    import json

    from vitl_viz.cli import main as cli

    app, port = served
    result = tmp_path / "r.json"
    assert cli(["learn", "acc", "--quiet", "--out", str(result)]) == 0
    doc = json.loads(result.read_text())
    last = doc["history"][-1]["iteration"]
    capsys.readouterr()
    with opened(port) as (browser, page):
        with page.expect_file_chooser() as fc:
            page.get_by_role("button", name="Load result").click()
        fc.value.set_files(str(result))
        page.get_by_text("Loaded from r.json").first.wait_for(timeout=ms(30))
        page.get_by_text("reach-avoid — proved").first.wait_for(timeout=ms(30))
        thumb = page.locator(f'[role=slider][aria-valuemax="{last}"]')
        thumb.focus()
        thumb.press("Home")
        for _ in range(10):
            thumb.press("ArrowRight")
        page.get_by_text(f"Iteration 10 (of {last})").first.wait_for(timeout=ms(30))
        page.get_by_text("Verdict: ").first.wait_for(timeout=ms(30))
        page.wait_for_function("() => !document.body.innerText.includes('verifying this θ')", timeout=ms(30))
        shown = page.get_by_text("Verdict: ").first.inner_text()
        theta = doc["history"][10]["theta"]
        assert cli(["verify", "acc", "--theta", ",".join(repr(t) for t in theta)]) != 0
        fresh = capsys.readouterr().out
        verdict = shown.split("Verdict: ", 1)[1].split(" — ", 1)[0].strip()
        assert verdict in ("unsafe", "unknown") and fresh.lstrip().startswith(verdict), (shown, fresh)
        assert app.worker.state.current.theta.tolist() == theta
        page.screenshot(path=str(ARTIFACTS / "viewer_scrubbed.png"))
        # a new tab: no 'Uploading undefined' notification
        other = browser.new_page(viewport={"width": 1400, "height": 900})
        other.goto(f"http://127.0.0.1:{port}")
        other.get_by_text(f"Iteration 10 (of {last})").first.wait_for(timeout=ms(30))
        other.wait_for_timeout(1000)
        assert "Uploading" not in other.inner_text("body")
        # a drag over the plot selects a box to zoom to; the camera does not rotate
        before = {cid: c.camera.wxyz.copy() for cid, c in app.server.get_clients().items()}
        lo0 = app.layers.frame.lo.copy()
        page.mouse.move(350, 300)
        page.mouse.down()
        page.mouse.move(450, 380, steps=8)
        page.mouse.up()
        t0 = time.time()
        while np.allclose(app.layers.frame.lo, lo0) and time.time() - t0 < limit(10):
            time.sleep(0.05)
        assert not np.allclose(app.layers.frame.lo, lo0), "the drag did not zoom"
        for cid, c in app.server.get_clients().items():
            assert np.allclose(c.camera.wxyz, before[cid], atol=1e-6), (before[cid], c.camera.wxyz)  # not rotated
        # viser's arrow keys rotate its camera (the slider's key presses above did): the plot stays flat
        page.mouse.click(700, 820)
        page.keyboard.down("ArrowUp")
        page.wait_for_timeout(400)
        page.keyboard.up("ArrowUp")
        page.wait_for_timeout(1000)
        for c in app.server.get_clients().values():
            assert np.allclose(np.abs(c.camera.wxyz), [0, 1, 0, 0], atol=1e-3), c.camera.wxyz  # looking straight down
        # the wheel zooms the data window, not the camera: once it settles the window is narrower, the
        # ticks are the new window's and the camera is back home
        from vitl_viz.navigation import CAMERA

        lo1, hi1 = app.layers.frame.lo.copy(), app.layers.frame.hi.copy()
        page.mouse.move(575, 420)
        page.mouse.wheel(0, -300)
        _until(lambda: np.all(app.layers.frame.hi - app.layers.frame.lo < 0.95 * (hi1 - lo1)), "the wheel did not zoom the window")
        _until(lambda: all(np.allclose(c.camera.position, CAMERA[0], atol=1e-3) for c in app.server.get_clients().values()),
               "the camera did not go home")
        fr = app.layers.frame
        ticks = [h.text for h in app.layers.static_nodes if getattr(h, "name", "").startswith("/axes/ticks/")]
        assert ticks == [text for text, _, _ in fr.axes()[1]]  # the labels are the new window's


KEY_DELAY_MS = 600  # a person typing slowly (issue 21): longer than a keystroke's trip, shorter than the pause


def _box(page, label: str):
    """The input a person types into beside ``label`` (a slider's box is its last input)."""
    row = page.locator(f'label:text-is("{label}")').locator("xpath=ancestor::div[.//input][1]")
    return row.locator("input:not([type=hidden])").last


def _type_slowly(page, label: str, text: str, delay_ms: int = KEY_DELAY_MS) -> None:
    box = _box(page, label)
    box.click()
    page.keyboard.press("Control+A")
    page.keyboard.type(text, delay=delay_ms)


def _until(condition, what: str, timeout: float = 30.0) -> None:
    t0 = time.time()
    while not condition():
        assert time.time() - t0 < limit(timeout), what
        time.sleep(0.05)


def test_number_boxes_apply_the_number_typed_never_a_prefix(served):
    """Typing slowly into every number box (and the slider boxes) applies the finished number once:
    no prefix ("0" of "0.5" is refused, "0" of "0.002" is a valid α, "2" of "20" a valid horizon) is
    ever posted; Enter applies at once; a text that is not a number is refused once, the value in
    use stays and the box shows it again."""
    if CHROMIUM is None:
        pytest.skip("Debian's chromium is not installed (`make test` installs it)")
    app, port = served
    posted: list[tuple[str, dict]] = []
    post = app.worker.post
    app.worker.post = lambda cmd, **kw: (posted.append((cmd, kw)), post(cmd, **kw))
    messages: list[tuple[str, str]] = []  # the errors shown
    show = app.on_message
    app.on_message = lambda st, title, body, kind: (kind == "error" and messages.append((title, body)), show(st, title, body, kind))
    st = app.worker.state
    o = lambda: app.worker.learner.options  # noqa: E731  (the options the next iteration uses)
    cases = [  # label, typed, what was posted, the applied value
        ("Perturbation range", "0.5", ("options", "perturbation"), lambda: float(np.max(o().perturbation)), 0.5),
        ("Step α (safety)", "0.002", ("options", "alpha"), lambda: o().alpha, 0.002),
        ("Horizon", "20", ("problem", "horizon"), lambda: st.pending.get("horizon"), 20),
        ("Weight λ", "2.5", ("options", "lam"), lambda: o().lam, 2.5),
        ("Max step |Δθ|", "0.25", ("options", "max_step"), lambda: o().max_step, 0.25),
        ("Step β (goal)", "0.0005", ("options", "beta"), lambda: o().beta, 0.0005),
        ("Seed", "12", ("options", "seed"), lambda: st.pending.get("seed"), 12),
        ("Max iterations", "50", ("options", "max_iter"), lambda: o().max_iter, 50),
        ("Animation (s per iteration)", "0.5", None, lambda: app.animate_s, 0.5),
    ]
    from vitl_viz.app import DEBOUNCE_S

    assert DEBOUNCE_S > KEY_DELAY_MS / 1000  # the shipped pause outlasts this typist's gaps between keys
    # ... which a loaded machine can deliver further apart than they were typed: here the pause is
    # 5x the typist's gap, so that only a pause the test makes can apply a number
    app.edits.pause_s = 5 * KEY_DELAY_MS / 1000
    with opened(port) as (browser, page):
        for i, (label, text, key, applied, value) in enumerate(cases):
            # the three (0.5, 0.002, 20) are typed by the slow typist and wait for the pause; the
            # others, typed with shorter gaps (every key still posts its text), end with Enter
            _type_slowly(page, label, text, KEY_DELAY_MS if i < 3 else KEY_DELAY_MS // 4)
            if i >= 3:
                page.keyboard.press("Enter")
            _until(lambda: applied() == value and app.wait_idle(1.0), f"{label}: {text} was not applied ({applied()!r})")
            if key is not None:
                cmd, name = key
                sent = [kw[name] for c, kw in posted if c == cmd and name in kw]
                assert sent == [value], (label, sent)  # the finished number, posted once
        assert not messages, messages
        # Enter applies at once: with a pause longer than the test, only the Enter can have applied it
        app.edits.pause_s = 600.0
        box = _box(page, "Weight λ")
        box.click()
        page.keyboard.press("Control+A")
        page.keyboard.type("3.5", delay=50)
        page.keyboard.press("Enter")
        _until(lambda: o().lam == 3.5, "Enter did not apply λ")
        # a text that is not a number is refused once; λ stays, and the box shows it again
        box.click()
        page.keyboard.press("Control+A")
        page.keyboard.type("1e", delay=50)
        page.keyboard.press("Enter")
        _until(lambda: messages and box.input_value() == "3.5", "the refused text stayed in the box")
        assert messages == [("Invalid setting", "Weight λ: '1e' is not a number.")]
        assert o().lam == 3.5 and app.gui_lam.value == "3.5"


def test_a_shipped_network_scene_opens_and_verifies_in_a_real_browser(capsys):
    """Issue 21 item 1: reachnn-b1-relu (no unsafe set: it cannot be learned) opens, says why before
    Start, and Verify shows the verdict `vitl verify reachnn-b1-relu --json` prints."""
    if CHROMIUM is None:
        pytest.skip("Debian's chromium is not installed (`make test` installs it)")
    import json
    import subprocess
    import sys

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    app = ViewerApp(server, "reachnn-b1-relu", animate_s=0.0)
    try:
        with opened(server.get_port()) as (browser, page):
            page.get_by_text("Learning not available").first.wait_for(timeout=ms(30))
            assert page.get_by_role("button", name="Start").is_disabled()
            page.get_by_role("button", name="Verify").click()
            page.get_by_text("Verdict: ").first.wait_for(timeout=ms(120))
            shown = page.get_by_text("Verdict: ").first.inner_text()
            ARTIFACTS.mkdir(exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "viewer_verified.png"))
        verdict = shown.split("Verdict: ", 1)[1].split(" — ", 1)[0].strip()
        out = subprocess.run([sys.executable, "-m", "vitl_viz", "verify", "reachnn-b1-relu", "--json"],
                             cwd=ROOT, capture_output=True, text=True, timeout=600)
        assert out.returncode in (0, 1), out.stderr
        assert verdict == json.loads(out.stdout)["verdict"], (shown, out.stdout[:300])
    finally:
        app.close()
        server.stop()


def test_the_time_plot_is_on_the_page_and_export_figure_downloads_it(served, tmp_path):
    """Issue 21: after Verify the *Time plot* folder shows one uPlot per state of ACC (titled by the
    state), and *Export figure* downloads the view as PNG and SVG."""
    if CHROMIUM is None:
        pytest.skip("Debian's chromium is not installed (`make test` installs it)")
    app, port = served
    with opened(port) as (browser, page):
        page.get_by_role("button", name="Verify").click()
        page.get_by_text("Verdict: ").first.wait_for(timeout=ms(60))
        page.get_by_text("Time plot", exact=True).first.wait_for(timeout=ms(10))
        for name in ("s [m]", "v [m/s]"):  # uPlot's own title element, one chart per state
            page.locator(".u-title", has_text=name).first.wait_for(timeout=ms(30))
        assert page.locator(".uplot canvas").count() >= 2
        with page.expect_download(timeout=ms(60)) as dl:
            page.get_by_role("button", name="Export figure").click()
        got = tmp_path / dl.value.suggested_filename
        dl.value.save_as(got)
        assert got.name in ("vitl_acc_theta_0.png", "vitl_acc_theta_0.svg"), got.name
        head = got.read_bytes()[:8]
        assert head == b"\x89PNG\r\n\x1a\n" or head.startswith(b"<?xml")


def _page_text(page) -> str:
    """The page's text with runs of white space made one space (markdown renders "a  b" as "a b")."""
    import re

    return re.sub(r"\s+", " ", page.inner_text("body"))


def _report_shown(page, rep: dict, iteration: int) -> None:
    """Waits for the repair panel's distance report of ``iteration`` and checks each of its lines against ``rep``."""
    import re

    from engine.repair import report_lines

    heading = f"Distance of the θ of iteration {iteration} from the shipped network (the run trains"  # (not "Computing the distance …")
    t0 = time.time()
    while heading not in (text := _page_text(page)):
        assert time.time() - t0 < limit(60), text[-3000:]
        page.wait_for_timeout(200)
    lines = report_lines(rep)
    for line in [lines[0].split(": ", 1)[1]] + lines[1:]:
        assert re.sub(r"\s+", " ", line.strip()) in text, (line, text[-3000:])


@contextlib.contextmanager
def _viz(*args: str):
    """`vitl viz ARGS --port P` in a process of its own, and Chromium showing it: the page."""
    import subprocess
    import sys

    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "vitl_viz", "viz", *args, "--port", str(port)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert f"127.0.0.1:{port}" in proc.stdout.readline()
        with opened(port) as (browser, page):
            yield page
    finally:
        proc.send_signal(2)
        try:
            proc.communicate(timeout=limit(20))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
            pytest.fail("the viewer did not stop on Ctrl-C")


def _double_pendulum_document(tmp_path) -> tuple[Path, dict]:
    """A repaired Double Pendulum (more robust) result built here: θ the shipped weights with the
    parameters the scene's repair trains (the two output biases) moved by a small step, as `vitl learn
    --out` writes it: the history θ_0, θ, and the distance report by the engine (records with no
    verdict of their own: the viewer verifies what it shows)."""
    import json

    from engine.learn import Iteration, free_parameters
    from engine.pipeline import LearnResult, repair_entry
    from scenes import get_scene

    scene = get_scene("arch-double-pendulum-more")
    options = scene.learn_options()
    theta0 = np.asarray(scene.initial_theta)
    trained = free_parameters(scene.template, options.train_layers, options.train_biases)
    assert trained is not None and len(trained) == 2  # the output biases
    theta = theta0.copy()
    theta[trained] += np.array([0.01, -0.02])
    history = [Iteration(0, theta0, {}, None, 0.0), Iteration(1, theta, {}, None, 0.0)]
    doc = LearnResult(scene, options, history, None, None, 0.0, scene.problem.horizon,
                      {"repair": repair_entry(scene, options, history[-1])}).to_json()
    f = tmp_path / "double_pendulum_repaired.json"
    f.write_text(json.dumps(doc))
    return f, doc


def test_a_loaded_double_pendulum_repair_shows_its_distance_report(tmp_path):
    """Issue 21: `vitl viz --load` a repaired Double Pendulum result (its report computed by the engine
    here): the page's repair panel shows that report for the θ shown, line by line, the θ's verdict and
    the shipped network's beside it, each labelled with its controller (both verifications take minutes
    on this scene: the page says they are under way; tests/test_viewer_repair.py checks the verdicts on
    Single Pendulum, the slow test below on a real Double Pendulum repair)."""
    if CHROMIUM is None:
        pytest.skip("Debian's chromium is not installed (`make test` installs it)")
    import re

    f, doc = _double_pendulum_document(tmp_path)
    rep = doc["repair"]
    assert rep["trained_layers"] == [3] and rep["trained_biases_only"]
    assert rep["layers"][2]["biases_change"] == pytest.approx(np.hypot(0.01, 0.02), rel=1e-12)
    assert rep["layers"][0]["relative_change"] == rep["layers"][1]["relative_change"] == 0.0
    with _viz("--load", str(f)) as page:
        page.get_by_text("Loaded from double_pendulum_repaired.json").first.wait_for(timeout=ms(60))
        _report_shown(page, rep, 1)
        text = _page_text(page)
        assert "Shipped network (θ_0, the scene's own weights):" in text
        assert re.search(r"Repaired network \(θ of iteration 1\): (verifying…|(unsafe|unknown|violated|proved) — )", text), text[-3000:]
        assert "the run trains layer 3, biases only" in text
        ARTIFACTS.mkdir(exist_ok=True)
        page.get_by_text("Distance of the θ").first.scroll_into_view_if_needed()
        page.screenshot(path=str(ARTIFACTS / "viewer_repair_panel.png"))


@pytest.mark.slow  # minutes: a real repair (3 updates, 81 s idle) and the verifications of both networks
@pytest.mark.xdist_group("dp_more_repair")  # on the worker of the other test that reads the repair
@pytest.mark.timeout(3600)
def test_a_real_double_pendulum_repair_loaded_shows_its_report_and_both_verdicts(dp_more_repair):
    """`vitl learn arch-double-pendulum-more --out` (the repair), then `vitl viz --load` of its file:
    the page shows the file's distance report (the viewer's own computation of it for the θ shown is
    the same numbers), the repaired network proved and the shipped one violated."""
    if CHROMIUM is None:
        pytest.skip("Debian's chromium is not installed (`make test` installs it)")
    import json

    code, out, stderr = dp_more_repair  # `vitl learn arch-double-pendulum-more --out` (shared with test_arch's)
    assert code == 0, stderr
    doc = json.loads(out.read_text())
    assert doc["verdict"] == "proved" and doc["repair"]["proved"]
    with _viz("--load", str(out)) as page:
        _report_shown(page, doc["repair"], doc["iterations"])
        page.get_by_text(f"Repaired network (θ of iteration {doc['iterations']}): proved").first.wait_for(timeout=ms(600))
        page.get_by_text("Shipped network (θ_0, the scene's own weights): violated").first.wait_for(timeout=ms(600))
        ARTIFACTS.mkdir(exist_ok=True)
        page.get_by_text("Distance of the θ").first.scroll_into_view_if_needed()
        page.screenshot(path=str(ARTIFACTS / "viewer_repair_panel_verified.png"))


def test_a_flat_x0_scene_opens_with_start_off_and_says_why(capsys):
    """Issue 21 item 2: arch-quad (X_0 fixes six velocities) opens with Start off and the reason
    `vitl learn arch-quad` gives on the page (Start used to run 112 s, then show an internal error)."""
    if CHROMIUM is None:
        pytest.skip("Debian's chromium is not installed (`make test` installs it)")
    from scenes import get_scene

    why = get_scene("arch-quad").why_not_learnable()
    with _viz("--scene", "arch-quad") as page:
        page.get_by_text("Learning not available").first.wait_for(timeout=ms(30))
        assert page.get_by_role("button", name="Start").is_disabled()
        assert page.get_by_role("button", name="Step").is_disabled()
        assert f"Learning not available: {why.split('; ')[0]}" in _page_text(page)
