"""What every verifier returns: a flowpipe (sets), a verdict, and a point map.

:func:`engine.reach.verify` returns a :class:`ReachResult` with three parts kept apart:

* :class:`Flowpipe`: the sets only (time-point and time-interval enclosures, the
  bounds of the controls, which periods meet X_u);
* :class:`Verdict`: reach-avoid / unsafe / unknown, the reason, a confirmed
  counterexample, the first goal and unsafe steps;
* a point map (:class:`PointMap`): how points of X_0 move along the flow, given by
  each backend beside its verifier (:class:`engine.reach.linear.AffinePointMap`,
  :class:`engine.reach.taylor.PolynomialPointMap`); metrics push samples through it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from ..sets import Polytope

Array = NDArray[np.float64]

REACH_AVOID = "reach-avoid"
UNSAFE = "unsafe"
UNKNOWN = "unknown"
# problems without an unsafe set (a goal only): proved / a confirmed counterexample
REACHED = "reached"
VIOLATED = "violated"
# any other property kind (stay inside, windowed conditions, conjunctions): proved / violated / unknown
PROVED = "proved"
VERDICTS = (REACH_AVOID, UNSAFE, UNKNOWN, REACHED, VIOLATED, PROVED)
PROVED_VERDICTS = (REACH_AVOID, REACHED, PROVED)
VIOLATED_VERDICTS = (UNSAFE, VIOLATED)


def verdict_group(kind: str) -> str:
    """``"proved"``, ``"violated"`` or ``"unknown"`` for any verdict word (what colours and counts
    go by: the words differ by property kind, reach-avoid's ``reach-avoid`` / ``unsafe`` among them)."""
    return PROVED if kind in PROVED_VERDICTS else VIOLATED if kind in VIOLATED_VERDICTS else UNKNOWN

__all__ = [
    "Flowpipe",
    "ReachSet",
    "Verdict",
    "PointMap",
    "ReachResult",
    "REACH_AVOID",
    "UNSAFE",
    "UNKNOWN",
    "REACHED",
    "VIOLATED",
    "PROVED",
    "VERDICTS",
    "PROVED_VERDICTS",
    "VIOLATED_VERDICTS",
    "verdict_group",
    "decide",
    "decide_problem",
    "decide_property",
    "check_parts",
]


@dataclass(frozen=True, eq=False)
class ReachSet:
    """What a verifier encloses of one control period ``[k T, (k + 1) T]``.

    ``interval`` encloses every state of the period, ``point`` every state at its end instant.
    ``pieces`` (may be empty) are tighter enclosures whose union holds the period's states: one per
    sub-step, or per time piece of a sub-step, in time order (``interval`` is their hull);
    ``models`` the Taylor models they were bounded from, one per piece, each in the state's and
    time's variables over its own time interval (empty when the verifier has none);
    ``point_model`` the end instant's state model (its symbols boxed), or None.  The property
    checks try the sets first and fall back on the pieces, then on the models
    (:func:`check_parts`).
    """

    interval: Polytope
    point: Polytope
    pieces: tuple = ()
    models: tuple = ()
    point_model: object = None

    def __post_init__(self):
        if self.models and len(self.models) != len(self.pieces):
            raise ValueError(f"a reach set's models ({len(self.models)}) and pieces ({len(self.pieces)}) must pair up")

    def without_models(self) -> "ReachSet":
        """The sets only (what a record kept for long, a learning iteration's, needs)."""
        return ReachSet(self.interval, self.point, self.pieces)


@dataclass(frozen=True, eq=False)
class Flowpipe:
    """Over-approximation of the closed loop's reachable states over a horizon.

    ``time_point_sets[k]`` encloses every state at the sampling instant ``k * period``
    (``k = 0 .. horizon``); ``time_interval_sets[k]`` encloses every state during the
    ``k``-th control period ``[k * period, (k + 1) * period]`` (``k = 0 .. horizon-1``).
    ``controls[k]`` bounds the control input of period ``k`` as ``(lo, hi)`` rows, shape
    (horizon, m, 2).  ``meets_unsafe[k]`` says whether time-interval set ``k`` meets X_u.
    ``reach_sets`` (empty, or one per period) are the periods' full records
    (:class:`ReachSet`: the sets above with their pieces and models), ``initial_model`` the
    model of the states at instant 0; build both with :meth:`of`.
    """

    time_point_sets: list[Polytope]
    time_interval_sets: list[Polytope]
    controls: Array
    period: float
    meets_unsafe: NDArray[np.bool_] | None = None
    reach_sets: tuple = ()
    initial_model: object = None

    def __post_init__(self):
        if self.reach_sets and len(self.reach_sets) != len(self.time_interval_sets):
            raise ValueError(f"{len(self.reach_sets)} reach sets for {len(self.time_interval_sets)} periods")

    @classmethod
    def of(cls, initial: Polytope, reach_sets, controls: Array, period: float, meets_unsafe=None,
           initial_model=None) -> "Flowpipe":
        """The flowpipe of the periods' records ``reach_sets`` from the initial set ``initial``."""
        reach_sets = tuple(reach_sets)
        return cls([initial] + [r.point for r in reach_sets], [r.interval for r in reach_sets], controls, period,
                   meets_unsafe, reach_sets, initial_model)

    @property
    def horizon(self) -> int:
        """Number of enclosed control periods (fewer than the problem's when the flowpipe stopped)."""
        return len(self.time_interval_sets)

    @property
    def last(self) -> Polytope:
        return self.time_point_sets[-1]

    def pieces(self, k: int) -> tuple:
        """Period ``k``'s pieces (:attr:`ReachSet.pieces`; empty when not recorded)."""
        return self.reach_sets[k].pieces if k < len(self.reach_sets) else ()

    def models(self, k: int) -> tuple:
        """Period ``k``'s flow models (:attr:`ReachSet.models`; empty when not recorded)."""
        return self.reach_sets[k].models if k < len(self.reach_sets) else ()

    def point_model(self, k: int):
        """The state model at instant ``k`` (None when not recorded)."""
        if k == 0:
            return self.initial_model
        return self.reach_sets[k - 1].point_model if k - 1 < len(self.reach_sets) else None

    def without_models(self) -> "Flowpipe":
        """The same sets without the Taylor models (for records kept for long)."""
        if not self.reach_sets and self.initial_model is None:
            return self
        return Flowpipe(self.time_point_sets, self.time_interval_sets, self.controls, self.period, self.meets_unsafe,
                        tuple(r.without_models() for r in self.reach_sets))

    def to_json(self) -> dict:
        return {
            "period": self.period,
            "horizon": self.horizon,
            "controls": self.controls.tolist(),
            "time_point_sets": [s.vertices().tolist() for s in self.time_point_sets],
            "time_interval_sets": [s.vertices().tolist() for s in self.time_interval_sets],
        }


@dataclass(frozen=True, eq=False)
class Verdict:
    """The decision on a flowpipe: ``kind`` is ``reach-avoid`` (proved), ``unsafe`` or ``unknown``.

    For a problem without an unsafe set the words are ``reached`` (proved),
    ``violated`` (a simulated run misses the goal at every allowed instant) or
    ``unknown``.  ``unsafe`` comes with ``counterexample``, an initial state whose
    densely simulated trajectory enters X_u (``violated``: whose run misses the goal).  ``goal_step`` is the first sampling instant whose set lies
    inside X_g; ``unsafe_step`` the first period whose time-interval set meets X_u.
    """

    kind: str
    reason: str
    counterexample: Array | None = None
    goal_step: int | None = None
    unsafe_step: int | None = None

    def __post_init__(self):
        if self.kind not in VERDICTS:
            raise ValueError(f"unknown verdict {self.kind!r} (one of {', '.join(VERDICTS)})")

    def __eq__(self, other):
        if isinstance(other, str):  # a migration hazard: `verdict == "reach-avoid"` would be silently False
            raise TypeError("compare verdict.kind with a verdict name, not the Verdict object")
        return NotImplemented

    __hash__ = object.__hash__

    @property
    def proved(self) -> bool:
        """The property is proved (``reach-avoid``, or ``reached`` for a goal-only problem)."""
        return self.kind in PROVED_VERDICTS

    @property
    def violated(self) -> bool:
        """A simulated counterexample confirms the property fails (``unsafe`` or ``violated``)."""
        return self.kind in VIOLATED_VERDICTS

    def to_json(self) -> dict:
        return {
            "verdict": self.kind,
            "reason": self.reason,
            "goal_step": self.goal_step,
            "unsafe_step": self.unsafe_step,
            "counterexample": None if self.counterexample is None else np.asarray(self.counterexample).tolist(),
        }


@runtime_checkable
class PointMap(Protocol):
    """How points of X_0 move along a verifier's flow."""

    def push(self, points: Array) -> Array:
        """Images of points of X_0 (shape (N, n)) at every sampling instant, shape (steps, N, n)."""
        ...


@dataclass(frozen=True, eq=False)
class ReachResult:
    """What a verifier returns: ``flowpipe`` (sets), ``verdict`` and ``point_map`` (None if the backend has none).

    ``info`` holds the backend's settings worth reporting (order, sub-steps, error radii).
    """

    flowpipe: Flowpipe
    verdict: Verdict
    point_map: PointMap | None = None
    info: dict = field(default_factory=dict)

    @property
    def proved(self) -> bool:
        return self.verdict.proved

    @property
    def violated(self) -> bool:
        return self.verdict.violated

    def safe_over(self, horizon: int) -> bool:
        """Proved safe for ``horizon`` periods: all of them enclosed, none meeting X_u."""
        return self.verdict.unsafe_step is None and self.flowpipe.horizon == horizon

    def push(self, points: Array) -> Array:
        """Images of points of X_0 at every sampling instant, shape (steps, N, n)."""
        if self.point_map is None:
            raise NotImplementedError("this verifier's result carries no point map")
        return self.point_map.push(points)

    def without_models(self) -> "ReachResult":
        """The same result without the flowpipe's Taylor models (:meth:`Flowpipe.without_models`)."""
        fp = self.flowpipe.without_models()
        return self if fp is self.flowpipe else ReachResult(fp, self.verdict, self.point_map, self.info)

    def to_json(self) -> dict:
        """The ``vitl verify --json`` object: verdict, reason and every set's vertices."""
        return {**self.verdict.to_json(), **self.flowpipe.to_json()}


def decide(period: float, horizon: int, computed: int, unsafe_step, goal_step, find_counterexample, stop_reason: str = "") -> Verdict:
    """The verdict from what a verifier found (shared by all verifiers).

    ``computed`` periods of ``horizon`` were enclosed (fewer when the flowpipe stopped,
    with ``stop_reason``); ``find_counterexample()`` returns ``(x0, t)`` or None and is
    only called when some time-interval set meets the unsafe set.
    """
    steps = {"goal_step": goal_step, "unsafe_step": unsafe_step}
    if unsafe_step is None and goal_step is not None and computed == horizon:
        return Verdict(REACH_AVOID, (
            f"proved: no time-interval set meets the unsafe set over {horizon} periods, "
            f"and every state is in the goal at step {goal_step} (t = {goal_step * period:.4g})"
        ), **steps)
    if unsafe_step is not None:
        found = find_counterexample()
        if found is not None:
            x0, t_hit = found
            return Verdict(UNSAFE, (
                f"counterexample: the trajectory from x0 = {np.array2string(np.asarray(x0), precision=6)} "
                f"enters the unsafe set at t = {t_hit:.4g}"
            ), np.asarray(x0), **steps)
        return Verdict(UNKNOWN, (
            f"the time-interval set of period {unsafe_step} "
            f"(t in [{unsafe_step * period:.4g}, {(unsafe_step + 1) * period:.4g}]) "
            "meets the unsafe set; no counterexample found"
        ), **steps)
    if computed < horizon:
        return Verdict(UNKNOWN, stop_reason or f"the flowpipe stops after period {computed} of {horizon}", **steps)
    return Verdict(UNKNOWN, f"safe over {horizon} periods, but no time-point set lies inside the goal", **steps)


def decide_problem(problem, computed: int, unsafe_step, goal_step, find_counterexample, find_goal_counterexample, stop_reason: str = "") -> Verdict:
    """:func:`decide` for any property kind of ``problem`` (:class:`engine.problem.ReachAvoidProblem`).

    Reach-avoid problems: :func:`decide`, verdict words as before.  Problems without
    an unsafe set: ``reached`` when every state is in the goal at an allowed instant
    (``goal_step``), else ``violated`` when ``find_goal_counterexample()`` returns a
    simulated run ``(x0, t, x_t)`` that is outside the goal at every allowed instant,
    else ``unknown``.
    """
    period, H = problem.system.period, problem.horizon
    if problem.unsafe is not None:
        return decide(period, H, computed, unsafe_step, goal_step, find_counterexample, stop_reason)
    steps = problem.goal_steps()
    when = "after the last period" if (steps.start == steps.stop - 1 == H) else f"at step {goal_step}"
    if goal_step is not None and computed == H:
        return Verdict(REACHED, f"proved: every state is in the goal {when} (step {goal_step}, t = {goal_step * period:.4g})",
                       goal_step=goal_step)
    found = find_goal_counterexample() if find_goal_counterexample is not None else None
    if found is not None:
        x0, t, xt = found
        return Verdict(VIOLATED, (
            f"counterexample: the trajectory from x0 = {np.array2string(np.asarray(x0), precision=6)} "
            f"is outside the goal at t = {t:.4g} (x = {np.array2string(np.asarray(xt), precision=6)})"
        ), np.asarray(x0), goal_step=goal_step)
    if computed < H:
        return Verdict(UNKNOWN, stop_reason or f"the flowpipe stops after period {computed} of {H}", goal_step=goal_step)
    return Verdict(UNKNOWN, "no time-point set at an allowed instant lies inside the goal; no counterexample found", goal_step=goal_step)


def _margin(s) -> float:
    """Slack kept to a region's faces: the enclosures' vertices are float sums."""
    return 1e-10 * (1.0 + float(np.abs(s.points).max()))


def _constraint_holds(con, s, models=None) -> bool:
    """``g <= 0`` over a time-interval set: on its bounding box, else on its Taylor models.

    Box check: ``g``'s interval extension (outward rounded) over the bounding box of
    ``s`` encloses ``g``'s range on every state of ``s``.  Model check (when the
    verifier hands the period's flow models ``x(xi, tau)``, one per sub-step, which
    together enclose every state of the period): ``g`` evaluated in Taylor-model
    arithmetic gives a model ``g(x(xi, tau)) in p_g(xi, tau) + I_g`` for every point
    of the domain and every member of the remainder, so the interval bound of
    ``p_g + I_g`` over the domain encloses ``g`` on every state the period can reach;
    it keeps the dependence between the states (Docking's speed against its
    distance), which the box loses (``con.g_models``, a form of the same sign, is
    used there when given); where its monomial-by-monomial range does not settle it, the
    polynomial is bounded by branch and bound (:meth:`engine.arith.taylor.TM.tight_range`).
    Either bound ``<= 0`` proves the part; a model
    that ``g`` cannot be evaluated on (a ``sqrt`` or divisor whose argument's range
    reaches 0) proves nothing.
    """
    from ..arith.interval import Interval
    from ..arith.ops import INTERVAL_OPS

    lo, hi = s.bounds()
    val = con.g(Interval(lo, hi), INTERVAL_OPS)
    if bool(np.all(np.asarray(val.hi) <= 0.0)):
        return True
    return bool(models) and all(_constraint_holds_on_model(con, tm) for tm in models)


def _constraint_holds_on_model(con, tm) -> bool:
    """``g <= 0`` over the whole domain of the Taylor model ``tm`` (see :func:`_constraint_holds`)."""
    from ..arith.taylor import TM_OPS

    try:
        with np.errstate(over="raise", invalid="raise"):
            g = (con.g_models or con.g)(tm, TM_OPS)
            val = g.range()
            if not (np.all(np.isfinite(val.hi)) and np.all(val.hi <= 0.0)):
                val = g.tight_range()  # the polynomial bounded cell by cell (branch and bound)
    except (ValueError, ZeroDivisionError, FloatingPointError):
        return False
    return bool(np.all(np.isfinite(val.hi)) and np.all(val.hi <= 0.0))


def _rows(region):
    """``region``'s inequalities ``A x <= b`` (a half-space's normalised as :func:`engine.sets.contains` does)."""
    from ..sets import HalfSpace

    A, b = region.halfspaces()
    A, b = np.atleast_2d(np.asarray(A, dtype=float)), np.atleast_1d(np.asarray(b, dtype=float))
    if isinstance(region, HalfSpace):
        nrm = float(np.linalg.norm(A))
        A, b = A / nrm, b / nrm
    return A, b


def _linear_form(tm, a):
    """The model of ``a . x`` for a state model ``x`` (Taylor-model arithmetic: its rounding in the remainder)."""
    terms = [(j, float(c)) for j, c in enumerate(a) if c != 0.0]
    j, c = terms[0]
    y = tm[j] if c == 1.0 else (-tm[j] if c == -1.0 else tm[j] * c)
    for j, c in terms[1:]:
        y = y + tm[j] * c
    return y


def _face_ranges(region, tm):
    """Per inequality ``a . x <= b`` of ``region``, lazily: ``(b, lo, hi)``, an enclosure ``[lo, hi]``
    of ``a . x`` over the model ``tm``'s domain by :meth:`engine.arith.taylor.TM.tight_range`
    (branch and bound of the polynomial, plus the remainder).  A row and its negation (a box's
    two faces along an axis) share one branch and bound.  A zero row gives ``(b, nan, nan)``
    (proves nothing)."""
    A, b = _rows(region)
    bounds: dict[tuple, tuple[float, float]] = {}
    for a, bi in zip(A, b):
        nz = np.flatnonzero(a)
        if nz.size == 0:
            yield bi, np.nan, np.nan
            continue
        sign = 1.0 if a[nz[0]] > 0 else -1.0
        key = tuple(sign * a)
        if key not in bounds:
            r = _linear_form(tm, sign * a).tight_range()
            bounds[key] = (float(r.lo), float(r.hi))
        lo, hi = bounds[key]
        yield (bi, lo, hi) if sign > 0 else (bi, -hi, -lo)


def _models_inside(region, models) -> bool:
    """Every state of every model lies in the convex ``region``: on each model every inequality
    ``a . x <= b`` of the region bounded below ``b`` (:func:`_face_ranges`)."""
    try:
        with np.errstate(over="raise", invalid="raise"):
            return all(hi <= bi for tm in models for bi, lo, hi in _face_ranges(region, tm))
    except FloatingPointError:
        return False


def _models_miss(region, models) -> bool:
    """No state of any model lies in the convex ``region``: on each model some inequality of the
    region is violated by every state (its ``a . x`` bounded below above ``b``, :func:`_face_ranges`)."""
    try:
        with np.errstate(over="raise", invalid="raise"):
            return all(any(lo > bi for bi, lo, hi in _face_ranges(region, tm)) for tm in models)
    except FloatingPointError:
        return False


def _period_holds(fp: Flowpipe, k: int, test, test_models) -> bool:
    """Whether period ``k``'s states pass ``test`` (a check of one set, true of all the states it
    encloses), tried on ever tighter enclosures of them: the period's set (the hull of its
    pieces), else each piece's set (their union encloses the period), else, for the pieces whose
    set fails, their flow models (``test_models``, branch and bound)."""
    if test(fp.time_interval_sets[k]):
        return True
    subs, models = fp.pieces(k), fp.models(k)
    if not subs:
        return bool(models) and test_models is not None and test_models(models)
    pending = [i for i, s in enumerate(subs) if not test(s)]
    return not pending or (bool(models) and test_models is not None and test_models([models[i] for i in pending]))


def check_parts(problem, flowpipe: Flowpipe) -> list[tuple[str, int | None, str]]:
    """Each part of ``problem``'s property checked on the flowpipe's sets (soundly).

    Returns ``(part, step, where)`` per part: ``step`` None when the sets prove it,
    else the first period (or instant) whose set does not.  The checks, every one an
    implication from an enclosure to all the states it encloses:

    * avoid ``X_u``: no time-interval set meets ``X_u``;
    * stay inside ``S``: every time-interval set lies inside ``S`` (its vertices satisfy
      every inequality of ``S`` with a small slack; ``S`` convex, so the hull does);
    * windowed condition on ``[t0, t1]``: the time-interval sets of the periods whose
      interior meets the window and the time-point sets of the instants in it lie
      inside the region (``inside``) or do not meet it (``avoid``);
    * nonlinear constraint ``g <= 0``: its interval extension over the bounding box of
      every time-interval set is ``<= 0`` (a box check), or, where the flowpipe records the
      period's Taylor models (:meth:`Flowpipe.models`), ``g`` in Taylor-model arithmetic on
      each of them bounds ``<= 0`` (:func:`_constraint_holds`);
    * goal: some time-point set at an allowed instant lies inside ``X_g``.

    Tighter enclosures, where the flowpipe records them (:func:`_period_holds`): a period
    whose set fails a check of the first three kinds passes when each of its pieces' sets
    (:attr:`ReachSet.pieces`) passes, or, piece by piece, when its flow model (a Taylor model
    in the state's and time's variables that encloses every state of the piece) does: every
    inequality of a convex region bounded by branch and bound on the model (inside), or one
    of them bounded past its face (avoid).  An instant's set likewise falls back on its
    state model (:meth:`Flowpipe.point_model`).

    Sets missing because the flowpipe stopped early prove nothing.
    """
    from ..problem import INSIDE
    from ..sets import contains, intersects

    period, H = problem.system.period, problem.horizon
    point_sets = flowpipe.time_point_sets
    Hc = flowpipe.horizon

    def period_ok(k, test, test_models):
        return k < Hc and _period_holds(flowpipe, k, test, test_models)

    def instant_ok(k, test, test_models):
        if k >= len(point_sets):
            return False
        if test(point_sets[k]):
            return True
        model = flowpipe.point_model(k)
        return model is not None and test_models([model])

    out = []
    if problem.unsafe is not None:
        X_u = problem.unsafe
        k = next((k for k in range(H) if not period_ok(k, lambda s: not intersects(s, X_u), lambda ms: _models_miss(X_u, ms))),
                 None)
        out.append(("avoid", k, "period"))
    if problem.safe is not None:
        S = problem.safe
        k = next((k for k in range(H) if not period_ok(k, lambda s: contains(S, s, _margin(s)), lambda ms: _models_inside(S, ms))),
                 None)
        out.append(("stay-inside", k, "period"))
    for i, c in enumerate(problem.conditions):
        def ok(s, c=c):
            return contains(c.region, s, _margin(s)) if c.kind == INSIDE else not intersects(s, c.region)

        def ok_models(ms, c=c):
            return _models_inside(c.region, ms) if c.kind == INSIDE else _models_miss(c.region, ms)

        bad_p = next((k for k in c.periods(period, H) if not period_ok(k, ok, ok_models)), None)
        bad_i = next((k for k in c.instants(period, H) if not instant_ok(k, ok, ok_models)), None)
        if bad_p is not None and (bad_i is None or bad_p < bad_i):
            out.append((f"condition {i} ({c.describe()})", bad_p, "period"))
        else:
            out.append((f"condition {i} ({c.describe()})", bad_i, "instant"))
    for i, con in enumerate(problem.constraints):
        k = next((k for k in range(H) if k >= Hc or not _constraint_holds(con, flowpipe.time_interval_sets[k], flowpipe.models(k))),
                 None)
        out.append((f"constraint {i} ({con.name})", k, "period"))
    if problem.goal is not None:
        X_g = problem.goal
        g = next((k for k in problem.goal_steps()
                  if instant_ok(k, lambda s: contains(X_g, s, _margin(s)), lambda ms: _models_inside(X_g, ms))), None)
        out.append(("goal", None if g is not None else -1, str(g)))
    return out


def decide_property(problem, flowpipe: Flowpipe, find_counterexample, stop_reason: str = "") -> Verdict:
    """The verdict for any property kind (:class:`engine.problem.ReachAvoidProblem`, not ``classic``).

    ``proved`` when :func:`check_parts` proves every part over the whole horizon;
    else ``violated`` when ``find_counterexample()`` returns a densely simulated run
    ``(x0, what, t, x_t)`` that violates some part (:func:`engine.simulate.property_miss`);
    else ``unknown`` with the first part the sets do not prove.  ``unsafe_step`` is the
    first period whose set fails a safety part (the complement of a safe set is
    unsafe), ``goal_step`` the first allowed instant whose set lies inside the goal.
    """
    period, H = problem.system.period, problem.horizon
    parts = check_parts(problem, flowpipe)
    goal_step = None
    for name, k, where in parts:
        if name == "goal" and k is None:
            goal_step = int(where)
    fails = [(name, k, where) for name, k, where in parts if k is not None]
    safety_steps = [k for name, k, where in fails if name != "goal" and where == "period"]
    steps = {"goal_step": goal_step, "unsafe_step": min(safety_steps) if safety_steps else None}
    computed = flowpipe.horizon
    if not fails and computed == H:
        return Verdict(PROVED, f"proved ({problem.kind}) over {H} periods: every part holds on the flowpipe's sets", **steps)
    found = find_counterexample() if find_counterexample is not None else None
    if found is not None:
        x0, what, t, xt = found
        return Verdict(VIOLATED, (
            f"counterexample: the trajectory from x0 = {np.array2string(np.asarray(x0), precision=6)} "
            f"{what} at t = {t:.4g} (x = {np.array2string(np.asarray(xt), precision=6)})"
        ), np.asarray(x0), **steps)
    if computed < H:
        return Verdict(UNKNOWN, (stop_reason or f"the flowpipe stops after period {computed} of {H}") + "; no counterexample found", **steps)
    name, k, where = fails[0]
    if name == "goal":
        why = "no time-point set at an allowed instant lies inside the goal"
    elif where == "period":
        why = f"the time-interval set of period {k} (t in [{k * period:.4g}, {(k + 1) * period:.4g}]) does not satisfy the {name} part"
    else:
        why = f"the time-point set at t = {k * period:.4g} does not satisfy the {name} part"
    return Verdict(UNKNOWN, why + "; no counterexample found", **steps)
