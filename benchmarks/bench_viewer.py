"""Viewer timings in a real browser (Debian's headless Chromium via Playwright).

    python benchmarks/bench_viewer.py [--repeats N]

1. launch to first full draw: from starting ``vitl viz`` (a fresh interpreter,
   imports included) to the page showing the GUI and the drawn sets (the unsafe
   set's red on the canvas, polled by screenshots of that region); target <= 3 s.  Browser start-up is excluded (the
   browser is already open, as a user's would be).
2. GUI round trip while the solver is busy: a new λ is typed into the page and
   the acknowledgement appears in it, with learning running; target <= 100 ms.
   Timed inside the page (``performance.now()`` from the input event to the frame
   after the acknowledgement enters the DOM), so the figure is the app's: from
   the page to the server, its callback, and back to the screen.  Also printed:
   the same edit driven and awaited through Playwright (each ``fill``, ``press``
   and ``wait_for`` is a DevTools round trip with actionability checks, 30-40 ms
   of the driver's own), and the time until the value is applied (a typed number
   applies ``DEBOUNCE_S`` after the last keystroke, or at Enter, so that typing 0.5
   never applies 0).
3. an ACC learning run to a proof in the viewer (Start clicked in the page,
   Animation 0, the page open and rendering) divided by the same learning run
   without a viewer (the scene's learner stepped to its proof, which is what
   ``vitl learn acc`` runs before its X_I search and simulations), and divided by
   ``vitl learn acc``'s whole wall time (the issue's measure); runs alternate,
   medians; target <= 1.5 for both.
4. Pause to a stopped X_I search: a depth-8 search on the oscillator's first θ
   (hundreds of Taylor-model cells) started from the page, Pause clicked in the
   page once it runs; the time until the worker is idle, and until the page says
   it was cancelled; target <= 0.5 s.
5. Verify in the viewer: arch-tora's shipped network verified by the page's *Verify*
   button (clicked to the verdict in the page) divided by the same verification
   without a viewer (``verify()`` in this process) and by ``vitl verify arch-tora``'s
   wall time (the issue's measure); medians; target <= 1.5.
6. launch to first full draw of arch-quad (12 states, a 12-64-64-64-3 sigmoid network, a
   flat X_0 that cannot be learned): as 1, the page showing the scene's status and X_0's
   blue on the canvas; target <= 3 s.

The browser renders with SwiftShader on the same 2 cores as the solver, so these
figures are pessimistic for a machine with a GPU.
"""

from __future__ import annotations

import argparse
import contextlib
import shutil
import socket
import statistics
import subprocess
import sys
import time
from io import BytesIO
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def red_pixels(png: bytes) -> int:
    from PIL import Image

    img = np.asarray(Image.open(BytesIO(png)).convert("RGB"), dtype=int)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(np.count_nonzero((r > 200) & (g < 215) & (b < 215) & (r - g > 25)))


def _box(page, label: str):
    """The text box beside ``label`` (the number boxes are text boxes: tests/test_browser.py's ``_box``)."""
    return page.locator(f'label:text-is("{label}")').locator("xpath=ancestor::div[.//input][1]").locator("input:not([type=hidden])").last


def x0_pixels(png: bytes) -> int:
    """Pixels of X_0's fill (the viewer's blue at 25 % over white)."""
    from PIL import Image

    from vitl_viz.layers import REGION_STYLE

    colour, opacity, _ = REGION_STYLE["x0"]
    ref = opacity * np.array(colour, dtype=float) + (1 - opacity) * 255.0
    img = np.asarray(Image.open(BytesIO(png)).convert("RGB"), dtype=float)
    return int(np.count_nonzero(np.abs(img - ref).max(axis=-1) < 8))


