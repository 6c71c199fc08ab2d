"""Navigation of the plot: the projection shown, the data window and the camera that looks at it.

The plot is 2-D in viser's 3-D scene: the camera looks straight down from +z with
``up = (0, 1, 0)`` and is kept there (viser's arrow keys would rotate it).  Zooming
never moves the camera: it changes the *data window* ``[lo, hi]`` that
:class:`~vitl_viz.layers.PlotLayers` maps onto the fixed frame, so tick labels
stay in the scene's units.  A drag draws a box to zoom to, shift+click zooms in
at the cursor, ctrl+click zooms out, the wheel and a right-drag (viser's dolly and pan of the
camera) become a data window once the camera settles (the camera then goes home), a click
reports what is drawn under the cursor,
*Fit* fits the window to the sets and the flowpipe, *Zoom to X_0* shows the X_I cells.

A projection is a pair of state indices ``dims`` (the scene's own first); a new
scene opens at its projection and a Reset keeps the one chosen.
"""

from __future__ import annotations

import threading
from itertools import combinations
from typing import Callable

import numpy as np
import viser


from .layers import PlotLayers, problem_window, property_states
from .plot import screen_to_plane
from .worker import State

CAMERA = ((0.3, -0.05, 3.3), (0.3, -0.05, 0.0))  # position, look-at: the whole plot, panel on the right
AMBIENT = float(np.pi)  # flat, unshaded colours under three.js' Lambert 1/pi


def projection_options(st: State) -> tuple[str, ...]:
    """Every pair of states as ``"a / b"``: the scene's own projection first (the one its field plots),
    then the pairs of the property's states (:func:`~vitl_viz.layers.property_states`), then the
    pairs with one of them, then the rest."""
    names = st.scene.problem.system.state_names
    i, j = st.scene.projection
    first = f"{names[i]} / {names[j]}"
    bound = set(property_states(st))
    pairs = sorted(combinations(range(len(names)), 2), key=lambda p: -len(bound & set(p)))  # stable: index order within
    return (first,) + tuple(o for o in (f"{names[a]} / {names[b]}" for a, b in pairs) if o != first)


def projection_of(st: State, option: str) -> tuple[int, int]:
    """The state indices of a :func:`projection_options` entry."""
    names = st.scene.problem.system.state_names
    a, b = option.split(" / ")
    return names.index(a), names.index(b)


