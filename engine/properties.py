"""Property parts: each kind of conjunct of a property is one class, and everything that reads a
property (the verifiers' checks, the falsifiers, the simulator's rates, both metrics, the figures)
asks the parts.

A :class:`engine.problem.ReachAvoidProblem` lists its parts (:attr:`~engine.problem.ReachAvoidProblem.parts`):
:class:`Avoid` (an unsafe set), :class:`StayInside` (a safe set), :class:`Window` (a set
condition over a time window, a :class:`Condition`), :class:`Bound` (a nonlinear constraint
``g(x) <= 0``, a :class:`Constraint`) and :class:`Reach` (the goal), then any further parts the
problem was given (``extra_parts``).  A part of a safety kind (all but the goal) answers:

* ``check(problem, flowpipe)``: the first period or instant whose enclosure it cannot prove, or
  None (sound: every test is an implication from an enclosure to all its states; tighter
  enclosures tried in turn: the period's set, its pieces' sets, their Taylor models);
* ``slack(problem, X, times)``: a signed margin per state, positive where the part holds (a
  lower bound on how far the state is from violating it), ``+inf`` where the part does not
  apply (outside its window); the falsifiers rank candidates by it, dense runs confirm a
  violation by it (:meth:`Part.violated`), the rates count runs by it (:meth:`Part.rate_bad`);
* its depth for both metrics (:meth:`Part.set_term` on the flowpipe, :meth:`Part.run_term` on runs,
  :meth:`Part.transport_term` on pushed samples for the Wasserstein metric);
* ``regions()``: the sets to draw, with their time windows, and ``level_regions()`` what is forbidden
  but is no set (a constraint's ``g(x) > 0``, drawn on a slice); ``label`` and ``describe()`` for reasons.

A new kind is a subclass and one line, ``PART_KINDS["name"] = Class`` (or the :func:`part_kind`
decorator): its ``slack`` and ``holds_on`` are all a verifier, the simulator and the metrics need
(the rest has defaults built from them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, ClassVar

import numpy as np
from numpy.typing import NDArray

from .sets import AnySet, Box, HalfSpace, contains, distance, intersects

Array = NDArray[np.float64]

__all__ = ["Part", "Avoid", "StayInside", "Window", "Bound", "Reach", "Condition", "Constraint", "ProblemError",
           "PART_KINDS", "part_kind", "INSIDE", "AVOID", "outside_depth", "transport_slack"]

INSIDE = "inside"
AVOID = "avoid"
GOAL_ANY_STEP = "any-step"
GOAL_LAST_STEP = "last-step"
_TIME_TOL = 1e-9


class ProblemError(ValueError):
    """The problem data are inconsistent (dimensions, empty or unbounded sets)."""


def outside_depth(region, x) -> Array:
    """``max_i (a_i . x - b_i)`` over the region's inequalities with unit-norm rows (shape ``x.shape[:-1]``).

    Positive outside (a lower bound on the distance to the region), negative inside
    (minus the distance to its boundary for a box or a half-space).
    """
    A, b = region.halfspaces()
    if isinstance(region, HalfSpace):
        norm = np.linalg.norm(region.a)
        A, b = A / norm, b / norm
    return (np.asarray(x, dtype=float) @ A.T - b).max(axis=-1)


def _describe_set(s) -> str:
    if isinstance(s, Box):
        return "the box " + " x ".join(f"[{lo:g}, {hi:g}]" for lo, hi in zip(s.lo, s.hi))
    if isinstance(s, HalfSpace):
        return f"the half-space {s.a.tolist()} . x <= {s.b:g}"
    return f"a polytope of {len(s.vertices())} vertices"


@dataclass(frozen=True)
class Condition:
    """A set condition active over the time window ``start <= t <= end`` (seconds).

    ``kind="inside"``: ``phi(x0, t) in region`` for every such ``t`` (Single Pendulum:
    ``x1 in [0, 1]`` for ``t in [0.5, 1]``); ``kind="avoid"``: ``phi(x0, t) not in
    region`` for every such ``t``.  ``region`` may be unbounded (a half-space).
    """

    kind: str
    region: AnySet
    start: float
    end: float

    def __post_init__(self):
        if self.kind not in (INSIDE, AVOID):
            raise ProblemError(f"condition kind must be {INSIDE!r} or {AVOID!r}, got {self.kind!r}")
        if not (math.isfinite(self.start) and math.isfinite(self.end) and 0.0 <= self.start <= self.end):
            raise ProblemError(f"condition window must be 0 <= start <= end (seconds), got [{self.start}, {self.end}]")

    def periods(self, period: float, horizon: int) -> list[int]:
        """Control periods ``k`` whose open interval ``(k p, (k+1) p)`` meets the window.

        Their time-interval sets must satisfy the condition; the window's end points on
        the sampling grid are covered by :meth:`instants` (time-point sets), so a window
        that starts or ends on a sampling instant does not drag in the neighbouring period.
        """
        tol = _TIME_TOL * period
        return [k for k in range(horizon) if k * period < self.end - tol and (k + 1) * period > self.start + tol]

    def instants(self, period: float, horizon: int) -> list[int]:
        """Sampling instants ``k`` (``0..horizon``) with ``start <= k p <= end``."""
        tol = _TIME_TOL * period
        return [k for k in range(horizon + 1) if self.start - tol <= k * period <= self.end + tol]

    def active(self, times):
        """Mask of the ``times`` (seconds, an array) inside the window."""
        t = np.asarray(times, dtype=float)
        tol = _TIME_TOL * max(1.0, abs(float(self.end)))
        return (t >= self.start - tol) & (t <= self.end + tol)

    def describe(self) -> str:
        return f"{'inside' if self.kind == INSIDE else 'outside'} {_describe_set(self.region)} for t in [{self.start:g}, {self.end:g}]"


@dataclass(frozen=True)
class Constraint:
    """A nonlinear constraint ``g(x) <= 0`` at all times (Docking's speed limit).

    ``g(x, ops)`` is written like a dynamics function (``x[..., i]``, ``ops.sqrt``...)
    and returns one value per state.  Simulation evaluates it on floats; the verifier
    first on intervals over the bounding box of each time-interval set (interval
    arithmetic with outward rounding, :mod:`engine.arith.interval`), which encloses
    its range there, and where that fails on the period's Taylor models (``g`` in
    Taylor-model arithmetic, then its range bound: it keeps the dependence between
    the states that the box loses; :meth:`Bound.check`).

    ``g_models`` (optional) is a form with the same sign as ``g`` at every state, used
    on Taylor models in place of ``g`` where ``g``'s own form cannot be expanded
    (``sqrt`` of a model whose range reaches 0: Docking's speed ``|v|`` with ``v``
    around 0, compared squared).  The scene states why the signs agree.
    """

    g: object
    name: str = "g(x) <= 0"
    g_models: object = None

    def __post_init__(self):
        if not callable(self.g):
            raise ProblemError("a constraint needs a function g(x, ops)")
        if self.g_models is not None and not callable(self.g_models):
            raise ProblemError("g_models must be a function g(x, ops) (or None)")


# ---------------------------------------------------------------------------------------------
# checks of one enclosure (sets and Taylor models), shared by the parts


def _margin(s) -> float:
    """Slack kept to a region's faces: the enclosures' vertices are float sums."""
    return 1e-10 * (1.0 + float(np.abs(s.points).max()))


def _rows(region):
    """``region``'s inequalities ``A x <= b`` (a half-space's normalised as :func:`engine.sets.contains` does)."""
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


def models_inside(region, models) -> bool:
    """Every state of every model lies in the convex ``region``: on each model every inequality
    ``a . x <= b`` of the region bounded below ``b`` (:func:`_face_ranges`)."""
    try:
        with np.errstate(over="raise", invalid="raise"):
            return all(hi <= bi for tm in models for bi, lo, hi in _face_ranges(region, tm))
    except FloatingPointError:
        return False


def models_miss(region, models) -> bool:
    """No state of any model lies in the convex ``region``: on each model some inequality of the
    region is violated by every state (its ``a . x`` bounded below above ``b``, :func:`_face_ranges`)."""
    try:
        with np.errstate(over="raise", invalid="raise"):
            return all(any(lo > bi for bi, lo, hi in _face_ranges(region, tm)) for tm in models)
    except FloatingPointError:
        return False


def constraint_holds(con: Constraint, s, models=()) -> bool:
    """``g <= 0`` over a time-interval set: on its bounding box, else on its Taylor models.

    Box check: ``g``'s interval extension (outward rounded) over the bounding box of
    ``s`` encloses ``g``'s range on every state of ``s``.  Model check (the period's flow
    models ``x(xi, tau)``, one per piece, which together enclose every state of the period):
    ``g`` evaluated in Taylor-model arithmetic gives a model ``g(x(xi, tau)) in p_g(xi, tau) + I_g``
    for every point of the domain and every member of the remainder, so the interval bound of
    ``p_g + I_g`` over the domain encloses ``g`` on every state the period can reach; it keeps
    the dependence between the states (Docking's speed against its distance), which the box
    loses (``con.g_models``, a form of the same sign, is used there when given); where its
    monomial-by-monomial range does not settle it, the polynomial is bounded by branch and bound
    (:meth:`engine.arith.taylor.TM.tight_range`).  Either bound ``<= 0`` proves the part; a model
    that ``g`` cannot be evaluated on (a ``sqrt`` or divisor whose argument's range reaches 0)
    proves nothing.
    """
    from .arith.interval import Interval
    from .arith.ops import INTERVAL_OPS

    lo, hi = s.bounds()
    val = con.g(Interval(lo, hi), INTERVAL_OPS)
    if bool(np.all(np.asarray(val.hi) <= 0.0)):
        return True
    return bool(models) and all(_constraint_holds_on_model(con, tm) for tm in models)


def _constraint_holds_on_model(con: Constraint, tm) -> bool:
    """``g <= 0`` over the whole domain of the Taylor model ``tm`` (see :func:`constraint_holds`)."""
    from .arith.taylor import TM_OPS

    try:
        with np.errstate(over="raise", invalid="raise"):
            g = (con.g_models or con.g)(tm, TM_OPS)
            val = g.range()
            if not (np.all(np.isfinite(val.hi)) and np.all(val.hi <= 0.0)):
                val = g.tight_range()  # the polynomial bounded cell by cell (branch and bound)
    except (ValueError, ZeroDivisionError, FloatingPointError):
        return False
    return bool(np.all(np.isfinite(val.hi)) and np.all(val.hi <= 0.0))


def period_holds(fp, k: int, test, test_models) -> bool:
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


def instant_holds(fp, k: int, test, test_models) -> bool:
    """Whether the states at instant ``k`` pass ``test``: its set, else its state model."""
    if k >= len(fp.time_point_sets):
        return False
    if test(fp.time_point_sets[k]):
        return True
    model = fp.point_model(k)
    return model is not None and test_models is not None and test_models([model])


# ---------------------------------------------------------------------------------------------
# per-point depths for the metrics


def signed_square(d: float) -> float:
    return float(d * abs(d))


def _distance_to(region, x: np.ndarray) -> np.ndarray:
    """Per point of ``x`` (N, n): its Euclidean distance to ``region`` (exact for a box, a lower bound else)."""
    if isinstance(region, Box):
        return np.linalg.norm(np.maximum(0.0, np.maximum(region.lo - x, x - region.hi)), axis=-1)
    return np.maximum(0.0, outside_depth(region, x))


def _depth_inside(region, x: np.ndarray) -> np.ndarray:
    """Per point: its distance to the complement of the convex ``region`` (0 outside it)."""
    return np.maximum(0.0, -outside_depth(region, x))


def _cost(cost: str):
    if cost not in ("euclidean", "sqeuclidean"):
        raise ValueError(f"unknown ground cost {cost!r}")
    return (lambda d: d**2) if cost == "sqeuclidean" else (lambda d: d)


def transport_slack(x: np.ndarray, region, cost: str = "euclidean", inside: bool = True) -> float:
    """The signed transport between the uniform measure on the points ``x`` (N, n) and the
    distributions on the violating side of ``region`` (:mod:`engine.metrics`, "Beyond").

    ``inside=True``: the points must be in ``region`` (a safe set, an ``inside`` condition);
    ``False``: they must stay out of it (an ``avoid`` condition).  Positive iff every point
    is on the right side (strictly: a point on the boundary counts as violating).
    """
    c = _cost(cost)
    out_d, in_d = _distance_to(region, x), _depth_inside(region, x)
    good, bad = (in_d, out_d) if inside else (out_d, in_d)
    if np.any(good <= 0):
        return -float(np.mean(c(bad)))
    return float(np.mean(c(good)))


def slack_transport(slack: np.ndarray, cost: str) -> float:
    """The transport term of a part given by per-point slacks (a constraint's ``-g(x_i)``): the mean
    cost of the slacks when all are positive, else minus the mean cost of the violations."""
    c = _cost(cost)
    if not np.all(slack > 0):
        return -float(np.mean(c(np.maximum(0.0, np.nan_to_num(-slack, nan=np.inf)))))
    return float(np.mean(c(slack)))


# ---------------------------------------------------------------------------------------------
# the parts

PART_KINDS: dict[str, type] = {}
"""Kind name -> part class: the registry a new kind is added to (one line, or :func:`part_kind`)."""


def part_kind(name: str):
    """Class decorator: register a part class under ``name`` (its ``kind``)."""

    def register(cls):
        cls.kind = name
        PART_KINDS[name] = cls
        return cls

    return register


class Part:
    """One conjunct of a property (module docstring).  Subclasses give ``label``, ``holds_on`` (and
    optionally ``holds_on_models``), ``slack``; the rest follows from them and may be refined."""

    kind: ClassVar[str] = "part"
    safety: ClassVar[bool] = True  # fails at a period or an instant (the goal's part: False)
    closed: ClassVar[bool] = False  # a state on the boundary violates it (a closed region to keep out of)

    @property
    def label(self) -> str:
        return self.kind

    def describe(self) -> str:
        return self.label

    @property
    def what(self) -> str:
        """How a run that violates the part is described (``"... at t = 1.5"``)."""
        return f"violates {self.label}"

    # -- which periods and instants the part constrains (all periods by default)
    def periods(self, problem) -> list[int]:
        return list(range(problem.horizon))

    def instants(self, problem) -> list[int]:
        return []

    # -- the proof
    def holds_on(self, s) -> bool:
        """Every state of the set ``s`` satisfies the part (sound)."""
        raise NotImplementedError

    def holds_on_models(self, models) -> bool:
        """Every state of every Taylor model in ``models`` satisfies the part (sound); False when unknown."""
        return False

    def check(self, problem, fp) -> tuple[int | None, str]:
        """The first period (``"period"``) or instant (``"instant"``) whose enclosure does not prove the
        part, or ``(None, ...)``; periods the flowpipe did not reach prove nothing."""
        bad_p = next((k for k in self.periods(problem)
                      if k >= fp.horizon or not period_holds(fp, k, self.holds_on, self.holds_on_models)), None)
        bad_i = next((k for k in self.instants(problem) if not instant_holds(fp, k, self.holds_on, self.holds_on_models)), None)
        if bad_p is not None and (bad_i is None or bad_p < bad_i):
            return bad_p, "period"
        if bad_i is not None:
            return bad_i, "instant"
        return None, "period"

    # -- runs
    def slack(self, problem, X: Array, times: Array) -> Array:
        """Per state of ``X`` (..., T, n) at ``times`` (T,): its signed margin (module docstring)."""
        raise NotImplementedError

    def violated(self, problem, X: Array, times: Array, margin) -> NDArray[np.bool_]:
        """States that violate the part by more than ``margin`` (what a dense run confirms)."""
        return self.slack(problem, X, times) < -margin

    def rate_bad(self, problem, X: Array, times: Array) -> NDArray[np.bool_]:
        """States counted as violating by the simulated rates."""
        s = self.slack(problem, X, times)
        return s <= 0 if self.closed else s < 0

    def score(self, problem, images: Array) -> Array | None:
        """Per sample: how deep its images at the sampling instants (steps, N, n) go into a violation
        (the falsifiers try the deepest first), or None where the part ranks nothing."""
        times = np.arange(len(images)) * problem.system.period
        s = self.slack(problem, np.swapaxes(images, 0, 1), times)  # (N, steps)
        with np.errstate(invalid="ignore"):
            return (-s).max(axis=1)

    # -- metrics
    def _constrained_sets(self, problem, fp) -> list:
        sets = [fp.time_interval_sets[k] for k in self.periods(problem) if k < fp.horizon]
        return sets + [fp.time_point_sets[k] for k in self.instants(problem) if k < len(fp.time_point_sets)]

    def set_term(self, problem, fp) -> float | None:
        """The geometric metric's term: ``s |s|`` of the smallest slack over the vertices of the sets
        the part constrains (None when it constrains none the flowpipe reached)."""
        sets = self._constrained_sets(problem, fp) or ([fp.time_point_sets[0]] if self.periods(problem) else [])
        if not sets:
            return None
        with np.errstate(invalid="ignore", over="ignore"):
            pts = np.concatenate([s.points for s in sets])
            return signed_square(float(np.nanmin(self.slack(problem, pts[None], np.zeros(len(pts))))))

    def run_term(self, problem, states: Array, times: Array) -> float | None:
        """The term of simulated runs ``states`` (N, T, n) at ``times``: ``s |s|`` of the smallest slack."""
        s = self.slack(problem, states, times)
        if not np.any(np.isfinite(s)):
            return None
        return signed_square(float(np.nanmin(s)))

    def transport_samples(self, problem, n: int, seed: int):
        """Fixed samples of a region the Wasserstein term transports to (None: the term uses slacks)."""
        return None

    def transport_term(self, problem, r: Array, cost: str, samples, nearest: Callable) -> float | None:
        """The Wasserstein metric's term from the pushed samples ``r`` (steps, N, n): by default the
        slack transport (:func:`slack_transport`) at the worst instant."""
        times = np.arange(len(r)) * problem.system.period
        with np.errstate(invalid="ignore", over="ignore"):
            s = self.slack(problem, np.swapaxes(r, 0, 1), times)  # (N, steps)
            ks = [k for k in range(s.shape[1]) if np.any(np.isfinite(s[:, k]))]
            return min((slack_transport(s[:, k], cost) for k in ks), default=None)

    # -- drawing
    def regions(self) -> list[tuple[str, object, tuple[float, float] | None]]:
        """``(name, set, time window or None)`` to draw; a part with no set to draw gives none."""
        return []

    def level_regions(self) -> list[tuple[str, Callable]]:
        """What the part forbids that is not a set: ``(name, h)``, ``h(X)`` one value per state of
        ``X`` (..., n), positive exactly where a state violates the part (a constraint's ``g``); drawn
        as the region ``h > 0`` of a 2-D slice (:func:`engine.geometry.slice_grid`).  None by default."""
        return []


@part_kind("avoid")
@dataclass(frozen=True, eq=False)
class Avoid(Part):
    """Never in the unsafe set ``region`` (closed: its boundary is unsafe)."""

    region: AnySet
    closed: ClassVar[bool] = True
    what: ClassVar[str] = "enters the unsafe set"

    @property
    def label(self) -> str:
        return "avoid"

    def holds_on(self, s) -> bool:
        return not intersects(s, self.region)

    def holds_on_models(self, models) -> bool:
        return models_miss(self.region, models)

    def slack(self, problem, X, times):
        return outside_depth(self.region, X)

    def rate_bad(self, problem, X, times):
        return self.region.contains_points(X)

    def set_term(self, problem, fp):
        return None  # the metric's own d_u (overlap, else distance: engine.metrics)

    def transport_samples(self, problem, n, seed):
        return None if problem.unsafe_bounded is None else problem.unsafe_bounded.sample(n, seed=seed + 2)

    def transport_term(self, problem, r, cost, samples, nearest):
        return None if samples is None else nearest(r, samples)

    def regions(self):
        return [("unsafe", self.region, None)]


@part_kind("stay-inside")
@dataclass(frozen=True, eq=False)
class StayInside(Part):
    """Always in the safe set ``region`` (its complement is an unbounded unsafe set)."""

    region: AnySet
    what: ClassVar[str] = "leaves the safe set"

    @property
    def label(self) -> str:
        return "stay-inside"

    def holds_on(self, s) -> bool:
        return contains(self.region, s, _margin(s))

    def holds_on_models(self, models) -> bool:
        return models_inside(self.region, models)

    def slack(self, problem, X, times):
        return -outside_depth(self.region, X)

    def set_term(self, problem, fp):
        tube = fp.time_interval_sets or fp.time_point_sets[:1]
        return signed_square(min(float((-outside_depth(self.region, s.points)).min()) for s in tube))

    def transport_term(self, problem, r, cost, samples, nearest):
        return min(transport_slack(rk, self.region, cost) for rk in r)

    def regions(self):
        return [("safe", self.region, None)]


@part_kind("window")
@dataclass(frozen=True, eq=False)
class Window(Part):
    """Condition ``index`` of the problem (:class:`Condition`): inside or outside a region over a time window."""

    condition: Condition
    index: int = 0

    @property
    def label(self) -> str:
        return f"condition {self.index} ({self.condition.describe()})"

    @property
    def what(self) -> str:
        return f"is not {self.condition.describe()}"

    @property
    def inside(self) -> bool:
        return self.condition.kind == INSIDE

    @property
    def closed(self) -> bool:  # a region to keep out of is closed
        return not self.inside

    def periods(self, problem):
        return self.condition.periods(problem.system.period, problem.horizon)

    def instants(self, problem):
        return self.condition.instants(problem.system.period, problem.horizon)

    def holds_on(self, s) -> bool:
        c = self.condition
        return contains(c.region, s, _margin(s)) if self.inside else not intersects(s, c.region)

    def holds_on_models(self, models) -> bool:
        c = self.condition
        return models_inside(c.region, models) if self.inside else models_miss(c.region, models)

    def slack(self, problem, X, times):
        d = outside_depth(self.condition.region, X)
        s = -d if self.inside else d
        return np.where(self.condition.active(times), s, np.inf)

    def score(self, problem, images):
        ks = [k for k in self.instants(problem) if k < len(images)]
        if not ks:
            return None
        d = outside_depth(self.condition.region, images[ks])
        return (d if self.inside else -d).max(axis=0)

    def set_term(self, problem, fp):
        sets = self._constrained_sets(problem, fp)
        if not sets:
            return None
        region = self.condition.region
        if self.inside:
            return signed_square(min(float((-outside_depth(region, s.points)).min()) for s in sets))
        return signed_square(max(0.0, min(distance(s, region) for s in sets)))

    def transport_samples(self, problem, n, seed):
        region = self.condition.region
        return None if self.inside or not region.bounded else region.sample(n, seed=seed + 3 + self.index)

    def transport_term(self, problem, r, cost, samples, nearest):
        ks = [k for k in self.instants(problem) if k < len(r)]
        if not ks:
            return None
        if samples is not None:
            return nearest(r[ks], samples)
        return min(transport_slack(r[k], self.condition.region, cost, inside=self.inside) for k in ks)

    def regions(self):
        c = self.condition
        return [(f"condition {self.index} ({c.kind}, t in [{c.start:g}, {c.end:g}])", c.region, (c.start, c.end))]


@part_kind("constraint")
@dataclass(frozen=True, eq=False)
class Bound(Part):
    """Constraint ``index`` of the problem (:class:`Constraint`): ``g(x) <= 0`` at all times."""

    constraint: Constraint
    index: int = 0

    @property
    def label(self) -> str:
        return f"constraint {self.index} ({self.constraint.name})"

    @property
    def what(self) -> str:
        return f"violates the constraint {self.constraint.name}"

    def holds_on(self, s) -> bool:
        return constraint_holds(self.constraint, s)

    def check(self, problem, fp):
        # the box of the period's set, else every one of its models (constraint_holds)
        k = next((k for k in range(problem.horizon)
                  if k >= fp.horizon or not constraint_holds(self.constraint, fp.time_interval_sets[k], fp.models(k))), None)
        return k, "period"

    def slack(self, problem, X, times):
        from .arith.ops import FLOAT_OPS

        return -self.constraint.g(X, FLOAT_OPS)

    def set_term(self, problem, fp):
        from .arith.ops import FLOAT_OPS

        tube = fp.time_interval_sets or fp.time_point_sets[:1]
        with np.errstate(invalid="ignore", over="ignore"):
            worst = max(float(np.nanmax(self.constraint.g(s.points, FLOAT_OPS))) for s in tube)
        return signed_square(-worst)

    def transport_term(self, problem, r, cost, samples, nearest):
        from .arith.ops import FLOAT_OPS

        with np.errstate(invalid="ignore", over="ignore"):
            return min(slack_transport(-self.constraint.g(rk, FLOAT_OPS), cost) for rk in r)

    def level_regions(self):
        from .arith.ops import FLOAT_OPS

        g = self.constraint.g
        return [(f"constraint {self.index} ({self.constraint.name}) violated", lambda X: g(X, FLOAT_OPS))]


@part_kind("reach")
@dataclass(frozen=True, eq=False)
class Reach(Part):
    """In the goal ``region`` at one of the allowed sampling instants (``problem.goal_steps()``)."""

    region: AnySet
    safety: ClassVar[bool] = False

    @property
    def label(self) -> str:
        return "goal"

    def holds_on(self, s) -> bool:
        return contains(self.region, s, _margin(s))

    def holds_on_models(self, models) -> bool:
        return models_inside(self.region, models)

    def check(self, problem, fp):
        """``(None, "k")`` with ``k`` the first allowed instant whose enclosure lies in the goal, else ``(-1, "None")``."""
        g = next((k for k in problem.goal_steps() if instant_holds(fp, k, self.holds_on, self.holds_on_models)), None)
        return (None if g is not None else -1), str(g)

    def slack(self, problem, X, times):
        return -outside_depth(self.region, X)

    def score(self, problem, images):
        ks = [k for k in problem.goal_steps() if k < len(images)]
        return outside_depth(self.region, images[ks]).min(axis=0) if ks else None

    def misses(self, problem, traj) -> list:
        """Per run: ``(what, t, x_t)`` when it is outside the goal at every allowed instant by more than
        ``1e-9 (1 + |x|)`` (the nearest instant reported), else None."""
        steps = [k for k in problem.goal_steps() if k < traj.samples.shape[1]]
        out: list = [None] * traj.samples.shape[0]
        if not steps:
            return out
        finite = np.all(np.isfinite(traj.states), axis=(1, 2))
        at = traj.samples[:, steps]
        depth = outside_depth(self.region, at)  # (N, S)
        miss = np.all(depth > 1e-9 * (1.0 + np.abs(at).max(axis=2)), axis=1) & finite
        for i in np.flatnonzero(miss):
            j = int(np.argmin(depth[i]))
            out[i] = ("misses the goal at every allowed instant, nearest", float(steps[j] * traj.times[traj.substeps]), at[i, j])
        return out

    def reached(self, problem, traj) -> NDArray[np.bool_]:
        """Per run: in the goal at some recorded state (at the allowed instants for a goal restricted in time)."""
        if problem.goal_at == GOAL_ANY_STEP:
            return np.any(self.region.contains_points(traj.states), axis=1)
        steps = [k for k in problem.goal_steps() if k < traj.samples.shape[1]]
        return np.any(self.region.contains_points(traj.samples[:, steps]), axis=1)

    def set_term(self, problem, fp):
        return None  # the goal is the metric's d_g, not a safety term

    def run_term(self, problem, states, times):
        return None

    def transport_term(self, problem, r, cost, samples, nearest):
        return None

    def regions(self):
        return [("goal", self.region, None)]