def launch_to_first_draw(browser, repeats: int, scene: str = "acc", drawn=red_pixels) -> list[float]:
    """``vitl viz --scene SCENE`` started to the page showing the scene's status and ``drawn``'s pixels."""
    times = []
    for _ in range(repeats):
        port = free_port()
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        t0 = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "vitl_viz", "viz", "--scene", scene, "--port", str(port)], cwd=ROOT,
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        try:
            proc.stdout.readline()  # the URL line: the server is listening
            page.goto(f"http://127.0.0.1:{port}")
            # The status text is sent after the scene's sets (messages arrive in order): once it
            # shows, the initial scene has arrived; then poll the canvas until the sets are drawn.
            page.get_by_text(f"Scene {scene}, horizon").first.wait_for(timeout=30000)
            while drawn(page.screenshot(clip={"x": 0, "y": 100, "width": 500, "height": 650})) < 2000:
                if time.perf_counter() - t0 > 30:
                    raise RuntimeError("the scene was not drawn within 30 s")
            times.append(time.perf_counter() - t0)
        finally:
            proc.send_signal(2)
            proc.wait(20)
            page.close()
    return times


@contextlib.contextmanager
def viewer_page(browser, scene: str = "acc"):
    """An in-process viewer on ``scene`` (Animation 0) and a browser page showing it, ready: ``(app, page)``."""
    import viser

    from vitl_viz.app import ViewerApp

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    app = ViewerApp(server, scene, animate_s=0.0)
    page = browser.new_page(viewport={"width": 1400, "height": 900})
    try:
        page.goto(f"http://127.0.0.1:{server.get_port()}")
        page.get_by_role("button", name="Start").wait_for(timeout=30000)
        yield app, page
    finally:
        page.close()
        app.close()
        server.stop()


def learn_without_end(app) -> None:
    """Start learning that keeps running (no steps, so no proof): the solver stays busy."""
    app.worker.post("options", alpha=0.0, beta=0.0, max_iter=100000)
    app.worker.post("start")
    time.sleep(1.0)


# In the page: set the box's value as typing does (React reads the native setter's value on the
# input event), then wait for the acknowledgement's text in the DOM and for the frame that shows it.
TYPE_AND_WAIT_JS = """(el, [value, expected]) => new Promise((resolve, reject) => {
  const shown = () => document.body.textContent.includes(expected);
  const obs = new MutationObserver(() => {
    if (shown()) {
      obs.disconnect();
      requestAnimationFrame(() => setTimeout(() => resolve(performance.now() - t0), 0));
    }
  });
  obs.observe(document.body, {subtree: true, childList: true, characterData: true});
  setTimeout(() => { obs.disconnect(); reject(new Error("no acknowledgement within 10 s")); }, 10000);
  const set = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, "value").set;
  const t0 = performance.now();
  set.call(el, value);
  el.dispatchEvent(new Event("input", {bubbles: true}));
})"""


def round_trip_while_busy(browser, repeats: int) -> tuple[list[float], list[float], int]:
    """In-page and driver-measured round trips of a typed λ, learning running; and the iterations run meanwhile."""
    with viewer_page(browser) as (app, page):
        learn_without_end(app)
        box = _box(page, "Weight λ")
        in_page, driver = [], []
        for k in range(repeats):
            value = f"{1.0 + 0.1 * (k + 1):.1f}"
            in_page.append(box.evaluate(TYPE_AND_WAIT_JS, [value, f"Weight λ = {float(value)}"]) / 1e3)
            value = f"{5.0 + 0.1 * (k + 1):.1f}"
            t0 = time.perf_counter()
            box.fill(value)  # the page sends the value as it is typed
            box.press("Enter")
            page.get_by_text(f"Weight λ = {float(value)}").first.wait_for(timeout=10000)
            driver.append(time.perf_counter() - t0)
            assert app.worker.state.status == "running"
        return in_page, driver, len(app.worker.state.history)


