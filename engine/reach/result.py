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
    "JSON_SCHEMA",
    "set_to_json",
    "model_to_json",
]


JSON_SCHEMA = 3
"""Version of ``vitl verify --json``'s keys (:meth:`Flowpipe.to_json`'s and the command's, the README's
table): 1 had the vertex lists only, 2 no ``split``."""

VERTEX_DIMENSION = 4
"""States up to which the JSON carries every set's vertex list by default (the hull's vertices grow
exponentially with the dimension: 6 states, thousands a set; ``--vertices`` asks for them anyway)."""

HULL_DIMENSION = 4
"""States up to which a set's H-representation is its hull's facets (Qhull on a 5-state set of 2,048
points took 2.2 s and gave 21,022 facets, on a 6-state one of 8,192 points 155 s and 406,674); above,
the rows of its bounding box, unless its hull is built anyway (``--vertices``)."""


def set_to_json(s, hull: bool | None = None) -> dict:
    """A set as its box and a sound H-representation: ``{"lo", "hi", "A", "b", "halfspaces"}``.

    Every point of the set satisfies ``lo <= x <= hi`` and ``A x <= b`` (rows of unit norm).
    ``halfspaces`` says where the rows come from: ``"hull"``, the facets of the set's sound hull
    (:func:`engine.sets.sound_hull`; facets Qhull split into simplices merged back, each offset
    raised over the set's points, :meth:`engine.sets.Polytope.covering_halfspaces`), or ``"box"``,
    the bounding box's 2n rows (exact when the set is a box: above 8 states every enclosure is).
    ``hull`` None: the hull where it is cheap (at most :data:`HULL_DIMENSION` states).
    """
    n = s.dim
    eye = np.eye(n)
    if not isinstance(s, Polytope):  # a Box: exact
        A, b = s.halfspaces()
        return {"lo": s.lo.tolist(), "hi": s.hi.tolist(), "A": A.tolist(), "b": b.tolist(), "halfspaces": "box"}
    Abox, bbox = s.covering_halfspaces(np.vstack([eye, -eye]))
    lo, hi = -bbox[n:], bbox[:n]
    if hull is None:
        hull = n <= HULL_DIMENSION
    if hull:
        Ah = s.halfspaces()[0]
        # Qhull's facets are simplices: a facet of 2^k vertices comes as many rows of one normal
        _, first = np.unique(np.round(Ah * 1e9), axis=0, return_index=True)
        A, b = s.covering_halfspaces(Ah[np.sort(first)])
    else:
        A, b = Abox, bbox
    return {"lo": lo.tolist(), "hi": hi.tolist(), "A": A.tolist(), "b": b.tolist(), "halfspaces": "hull" if hull else "box"}


def model_to_json(t) -> dict:
    """A Taylor model (:class:`engine.arith.taylor.TM` of shape (n,)) as JSON: the state lies in
    ``sum_j coefficients[i][j] * prod_v z_v ** exponents[j][v] + [remainder[i][0], remainder[i][1]]``
    for some ``z`` of the model's domain: ``variables - time`` of them in [-1, 1] (the initial
    set's coordinates, then symbols of carried remainders), the last in [0, ``h``] when ``time``."""
    sp = t.space
    return {
        "variables": int(sp.n_vars),
        "time": sp.h is not None,
        "h": sp.h,
        "order": int(sp.order),
        "exponents": sp.exps.tolist(),
        "coefficients": np.asarray(t.c).tolist(),
        "remainder": np.stack([np.asarray(t.rem.lo), np.asarray(t.rem.hi)], axis=-1).tolist(),
    }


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
        if self.initial_model is None and all(not r.models and r.point_model is None for r in self.reach_sets):
            return self
        return Flowpipe(self.time_point_sets, self.time_interval_sets, self.controls, self.period, self.meets_unsafe,
                        tuple(r.without_models() for r in self.reach_sets))

    def to_json(self, vertices: bool | None = None, models: bool = False) -> dict:
        """The sets as JSON (schema :data:`JSON_SCHEMA`, the README's table): every set as its box and
        an H-representation (:func:`set_to_json`); the vertex lists too where ``vertices`` (None: for
        at most :data:`VERTEX_DIMENSION` states), the Taylor models with ``models``
        (:func:`model_to_json`, one list per period, one model per piece)."""
        n = self.time_point_sets[0].dim
        if vertices is None:
            vertices = n <= VERTEX_DIMENSION
        hull = True if vertices else None  # the hull is built for the vertices: its facets come free
        out = {
            "schema": JSON_SCHEMA,
            "dimension": n,
            "period": self.period,
            "horizon": self.horizon,
            "controls": self.controls.tolist(),
            "time_point_enclosures": [set_to_json(s, hull) for s in self.time_point_sets],
            "time_interval_enclosures": [set_to_json(s, hull) for s in self.time_interval_sets],
            "vertices": bool(vertices),
        }
        if vertices:
            out["time_point_sets"] = [s.vertices().tolist() for s in self.time_point_sets]
            out["time_interval_sets"] = [s.vertices().tolist() for s in self.time_interval_sets]
        if models:
            out["models"] = [[model_to_json(m) for m in self.models(k)] for k in range(self.horizon)]
        return out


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
    def group(self) -> str:
        """``proved``, ``violated`` or ``unknown`` whatever the word (:func:`verdict_group`)."""
        return verdict_group(self.kind)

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

    def to_json(self, vertices: bool | None = None, models: bool = False) -> dict:
        """The ``vitl verify --json`` object: verdict, reason and the sets (:meth:`Flowpipe.to_json`)."""
        return {**self.verdict.to_json(), **self.flowpipe.to_json(vertices, models)}


