"""The time plot's cost per record drawn, and *Export figure*'s, in-process (no browser).

    python benchmarks/bench_timeplot.py [--repeats N]

Per scene: the θ shown verified once (Verify), then, medians over N repeats, the seconds the painter
spends bringing the time plot to a new record (:meth:`vitl_viz.timeplot.TimePlotPanel.sync`:
the per-period bounds of every set, the limits, the uPlot arrays of every state shown, sent to
viser's message buffer) and those of rendering the export (PNG and SVG, matplotlib).  The first
against the whole frame the painter draws for a new record (the phase plane's flowpipe
included), to show what the time plot adds to learning in the viewer.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SCENES = ("acc", "oscillator", "arch-tora-relu-tanh")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args()
    import socket

    import viser

    from vitl_viz.app import ViewerApp

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    app = ViewerApp(server, SCENES[0], animate_s=0.0)
    print(f"{'scene':22s} {'states':>6s} {'periods':>7s} {'time plot (ms)':>15s} {'whole frame (ms)':>17s} {'export (s)':>11s}")
    try:
        for name in SCENES:
            if app.worker.state.scene.name != name:
                app.worker.post("problem", scene=name)
                app.worker.post("reset")
                time.sleep(0.05)
                assert app.wait_idle(600)
            app.worker.post("verify")
            time.sleep(0.05)
            assert app.wait_idle(600)
            st = app.worker.state
            rec = st.current
            tp, whole, export = [], [], []
            for _ in range(args.repeats):
                with app._draw_lock:
                    app.timeplot._key = None  # as for a record not drawn yet
                    t0 = time.perf_counter()
                    app.timeplot.sync(st, rec, app.nav.dims)
                    tp.append(time.perf_counter() - t0)
                    app._drawn.clear()
                    app.timeplot._key = None
                    t0 = time.perf_counter()
                    app._sync()
                    whole.append(time.perf_counter() - t0)
            for _ in range(max(1, args.repeats // 10)):
                t0 = time.perf_counter()
                app.timeplot.export(None).join(120)
                export.append(time.perf_counter() - t0)
            print(f"{name:22s} {st.scene.problem.system.n:6d} {rec.flowpipe.horizon:7d} {1e3 * statistics.median(tp):15.1f} "
                  f"{1e3 * statistics.median(whole):17.1f} {statistics.median(export):11.2f}")
    finally:
        app.close()
        server.stop()


if __name__ == "__main__":
    main()