def learning_ratio(browser, repeats: int) -> tuple[list[float], list[float], list[float]]:
    from scenes import get_scene

    viewer_t, bare_t, cli_t = [], [], []
    for _ in range(repeats):
        with viewer_page(browser) as (app, page):
            page.wait_for_timeout(1000)
            t0 = time.perf_counter()
            page.get_by_role("button", name="Start").click()
            while app.worker.state.status != "proved":
                if time.perf_counter() - t0 > 300:
                    raise RuntimeError("the viewer did not prove ACC within 300 s")
                time.sleep(0.005)
            viewer_t.append(time.perf_counter() - t0)
            n_viewer = len(app.worker.state.history)
        scene = get_scene("acc")
        t0 = time.perf_counter()
        learner = scene.make_learner(scene.learn_options())
        n = 0
        while not learner.done:
            learner.step()
            n += 1
        bare_t.append(time.perf_counter() - t0)
        assert n == n_viewer, (n, n_viewer)  # the same run
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "vitl_viz", "learn", "acc", "--quiet"], cwd=ROOT, check=True, capture_output=True)
        cli_t.append(time.perf_counter() - t0)
    return viewer_t, bare_t, cli_t


def pause_stops_search(browser, repeats: int) -> tuple[list[float], list[float], list[float]]:
    from playwright.sync_api import expect

    idle, shown, received = [], [], []
    # the oscillator's first θ: each cell a Taylor-model verification, hundreds of them at depth 8
    # (ACC's linear cells became fast enough that a depth-12 search could end before the click)
    with viewer_page(browser, "oscillator") as (app, page):
        arrived = app.worker.posted_at  # when the server got each command
        app.worker.post("step")
        assert app.wait_idle(60)
        app.gui_depth.value = 8
        for _ in range(repeats):
            page.get_by_role("button", name="Search X_I").click()
            t_start = time.perf_counter()
            while app.worker.state.search is None or app.worker.state.search.partition.depth < 4:
                if time.perf_counter() - t_start > 30:
                    raise RuntimeError("the search did not start")
                time.sleep(0.01)
            page.get_by_text("searching…").first.wait_for(timeout=10000)
            pause = page.get_by_role("button", name="Pause")
            expect(pause).to_be_enabled(timeout=10000)
            pause.scroll_into_view_if_needed()
            box = pause.bounding_box()
            arrived.clear()
            t0 = time.perf_counter()
            # the mouse, not locator.click(): no waiting for the page to settle first (a user does not)
            page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
            while not app.worker.idle() or "pause" not in arrived:
                if time.perf_counter() - t0 > 30:
                    raise RuntimeError("Pause did not stop the search within 30 s")
                time.sleep(0.002)
            t1 = time.perf_counter()
            idle.append(t1 - t0)
            received.append(t1 - arrived["pause"])
            page.get_by_text("cancelled after round").first.wait_for(timeout=10000)
            shown.append(time.perf_counter() - t0)
            assert app.worker.state.search.state == "cancelled"
    return idle, shown, received


def round_trip_applied(browser, repeats: int) -> list[float]:
    """Typing a λ to the worker using it (the debounce included), learning running."""
    with viewer_page(browser) as (app, page):
        learn_without_end(app)
        box = _box(page, "Weight λ")
        times = []
        for k in range(repeats):
            value = 3.0 + 0.1 * (k + 1)
            box.fill(f"{value:.1f}")
            t0 = time.perf_counter()
            while abs(app.worker.learner.options.lam - value) > 1e-9:
                if time.perf_counter() - t0 > 10:
                    raise RuntimeError("λ was not applied")
                time.sleep(0.002)
            times.append(time.perf_counter() - t0)
        return times


