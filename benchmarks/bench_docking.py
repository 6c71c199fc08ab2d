"""Docking (``arch-docking``) proved cell by cell: the grid, the time per cell, what stops a cell.

    python benchmarks/bench_docking.py [--out FILE] [--limit N] [--grid 4,4,8,8] [--depth D]
    python benchmarks/bench_docking.py --falsify [--sobol N] [--starts K]

``--falsify`` looks for a violation first: exact runs of the linear plant (the matrix exponential,
50 states a period) from X_0's 16 corners and ``--sobol`` scrambled Sobol points, Nelder-Mead on
the least margin over time from the ``--starts`` worst of them, the margin between the dense
instants minimised over the period's continuous time, and the best points confirmed (or not) by
the project's dense check (:func:`engine.simulate.property_miss`).  It prints the least margin
``0.2 + 2n|r| - |v|`` each search reached, where and when.

X_0 = [70, 106]^2 x [-0.28, 0.28]^2 is cut into the grid of :data:`scenes.arch.DOCKING_PROOF`
(one count per state), and each grid cell is verified by an adaptive split of its own
(:class:`engine.reach.AdaptiveSplitOptions` with that split's base, at most ``--depth``
bisections below the grid cell, the split's own depth by default).  The speed limit holds on X_0 when it
holds on every grid cell (the cells cover X_0 and the property is one about single
trajectories): the same argument, and the same verdict, as one adaptive split with that grid,
run here one grid cell at a time so that a run of tens of minutes keeps what it has done.

Every grid cell's outcome is a line of ``--out`` (JSON: the cell, its verdict, the
verifications it took, seconds and processor seconds); ``--out`` is read back first and the
cells it has are not verified again (a run cut short goes on where it stopped).  The cells
are taken in a fixed shuffled order, so that the first ``--limit`` are a sample of X_0 and
the total can be extrapolated from them: the last lines print the proved count, the
seconds per cell (median, total) and, for a partial run, the extrapolated total.  The
machine's 2 cores are shared: read the times as upper bounds.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.reach import AdaptiveSplitOptions, SplitReachOptions  # noqa: E402
from engine.simulate import property_miss, rollout  # noqa: E402
from scenes import get_scene  # noqa: E402
from scenes.arch import DOCKING_PROOF, docking_affine  # noqa: E402


def falsify(problem, controller, sobol: int, starts: int) -> None:
    """The searches of ``--falsify`` (module docstring), printed."""
    from scipy.optimize import minimize, minimize_scalar

    system = dataclasses.replace(problem.system, affine=docking_affine())
    (part,) = problem.parts
    x0, H, S = problem.x0, problem.horizon, 50
    lo, hi = x0.lo, x0.hi

    def margins(points):
        traj = rollout(system, controller, points, H, substeps=S, method="exact")
        return part.slack(problem, traj.states, traj.times), traj

    def least(points):
        m, _ = margins(points)
        return m.min(axis=1), m.argmin(axis=1) / S

    t0 = time.perf_counter()
    corners = x0.vertices()
    m, t = least(corners)
    i = int(np.argmin(m))
    print(f"16 corners: least margin {m[i]:.6f} m/s at t = {t[i]:g} s from {corners[i]}")
    pts = x0.sample(sobol, seed=1)
    ms, ts = least(pts)
    i = int(np.argmin(ms))
    print(f"{sobol} Sobol points: least margin {ms[i]:.6f} at t = {ts[i]:g} s from {np.round(pts[i], 4)}")
    every = np.vstack([corners, pts])
    seeds = every[np.argsort(np.concatenate([m, ms]))[:starts]]

    def box_point(z):  # an unconstrained parametrisation of X_0
        return lo + (hi - lo) * (0.5 + 0.5 * np.sin(z))

    found = []
    for s0 in seeds:
        z0 = np.arcsin(np.clip(2 * (s0 - lo) / (hi - lo) - 1, -1, 1))
        r = minimize(lambda z: least(box_point(z)[None])[0][0], z0, method="Nelder-Mead",
                     options={"maxfev": 300, "xatol": 1e-9, "fatol": 1e-12})
        found.append((r.fun, box_point(r.x)))
    found.sort(key=lambda f: f[0])
    best = found[0][1]
    mb, traj = margins(best[None])
    j = int(np.argmin(mb[0]))
    k = min(j // S, H - 1)
    xk, u = traj.samples[0, k], np.asarray(controller(traj.samples[0, k][None]), dtype=float)[0]
    form = system.affine

    def at(tau):  # the margin at t = k + tau, the state by the exact flow of the held control
        Phi, Gam = form.flow_matrices(tau)
        x = Phi @ xk + Gam @ (form.B @ u)
        return float(part.slack(problem, x[None, None], np.array([k + tau]))[0, 0])

    cont = min(minimize_scalar(at, bounds=(0.0, 1.0), method="bounded", options={"xatol": 1e-10}).fun, at(0.0), at(1.0))
    print(f"Nelder-Mead from the {starts} worst (300 evaluations each): least margin {found[0][0]:.6f} at "
          f"t = {j / S:g} s from {np.round(best, 6)}; over period {k}'s continuous time {cont:.6f}")
    late = [minimize(lambda z: margins(box_point(z)[None])[0][0, S // 2:].min(), np.arcsin(
        np.clip(2 * (s0 - lo) / (hi - lo) - 1, -1, 1)), method="Nelder-Mead", options={"maxfev": 300}).fun for s0 in seeds[:8]]
    print(f"least margin at t >= 0.5 s (Nelder-Mead from the {len(late)} worst): {min(late):.6f}")
    hit = property_miss(problem, controller, np.vstack([corners, [f[1] for f in found]]))
    print("dense confirmation (engine.simulate.property_miss, 40 states a period): "
          + ("no violation" if hit is None else f"VIOLATED from {hit[0]}: {hit[1]} at t = {hit[2]:g}"))
    print(f"{time.perf_counter() - t0:.0f} s")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="docking_cells.jsonl", help="one JSON line per grid cell (read back: resumes)")
    ap.add_argument("--limit", type=int, default=None, help="verify at most this many grid cells (a sample of X_0)")
    ap.add_argument("--grid", default=",".join(map(str, DOCKING_PROOF.cells)), help="cells per state")
    ap.add_argument("--depth", type=int, default=DOCKING_PROOF.max_depth, help="bisections of a grid cell that is not proved")
    ap.add_argument("--falsify", action="store_true", help="search for a violation instead (module docstring)")
    ap.add_argument("--sobol", type=int, default=4096, help="with --falsify: Sobol points of X_0")
    ap.add_argument("--starts", type=int, default=24, help="with --falsify: Nelder-Mead starts")
    args = ap.parse_args()
    grid = tuple(int(c) for c in args.grid.split(","))
    scene = get_scene("arch-docking")
    problem, controller = scene.problem, scene.controller
    if args.falsify:
        falsify(problem, controller, args.sobol, args.starts)
        return
    boxes = SplitReachOptions(DOCKING_PROOF.base, grid).boxes(problem.x0)
    order = np.random.default_rng(0).permutation(len(boxes))
    out = Path(args.out)
    done = {}
    if out.exists():
        for line in out.read_text().splitlines():
            rec = json.loads(line)
            if rec.get("grid") == list(grid):
                done[rec["index"]] = rec
    todo = [int(i) for i in order if int(i) not in done][: args.limit]
    split = AdaptiveSplitOptions(DOCKING_PROOF.base, cells=None, max_depth=args.depth)
    print(f"{len(boxes)} grid cells {grid}, {len(done)} already in {out}, {len(todo)} to verify", flush=True)
    with out.open("a") as log:
        for j, i in enumerate(todo):
            cell = boxes[i]
            t, c = time.perf_counter(), time.process_time()
            res = split.reach(problem.with_x0(cell), controller)
            rec = {"grid": list(grid), "index": i, "lo": cell.lo.tolist(), "hi": cell.hi.tolist(),
                   "verdict": res.verdict.kind, "proved": bool(res.proved), "violated": bool(res.violated),
                   "verified": int(res.info.get("cells", 1)), "leaves": int(res.info.get("proved_cells", 0)),
                   "s": time.perf_counter() - t, "cpu_s": time.process_time() - c,
                   "reason": "" if res.proved else res.verdict.reason}
            log.write(json.dumps(rec) + "\n")
            log.flush()
            done[i] = rec
            print(f"[{j + 1}/{len(todo)}] cell {i}: {rec['verdict']} ({rec['verified']} verified, {rec['s']:.1f} s)"
                  + ("" if rec["proved"] else f": {rec['reason'][:160]}"), flush=True)
            if rec["violated"]:
                break
    recs = list(done.values())
    proved = sum(r["proved"] for r in recs)
    secs = [r["s"] for r in recs]
    verified = sum(r["verified"] for r in recs)
    print(f"grid cells: {len(recs)} of {len(boxes)} verified, {proved} proved, "
          f"{sum(r['violated'] for r in recs)} violated; {verified} verifications in all")
    if secs:
        total = sum(secs)
        print(f"seconds a grid cell: median {statistics.median(secs):.2f}, max {max(secs):.2f}; total {total:.0f} s "
              f"({sum(r['cpu_s'] for r in recs):.0f} s processor)")
        if len(recs) < len(boxes):
            print(f"extrapolated to all {len(boxes)} grid cells: {total / len(recs) * len(boxes):.0f} s")
    if len(recs) == len(boxes) and proved == len(boxes):
        print("PROVED: the speed limit holds on X_0 (every grid cell proved)")


if __name__ == "__main__":
    main()
