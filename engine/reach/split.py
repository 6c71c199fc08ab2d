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

:class:`AdaptiveSplitOptions` refines only where needed: it starts from a grid,
bisects each cell that is not proved (along the axis of X_0 the flowpipe is most
sensitive to), hardest cells first, down to a depth limit, within a cell count and
a time limit when one is set; see its docstring for the soundness argument.  Its cells
can be verified on an executor's workers (local processes, a Dask cluster) with the same
result as in one process.
"""

from __future__ import annotations

import dataclasses
import heapq
import itertools
import pickle
import time
import uuid
from dataclasses import dataclass, field, replace

import numpy as np

from ..cancel import checkpoint, stage
from ..sets import Box, Polytope
from .result import Flowpipe, ReachResult, Verdict

__all__ = ["SplitReachOptions", "AdaptiveSplitOptions", "without_counterexample", "probe_options", "work_of", "split_summary",
           "NOT_RECORDED"]

NOT_RECORDED = {"recorded": False}
"""The metadata of an options field that says where the work runs, not what it computes (an executor):
left out of the recorded settings (:func:`engine.reach.strategy.settings_to_json`) and of equality."""


def work_of(result: ReachResult) -> int:
    """The work a result took, in the budgets' unit: control periods enclosed, summed over the cells
    verified (``info["work"]`` where the verifier counts it, else the flowpipe's length).  A count, so
    that a limit on it gives the same verdict on a busy machine as on an idle one."""
    return int(result.info.get("work", result.flowpipe.horizon))


def split_summary(info: dict, leaves: bool = False) -> dict | None:
    """A split's result in counts (``vitl verify --json``'s ``"split"``), from its ``info``; None for a
    result that is not a split's (X_0 verified whole).

    ``type``: ``"split"`` (:class:`SplitReachOptions`, a fixed grid) or ``"adaptive-split"``
    (:class:`AdaptiveSplitOptions`); ``grid``: the first grid's cells per axis; ``cells``: the cells
    verified; ``proved_cells``: how many of them were proved; ``leaves``: how many cells the verdict
    rests on (the proved ones and the one that failed, if any: they cover X_0 when it is proved);
    ``levels``: 1 for the grid, one more for each bisection down to the deepest cell verified;
    ``work``: control periods enclosed over the split's cells (:func:`work_of`).  With ``leaves``
    also ``leaf_cells``: each leaf's box ``lo``, ``hi`` and its verdict, in the order verified."""
    if "grid" not in info:
        return None
    paths = info.get("cell_paths")  # an adaptive split's tree: the grid index, then one ".0" / ".1" a bisection
    out = {"type": "split" if paths is None else "adaptive-split", "grid": [int(c) for c in info["grid"]],
           "cells": int(info["cells"]), "proved_cells": int(info["proved_cells"]), "leaves": len(info["leaves"]),
           "levels": 1 + max((p.count(".") for p in paths or ()), default=0), "work": int(info["work"])}
    if leaves:
        out["leaf_cells"] = [{"lo": c.lo.tolist(), "hi": c.hi.tolist(), "verdict": kind} for c, kind in info["leaves"]]
    return out


def without_counterexample(options):
    """``options`` with its counterexample search off: its own ``counterexample`` setting,
    else (a wrapper such as :class:`AdaptiveSplitOptions`) its ``base``'s; other options unchanged.

    What a verification whose verdict only feeds metrics, or is decided elsewhere, asks of
    any verifier (the learner's perturbed verifications, the split verifiers' cells).
    """
    if options is None or not dataclasses.is_dataclass(options):
        return options
    names = {f.name for f in dataclasses.fields(options)}
    if "counterexample" in names:
        return replace(options, counterexample=False)
    if "base" in names:
        return replace(options, base=without_counterexample(options.base))
    return options


