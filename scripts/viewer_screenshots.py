"""The README's viewer screenshots, taken in Debian's headless Chromium (Playwright).

    python scripts/viewer_screenshots.py [timeplot | property | repair FILE]

docs/screenshot.png: ACC learned to a proof from the Start button, 30 simulations,
the plot's legend in view.
docs/screenshot_xi.png: a late-braking ACC controller loaded as a bare controller
file, its X_I search (the scene's depth) in the *Zoom to X_0* view, a cell picked.
docs/screenshot_timeplot.png: the oscillator learned to a proof, the *Time plot* folder in
view (``timeplot``: this one only).
docs/screenshot_property.png (``property``): Double Pendulum more robust's shipped network verified
(violated), its counterexample run and the safe set in the projection the panel proposes.
docs/screenshot_repair.png (``repair FILE``): a repaired Double Pendulum result (``vitl learn
arch-double-pendulum-more --out FILE``) loaded, in x1 / x3 (where the shipped network's runs
leave the safe set), the *Repair* panel with the distance report and both verdicts in view.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import socket
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
ARGS = ["--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait(ready, timeout: float = 180.0) -> None:
    t0 = time.time()
    while not ready():
        if time.time() - t0 > timeout:
            raise RuntimeError("the viewer did not get there in time")
        time.sleep(0.1)


def collapse(page, *folders: str) -> None:
    for name in folders:
        page.get_by_text(name, exact=True).first.click()
        page.wait_for_timeout(200)


def close_notifications(page) -> None:
    """Close the toasts (software WebGL's warning, Proved...): they would cover the plot's corner."""
    buttons = page.locator(".mantine-Notification-root button")
    for _ in range(buttons.count()):
        buttons.first.click()
        page.wait_for_timeout(300)


@contextlib.contextmanager
def viewer_page(chromium: str, scene: str):
    """The viewer on ``scene`` open in headless Chromium, its controls drawn: ``(app, browser, page)``."""
    import viser
    from playwright.sync_api import sync_playwright

    from vitl_viz.app import ViewerApp

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    app = ViewerApp(server, scene, animate_s=0.0)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=ARGS)
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(f"http://127.0.0.1:{server.get_port()}")
            page.get_by_role("button", name="Start").wait_for(timeout=30000)
            yield app, browser, page
            browser.close()
    finally:
        app.close()
        server.stop()


def timeplot_shot(chromium: str) -> None:
    """docs/screenshot_timeplot.png: the oscillator learned to a proof, the time plot in view."""
    with viewer_page(chromium, "oscillator") as (app, browser, page):
        page.get_by_role("button", name="Start").click()
        wait(lambda: app.worker.state.status in ("proved", "stopped") and app.wait_idle(1), timeout=600)
        collapse(page, "Problem", "Learning", "Run", "Status")
        close_notifications(page)
        page.wait_for_timeout(2500)
        page.screenshot(path=str(ROOT / "docs" / "screenshot_timeplot.png"))


def property_shot(chromium: str) -> None:
    """docs/screenshot_property.png: a violated verdict's counterexample where the violation shows."""
    from vitl_viz.layers import violation_projection

    with viewer_page(chromium, "arch-double-pendulum-more") as (app, browser, page):
        page.get_by_role("button", name="Verify").click()
        st = app.worker.state
        wait(lambda: st.current is not None and st.current.flowpipe is not None and app.wait_idle(1), timeout=600)
        run = app._counterexample_run(st, st.current)
        (i, j), _ = violation_projection(st, run)
        names = st.scene.problem.system.labels
        app.gui_dims.value = f"{names[i]} / {names[j]}"
        wait(lambda: app.nav.dims == (i, j) and app.wait_idle(1))
        page.get_by_role("button", name="Fit").click()
        wait(lambda: app.wait_idle(1))
        collapse(page, "Problem", "Learning", "Run", "Time plot")
        close_notifications(page)
        page.wait_for_timeout(2500)
        page.screenshot(path=str(ROOT / "docs" / "screenshot_property.png"))


def repair_shot(chromium: str, path: Path) -> None:
    """docs/screenshot_repair.png: a repaired result loaded, the Repair panel in view."""
    with viewer_page(chromium, "acc") as (app, browser, page):
        with page.expect_file_chooser() as fc:
            page.get_by_role("button", name="Load result").click()
        fc.value.set_files(str(path))
        st = app.worker.state
        wait(lambda: st.loaded_from == path.name and st.shipped_result is not None and st.current is not None
             and st.current.flowpipe is not None and app.wait_idle(1), timeout=900)
        names = st.scene.problem.system.labels
        app.gui_dims.value = f"{names[0]} / {names[2]}"  # x3: where the shipped network's runs leave the safe set
        wait(lambda: app.nav.dims == (0, 2) and app.wait_idle(1))
        page.get_by_role("button", name="Fit").click()
        wait(lambda: app.wait_idle(1))
        collapse(page, "Problem", "Learning", "Run", "Status", "Time plot", "Plot", "X_I and simulation", "Result")
        close_notifications(page)
        page.wait_for_timeout(2500)
        page.screenshot(path=str(ROOT / "docs" / "screenshot_repair.png"))


def main() -> None:
    chromium = shutil.which("chromium")
    if chromium is None:
        sys.exit("needs Debian's chromium (apt-get install chromium)")
    if sys.argv[1:] == ["property"]:
        property_shot(chromium)
        print("wrote docs/screenshot_property.png")
        return
    if sys.argv[1:2] == ["repair"] and len(sys.argv) == 3:
        repair_shot(chromium, Path(sys.argv[2]))
        print("wrote docs/screenshot_repair.png")
        return
    if sys.argv[1:] == ["timeplot"]:
        timeplot_shot(chromium)
        print("wrote docs/screenshot_timeplot.png")
        return
    with viewer_page(chromium, "acc") as (app, browser, page):
        page.get_by_role("button", name="Start").click()
        page.get_by_text("reach-avoid — proved").first.wait_for(timeout=120000)
        app.gui_sim_n.value = 30
        page.get_by_role("button", name="Simulate").click()
        page.get_by_text("Simulations of iteration").first.wait_for(timeout=60000)
        collapse(page, "Problem", "Learning", "Run", "Status", "Time plot")
        close_notifications(page)
        page.wait_for_timeout(2500)
        page.screenshot(path=str(ROOT / "docs" / "screenshot.png"))

        with tempfile.TemporaryDirectory() as d:
            f = Path(d) / "late_braking.json"
            f.write_text(json.dumps({"type": "linear", "K": [[0.4658, -1.5]], "b": [0.0]}))
            with page.expect_file_chooser() as fc:
                page.get_by_role("button", name="Load result").click()
            fc.value.set_files(str(f))
            wait(lambda: app.worker.state.loaded_from == f.name and app.wait_idle(1))
        page.get_by_role("button", name="Zoom to X_0").click()
        page.get_by_role("button", name="Search X_I").click()
        wait(lambda: app.worker.state.search is not None and app.worker.state.search.state == "done" and app.wait_idle(1))
        x0 = app.worker.state.problem.x0
        app.gui_pick.content = app.nav.pick(x0.lo + [0.1, 0.9] * (x0.hi - x0.lo))
        close_notifications(page)
        page.wait_for_timeout(2500)
        page.screenshot(path=str(ROOT / "docs" / "screenshot_xi.png"))
    timeplot_shot(chromium)
    print("wrote docs/screenshot.png, docs/screenshot_xi.png, docs/screenshot_timeplot.png")


if __name__ == "__main__":
    t0 = time.time()
    main()
    print(f"{time.time() - t0:.1f} s")
