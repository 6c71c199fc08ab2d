"""The Python hull (engine.hull.space_hull) against Qhull on the point sets the verifier really hulls.

    python benchmarks/bench_hull.py [--only reachnn-b4-relu,arch-tora] [--repeats 3]

Each scene is verified and its result written as JSON (as ``vitl verify NAME --json`` does),
and every point set :func:`engine.sets.sound_hull` receives is kept.  Per set, in its
points' own affine subspace (as sound_hull sees it): the Python hull and Qhull, their
volumes' relative difference, vertex and facet counts, the Python hull's failures
(``HullFailed``: sound_hull then takes Qhull's), and whether ``sound_hull`` ends with its
box with either; then the median time per hull of each (min over ``--repeats``).

Measured on the shared 2-core machine (loaded, load average 4-6: read the ratios), min of 3;
"boxed" counts the sets sound_hull ends with a box for (the 8-corner X_0 box itself is one, with
either hull); "vol diff" the largest relative volume difference where the Python hull succeeds:

====================  ====  =  =====  =====  =====  ========  =============  ===============  =====  =====
scene                 sets  k  fails  boxed  boxed  vol diff  vertices       facets           py ms  qh ms
                                      (py)   (qh)             py / qh        py / qh          /hull  /hull
====================  ====  =  =====  =====  =====  ========  =============  ===============  =====  =====
reachnn-b4-relu         21  3      0      1      1   3.3e-15  8-44/8-44      12-84/12-84       2.73   0.23
reachnn-b4-sigmoid      21  3      0      1      1   1.3e-15  8-44/8-44      12-84/12-84       2.62   0.24
reachnn-b4-tanh         21  3      0      1      1   1.1e-15  8-44/8-44      12-84/12-84       2.63   0.25
reachnn-b4-relu_tanh    21  3      0      1      1   9.7e-15  8-44/8-44      12-84/12-84       2.65   0.25
reachnn-b5-relu         21  3      0      1      1   1.4e-11  8-44/8-44      12-84/12-84       2.55   0.23
reachnn-b5-sigmoid      21  3      0      1      1   3.3e-15  8-44/8-44      12-84/12-84       2.51   0.25
reachnn-b5-tanh         21  3      0      1      1   2.5e-15  8-44/8-44      12-84/12-84       2.74   0.23
reachnn-b5-relu_tanh    21  3      0      1      1   4.7e-15  8-44/8-44      12-84/12-84       2.60   0.24
reachnn-b6-relu         21  4      3      -      -   7.9e-15  16-187/16-186  42-1009/58-1220  38.94   3.03
arch-tora               41  4     10      -      -   3.7e-15  19-409/16-409  64-2338/60-2720  57.84   4.41
====================  ====  =  =====  =====  =====  ========  =============  ===============  =====  =====

In 3-D the Python hull is ~11x slower per hull than Qhull but 21 hulls (~55 ms) cost far less
than importing scipy.spatial (0.35-0.6 s); b5-relu's 1.4e-11 is a cluster of corners 1e-10 apart
left out and grown over.  In 4-D it is ~13x slower (21 hulls: 0.8 s against Qhull's 0.06 s plus
the import) and raises on the zonotopes' coplanar faces (3 of 21, 10 of 41): Qhull stays there.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

import engine.sets as sets  # noqa: E402
from engine.hull import HullFailed, space_hull  # noqa: E402

DEFAULT = ["reachnn-b4-relu", "reachnn-b6-relu", "arch-tora"]


def recorded_sets(name: str) -> list[np.ndarray]:
    """The point sets sound_hull receives while ``name`` is verified and its result written as JSON."""
    from engine.reach import verify
    from scenes import get_scene

    got: list[np.ndarray] = []
    real = sets.sound_hull

    def keep(points, pad=0.0):
        got.append(np.array(points, dtype=float))
        return real(points, pad)

    sets.sound_hull = keep
    try:
        sc = get_scene(name)
        verify(sc.problem, sc.controller, getattr(sc, "verify_options", None)).to_json()
    finally:
        sets.sound_hull = real
    return got


def subspace(points: np.ndarray) -> np.ndarray:
    """The points in their affine hull's coordinates, as sound_hull hulls them (interior pruned above 2,000)."""
    P = np.unique(points, axis=0)
    D = P - P.mean(axis=0)
    _, sv, vt = np.linalg.svd(D, full_matrices=False)
    Y = D @ vt[: int(np.count_nonzero(sv > sets._THIN * sv[0]))].T
    return Y[sets._not_deep_inside(Y, float(np.abs(D).max()))]


def boxed(points: np.ndarray, builders: tuple) -> bool:
    """Whether sound_hull, trying ``builders`` for 3-D subspaces, ends with its subspace's box."""
    old = sets._HULLS.get(3)
    sets._HULLS[3] = builders
    try:
        h = sets.sound_hull(points)
    finally:
        sets._HULLS[3] = old
    return h.rank >= 3 and len(h.extreme) == len(np.unique(points, axis=0)) and len(h.vertices) == 2 ** h.rank


def timed(fn, Y, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        try:
            fn(Y)
        except HullFailed:
            pass
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="", help="comma-separated scene names (default: %s)" % ",".join(DEFAULT))
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    if a.repeats < 1:
        ap.error("--repeats must be at least 1")
    names = [s for s in a.only.split(",") if s] or DEFAULT
    print(f"{'scene':<20} {'sets':>4} {'k':>2} {'fails':>5} {'boxed py':>8} {'boxed qh':>8} {'vol diff':>9} "
          f"{'verts py/qh':>11} {'facets py/qh':>13} {'py ms':>7} {'qh ms':>7}", flush=True)
    for name in names:
        by_k: dict[int, list] = {}
        for pts in recorded_sets(name):
            Y = subspace(pts)
            if Y.shape[1] in (3, 4) and len(Y) > Y.shape[1]:
                by_k.setdefault(Y.shape[1], []).append((pts, Y))
        for k, group in sorted(by_k.items()):
            fails = box_py = box_qh = 0
            diff, vp, vq, fp, fq, tp, tq = 0.0, [], [], [], [], [], []
            for pts, Y in group:
                q = sets._qhull(Y)
                vq.append(len(q.vertices))
                fq.append(len(q.simplices))
                tq.append(timed(sets._qhull, Y, a.repeats))
                tp.append(timed(space_hull, Y, a.repeats))
                try:
                    h = space_hull(Y)
                    vp.append(len(h.vertices))
                    fp.append(len(h.simplices))
                    diff = max(diff, abs(h.volume - q.volume) / q.volume)
                except HullFailed:
                    fails += 1
                if k == 3:
                    box_py += boxed(pts, (space_hull, sets._qhull))
                    box_qh += boxed(pts, (sets._qhull,))
            rng = lambda v: f"{min(v)}-{max(v)}" if v else "-"  # noqa: E731
            print(f"{name:<20} {len(group):>4} {k:>2} {fails:>5} {box_py if k == 3 else '-':>8} "
                  f"{box_qh if k == 3 else '-':>8} {diff:9.1e} {rng(vp) + '/' + rng(vq):>11} "
                  f"{rng(fp) + '/' + rng(fq):>13} {1e3 * statistics.median(tp):7.2f} {1e3 * statistics.median(tq):7.2f}",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
