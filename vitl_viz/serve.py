"""``vitl viz``: the viewer's server, started before anything else is imported.

:func:`check_bindable` refuses an address this machine cannot listen on, before viser
is imported; :func:`main` then starts the server and prints the URL as soon as viser
listens; :class:`vitl_viz.app.ViewerApp`, the engine and the scene are imported and
built after it.
"""

from __future__ import annotations

import contextlib
import errno
import io
import ipaddress
import signal
import socket
import threading


class BindError(ValueError):
    """The viewer cannot listen where it is asked to (said in one sentence, naming ``--host``)."""


def check_bindable(host: str, port: int, timeout: float = 1.0) -> int:
    """Refuse a ``--host`` this machine cannot listen on, within ``timeout`` seconds; the port to use.

    The server would otherwise retry port after port on it forever.  The name is resolved
    in a helper thread (a DNS lookup may take long), then a socket is bound to each
    address it gives; a busy port is fine (the viewer takes the next free one).  Port 0
    becomes the port the system gives the first address, free on all of them: the
    server would otherwise get a different one per address (IPv4 and IPv6 for ``''``)
    and report only one.
    """
    found: dict = {}

    def resolve():
        try:
            found["infos"] = socket.getaddrinfo(host or None, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
        except (socket.gaierror, UnicodeError, OSError) as exc:
            found["error"] = getattr(exc, "strerror", None) or str(exc)

    worker = threading.Thread(target=resolve, daemon=True)
    worker.start()
    worker.join(timeout)
    if worker.is_alive():
        raise BindError(f"--host {host!r}: no answer resolving it within {timeout:g} s")
    if "error" in found:
        raise BindError(f"--host {host!r} is not an address of this machine: {found['error']}")
    for *_, addr in found["infos"]:
        kind = _not_unicast(addr[0])
        if kind:
            raise BindError(f"--host {host!r} is a {kind} address ({addr[0]}), not an address of this machine to serve on")
    for _ in range(20):
        chosen, socks = port, []
        try:
            for family, kind, proto, _, addr in found["infos"]:
                sock = socket.socket(family, kind, proto)
                socks.append(sock)
                if family == socket.AF_INET6:
                    sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
                try:
                    sock.bind((addr[0], chosen) + tuple(addr[2:]))
                except OSError as exc:
                    if exc.errno != errno.EADDRINUSE:
                        raise BindError(f"--host {host!r}: cannot listen on {addr[0]} ({exc.strerror})") from exc
                    if port == 0:
                        break  # the port the first address got is taken on another: draw again
                else:
                    chosen = chosen or sock.getsockname()[1]
            else:
                return chosen
        finally:
            for sock in socks:
                sock.close()
    return port


def _not_unicast(address: str) -> str | None:
    """``"broadcast"`` or ``"multicast"`` for such an address (a server bound there is reached by nobody), else None."""
    try:
        ip = ipaddress.ip_address(address.split("%")[0])
    except ValueError:
        return None
    if ip.is_multicast:
        return "multicast"
    if ip.version == 4 and ip == ipaddress.IPv4Address("255.255.255.255"):
        return "broadcast"
    return None


def main(scene: str = "acc", host: str = "127.0.0.1", port: int = 8080, metric: str | None = None,
         load: tuple[str, bytes] | None = None) -> None:
    """Start the viewer, print its URL, serve until Ctrl-C (SIGINT) or SIGTERM.

    Only viser is imported before the URL is printed: the app, the engine and the
    scene follow while a browser opening the URL loads viser's client (a page that
    connects early gets everything added so far, then the rest as it is added).
    ``load``: a result document's file name and bytes, opened as *Load result* opens it.
    """
    # Python leaves SIGINT ignored when the viewer was started from a shell that ignores
    # it (a background job of a script): stop on it anyway, and on SIGTERM too.  The handler
    # only asks the loop below to stop: an exception raised from it while the engine is being
    # imported leaves CPython thinking an interrupt went unhandled (it then ends the process by
    # SIGINT, exit -2, however the exception was handled).
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: stop.set())
    import viser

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

        app = ViewerApp(server, scene, metric, load=load)  # a stop asked for meanwhile is taken right after
        while not stop.wait(0.5):
            pass
        print("stopping the viewer", flush=True)
    finally:
        if app is not None:
            app.close()
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()
