"""``vitl viz``: the viewer's server, started before anything else is imported.

The URL is printed as soon as viser listens; :class:`vitl_viz.app.ViewerApp`,
the engine and the scene are imported and built after it.
"""

from __future__ import annotations

import contextlib
import io
import signal
import threading

import viser


def main(scene: str = "acc", host: str = "127.0.0.1", port: int = 8080, metric: str | None = None) -> None:
    """Start the viewer, print its URL, serve until Ctrl-C (SIGINT) or SIGTERM.

    Only viser is imported before the URL is printed: the app, the engine and the
    scene follow while a browser opening the URL loads viser's client (a page that
    connects early gets everything added so far, then the rest as it is added).
    """
    # Python leaves SIGINT ignored when the viewer was started from a shell that ignores
    # it (a background job of a script): stop on it anyway, and on SIGTERM too.  The handler
    # only asks the loop below to stop: an exception raised from it while the engine is being
    # imported leaves CPython thinking an interrupt went unhandled (it then ends the process by
    # SIGINT, exit -2, however the exception was handled).
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: stop.set())
    with contextlib.redirect_stdout(io.StringIO()):  # viser's banner; we print the URL ourselves
        server = viser.ViserServer(host=host, port=port, label="vitl", verbose=False)
    app = None
    try:
        real_port = server.get_port()
        if host in ("0.0.0.0", "", "::"):  # say what was bound: every interface, reachable here on loopback
            print(f"vitl viewer for scene {scene!r}: listening on every interface, port {real_port}: "
                  f"http://127.0.0.1:{real_port} from this machine", flush=True)
        else:
            print(f"vitl viewer for scene {scene!r}: http://{host}:{real_port}", flush=True)
        if port == 0:
            print(f"(port 0: the system chose {real_port})", flush=True)
        elif real_port != port:
            print(f"(port {port} was busy; using {real_port})", flush=True)
        from .app import ViewerApp  # the engine and the scenes load while the browser loads the page

        app = ViewerApp(server, scene, metric)  # a stop asked for meanwhile is taken right after
        while not stop.wait(0.5):
            pass
        print("stopping the viewer", flush=True)
    finally:
        if app is not None:
            app.close()
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()