@dataclass(frozen=True)
class SplitReachOptions:
    """Split X_0 into ``cells`` (one count per state) and verify each cell with ``base``.

    ``counterexample=False`` turns the base verifier's counterexample search off on
    every cell (what the learner's perturbed verifications ask of any verifier).
    ``info`` holds the cells verified (``cells``, ``proved_cells``; ``leaves``: each one's box and
    verdict), the ``grid`` and the ``work`` (:func:`split_summary` counts them).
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
        base = self.base if self.counterexample else without_counterexample(self.base)
        results = []
        boxes = self.boxes(problem.x0)
        for i, cell in enumerate(boxes):
            with stage("cell", i + 1, len(boxes)):
                res = base.reach(problem.with_x0(cell), controller)
            results.append(res)
            if res.violated:
                break  # one confirmed counterexample decides
        verdict = _combine(results, len(self.boxes(problem.x0)))
        fp = _union(results, problem)
        info = {"cells": len(results), "proved_cells": sum(r.proved for r in results), "grid": list(self.cells),
                "leaves": [(cell, r.verdict.kind) for cell, r in zip(boxes, results)],
                "work": sum(work_of(r) for r in results), "time_s": time.perf_counter() - t0}
        point_map = None
        if all(r.point_map is not None for r in results):
            point_map = SplitPointMap(self, problem, controller, results, fp.horizon)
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
            base = without_counterexample(self._options.base)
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


@dataclass(frozen=True)
class AdaptiveSplitOptions:
    """Verify X_0 by adaptive bisection: split only the cells that are not proved.

    The cells of the grid ``cells`` (one count per state; None: X_0 whole) are verified
    with ``base``; a cell that is not proved is bisected at its midpoint along one
    axis and its two halves are queued, at most ``max_depth`` bisections below the
    grid, at most ``max_cells`` verifications in all and, when ``max_work`` is set, at most that
    many control periods enclosed over all the cells verified (:func:`work_of`).  ``budget_s`` is
    a time limit in seconds, None (the default) for none: the limits are counts of work, so that
    the verdict is the same on a busy machine as on an idle one; only a limit the user sets in
    seconds can make it depend on the machine's speed (``unknown`` at the limit, which the
    reason names and ``info["cut_by"]`` records).
    The queue runs hardest first: a cell whose parent's flowpipe stopped earliest (or
    failed a part earliest) comes first, so an instance that cannot be proved fails
    fast.  The axis (``axis="sensitive"``): the one whose unit move from the cell's
    centre moves the parent's polynomial point map farthest at its last computed
    instant, each state measured in units of that instant's set width; ``"widest"``:
    the widest side of the cell relative to X_0's (also the fallback without a
    point map).

    Soundness:

    * **proved** only when every leaf is proved by ``base`` (a full proof on that
      cell): bisection at one floating-point midpoint ``m`` gives ``[lo, m]`` and
      ``[m, hi]``, so the leaves cover X_0 exactly, and each part of the property is
      a statement about single trajectories (or every trajectory at one instant),
      which holds on a union when it holds on each member;
    * **violated** only by a confirmed counterexample: ``base`` runs without its own
      counterexample search (``counterexample=False`` when it has that setting); once
      the grid is verified with some cell not proved, X_0's corners, centre and
      ``falsify`` samples are simulated densely before any refinement (a violated
      controller is then found at the cost of the grid, not of a refinement down to the
      depth limit); a cell that stays unproved at the depth limit (or when the cell
      count or a time limit runs out) has its own simulated likewise, and only such a
      run counts (:func:`engine.simulate.first_entry` into
      X_u for a reach-avoid problem, as :func:`engine.reach.result.decide` counts it;
      :func:`engine.simulate.property_miss` for the other kinds);
    * else **unknown**, naming the first cell that failed and why (the search stops
      there: no later cell can make the whole proved).

    The flowpipe is the per-step hull of the results covering X_0 (proved leaves and
    the last result of each region not refined further): an enclosure for drawing.
    When the search stops at a failed cell before some cells of the first grid were
    verified, those cells have no result and are not in it (the verdict is then
    unknown or violated, never proved).

    ``executor`` (:mod:`engine.executors`; None: this process) is where the cells are
    verified: with several workers they are computed ahead of the search, the likely
    longest first, while the search takes them in its own order and charges their work in
    that order (:class:`_Cells`), so the result (verdict, reason, sets, leaves, counterexample)
    is the same on any number of workers.  It is not a setting: left out of the recorded
    settings and of equality (:data:`NOT_RECORDED`).  ``info["cell_s"]`` holds each cell's
    seconds, ``info["cell_cpu_s"]`` its processor seconds and ``info["cell_paths"]`` its place
    in the tree (grid index, then 0 / 1 a half), in the search's order; ``info["leaves"]`` the
    leaves (box, verdict), ``info["grid"]`` the first grid; :func:`split_summary` counts them.
    """

    base: object
    cells: tuple[int, ...] | None = None
    max_depth: int = 6
    max_cells: int = 512
    budget_s: float | None = None
    axis: str = "sensitive"
    falsify: int = 32
    max_work: int | None = None
    executor: object = field(default=None, compare=False, repr=False, metadata=NOT_RECORDED)

    def __post_init__(self):
        if self.cells is not None:
            object.__setattr__(self, "cells", tuple(int(c) for c in self.cells))
            if any(c < 1 for c in self.cells):
                raise ValueError(f"cell counts must be >= 1, got {self.cells}")
        if not callable(getattr(self.base, "reach", None)):
            raise ValueError("base must be verifier options (an object with reach(problem, controller))")
        if self.max_depth < 0 or self.max_cells < 1 or not (self.budget_s is None or self.budget_s > 0):
            raise ValueError("max_depth must be >= 0, max_cells >= 1 and budget_s > 0 (or None: no time limit)")
        if self.axis not in ("sensitive", "widest"):
            raise ValueError(f"axis must be 'sensitive' or 'widest', got {self.axis!r}")
        if self.max_work is not None and (isinstance(self.max_work, bool) or int(self.max_work) != self.max_work or self.max_work < 1):
            raise ValueError(f"max_work must be a whole number of periods >= 1 (or None: no limit), got {self.max_work!r}")

    def reach(self, problem, controller, first: ReachResult | None = None) -> ReachResult:
        """The verdict on ``problem`` (see the class docstring).  ``first``: the result of ``base``
        without its counterexample search on X_0 whole, when the caller has it (the automatic
        strategy's last try), taken as the first cell's instead of verifying X_0 again; only
        used when the grid is X_0 whole."""
        t0 = time.perf_counter()
        if not isinstance(problem.x0, Box):
            raise ValueError("splitting needs a box X_0")
        x0 = problem.x0
        grid = SplitReachOptions(self.base, self.cells or (1,) * x0.dim).boxes(x0)
        base = without_counterexample(self.base)  # counterexamples are sought on failed leaves only
        plain = replace(self, executor=None)
        cells = _Cells(plain, base, problem, controller, self.executor)
        tick = itertools.count()
        # (difficulty, order, depth, cell, parent result, path): difficulty = the parent's failing step;
        # path = the grid index, then 0 / 1 for the lower / upper half of each bisection
        queue = [(0, next(tick), 0, c, None, (i,)) for i, c in enumerate(grid)]
        for q in queue:
            cells.offer(q[5], q[3], np.inf)
        proved: list[ReachResult] = []
        leaves: list[tuple[Box, str]] = []  # the proved cells and the failed one (with its verdict)
        paths: list[str] = []
        seconds: list[float] = []
        cpu: list[float] = []
        verified = 0
        work = 0
        failed = None  # (cell, result, why)

        def cover(*extra) -> Flowpipe:
            """The hull of the results covering X_0 so far (proved leaves, ``extra``, the parents of queued cells)."""
            results = proved + [r for r in extra if r is not None] + [q[4] for q in queue if q[4] is not None]
            return _union(list({id(r): r for r in results}.values()), problem)

        def record() -> dict:
            return {"cells": verified, "proved_cells": len(proved), "grid": list(self.cells or (1,) * x0.dim),
                    "leaves": leaves, "work": work,
                    "cell_paths": paths, "cell_s": seconds, "cell_cpu_s": cpu, "time_s": time.perf_counter() - t0}

        try:
            while queue:
                _, _, depth, cell, parent, path = heapq.heappop(queue)
                checkpoint()
                if depth >= 1 and verified == len(grid):
                    # the grid is verified and some cell is not proved: before refining, simulate X_0 (its
                    # corners, centre and ``falsify`` samples) once; a confirmed violation ends the search
                    found = self._falsify(problem, controller, x0)
                    if found is not None:
                        return self._violated(problem, found, cover(parent), parent.verdict.unsafe_step, record())
                if first is not None and len(grid) == 1 and verified == 0:
                    done = _settle(plain, x0, cell, depth, first, 0.0)
                    cells.offered(path, done)
                else:
                    with stage(f"cell {verified + 1} (depth {depth}, {len(proved)} proved)"):
                        done = cells.get(path, cell)
                res = done.result
                verified += 1
                work += work_of(res)
                paths.append(".".join(map(str, path)))
                seconds.append(done.seconds)
                cpu.append(done.cpu_seconds)
                if res.proved:
                    proved.append(res)
                    leaves.append((cell, res.verdict.kind))
                    continue
                if res.violated:  # a base without the setting found a confirmed counterexample itself
                    failed = (cell, res, "")
                    break
                # the work the two halves would take at most: this cell's flowpipe each
                out_of = ("the depth limit" if depth >= self.max_depth else "the cell count" if verified + len(queue) + 2 > self.max_cells
                          else "the work budget" if self.max_work is not None and work + 2 * problem.horizon > self.max_work
                          else "the time limit" if self.budget_s is not None and time.perf_counter() - t0 > self.budget_s
                          else None)
                if out_of is not None:
                    failed = (cell, res, out_of)
                    break
                if done.children is None:
                    failed = (cell, res, "a cell too thin to bisect")
                    break
                difficulty = _difficulty(res)
                for j, child in enumerate(done.children):
                    heapq.heappush(queue, (difficulty, next(tick), depth + 1, child, res, path + (j,)))
        finally:
            cells.close()
        fp = cover(None if failed is None else failed[1])
        if failed is not None:
            leaves.append((failed[0], failed[1].verdict.kind))
        info = record()
        if failed is None:
            goal = [r.verdict.goal_step for r in proved if r.verdict.goal_step is not None]
            verdict = Verdict(proved[0].verdict.kind, f"proved on each of the {len(proved)} cells of an adaptive split of X_0 "
                              f"({verified} verified): {proved[0].verdict.reason}", goal_step=max(goal) if goal else None)
            return ReachResult(fp, verdict, None, info=info)
        cell, res, out_of = failed
        if out_of == "the time limit":
            info["cut_by"] = f"the time limit of {self.budget_s:g} s"
            out_of = f"the time limit of {self.budget_s:g} s (wall-clock: on a faster or idler machine the search may go further)"
        if res.violated:
            v = res.verdict
            return ReachResult(fp, Verdict(v.kind, f"in the cell {_describe(cell)}: {v.reason}", v.counterexample,
                                           v.goal_step, v.unsafe_step), None, info=info)
        found = self._falsify(problem, controller, cell)
        if found is not None:
            return self._violated(problem, found, fp, res.verdict.unsafe_step, info)
        return ReachResult(fp, Verdict("unknown", (
            f"the cell {_describe(cell)} is not proved at {out_of} ({verified} cells verified, {len(proved)} proved): "
            f"{res.verdict.reason.removesuffix('; no counterexample found')}; no counterexample found"), unsafe_step=res.verdict.unsafe_step), None, info=info)

    @staticmethod
    def _violated(problem, found, fp: Flowpipe, unsafe_step, info: dict) -> ReachResult:
        """The result for a confirmed counterexample ``found`` (from :meth:`_falsify`) with the flowpipe ``fp``."""
        x0c, what = found
        kind = "unsafe" if problem.classic and problem.unsafe is not None else "violated"
        return ReachResult(fp, Verdict(kind, (
            f"counterexample: the trajectory from x0 = {np.array2string(np.asarray(x0c), precision=6)} {what}"),
            np.asarray(x0c), unsafe_step=unsafe_step), None, info=info)

    def _axis(self, cell: Box, x0: Box, res: ReachResult) -> int:
        """The axis to bisect ``cell`` along (see the class docstring)."""
        rel = (cell.hi - cell.lo) / np.where(x0.hi > x0.lo, x0.hi - x0.lo, 1.0)
        splittable = cell.hi > cell.lo
        if self.axis == "sensitive" and res.point_map is not None:
            k = min(res.flowpipe.horizon, len(res.flowpipe.time_point_sets) - 1)
            lo, hi = res.flowpipe.time_point_sets[k].bounds()
            scale = np.maximum(hi - lo, 1e-12)
            c, r = cell.center, cell.radius
            probes = np.vstack([c + s * r[i] * np.eye(len(c))[i] for i in range(len(c)) for s in (-1.0, 1.0)])
            try:
                images = res.point_map.push(probes)
                img = images[min(k, len(images) - 1)]
            except (ValueError, FloatingPointError):
                img = None
            if img is not None and np.all(np.isfinite(img)):
                move = np.linalg.norm((img[1::2] - img[0::2]) / scale, axis=1)
                move = np.where(splittable, move, -1.0)
                if move.max() > 0:
                    return int(np.argmax(move))
        return int(np.argmax(np.where(splittable, rel, -1.0)))

    def _falsify(self, problem, controller, cell: Box):
        """``(x0, what)``: a densely simulated run from ``cell`` (corners, centre, ``falsify`` samples)
        that violates the property, or None.  A reach-avoid problem (an unsafe set and a goal,
        :attr:`engine.problem.ReachAvoidProblem.classic`) counts only an entry into X_u, as
        :func:`engine.reach.result.decide` does; any other kind any part (:func:`engine.simulate.property_miss`)."""
        from ..simulate import first_entry, property_miss

        corners = cell.vertices()
        if len(corners) > 64:
            corners = corners[np.random.default_rng(0).choice(len(corners), 64, replace=False)]
        starts = np.vstack([corners, cell.center[None]] + ([cell.sample(self.falsify, seed=0)] if self.falsify else []))
        sub = problem.with_x0(cell)
        if problem.classic and problem.unsafe is not None:
            hit = first_entry(sub, controller, starts, problem.horizon)
            return None if hit is None else (hit[0], f"enters the unsafe set at t = {hit[1]:.4g}")
        hit = property_miss(sub, controller, starts)
        return None if hit is None else (hit[0], f"{hit[1]} at t = {hit[2]:.4g} (x = {np.array2string(np.asarray(hit[3]), precision=6)})")


@dataclass(frozen=True)
class _Done:
    """A verified cell: its result (without point map and models: what the split keeps), its two
    halves when it is to be bisected (None: proved, violated, at the depth limit or too thin), the
    seconds it took and the processor seconds of the process that verified it (what a busy machine
    changes less)."""

    result: ReachResult
    children: tuple[Box, Box] | None
    seconds: float
    cpu_seconds: float = 0.0


def _settle(options: "AdaptiveSplitOptions", x0: Box, cell: Box, depth: int, res: ReachResult, seconds: float) -> _Done:
    """What the split needs of ``res``, the result on ``cell``: decided from that result alone (the
    bisection's axis from its point map), so that it is the same wherever the cell was verified."""
    children = None
    if not res.proved and not res.violated and depth < options.max_depth:
        i = options._axis(cell, x0, res)
        mid = 0.5 * (cell.lo[i] + cell.hi[i])
        if cell.lo[i] < mid < cell.hi[i]:
            lo_hi, hi_lo = cell.hi.copy(), cell.lo.copy()
            lo_hi[i], hi_lo[i] = mid, mid
            children = (Box(cell.lo, lo_hi), Box(hi_lo, cell.hi))
    return _Done(ReachResult(res.flowpipe.without_models(), res.verdict, None, res.info), children, seconds)


def _verify_cell(context: tuple, cell: Box, depth: int) -> _Done:
    """Verify ``cell`` with the split's ``base`` (``context``: options, base, problem, controller and
    numpy's error settings of the process that runs the split)."""
    options, base, problem, controller, errors = context
    t, c = time.perf_counter(), time.process_time()
    with np.errstate(**errors):
        res = base.reach(problem.with_x0(cell), controller)
        done = _settle(options, problem.x0, cell, depth, res, 0.0)
    return replace(done, seconds=time.perf_counter() - t, cpu_seconds=time.process_time() - c)


_CONTEXTS: dict[str, tuple] = {}


def _cell_job(job: tuple) -> _Done:
    """A worker's job: ``(token, context as pickled bytes, cell, depth)``; the context is unpickled once
    per worker and split (the token), so that the problem and controller a worker verifies every cell
    with are one object, as in one process."""
    token, blob, cell, depth = job
    context = _CONTEXTS.get(token)
    if context is None:
        _CONTEXTS.clear()  # a worker serves one split at a time
        context = _CONTEXTS[token] = pickle.loads(blob)
    return _verify_cell(context, cell, depth)


class _Cells:
    """The cells' verifications of one adaptive split: each computed here when the search asks for it
    (no executor, or one worker), or ahead of the search on an executor's workers.

    The search (:meth:`AdaptiveSplitOptions.reach`) asks for the cells one at a time in its own order
    and charges their work in that order, so its verdict, reason, sets and counterexample are the same
    on any number of workers: the workers only compute earlier what it would compute.  Which cells they
    compute: the grid's, then the two halves of each cell that comes back unproved (decided from that
    cell's result alone), the likely longest first (the parent's work, :func:`work_of`), the cell the
    search waits on before any other; at most ``ahead`` results computed and not yet asked for (what a
    search that stops early, at a limit or a counterexample, can have spent for nothing).
    """

    POLL_S = 0.5

    def __init__(self, options, base, problem, controller, executor):
        self._context = (options, base, problem, controller, np.geterr())
        self._executor = executor
        self._workers = 1 if executor is None else max(1, int(executor.workers))
        self.parallel = self._workers > 1
        self._ahead = 8 * self._workers
        if self.parallel:
            self._token = uuid.uuid4().hex
            self._blob = pickle.dumps(self._context)
        self._waiting: list = []  # heap of (-cost, order, path, cell): cells offered, not submitted
        self._offered: set = set()
        self._sent: set = set()
        self._flight: dict = {}  # future -> path
        self._done: dict = {}  # path -> _Done (or the exception its verification raised)
        self._order = itertools.count()

    def offer(self, path: tuple, cell: Box, cost: float) -> None:
        """A cell the search may ask for (``cost``: an estimate of its work, the longest first)."""
        if self.parallel and path not in self._offered:
            self._offered.add(path)
            heapq.heappush(self._waiting, (-cost, next(self._order), path, cell))

    def offered(self, path: tuple, done: _Done) -> None:
        """``done`` was computed by the caller: its halves are offered."""
        if done.children is not None:
            for j, child in enumerate(done.children):
                self.offer(path + (j,), child, work_of(done.result))

    def _submit(self, path: tuple, cell: Box) -> None:
        self._offered.add(path)
        self._sent.add(path)
        fut = self._executor.submit(_cell_job, (self._token, self._blob, cell, len(path) - 1))
        self._flight[fut] = path

    def _fill(self) -> None:
        while self._waiting and len(self._flight) < self._workers and len(self._flight) + len(self._done) < self._ahead:
            _, _, path, cell = heapq.heappop(self._waiting)
            if path not in self._sent:
                self._submit(path, cell)

    def get(self, path: tuple, cell: Box) -> _Done:
        """The cell at ``path`` verified (waiting for it, and keeping the workers busy meanwhile)."""
        if not self.parallel:
            return _verify_cell(self._context, cell, len(path) - 1)
        while path not in self._done:
            if path not in self._sent:
                self._submit(path, cell)
            self._fill()
            for fut in self._executor.wait_any(list(self._flight), timeout=self.POLL_S):
                got = self._flight.pop(fut)
                try:
                    self._done[got] = done = fut.result()
                except Exception as exc:  # noqa: BLE001 - raised when (if) the search asks for that cell
                    self._done[got] = exc
                else:
                    self.offered(got, done)
            checkpoint()
        done = self._done.pop(path)
        if isinstance(done, Exception):
            raise done
        self._fill()
        return done

    def close(self) -> None:
        """Cancel what was submitted and not started (the search is over)."""
        for fut in self._flight:
            fut.cancel()
        self._flight.clear()


def _difficulty(res: ReachResult) -> int:
    """The earliest step at which ``res`` fails (its flowpipe's length or the first failing period)."""
    k = res.flowpipe.horizon
    if res.verdict.unsafe_step is not None:
        k = min(k, res.verdict.unsafe_step)
    return int(k)


def _describe(cell: Box) -> str:
    return " x ".join(f"[{a:.6g}, {b:.6g}]" for a, b in zip(cell.lo, cell.hi))


def _union(results: list[ReachResult], problem) -> Flowpipe:
    """The cells' flowpipes joined per step (the hull of their sets; as long as the shortest)."""
    steps = min(r.flowpipe.horizon for r in results)
    point_sets = [Polytope(np.vstack([r.flowpipe.time_point_sets[k].points for r in results])) for k in range(steps + 1)]
    interval_sets = [Polytope(np.vstack([r.flowpipe.time_interval_sets[k].points for r in results])) for k in range(steps)]
    ctrl = np.stack([np.stack([np.min([r.flowpipe.controls[k][:, 0] for r in results], axis=0),
                               np.max([r.flowpipe.controls[k][:, 1] for r in results], axis=0)], axis=-1)
                     for k in range(steps)]) if steps else np.zeros((0, problem.system.m, 2))
    meets = None
    if all(r.flowpipe.meets_unsafe is not None for r in results):
        meets = np.any([r.flowpipe.meets_unsafe[:steps] for r in results], axis=0)
    return Flowpipe(point_sets, interval_sets, ctrl, problem.system.period, meets)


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


def probe_options(options):
    """The verifier for verifications that only feed metrics (the learner's perturbed ones).

    ``options`` without its counterexample search (:func:`without_counterexample`); for an
    :class:`AdaptiveSplitOptions`, its first grid with every cell verified once by its base
    (a :class:`SplitReachOptions`; X_0 whole when it has no grid), without the refinement:
    the cells' sets still enclose every run from X_0 (what the metrics measure), at a bounded
    cost the same for theta + p and theta - p, where the refinement (the proof's) would
    spend a varying number of verifications on each.
    """
    own = getattr(options, "probe_options", None)
    if callable(own):  # a strategy that calls other verifiers says which one probes (its starting settings)
        return own()
    if isinstance(options, AdaptiveSplitOptions):
        base = without_counterexample(options.base)
        if options.cells is None or all(c == 1 for c in options.cells):
            return base
        return SplitReachOptions(base, options.cells, counterexample=False)
    return without_counterexample(options)