def decide(period: float, horizon: int, computed: int, unsafe_step, goal_step, find_counterexample, stop_reason: str = "") -> Verdict:
    """The verdict from what a verifier found (shared by all verifiers).

    ``computed`` periods of ``horizon`` were enclosed (fewer when the flowpipe stopped,
    with ``stop_reason``); ``find_counterexample()`` returns ``(x0, t)`` or None and is
    only called when some time-interval set meets the unsafe set (None: no search).
    """
    steps = {"goal_step": goal_step, "unsafe_step": unsafe_step}
    if unsafe_step is None and goal_step is not None and computed == horizon:
        return Verdict(REACH_AVOID, (
            f"proved: no time-interval set meets the unsafe set over {horizon} periods, "
            f"and every state is in the goal at step {goal_step} (t = {goal_step * period:.4g})"
        ), **steps)
    if unsafe_step is not None:
        found = find_counterexample() if find_counterexample is not None else None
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
    else ``unknown``.  The one place goal counterexamples become verdicts: with an unsafe
    set, ``find_goal_counterexample`` (None: no search) is called only where the sets are
    safe over the whole horizon and no allowed instant's set lies inside the goal, and its
    run makes the verdict ``violated`` (``t``, ``x_t``: the run's nearest approach); the
    verifiers pass None there (learning verifies such controllers at every iteration and
    needs no search), the automatic strategy a search at its ladder's end.
    """
    period, H = problem.system.period, problem.horizon
    avoid = problem.unsafe is not None
    if avoid:
        verdict = decide(period, H, computed, unsafe_step, goal_step, find_counterexample, stop_reason)
        if verdict.kind != UNKNOWN or unsafe_step is not None or computed < H:
            return verdict  # proved, unsafe, or a set that meets X_u or stopped: no goal to miss yet
    else:
        steps = problem.goal_steps()
        when = "after the last period" if (steps.start == steps.stop - 1 == H) else f"at step {goal_step}"
        if goal_step is not None and computed == H:
            return Verdict(REACHED, f"proved: every state is in the goal {when} (step {goal_step}, t = {goal_step * period:.4g})",
                           goal_step=goal_step)
    found = find_goal_counterexample() if find_goal_counterexample is not None else None
    if found is not None:
        x0, t, xt = found
        start, at = np.array2string(np.asarray(x0), precision=6), np.array2string(np.asarray(xt), precision=6)
        why = (f"safe over {H} periods, but the trajectory from x0 = {start} is outside the goal at every allowed "
               f"instant (nearest at t = {t:.4g}, x = {at})") if avoid else (
               f"the trajectory from x0 = {start} is outside the goal at t = {t:.4g} (x = {at})")
        return Verdict(VIOLATED, f"counterexample: {why}", np.asarray(x0), goal_step=goal_step)
    if avoid:
        return verdict
    if computed < H:
        return Verdict(UNKNOWN, stop_reason or f"the flowpipe stops after period {computed} of {H}", goal_step=goal_step)
    return Verdict(UNKNOWN, "no time-point set at an allowed instant lies inside the goal; no counterexample found", goal_step=goal_step)


def check_parts(problem, flowpipe: Flowpipe) -> list[tuple[str, int | None, str]]:
    """Each part of ``problem``'s property checked on the flowpipe's sets (soundly): ``(label, step,
    where)`` per part (:meth:`engine.properties.Part.check`), ``step`` None when the enclosures
    prove it, else the first period (or instant) whose enclosure does not; the goal's ``where`` is
    the first allowed instant whose set lies inside the goal.  Each part tries the period's set,
    then its pieces' sets, then their Taylor models (:func:`engine.properties.period_holds`); sets
    missing because the flowpipe stopped early prove nothing."""
    return [(part.label,) + tuple(part.check(problem, flowpipe)) for part in problem.parts]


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
    checked = list(zip(problem.parts, check_parts(problem, flowpipe)))
    goal_step = next((int(where) for part, (name, k, where) in checked if not part.safety and k is None), None)
    fails = [(part, name, k, where) for part, (name, k, where) in checked if k is not None]
    safety_steps = [k for part, name, k, where in fails if part.safety and where == "period"]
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
    part, name, k, where = fails[0]
    if not part.safety:
        why = "no time-point set at an allowed instant lies inside the goal"
    elif where == "period":
        why = f"the time-interval set of period {k} (t in [{k * period:.4g}, {(k + 1) * period:.4g}]) does not satisfy the {name} part"
    else:
        why = f"the time-point set at t = {k * period:.4g} does not satisfy the {name} part"
    return Verdict(UNKNOWN, why + "; no counterexample found", **steps)