class Navigation:
    """The projection ``dims`` and data ``window`` the plot shows, the camera, and the plot's pointer events.

    ``redraw()`` is called (under ``lock``) whenever what is shown changes; ``report(text)``
    receives what a click found under the cursor.
    """

    def __init__(self, server: viser.ViserServer, layers: PlotLayers, state: Callable[[], State],
                 lock: threading.RLock, redraw: Callable[[], None], report: Callable[[str], None]):
        self.server, self.layers, self._state, self.lock = server, layers, state, lock
        self._redraw, self._report = redraw, report
        st = state()
        self.dims: tuple[int, int] = tuple(st.scene.projection)
        self.window: tuple[np.ndarray, np.ndarray] | None = None  # None: the scene's window
        self._auto = True  # the window is the scene's own, chosen before a flowpipe was there to fit
        self._dims_scene: str | None = None  # the scene whose projection self.dims started from
        self._camera_lock = threading.Lock()
        self._camera_timers: dict[int, threading.Timer] = {}  # client id -> the settle timer of its camera's last move

    # ------------------------------------------------------------ projection
    def open(self, st: State) -> bool:
        """A reset of ``st``: a new scene opens at its own projection (returns True), a Reset keeps the one chosen."""
        with self.lock:
            new_scene = st.scene.name != self._dims_scene
            if new_scene:
                self.dims, self._dims_scene = tuple(st.scene.projection), st.scene.name
            self.window = None
        return new_scene

    def project(self, st: State, dims: tuple[int, int]) -> None:
        """Show the projection ``dims`` (the window goes back to the scene's); a projection the
        scene does not have (posted before a scene switch) is dropped."""
        with self.lock:
            if dims != self.dims and max(dims) < st.scene.problem.system.n:
                self.dims = dims
                self.window = None

    def window_for(self, st: State) -> tuple[np.ndarray, np.ndarray]:
        """The data window to draw ``st`` in (the same object while it does not change).

        After a scene opens, a Reset or a new projection it is the scene's own (X_0 and the
        property's regions), and the first flowpipe of a θ asked for (Verify before any
        iteration, a loaded result) fits it to the sets and that flowpipe, once; learning draws
        in the scene's window (Fit fits it to the flowpipe shown).  A
        projection beyond the scene's states (the worker has switched scenes and :meth:`open`
        has not run yet) falls back to the scene's own: a 2-state scene's sets are never indexed
        at a 4-state one's x3 / x4."""
        with self.lock:
            if max(self.dims) >= st.scene.problem.system.n:
                self.dims = tuple(st.scene.projection)
                self.window = None
            rec = st.current
            # a θ asked for (Verify's θ_0, a loaded result) fits the window; a learning run's first
            # iterate does not: a diverging θ_0 would leave the proof a dot in a corner
            fits = rec is not None and rec.flowpipe is not None and (rec is st.checked or bool(st.loaded_from))
            if self.window is None or (self._auto and fits):
                self.window = problem_window(st, self.dims, rec if fits else None)
                self._auto = not fits
            return self.window

    # ---------------------------------------------------------------- window
    def zoom_to(self, lo, hi) -> None:
        """Show the data window ``[lo, hi]`` (in the projection's two coordinates)."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi - lo > 1e-12)):
            return
        with self.lock:
            self.window, self._auto = (lo, hi), False
            self._redraw()

    def fit(self) -> None:
        """Window = the sets and the shown flowpipe (:func:`~vitl_viz.layers.problem_window`)."""
        st = self._state()
        lo, hi = problem_window(st, self.dims, st.current)
        self._home_all()
        self.zoom_to(lo, hi)

    def zoom_to_x0(self) -> None:
        """Window = X_0 with a margin: every X_I cell visible."""
        lo, hi = self._state().problem.x0.bounds()
        i, j = self.dims
        lo, hi = lo[[i, j]], hi[[i, j]]
        pad = 0.08 * np.maximum(hi - lo, 1e-9)
        self._home_all()
        self.zoom_to(lo - pad, hi + pad)

    def pick(self, p) -> str:
        """What lies under the data point ``p``: flowpipe periods (of the θ shown) and the X_I cell."""
        st = self._state()
        return self.layers.describe(p, st.current, st.partition, self.dims)

    # ---------------------------------------------------------------- camera
    def setup(self) -> None:
        """Lights, the straight-down camera for every client, and the plot's clicks and box selection."""
        scene = self.server.scene
        # A flat plot needs no image-based lighting; without it the first frame in a
        # software-rendered browser comes ~4 s sooner (no environment-map prefiltering).
        scene.configure_environment_map(hdri=None)
        scene.configure_default_lights(enabled=False)
        scene.add_light_ambient("/light", color=(255, 255, 255), intensity=AMBIENT)
        cam = self.server.initial_camera
        cam.position, cam.look_at = CAMERA
        cam.up = (0.0, 1.0, 0.0)
        cam.fov = 0.7

        @self.server.on_client_connect
        def _(client: viser.ClientHandle) -> None:
            self._home(client)

            @client.camera.on_update
            def _(cam) -> None:
                self._keep_flat(cam)
                self._camera_moved(client)

        for modifier, zoom in ((None, 1.0), ("shift", 0.5), ("cmd/ctrl", 2.0)):
            scene.on_click(modifier=modifier)(lambda ev, zoom=zoom: self._click(ev, zoom))

        @scene.on_rect_select()
        def _(ev) -> None:
            a = self._data_at(ev.client, *ev.screen_min)
            b = self._data_at(ev.client, *ev.screen_max)
            if a is not None and b is not None:
                self.zoom_to(np.minimum(a, b), np.maximum(a, b))

    CAMERA_SETTLE_S = 0.3
    """A wheel or a right-drag moves viser's camera; this long after its last move the move becomes
    a change of the data window (and the camera goes home), so that the ticks follow."""

    def _camera_moved(self, client) -> None:
        with self._camera_lock:
            timer = self._camera_timers.pop(client.client_id, None)
            if timer is not None:
                timer.cancel()
            timer = threading.Timer(self.CAMERA_SETTLE_S, self._camera_to_window, args=(client,))
            timer.daemon = True
            self._camera_timers[client.client_id] = timer
            timer.start()

    def _camera_to_window(self, client) -> None:
        """The data window the frame shows under ``client``'s camera (a dolly or a pan of the straight-down
        view maps the plane affinely: scale and shift, read off two screen points), then the camera home."""
        with self._camera_lock:
            self._camera_timers.pop(client.client_id, None)
        fr, view = self.layers.frame, _view(client)
        if fr is None or view is None:
            return
        position, wxyz, fov, aspect = view
        home_pos = np.asarray(CAMERA[0], float)
        if np.allclose(position, home_pos, atol=1e-4):  # at home: nothing moved (or the camera just went home)
            return
        pts = ((0.25, 0.25), (0.75, 0.75))
        now = [screen_to_plane(u, v, position, wxyz, fov, aspect) for u, v in pts]
        home = [screen_to_plane(u, v, home_pos, HOME_WXYZ, fov, aspect) for u, v in pts]
        if any(p is None for p in now + home):
            return
        scale = (now[1] - now[0]) / np.where(np.abs(home[1] - home[0]) > 1e-12, home[1] - home[0], 1.0)
        if not np.all(np.isfinite(scale)) or np.any(scale <= 0):
            return
        shift = now[0] - scale * home[0]
        corners = np.array([[-fr.width / 2, -fr.height / 2], [fr.width / 2, fr.height / 2]]) * scale + shift
        lo, hi = fr.data(corners)
        self._home(client)
        self.zoom_to(lo, hi)

    def _home_all(self) -> None:
        for client in self.server.get_clients().values():
            self._home(client)

    @staticmethod
    def _home(client) -> None:
        client.camera.position, client.camera.look_at = CAMERA
        client.camera.up_direction = (0.0, 1.0, 0.0)

    @staticmethod
    def _keep_flat(cam) -> None:
        """The plot is 2-D: a camera turned off the straight-down view (viser's arrow keys
        rotate it) is put back above the point it looks at, at the same distance."""
        w, x, y, z = (float(c) for c in cam.wxyz)
        forward_z = 1 - 2 * (x * x + y * y)  # z component of the camera's +z axis in the world
        if forward_z < -0.99999:
            return
        look = np.asarray(cam.look_at, dtype=float)
        dist = max(float(np.linalg.norm(np.asarray(cam.position) - look)), 1e-3)
        cam.position = (look[0], look[1], dist)
        cam.look_at = (look[0], look[1], 0.0)
        cam.up_direction = (0.0, 1.0, 0.0)

    def _data_at(self, client, u: float, v: float) -> np.ndarray | None:
        view = _view(client)
        w = None if view is None else screen_to_plane(u, v, *view)
        fr = self.layers.frame
        return None if w is None or fr is None else fr.data(w)[0]

    def _click(self, ev, zoom: float) -> None:
        p = self._data_at(ev.client, *ev.screen_pos)
        if p is None:
            return
        if zoom == 1.0:
            self._report(self.pick(p))
        else:
            fr = self.layers.frame
            half = 0.5 * (fr.hi - fr.lo) * zoom
            self.zoom_to(p - half, p + half)


HOME_WXYZ = np.array([0.0, 1.0, 0.0, 0.0])
"""The home camera's orientation: looking along -z (viser's camera looks along its local +z, +y
down), with the plot's +y up on the screen: a rotation of pi about the x axis."""


def _view(client):
    """``(position, wxyz, fov, aspect)`` of ``client``'s camera (what :func:`screen_to_plane` takes),
    or None before the client has sent its camera."""
    cam = client.camera
    try:
        aspect = cam.image_width / max(cam.image_height, 1) if cam.image_height else 1400 / 900
        return np.asarray(cam.position, float), np.asarray(cam.wxyz, float), float(cam.fov), aspect
    except AssertionError:  # no camera state from this client yet
        return None