def verify_ratio(browser, repeats: int, scene_name: str = "arch-tora") -> tuple[list[float], list[float], list[float]]:
    """Verify clicked in the page to its verdict shown, against verify() alone and `vitl verify`."""
    from engine.reach import verify
    from scenes import get_scene

    viewer_t, bare_t, cli_t = [], [], []
    scene = get_scene(scene_name)
    for _ in range(repeats):
        with viewer_page(browser, scene_name) as (app, page):
            page.wait_for_timeout(1000)
            t0 = time.perf_counter()
            page.get_by_role("button", name="Verify").click()
            page.get_by_text("Verdict: ").first.wait_for(timeout=300000)
            viewer_t.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        verify(scene.problem, scene.controller, scene.verify_options)
        bare_t.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "vitl_viz", "verify", scene_name], cwd=ROOT, capture_output=True)
        cli_t.append(time.perf_counter() - t0)
    return viewer_t, bare_t, cli_t


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--only", default="first,roundtrip,ratio,pause,verify,quad",
                    help="comma-separated: first, roundtrip, ratio, pause, verify, quad")
    args = ap.parse_args()
    only = set(args.only.split(","))
    from playwright.sync_api import sync_playwright

    from vitl_viz.app import DEBOUNCE_S

    chromium = shutil.which("chromium")
    if chromium is None:
        sys.exit("needs Debian's chromium (apt-get install chromium)")
    med = statistics.median

    def say(line: str) -> None:
        print(line, flush=True)

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=ARGS)
        try:
            if "first" in only:
                first = launch_to_first_draw(browser, args.repeats)
                say(f"launch to first full draw      median {med(first):6.2f} s     target <= 3 s   ({med(first) / 3:.2f} of target)  runs {[round(t, 2) for t in first]}")
            if "roundtrip" in only:
                rt, driver, busy = round_trip_while_busy(browser, 4 * args.repeats)
                p90 = sorted(rt)[int(0.9 * (len(rt) - 1))]
                say(f"GUI round trip, solver busy    median {1e3 * med(rt):6.1f} ms    target <= 100 ms ({med(rt) / 0.1:.2f} of target)  "
                    f"p90 {1e3 * p90:.0f} ms, max {1e3 * max(rt):.0f} ms, {busy} iterations ran meanwhile (timed in the page)")
                say(f"  through Playwright           median {1e3 * med(driver):6.1f} ms    (fill, Enter and wait_for: the driver's round trips included)")
                applied = round_trip_applied(browser, args.repeats)
                say(f"  typed λ applied (debounced)  median {1e3 * med(applied):6.1f} ms    (debounce {1e3 * DEBOUNCE_S:.0f} ms after the last keystroke)")
            if "ratio" in only:
                v, bare, cli = learning_ratio(browser, 3)
                say(f"ACC to a proof, viewer/engine  ratio  {med(v) / med(bare):6.2f}       target <= 1.5   viewer {med(v):.2f} s, learner alone {med(bare):.2f} s "
                    f"(runs {[round(t, 2) for t in v]} / {[round(t, 2) for t in bare]})")
                say(f"  viewer / `vitl learn acc`    ratio  {med(v) / med(cli):6.2f}       target <= 1.5   (the issue's measure: the CLI's whole run, "
                    f"{med(cli):.2f} s, includes its start-up, X_I search and simulations; the ratio above is the stricter one)")
            if "pause" in only:
                idle, shown, received = pause_stops_search(browser, args.repeats)
                say(f"Pause to a stopped X_I search  median {med(idle):6.3f} s     target <= 0.5 s ({med(idle) / 0.5:.2f} of target)  max {max(idle):.3f} s "
                    f"from the click; {med(received):.3f} s from the server receiving it; the page says so after {med(shown):.3f} s")
            if "verify" in only:
                v, bare, cli = verify_ratio(browser, 3)
                say(f"arch-tora Verify, viewer/engine ratio {med(v) / med(bare):6.2f}       target <= 1.5   viewer {med(v):.2f} s "
                    f"(click to the verdict in the page), verify() alone {med(bare):.2f} s")
                say(f"  viewer / `vitl verify`       ratio  {med(v) / med(cli):6.2f}       target <= 1.5   (the CLI's whole run, {med(cli):.2f} s)")
            if "quad" in only:
                first = launch_to_first_draw(browser, args.repeats, "arch-quad", x0_pixels)
                say(f"arch-quad launch to first draw median {med(first):6.2f} s     target <= 3 s   ({med(first) / 3:.2f} of target)  runs {[round(t, 2) for t in first]}")
        finally:
            browser.close()


if __name__ == "__main__":
    main()
