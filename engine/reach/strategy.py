"""The automatic strategy: one search over the verifier's settings, the same for every problem.

:class:`AutoReachOptions` is verifier options like the others (docs/design.md, principle 3:
``verify(problem, controller, AutoReachOptions())``) that calls the others.  From its
starting settings (``start``: a scene's tuned settings, or the verifier's defaults) it
tries ever more expensive ones, each chosen by why the last one failed:

* **the flowpipe stopped** (a remainder that did not contract, a set past the blow-up
  width: :attr:`ReachResult.info` ``["stopped"]``): more sub-steps a period (shorter steps
  contract), then a higher Taylor order;
* **a safety part failed on a period's set while the sets at both of its instants pass**
  (the enclosure over the period's time reaches past the states): more time pieces per
  sub-step (:func:`engine.reach.enclosure.time_pieces`, no integration), then more sub-steps;
* **the sets are too wide** (the goal not reached, an instant's set failing): more
  sub-steps, then a higher order, then a higher activation degree of the layer-wise network
  abstraction (the order first lost TORA sigmoid: sub-steps are what prove it);

and, when a try no longer gets further (``patience`` tries in a row that enclose no more
periods, fail no later and shrink the last set by less than a tenth), when a flowpipe that
needed shorter steps to reach the horizon is then too wide, or when a limit of the settings is
reached, the adaptive split of X_0 (:class:`engine.reach.split.AdaptiveSplitOptions`: the
cells bisected along the axis the flowpipe is most sensitive to) with the best settings
found, whose first cell is the last try's result.  The first try's sets, and before the split
the best try's (when another), are searched for a counterexample (the verifier's own search on the
point map already computed, and for a reach-avoid problem a run that never reaches the goal): a
violated problem is decided by its first search, not by ever tighter settings.  It stops at the first proof or
confirmed violation (a counterexample of the falsifiers, confirmed by dense simulation, is
final), or at the budget.

**Budgets are counts of work**, not seconds: ``budget`` work units, one unit a control
period enclosed on one cell (:func:`engine.reach.split.work_of`; default
``DEFAULT_RUNS`` verifications of X_0 whole, ``DEFAULT_RUNS * horizon`` units), so that the
same command gives the same verdict on a busy machine as on an idle one.  A wall-clock
limit exists only when asked for (``time_limit``); a verdict it cut says so in its reason
and in ``info["cut_by"]``.

Soundness is the verifiers': every verdict returned is one verifier's verdict with one set
of settings (a proof on X_0, or on every cell of a split of it; a violation with its
confirmed counterexample), and ``info["settings"]`` records those settings
(:func:`settings_to_json`), so that ``verify(problem, controller, settings_from_json(...))``
repeats the verdict exactly.  ``info["strategy"]`` lists the tries (settings, verdict, why
it failed, work).

:class:`VerifierChoice` is the command line's choice of verifier (``--strategy``,
``--settings``, ``--order`` ...) as data, resolved against a scene's settings where the
verification runs (:meth:`VerifierChoice.options`): the CLI builds one, a suite's or a
bench's job carries it to its worker.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..abstraction import BernsteinAbstraction, LayerwiseAbstraction
from ..sets import Box
from .linear import AffineReachOptions
from .result import ReachResult, Verdict
from .split import NOT_RECORDED, AdaptiveSplitOptions, SplitReachOptions, probe_options, without_counterexample, work_of
from .taylor import TaylorReachOptions, decide_sets

__all__ = ["AutoReachOptions", "VerifierChoice", "settings_to_json", "settings_from_json", "describe_settings",
           "on_executor", "DEFAULT_RUNS", "STRATEGIES", "ABSTRACTIONS"]

DEFAULT_RUNS = 128
"""The default budget: this many verifications of X_0 whole (``DEFAULT_RUNS * horizon`` work units):
room for the ladder and a split of about a hundred cells (NAV point from the defaults needs ~90;
at 48 it ended unknown at the budget)."""

STRATEGIES = ("auto", "fixed")
ABSTRACTIONS = {"layerwise": LayerwiseAbstraction, "bernstein": BernsteinAbstraction}


# ------------------------------------------------------------------ settings as data

def _types() -> dict:
    return {"taylor": TaylorReachOptions, "affine": AffineReachOptions, "split": SplitReachOptions,
            "adaptive-split": AdaptiveSplitOptions, "layerwise": LayerwiseAbstraction, "bernstein": BernsteinAbstraction,
            "auto": AutoReachOptions}


def settings_to_json(options) -> dict:
    """``options`` (any of the verifiers' options, nested ones included) as a JSON-ready object:
    ``{"type": name, field: value, ...}`` with every field, defaults too, so that a later
    version's defaults do not change what it repeats."""
    names = {cls: name for name, cls in _types().items()}
    if type(options) not in names:
        raise ValueError(f"settings of type {type(options).__name__} cannot be recorded (known: {', '.join(_types())})")
    out = {"type": names[type(options)]}
    for f in _recorded(type(options)):
        out[f.name] = _value_to_json(getattr(options, f.name))
    return out


def _recorded(cls) -> list:
    """The fields of the options ``cls`` that are settings (not where the work runs: :data:`NOT_RECORDED`)."""
    return [f for f in dataclasses.fields(cls) if f.metadata.get("recorded", True)]


def _value_to_json(v):
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return settings_to_json(v)
    if isinstance(v, (tuple, list)):
        return [_value_to_json(x) for x in v]
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return float(v)
    return v


def settings_from_json(doc, where: str = "settings") -> object:
    """The options :func:`settings_to_json` wrote; unknown types and keys are refused
    (docs/design.md, principle 4: a setting silently ignored changes what is proved)."""
    if not isinstance(doc, dict) or not isinstance(doc.get("type"), str):
        raise ValueError(f"{where}: settings must be an object with a \"type\" ({', '.join(_types())})")
    cls = _types().get(doc["type"])
    if cls is None:
        raise ValueError(f"{where}: unknown settings type {doc['type']!r} (known: {', '.join(_types())})")
    fields = {f.name: f for f in _recorded(cls)}
    unknown = sorted(set(doc) - set(fields) - {"type"})
    if unknown:
        raise ValueError(f"{where}: {doc['type']} settings have no {', '.join(repr(k) for k in unknown)} "
                         f"(known: {', '.join(fields)})")
    kw = {}
    for k, v in doc.items():
        if k == "type":
            continue
        if isinstance(v, dict):
            v = settings_from_json(v, f"{where}.{k}")
        elif isinstance(v, list):
            v = tuple(v)
        kw[k] = v
    try:
        return cls(**kw)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None


def describe_settings(options) -> str:
    """One line naming the settings that matter: ``taylor order 4, 2 sub-steps, layerwise degree 3, split 2x2``."""
    if isinstance(options, AdaptiveSplitOptions):
        grid = "x".join(map(str, options.cells)) if options.cells else "X_0 whole"
        return f"{describe_settings(options.base)}; adaptive split from {grid} (depth {options.max_depth})"
    if isinstance(options, SplitReachOptions):
        return f"{describe_settings(options.base)}; split {'x'.join(map(str, options.cells))}"
    if isinstance(options, AffineReachOptions):
        return f"exact affine, {options.substeps} sub-steps"
    if isinstance(options, TaylorReachOptions):
        a = options.abstraction
        name = {LayerwiseAbstraction: "layerwise", BernsteinAbstraction: "bernstein"}.get(type(a), type(a).__name__)
        out = f"taylor order {options.order}, {options.substeps} sub-step{'s' * (options.substeps != 1)}, {name} degree {getattr(a, 'degree', '-')}"
        out += f", {options.time_pieces} time pieces" if options.time_pieces > 1 else ""
        return out + (", Jacobian along the models" if options.model_jacobian else "")
    return type(options).__name__


# ------------------------------------------------------------------ the strategy

def _parts(options):
    """``(base, cells, adaptive)``: the verifier under a split, the split's grid (None: X_0 whole)
    and the adaptive split itself when it is one."""
    if isinstance(options, AdaptiveSplitOptions):
        return options.base, options.cells, options
    if isinstance(options, SplitReachOptions):
        return options.base, options.cells, None
    return options, None, None


def _wrap(base, cells):
    return SplitReachOptions(base, cells) if cells is not None and any(c > 1 for c in cells) else base


def _diagnose(problem, res: ReachResult) -> str:
    """Why ``res`` is not a proof: ``"stopped"`` (the flowpipe did not reach the horizon), ``"time"``
    (a safety part fails on a period's set while the sets at both its instants pass) or ``"width"``."""
    fp = res.flowpipe
    if fp.horizon < problem.horizon:
        return "stopped"
    for part in problem.parts:
        k, where = part.check(problem, fp)
        if k is None:
            continue
        if part.safety and where == "period":
            ends = [fp.time_point_sets[j] for j in (k, k + 1) if j < len(fp.time_point_sets)]
            if ends and all(part.holds_on(s) for s in ends):
                return "time"
        return "width"
    return "width"


def _score(problem, res: ReachResult) -> tuple:
    """How far ``res`` got: periods enclosed, the first failing period, minus the last set's width."""
    fp = res.flowpipe
    fail = res.verdict.unsafe_step if res.verdict.unsafe_step is not None else problem.horizon
    width = float(np.sum(np.ptp(fp.last.points, axis=0))) if fp.horizon else float("inf")
    return fp.horizon, int(fail), width


def _better(a: tuple, b: tuple) -> bool:
    """Whether score ``a`` is progress over ``b`` (:func:`_score`)."""
    if a[:2] != b[:2]:
        return a[:2] > b[:2]
    return a[2] < 0.9 * b[2]


@dataclass(frozen=True)
class AutoReachOptions:
    """The automatic strategy (module docstring).

    start: the first settings tried (a scene's tuned ones; any verifier options, a split of X_0
        included); None: the verifier's defaults (:class:`AffineReachOptions`: exact for an affine
        loop, else Taylor models at :class:`TaylorReachOptions`' defaults, of order 3 above four states).
    budget: work units (control periods enclosed, summed over the cells verified); None:
        ``DEFAULT_RUNS * horizon``.
    time_limit: wall-clock seconds, None (the default) for none; only a limit given here makes the
        verdict depend on the machine's speed, and a verdict it cut says so.
    counterexample: search counterexamples (the starting settings' search and the split's
        falsification); False for verifications that only feed metrics.
    max_order, max_substeps, max_time_pieces, max_degree: the ladder's limits.
    max_depth: bisections below the start's grid in the adaptive split; falsify: its simulated
        samples per failed cell.
    patience: tries in a row that get no further (:func:`_better`) before the split.
    executor: where an adaptive split's cells are verified (:class:`AdaptiveSplitOptions`' ``executor``,
        given to every split the strategy runs; None: this process); not a setting (not recorded), the
        verdict is the same on any number of workers.
    """

    start: object = None
    budget: int | None = None
    time_limit: float | None = None
    counterexample: bool = True
    max_order: int = 6
    max_substeps: int = 16
    max_time_pieces: int = 8
    max_degree: int = 5
    max_depth: int = 12
    falsify: int = 32
    patience: int = 1
    executor: object = field(default=None, compare=False, repr=False, metadata=NOT_RECORDED)

    def __post_init__(self):
        if self.start is not None and not callable(getattr(self.start, "reach", None)):
            raise ValueError("start must be verifier options (an object with reach(problem, controller)), or None")
        if isinstance(self.start, AutoReachOptions):
            raise ValueError("start must be the settings of one verifier, not another automatic strategy")
        if self.budget is not None and (isinstance(self.budget, bool) or int(self.budget) != self.budget or self.budget < 1):
            raise ValueError(f"budget must be a whole number of work units >= 1 (or None: the default), got {self.budget!r}")
        if self.time_limit is not None and not (np.isfinite(self.time_limit) and self.time_limit > 0):
            raise ValueError(f"time_limit must be a number of seconds > 0 (or None: none), got {self.time_limit!r}")
        for name in ("max_order", "max_substeps", "max_time_pieces", "max_degree"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if self.max_depth < 0 or self.falsify < 0 or self.patience < 1:
            raise ValueError("max_depth and falsify must be >= 0, patience >= 1")

    def probe_options(self):
        """What a verification that only feeds metrics uses (:func:`engine.reach.split.probe_options`):
        the starting settings, without the search (a bounded cost, the same for theta + p and theta - p)."""
        return probe_options(self.start if self.start is not None else AffineReachOptions())

    # -- the ladder
    def _next(self, base, why: str, problem, controller):
        """The settings to try after ``base`` failed for the reason ``why``; None at the ladder's end."""
        if isinstance(base, AffineReachOptions):  # its one setting: the chord bound's sub-steps (error ~ 1/S^2)
            return replace(base, substeps=2 * base.substeps) if base.substeps * 2 <= 8 * self.max_substeps else None
        if not isinstance(base, TaylorReachOptions):
            return None
        a = base.abstraction
        degree = getattr(a, "degree", None)
        can_degree = (isinstance(a, LayerwiseAbstraction) and getattr(controller, "layers", None) is not None
                      and degree < min(base.order, self.max_degree))
        taken = max(base.substeps, int(np.ceil(problem.system.period / base.max_step)))  # what the verifier takes
        steps = [replace(base, substeps=2 * taken)] if 2 * taken <= self.max_substeps else []
        order = [replace(base, order=base.order + 1)] if base.order < self.max_order else []
        pieces = [replace(base, time_pieces=2 * base.time_pieces)] if 2 * base.time_pieces <= self.max_time_pieces else []
        deg = [base.with_degree(degree + 1)] if can_degree else []
        plan = {"stopped": steps + order, "time": pieces + steps, "width": steps + order + deg}[why]
        return plan[0] if plan else None

    def reach(self, problem, controller) -> ReachResult:
        t0 = time.perf_counter()
        H = problem.horizon
        budget = int(self.budget) if self.budget is not None else DEFAULT_RUNS * H
        start = self.start if self.start is not None else AffineReachOptions()
        if not self.counterexample:
            start = without_counterexample(start)
        tries: list[dict] = []
        used = 0

        def run(options, **kw) -> ReachResult:
            nonlocal used
            t1 = time.perf_counter()
            if self.executor is not None:
                options = on_executor(options, self.executor)
            res = options.reach(problem, controller, **kw)
            used += work_of(res)
            tries.append({"settings": describe_settings(options), "verdict": res.verdict.kind, "work": work_of(res),
                          "time_s": time.perf_counter() - t1})
            return res

        def finish(res: ReachResult, options, verdict: Verdict | None = None, cut_by: str | None = None) -> ReachResult:
            info = {k: v for k, v in res.info.items() if k not in ("settings", "strategy")}
            if cut_by is not None:
                info["cut_by"] = cut_by
            info["settings"] = settings_to_json(options)
            info["settings_text"] = describe_settings(options)
            info["strategy"] = {"name": "auto", "budget": budget, "time_limit": self.time_limit, "work": used, "tries": tries}
            info["time_s"] = time.perf_counter() - t0
            return ReachResult(res.flowpipe, verdict or res.verdict, res.point_map, info)

        def out_of_time() -> bool:
            return self.time_limit is not None and time.perf_counter() - t0 > self.time_limit

        # every try without the counterexample search (a provable problem would pay for it at each
        # try that falls short); the first try's sets are searched, and the best try's, at the
        # ladder's end, before the split
        if isinstance(start, AffineReachOptions) and not start.applies(problem, controller):
            # Taylor models, at an order by the dimension: a model of order K in n symbols has
            # C(n + K, K) terms (12 states: 455 at order 3, 1,820 at 4; QUAD from order 4 took 3.3x its
            # tuned order 3), and every tuned setting above four states is of order 3 or less
            start = TaylorReachOptions(order=4 if problem.system.n <= 4 else 3, counterexample=start.counterexample)
        quiet = without_counterexample(start)
        res = run(quiet)
        if res.proved or res.violated:
            return finish(res, quiet)
        # a violated problem is decided by a search, not by tighter settings: the first try's sets are
        # searched at once (Double Pendulum more robust from the defaults: violated after 7 tries up to
        # order 6 and 16 sub-steps, 3.4x its tuned time; the first try's search finds the run)
        searched_first = None
        if self.counterexample and isinstance(quiet, TaylorReachOptions):
            found = _counterexample(problem, controller, res, True)
            if found is not None:
                return finish(res, _with_counterexample(quiet), found)
            searched_first = res
        base, cells, adaptive = _parts(quiet)
        cost = H * int(np.prod(cells)) if cells is not None else H
        best = (_score(problem, res), base, res if adaptive is None and cost == H else None, quiet)
        stalls = 0
        last = res
        stopped = False
        while stalls < self.patience and used + cost <= budget and not out_of_time():
            why = _diagnose(problem, last)
            tries[-1]["why"] = why
            if why == "width" and stopped:
                # it needed shorter steps to reach the horizon and is still too wide: the width is
                # X_0's (the symbols' growth over a wide set), which cells shrink and finer steps do
                # not (TORA from the defaults: 16 sub-steps and orders 5, 6 proved nothing, a split
                # at 8 did)
                break
            stopped = stopped or why == "stopped"
            nxt = self._next(base, why, problem, controller)
            if nxt is None:
                break
            base = nxt
            options = _wrap(base, cells)
            last = run(options)
            if last.proved or last.violated:
                return finish(last, options)
            score = _score(problem, last)
            if _better(score, best[0]):
                best, stalls = (score, base, last if options is base else None, options), 0
            else:
                stalls += 1
        if "why" not in tries[-1]:
            tries[-1]["why"] = _diagnose(problem, last)
        if out_of_time():
            return self._cut(finish, last, best[3], f"the time limit of {self.time_limit:g} s")
        _, base, first, tried = best
        if self.counterexample and not isinstance(tried, AdaptiveSplitOptions):
            searched = _with_counterexample(tried)
            res = first if isinstance(tried, TaylorReachOptions) and first is not None else None
            search = res is not None  # the verifier's search on its sets already computed
            if res is None:  # no result of these settings to search from: run them with the search
                res = run(searched)
                if res.violated or res.proved:
                    return finish(res, searched)
            found = None if res is searched_first else _counterexample(problem, controller, res, search)
            if found is not None:
                return finish(res, searched, found)
        split = AdaptiveSplitOptions(
            base, cells=cells, max_depth=max(self.max_depth, adaptive.max_depth if adaptive is not None else 0),
            max_cells=10**9, max_work=max(1, budget - used),
            budget_s=None if self.time_limit is None else max(1e-9, self.time_limit - (time.perf_counter() - t0)),
            falsify=self.falsify if self.counterexample else 0)
        res = run(split, first=first)
        if first is not None:
            used -= work_of(first)  # the split's first cell was the try above, counted there
            tries[-1]["work"] -= work_of(first)
        if res.proved or res.violated:
            return finish(res, split)
        cut = res.info.get("cut_by")
        if cut is None and "at the work budget" in res.verdict.reason:
            cut = f"the budget of {budget} work units"
        v = res.verdict
        prefix = (f"not decided within the budget of {budget} work units (control periods x cells; "
                  f"{len(tries)} tries of the automatic strategy): ") if cut and "work units" in cut else ""
        return finish(res, split, Verdict(v.kind, prefix + v.reason, v.counterexample, v.goal_step, v.unsafe_step), cut_by=cut)

    def _cut(self, finish, res: ReachResult, options, limit: str) -> ReachResult:
        v = res.verdict
        why = f"stopped at {limit} (wall-clock, asked for: on a faster or idler machine the search may go further): {v.reason}"
        return finish(res, options, Verdict("unknown", why, None, v.goal_step, v.unsafe_step), cut_by=limit)


def _counterexample(problem, controller, res: ReachResult, search: bool) -> Verdict | None:
    """A violation confirmed by a densely simulated run from ``res``'s sets and point map, or None
    (:func:`engine.reach.taylor.decide_sets`).

    ``search``: the Taylor-model verifier's own search (``res`` a result of its settings without it:
    what running them again with ``counterexample=True`` would find, the flowpipe does not depend on
    the search, without enclosing the flowpipe a second time).  Either way, for a reach-avoid problem
    whose sets are safe over the horizon and miss the goal, a run outside the goal at every allowed
    instant: the verifiers do not search it (a flowpipe that misses the goal is ``unknown`` to them;
    learning verifies such controllers at every iteration and needs no search), here it is searched
    on the first try's sets and the best try's, and no tighter setting or split can prove it away."""
    pm, v = res.point_map, res.verdict
    if pm is None or not isinstance(problem.x0, Box) or res.proved or res.violated:
        return None
    if not search and (problem.unsafe is None or not problem.classic):
        return None  # the verifier searched; a goal miss is a reach-avoid problem's
    found = decide_sets(problem, controller, res.flowpipe, pm, problem.x0, v.unsafe_step, v.goal_step,
                        res.info.get("stopped", ""), search=search, goal_miss=True)
    return found if found.violated else None


def on_executor(options, executor):
    """``options`` with its adaptive splits' cells verified on ``executor`` (:mod:`engine.executors`):
    the options themselves when they are an adaptive split or the automatic strategy (whose splits
    it hands the executor on), else unchanged.  The result does not depend on it."""
    if isinstance(options, (AdaptiveSplitOptions, AutoReachOptions)) and options.executor is not executor:
        return replace(options, executor=executor)
    return options


def _with_counterexample(options):
    """``options`` with the counterexample search on (the reverse of :func:`without_counterexample`)."""
    if isinstance(options, SplitReachOptions):
        return replace(options, counterexample=True, base=_with_counterexample(options.base))
    return replace(options, counterexample=True)


# ------------------------------------------------------------------ the command line's choice

@dataclass(frozen=True)
class VerifierChoice:
    """The verifier a command was asked for, as data (JSON-ready, so that a job carries it).

    strategy: ``"auto"`` (:class:`AutoReachOptions` from the starting settings) or ``"fixed"``
        (the starting settings once).
    settings: where the starting settings come from: ``"scene"`` (the scene's tuned settings),
        ``"auto"`` (the verifier's defaults, nothing tuned) or a settings object
        (:func:`settings_to_json`, e.g. ``vitl verify --json``'s ``"settings"``).
    order, substeps, abstraction (``"layerwise"`` / ``"bernstein"``), degree, time_pieces, split
    (cells per axis): changes to the starting settings; budget (work units) and time_limit
    (seconds): the strategy's limits (or an adaptive split's, under ``fixed``).
    """

    strategy: str = "auto"
    settings: object = "scene"
    order: int | None = None
    substeps: int | None = None
    abstraction: str | None = None
    degree: int | None = None
    time_pieces: int | None = None
    split: tuple[int, ...] | None = None
    budget: int | None = None
    time_limit: float | None = None

    def __post_init__(self):
        if self.strategy not in STRATEGIES:
            raise ValueError(f"--strategy must be one of {', '.join(STRATEGIES)}, got {self.strategy!r}")
        if isinstance(self.settings, dict):
            settings_from_json(self.settings, "--settings")
        elif self.settings not in ("scene", "auto"):
            raise ValueError(f"--settings must be 'scene', 'auto' or a settings file, got {self.settings!r}")
        for name in ("order", "substeps", "degree", "time_pieces", "budget"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1):
                raise ValueError(f"--{name.replace('_', '-')} must be a whole number >= 1, got {v!r}")
        if self.order is not None and self.order > 12:
            raise ValueError(f"--order must be at most 12, got {self.order}")
        if self.abstraction is not None and self.abstraction not in ABSTRACTIONS:
            raise ValueError(f"--abstraction must be one of {', '.join(ABSTRACTIONS)}, got {self.abstraction!r}")
        if self.split is not None:
            object.__setattr__(self, "split", tuple(self.split))
            if not self.split or any(isinstance(c, bool) or not isinstance(c, (int, np.integer)) or c < 1 for c in self.split):
                raise ValueError(f"--split must be cell counts >= 1, one per state (e.g. 2,2,1,1), got {self.split!r}")
        if self.time_limit is not None and not (isinstance(self.time_limit, (int, float)) and np.isfinite(self.time_limit)
                                                and self.time_limit > 0):
            raise ValueError(f"--time-limit must be a number of seconds > 0, got {self.time_limit!r}")

    @property
    def is_default(self) -> bool:
        return self == VerifierChoice()

    def to_json(self) -> dict:
        return {f.name: _value_to_json(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def from_json(cls, doc: dict) -> "VerifierChoice":
        doc = dict(doc)
        if doc.get("split") is not None:
            doc["split"] = tuple(doc["split"])
        return cls(**doc)

    @staticmethod
    def read_settings(path: str) -> dict:
        """The settings object in the file ``path``: one written by :func:`settings_to_json`, or a
        ``vitl verify --json`` output (its ``"settings"``)."""
        try:
            doc = json.loads(Path(path).read_text())
        except OSError as exc:
            raise ValueError(f"--settings: cannot read {path}: {exc.strerror or exc}") from None
        except (ValueError, RecursionError) as exc:
            raise ValueError(f"--settings: {path} is not JSON ({str(exc)[:80]})") from None
        if isinstance(doc, dict) and "type" not in doc and isinstance(doc.get("settings"), dict):
            doc = doc["settings"]
        settings_from_json(doc, f"--settings {path}")
        return doc

    def options(self, scene_options, problem=None, controller=None):
        """The verifier options this choice means for a scene whose settings are ``scene_options``
        (``problem``: to check ``split`` against its dimension; with ``controller``, to tell whether
        the exact affine verifier applies, whose only setting here is ``substeps``)."""
        start = (scene_options if self.settings == "scene" else None if self.settings == "auto"
                 else settings_from_json(self.settings, "--settings"))
        if isinstance(start, AutoReachOptions):  # a recorded strategy: its start, its limits unless given
            auto = start
            start = auto.start
        else:
            auto = None
        if getattr(start, "discrete_time", False) or (problem is not None and getattr(problem.system, "discrete", False)):
            # a discrete-time plant has one verifier (engine.reach.discrete), with its own bisection of X_0
            # and no order, sub-steps or abstraction: nothing here to search or change
            changed = [f"--{k.replace('_', '-')}" for k in ("order", "substeps", "abstraction", "degree", "time_pieces", "split",
                                                            "budget", "time_limit") if getattr(self, k) is not None]
            if changed:
                raise ValueError(f"{', '.join(changed)}: not a setting of the discrete-time verifier (a discrete-time plant has no order, sub-steps or abstraction)")
            from .discrete import DiscreteReachOptions

            return start if getattr(start, "discrete_time", False) else DiscreteReachOptions()
        start = self._changed(start, problem, controller)
        if self.strategy == "fixed":
            if start is None:
                start = AffineReachOptions()
            if self.budget is not None or self.time_limit is not None:
                if not isinstance(start, AdaptiveSplitOptions):
                    raise ValueError("--budget and --time-limit limit a search: the automatic strategy's "
                                     "(--strategy auto) or an adaptive split's; these fixed settings run once")
                start = replace(start, max_work=self.budget if self.budget is not None else start.max_work,
                                budget_s=self.time_limit if self.time_limit is not None else start.budget_s)
            return start
        kw = {"start": start}
        if self.budget is not None:
            kw["budget"] = self.budget
        if self.time_limit is not None:
            kw["time_limit"] = self.time_limit
        return replace(auto, **kw) if auto is not None else AutoReachOptions(**kw)

    def _changed(self, start, problem, controller):
        """``start`` with the explicit settings applied (to its base under a split)."""
        taylor = {k: getattr(self, k) for k in ("order", "time_pieces") if getattr(self, k) is not None}
        wants_taylor = bool(taylor) or self.abstraction is not None or self.degree is not None
        if not wants_taylor and self.substeps is None and self.split is None:
            return start
        if start is None:
            start = AffineReachOptions()
        base, cells, adaptive = _parts(start)
        exact = problem is not None and controller is not None and AffineReachOptions.applies(problem, controller)
        if isinstance(base, AffineReachOptions) and (wants_taylor or not exact):
            base = TaylorReachOptions(counterexample=base.counterexample)
        if not isinstance(base, (TaylorReachOptions, AffineReachOptions)):
            raise ValueError(f"the settings {type(base).__name__} have no order, sub-steps or abstraction to change")
        if self.substeps is not None:
            base = replace(base, substeps=self.substeps)
        if isinstance(base, TaylorReachOptions):
            if self.abstraction is not None and not isinstance(base.abstraction, ABSTRACTIONS[self.abstraction]):
                base = replace(base, abstraction=ABSTRACTIONS[self.abstraction]())
            if taylor:
                base = replace(base, **taylor)
            if self.degree is not None:
                base = base.with_degree(self.degree)
        if self.split is not None:
            if problem is not None and len(self.split) != problem.system.n:
                raise ValueError(f"--split gives {len(self.split)} cell counts for {problem.system.n} states")
            cells = self.split
        if adaptive is not None:
            return replace(adaptive, base=base, cells=cells)
        return _wrap(base, cells)

    def argv(self, settings_path: str | None = None) -> list[str]:
        """The command-line flags that give this choice; a settings object is named by the file
        ``settings_path`` it was written to (the caller writes it)."""
        if isinstance(self.settings, dict) and settings_path is None:
            raise ValueError("a settings object has no command-line spelling; write it to a file for --settings")
        out = ["--strategy", self.strategy, "--settings", settings_path if isinstance(self.settings, dict) else self.settings]
        for f in ("order", "substeps", "abstraction", "degree", "time_pieces", "budget", "time_limit"):
            v = getattr(self, f)
            if v is not None:
                out += [f"--{f.replace('_', '-')}", str(v)]
        if self.split is not None:
            out += ["--split", ",".join(map(str, self.split))]
        return out
