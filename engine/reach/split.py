"""Verification on a grid of sub-boxes of X_0: the property holds on X_0 iff it holds on every cell.

:class:`SplitReachOptions` wraps another verifier's options (``base``) and cuts the box
enclosing X_0 into ``cells[i]`` equal parts along axis ``i``; each cell is verified
alone (``base.reach`` on the problem with that cell as X_0).  The verdict:

* proved when every cell is proved (the cells cover X_0, and the property is a
  statement about each trajectory, so it holds on their union);
* violated when some cell's verdict is violated (its counterexample lies in that
  cell, hence in X_0, and was confirmed by simulation);
* unknown otherwise, with the first unproved cell and its reason.

The flowpipe returned is the union per step: the hull of all cells' sets, an
enclosure for drawing (the verdict is read from the cells, never from the hull).  A
polytope X_0 is split through its bounding box, each cell intersected with nothing:
so only boxes are accepted.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, replace

import numpy as np

from ..sets import Box, Polytope
from .result import Flowpipe, ReachResult, Verdict

__all__ = ["SplitReachOptions"]


@dataclass(frozen=True)
class SplitReachOptions:
    """Split X_0 into ``cells`` (one count per state) and verify each cell with ``base``.

    ``counterexample=False`` turns the base verifier's counterexample search off on
    every cell (what the learner's perturbed verifications ask of any verifier).
    """

    base: object
    cells: tuple[int, ...]
    counterexample: bool = True

    def __post_init__(self):
        object.__setattr__(self, "cells", tuple(int(c) for c in self.cells))
        if any(c < 1 for c in self.cells):
            raise ValueError(f"cell counts must be >= 1, got {self.cells}")
        if not callable(getattr(self.base, "reach", None)):
            raise ValueError("base must be verifier options (an object with reach(problem, controller))")

    def boxes(self, x0: Box) -> list[Box]:
        """The cells of ``x0``, in lexicographic order (the last cell of an axis ends exactly at ``hi``)."""
        if len(self.cells) != x0.dim:
            raise ValueError(f"cells gives {len(self.cells)} counts for a {x0.dim}-dimensional X_0")
        k = np.array(self.cells)
        w = (x0.hi - x0.lo) / k
        out = []
        for idx in itertools.product(*[range(c) for c in self.cells]):
            i = np.array(idx)
            lo = x0.lo + i * w
            hi = np.where(i == k - 1, x0.hi, x0.lo + (i + 1) * w)
            out.append(Box(lo, hi))
        return out

    def reach(self, problem, controller) -> ReachResult:
        t0 = time.perf_counter()
        if not isinstance(problem.x0, Box):
            raise ValueError("splitting needs a box X_0")
        base = self.base if self.counterexample else replace(self.base, counterexample=False)
        results = []
        for cell in self.boxes(problem.x0):
            res = base.reach(problem.with_x0(cell), controller)
            results.append(res)
            if res.violated:
                break  # one confirmed counterexample decides
        verdict = _combine(results, len(self.boxes(problem.x0)))
        steps = min(r.flowpipe.horizon for r in results)
        point_sets = [Polytope(np.vstack([r.flowpipe.time_point_sets[k].points for r in results])) for k in range(steps + 1)]
        interval_sets = [Polytope(np.vstack([r.flowpipe.time_interval_sets[k].points for r in results])) for k in range(steps)]
        ctrl = np.stack([np.stack([np.min([r.flowpipe.controls[k][:, 0] for r in results], axis=0),
                                   np.max([r.flowpipe.controls[k][:, 1] for r in results], axis=0)], axis=-1)
                         for k in range(steps)]) if steps else np.zeros((0, problem.system.m, 2))
        meets = None
        if all(r.flowpipe.meets_unsafe is not None for r in results):
            meets = np.any([r.flowpipe.meets_unsafe[:steps] for r in results], axis=0)
        fp = Flowpipe(point_sets, interval_sets, ctrl, problem.system.period, meets)
        info = {"cells": len(results), "time_s": time.perf_counter() - t0}
        point_map = None
        if all(r.point_map is not None for r in results):
            point_map = SplitPointMap(self, problem, controller, results, steps)
        return ReachResult(fp, verdict, point_map, info=info)


class SplitPointMap:
    """Points of X_0 moved by the point map of the cell they lie in (the first, on a shared face).

    A cell left unverified (the search stopped at a counterexample) is verified when a
    point of it is first pushed, without the counterexample search.  Images are kept for
    the ``steps`` instants every cell's flowpipe reached (the flowpipe's length).
    """

    def __init__(self, options: SplitReachOptions, problem, controller, results: list[ReachResult], steps: int):
        self._options, self._problem, self._controller = options, problem, controller
        self._boxes = options.boxes(problem.x0)
        self._maps = [r.point_map for r in results] + [None] * (len(self._boxes) - len(results))
        self._steps = steps

    def _map(self, i: int):
        if self._maps[i] is None:
            from dataclasses import fields, replace

            base = self._options.base
            if "counterexample" in {f.name for f in fields(base)}:
                base = replace(base, counterexample=False)
            self._maps[i] = base.reach(self._problem.with_x0(self._boxes[i]), self._controller).point_map
        return self._maps[i]

    def push(self, points: np.ndarray) -> np.ndarray:
        """Images at the sampling instants 0..steps, shape (steps + 1, N, n)."""
        x = np.asarray(points, dtype=float)
        out = np.empty((self._steps + 1,) + x.shape)
        todo = np.ones(len(x), dtype=bool)
        for i, box in enumerate(self._boxes):
            here = todo & np.all((x >= box.lo) & (x <= box.hi), axis=1)
            if here.any():
                out[:, here] = self._map(i).push(x[here])[: self._steps + 1]
                todo &= ~here
        if todo.any():
            raise ValueError("points outside X_0 have no image under the flowpipe's point map")
        return out


def _combine(results: list[ReachResult], total: int) -> Verdict:
    """One verdict from the cells' verdicts (see the module docstring)."""
    for i, r in enumerate(results):
        if r.violated:
            v = r.verdict
            return Verdict(v.kind, f"cell {i + 1} of {total}: {v.reason}", v.counterexample, v.goal_step, v.unsafe_step)
    if len(results) == total and all(r.proved for r in results):
        kind = results[0].verdict.kind
        goal = [r.verdict.goal_step for r in results if r.verdict.goal_step is not None]
        return Verdict(kind, f"proved on each of the {total} cells of X_0: {results[0].verdict.reason}",
                       goal_step=max(goal) if goal else None)
    i, r = next((i, r) for i, r in enumerate(results) if not r.proved)
    return Verdict("unknown", f"cell {i + 1} of {total} is not proved: {r.verdict.reason}",
                   goal_step=None, unsafe_step=r.verdict.unsafe_step)
