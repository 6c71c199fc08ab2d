"""The repair panel: how far the θ shown moved from the scene's shipped network, and both verdicts.

A scene whose learning starts from its shipped network (:attr:`engine.scene.Scene.repairs_shipped`:
the ARCH-COMP instances, ``vitl learn arch-...``) learns a *repair* of it.  The panel shows, for
the θ shown (a live iteration or a loaded result's):

* the shipped network's verdict (θ_0: the worker's verification of it with the horizon and verifier
  settings in use, :attr:`vitl_viz.worker.State.shipped_result`) beside the θ shown's, each labelled
  with the controller it is for;
* the distance report ``vitl learn`` prints (:func:`engine.pipeline.repair_entry`, lines by
  :func:`engine.repair.report_lines`): per layer the relative change of weights and biases,
  ``|θ - θ_0| / |θ_0|``, and ``max |u - u_0|`` over X_0 bracketed by a sampled lower bound and a
  sound upper bound, with the parameters the run trains marked.

The report is computed for the θ shown on a thread of the panel's own (0.1-2 s: interval arithmetic
through both networks over a grid of 4096 cells of X_0, and 4096 samples), so that neither the
painter nor the solver waits for it; the newest θ asked for is computed next, the panel says so
meanwhile and is redrawn when it is ready.  The texts are pure functions of the worker's state
(:func:`verdicts_text`, :func:`distance_text`).
"""

from __future__ import annotations

import threading
import traceback
from typing import Any, Callable

import numpy as np
import viser

from engine.learn import Iteration
from engine.pipeline import repair_entry
from engine.repair import report_lines

from .worker import SHIPPED_BUSY, State


def _verdict(res) -> str:
    return f"**{res.verdict.kind}** — {res.verdict.reason}"


def verdicts_text(st: State, rec: Iteration | None, shipped_is_shown: bool) -> str:
    """The shipped network's verdict and the θ shown's, each labelled with its controller."""
    shipped = st.shipped_result
    if shipped is not None:
        first = _verdict(shipped)
    elif st.busy.startswith(SHIPPED_BUSY):
        first = "verifying…" + (f" ({st.where})" if st.where else "")
    elif not st.history:
        first = "not verified yet: *Verify* checks it (θ_0 is the shipped network)"
    elif st.shipped_declined:
        first = "not verified (stopped): *Verify the shipped network* checks it"
    else:
        first = "waiting to be verified"
    lines = [f"**Shipped network** (θ_0, the scene's own weights): {first}"]
    if rec is None or shipped_is_shown:
        what = "θ_0" if rec is None else f"iteration {rec.index}"
        lines.append(f"**θ shown** ({what}) is the shipped network: nothing repaired yet.")
    else:
        if rec.reach is not None:
            verdict = _verdict(rec.reach)
        elif rec.verdict_kind is not None:
            verdict = f"verifying… (the file records **{rec.verdict_kind}**)"
        else:
            verdict = "verifying…"
        lines.append(f"**Repaired network** (θ of iteration {rec.index}): {verdict}")
    return "  \n".join(lines)


def distance_text(report: dict, label: str) -> str:
    """The distance report of the θ ``label`` names, in markdown lines."""
    lines = report_lines(report)
    head, rest = lines[0], [ln.strip() for ln in lines[1:]]
    trained = report.get("trained_layers")
    layers = trained if trained is not None else [k["layer"] for k in report.get("layers", [])]
    what = ("all parameters" if trained is None and not report.get("trained_biases_only") else
            f"layer{'s' if len(layers) != 1 else ''} {', '.join(map(str, layers))}"
            + (", biases only" if report.get("trained_biases_only") else ""))
    return "  \n".join([f"**Distance of {label} from the shipped network** (the run trains {what}):",
                        head.split(": ", 1)[1]] + rest)


class _Reports:
    """Distance reports computed on a thread: :meth:`get` returns a finished one or asks for it (the
    newest request replaces one not started), and ``ready()`` is called when one is finished."""

    KEEP = 8  # reports kept (scrubbing back and forth)

    def __init__(self, ready: Callable[[], None]):
        self.ready = ready
        self._lock = threading.Lock()
        self._done: dict[Any, dict] = {}
        self._wanted: tuple[Any, Callable[[], dict]] | None = None
        self._thread: threading.Thread | None = None

    def get(self, key, compute: Callable[[], dict]) -> dict | None:
        with self._lock:
            if key in self._done:
                return self._done[key]
            self._wanted = (key, compute)
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="vitl-repair-report", daemon=True)
                self._thread.start()
        return None

    def busy(self) -> bool:
        with self._lock:
            return self._thread is not None

    def _run(self) -> None:
        while True:
            with self._lock:
                if self._wanted is None:
                    self._thread = None
                    return
                (key, compute), self._wanted = self._wanted, None
            try:
                report = compute()
            except Exception:  # the panel says it has none; the details go to the log
                traceback.print_exc()
                report = {}
            with self._lock:
                self._done[key] = report
                while len(self._done) > self.KEEP:
                    self._done.pop(next(iter(self._done)))
            self.ready()


class RepairPanel:
    """The *Repair* folder: shown for a repair scene only; :meth:`draw` brings it up to the θ shown
    (``ready`` is called when a distance report it asked for is finished: the app redraws)."""

    def __init__(self, server: viser.ViserServer, post: Callable[..., None], ready: Callable[[], None]):
        g = server.gui
        self.folder = g.add_folder("Repair", visible=False)
        with self.folder:
            self.gui_verdicts = g.add_markdown("")
            self.gui_distance = g.add_markdown("")
            self.gui_verify_shipped = g.add_button(
                "Verify the shipped network", visible=False,
                hint="its verdict with the horizon and verifier settings in use (after Pause or Cancel stopped it)")
        self.gui_verify_shipped.on_click(lambda _: post("verify_shipped"))
        self.reports = _Reports(ready)

    def report(self, st: State, rec: Iteration) -> dict | None:
        """The distance report of ``rec``'s θ, or None while it is computed."""
        scene, o = st.scene, st.options
        key = (id(scene), rec.theta.tobytes(), o.train_layers, o.train_biases, rec.index, rec.verdict_kind)
        return self.reports.get(key, lambda: repair_entry(scene, o, rec))

    def computing(self) -> bool:
        """A distance report is being computed (the page is not up to date yet)."""
        return self.reports.busy()

    def draw(self, st: State, rec: Iteration | None) -> None:
        sc = st.scene
        shown = sc.repairs_shipped and sc.controller is not None
        if self.folder.visible != shown:
            self.folder.visible = shown
        if not shown:
            return
        theta0 = np.asarray(sc.initial_theta, dtype=float)
        is_shipped = rec is None or np.array_equal(rec.theta, theta0)
        self.gui_verdicts.content = verdicts_text(st, rec, is_shipped)
        if rec is None or not st.history:
            self.gui_distance.content = "*The distance report follows the first iteration (θ_0 is the shipped network).*"
        else:
            report = self.report(st, rec)
            label = f"the θ of iteration {rec.index}"
            self.gui_distance.content = (f"*Computing the distance of {label} from the shipped network…*" if report is None
                                         else distance_text(report, label) if report else
                                         f"*No distance report for {label} (details in the server's log).*")
        stopped = st.shipped_result is None and st.shipped_declined and bool(st.history)
        if self.gui_verify_shipped.visible != stopped:
            self.gui_verify_shipped.visible = stopped
