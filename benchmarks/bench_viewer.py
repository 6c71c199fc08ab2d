"""Viewer timings in a real browser (Debian's headless Chromium via Playwright).

    python benchmarks/bench_viewer.py [--repeats N]

1. launch to first full draw: from starting ``vitl viz`` (a fresh interpreter,
   imports included) to the page showing the GUI and the drawn sets (the unsafe
   set's red on the canvas, polled by screenshots of that region); target <= 3 s.  Browser start-up is excluded (the
   browser is already open, as a user's would be).
2. GUI round trip while the solver is busy: type a new λ into the page and wait
   for the acknowledgement to appear in the page, with learning running; target
   <= 100 ms.
3. drawing cost per iteration against that iteration's verification time, ACC.

The browser renders with SwiftShader on the same 2 cores as the solver, so these
figures are pessimistic for a machine with a GPU.
"""

from __future__ import annotations

import argparse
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


def launch_to_first_draw(browser, repeats: int) -> list[float]:
    times = []
    for _ in range(repeats):
        port = free_port()
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        t0 = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "vitl_viz", "viz", "--port", str(port)], cwd=ROOT,
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        try:
            proc.stdout.readline()  # the URL line: the server is listening
            page.goto(f"http://127.0.0.1:{port}")
            # The status text is sent after the scene's sets (messages arrive in order): once it
            # shows, the initial scene has arrived; then poll the canvas until the sets are drawn.
            page.get_by_text("press Start or Step").first.wait_for(timeout=30000)
            while red_pixels(page.screenshot(clip={"x": 0, "y": 100, "width": 500, "height": 650})) < 2000:
                if time.perf_counter() - t0 > 30:
                    raise RuntimeError("the scene was not drawn within 30 s")
            times.append(time.perf_counter() - t0)
        finally:
            proc.send_signal(2)
            proc.wait(20)
            page.close()
    return times


def round_trip_while_busy(browser, repeats: int) -> tuple[list[float], int]:
    import viser

    from vitl_viz.app import ViewerApp

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    app = ViewerApp(server, "acc", animate_s=0.0)
    page = browser.new_page(viewport={"width": 1400, "height": 900})
    try:
        page.goto(f"http://127.0.0.1:{server.get_port()}")
        page.get_by_role("button", name="Start").wait_for(timeout=30000)
        app.worker.post("options", alpha=0.0, beta=0.0, max_iter=100000)  # keeps learning without converging
        app.worker.post("start")
        time.sleep(1.0)
        box = page.get_by_label("Weight λ")
        times = []
        for k in range(repeats):
            value = f"{1.0 + 0.1 * (k + 1):.1f}"  # the input rounds to its step, 0.1
            box.fill(value)
            t0 = time.perf_counter()
            box.press("Enter")
            page.get_by_text(f"Weight λ = {float(value)}").first.wait_for(timeout=10000)
            times.append(time.perf_counter() - t0)
            assert app.worker.state.status == "running"
        busy_iterations = len(app.worker.state.history)
        return times, busy_iterations
    finally:
        page.close()
        app.close()
        server.stop()


def draw_cost(repeats: int) -> tuple[float, float]:
    import viser

    from engine.controllers import LinearController
    from engine.learn import Iteration
    from engine.reach import verify
    from vitl_viz.app import ViewerApp

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    app = ViewerApp(server, "acc", animate_s=0.0)
    try:
        sc = app.worker.state.scene
        ctrls = [LinearController([[0.8 + 0.005 * i, -3.0]]) for i in range(repeats)]
        t_verify = []
        recs = []
        for c in ctrls:
            t0 = time.perf_counter()
            fp = verify(sc.problem, c)
            t_verify.append(time.perf_counter() - t0)
            recs.append(Iteration(0, np.zeros(2), {}, fp, 0.0))
        app.draw_times.clear()
        for r in recs:
            app._draw_flowpipe(r)
        return statistics.median(app.draw_times), statistics.median(t_verify)
    finally:
        app.close()
        server.stop()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    chromium = shutil.which("chromium")
    if chromium is None:
        sys.exit("needs Debian's chromium (apt-get install chromium)")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=ARGS)
        try:
            first = launch_to_first_draw(browser, args.repeats)
            rt, busy = round_trip_while_busy(browser, 4 * args.repeats)
        finally:
            browser.close()
    draw, ver = draw_cost(30)
    print(f"launch to first full draw      median {statistics.median(first):6.2f} s     target <= 3 s   ({statistics.median(first) / 3:.2f} of target)  runs {[round(t, 2) for t in first]}")
    print(f"GUI round trip, solver busy    median {1e3 * statistics.median(rt):6.1f} ms    target <= 100 ms ({statistics.median(rt) / 0.1:.2f} of target)  max {1e3 * max(rt):.0f} ms, {busy} iterations ran meanwhile")
    print(f"draw one ACC iteration         median {1e3 * draw:6.2f} ms    one ACC verification {1e3 * ver:.2f} ms (ratio {draw / ver:.1f}; an iteration is 3 verifications + metrics)")


if __name__ == "__main__":
    main()
