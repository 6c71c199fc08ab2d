"""Taylor-model flowpipes for nonlinear plants under zero-order-hold control (Flow* style).

The state at a sampling instant is a Taylor model ``x(xi) = p(xi) + I`` over the
normalised initial set ``xi in [-1, 1]^n`` (``x0 = c + r * xi``).  Each control
period (docs/design.md, principle 6):

1. the control is a TM ``u(xi)`` of the period's controller ``controller.at(k)``
   (a switched controller changes here): ``K x + b`` for an affine controller, else
   the options' network abstraction (:mod:`engine.abstraction`): by default the
   state's model pushed through the network layer by layer, or the global
   Bernstein approximation ``B(x(xi)) + [-eps, eps]`` of the controller on the box
   enclosing the current set (:mod:`engine.bernstein`);
2. per sub-step of length ``h``, Picard iteration builds the flow polynomial
   ``q(xi, tau) = x(xi) + int_0^tau f(q, u)`` (``order`` iterations reach the order
   in ``tau``); then a remainder ``J`` with ``P(q + J) - q ⊆ J`` is found by
   widening until the Picard operator maps it into itself, and refined by a few
   more applications;
3. ``q + J`` over ``tau in [0, h]`` encloses every state of the sub-step (the
   time-interval set), ``q(xi, h) + J`` is the next start.

Sets to draw and to check come from each model as the intersection of its
interval range (a box) and a parallelotope from its linear part plus a box for
the rest; both are enclosures, so the check may use either.

Symbolic flow (``symbolic_flow``, the default with the layer-wise abstraction's
symbolic remainders).  Boxing remainders wraps them: an interval ``J`` of the state
at an instant is mapped by the next periods' flow, whose rotation (TORA's
oscillator) turns the box and the next box holds the turned one; re-framing
(``reinit``) boxes it in a parallelotope instead, which wraps as much (TORA's first
re-framed set was 2.3 times its model's range).  Instead, the state at a sampling
instant is ``x(xi) + L e``, with symbols ``e in [-1, 1]^s`` that no model holds:

1. the control: the network takes ``x + L e`` with ``L``'s symbols passed through
   every layer (:meth:`engine.abstraction.LayerwiseAbstraction.abstract_with_symbols`;
   an affine controller: ``Lu = K L``): ``u(xi) + Lu e``; its interval remainder
   becomes one new symbol per input (its midpoint into the constant term);
2. per sub-step, the *centre* flowpipe ``q + J`` of ``x`` under ``u`` as above (the
   models' own remainders are rounding only); a true trajectory starts ``d0 = L e``
   from a centre one under a control ``Lu e`` away, and by the mean value theorem
   ``(d, du)`` follows ``z' = A~(tau) z`` with ``A~`` in the interval Jacobian of the
   plant over a box holding both trajectories; :mod:`engine.reach.sensitivity`
   bounds the fundamental matrix, ``Phi(h) in E +- Er``, and ``|d(tau)| <= D`` (valid
   once the box it assumed holds the centre flowpipe plus ``D``, checked);
3. the time-interval set is ``q + J + [-D, D]``; at the sub-step's end the symbols
   move exactly, ``L <- E[:n] (L; Lu)``, and ``Er |(L; Lu)| 1`` plus rounding goes
   into the model's remainder;
4. at the period's end the model's remainder (the flow's ``J``, truncation, the
   sensitivity's error) becomes ``n`` new symbols; past ``max_symbols`` the smallest
   columns of ``L`` are boxed first.

Where no sensitivity is found (a Jacobian that cannot be bounded, a step too long
for the series) the symbols are boxed into the model and the control and the
sub-step is redone, as without the option.  The time-point sets box ``L e``; the
models are never re-framed (their polynomial stays in the first frame).
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, replace

import numpy as np

from ..abstraction import LayerwiseAbstraction, NetworkAbstraction, box_symbols, to_symbols
from ..arith.interval import Interval
from ..arith.taylor import TM, TM_OPS, space
from ..cancel import finished, stage
from ..controllers import controller_at
from ..problem import ReachAvoidProblem
from ..sets import Box, Polytope, contains, intersects
from .enclosure import enclosure, time_pieces
from .falsify import PolynomialPointMap, goal_counterexample, property_counterexample, unsafe_counterexample
from .flow import Diverged, carry_symbols, control_model, control_symbolic, picard, reframe, validate_remainder
from .result import Flowpipe, ReachResult, ReachSet, Verdict, decide_problem, decide_property

__all__ = ["TaylorReachOptions", "PolynomialPointMap", "reach_taylor", "decide_sets"]

REFRAME = 1e-3  # reinit's default: where the flow is not symbolic, re-frame past this fraction


@dataclass(frozen=True)
class TaylorReachOptions:
    """Settings of the Taylor-model verifier.

    order: truncation order of the models (in xi and tau together).
    substeps: integration sub-steps per control period; at least ``ceil(period / max_step)``
        are taken (a model's time variable ranges over ``[0, h]``, which needs ``h <= 1``;
        a scene with a 2 s period validated no remainder at ``h = 1`` and did at 0.5).
    abstraction: how a non-affine controller becomes a TM, an options object with its own
        settings: :class:`engine.abstraction.LayerwiseAbstraction` (layer by layer; ``degree``
        of each activation's polynomial, at most ``order``: a higher degree is capped there,
        the model would truncate its terms anyway; ``symbolic``: the state's and every
        activation's remainder carried as symbols through the following layers, boxed at the
        network's output), :class:`engine.abstraction.BernsteinAbstraction` (one global
        Bernstein polynomial; ``degree`` per state, ``grid`` points per axis for its sampled
        error), or any object with ``abstract(controller, x) -> TM``.
    refine: extra Picard applications to shrink a validated remainder.
    max_widen: attempts to find a contracting remainder before giving up.
    counterexample: search and confirm a counterexample when the unsafe set is met.
    blowup: a set wider than this counts as diverged; the flowpipe stops there.
    reinit: where the flow is not symbolic (``symbolic_flow=False``, or an abstraction that
        passes no symbols), at a sampling instant, when the remainder and nonlinear terms exceed
        this fraction of the linear extent, replace the model by an enclosing parallelotope
        aligned with its linear part (zero remainder).  This stops the wrapping effect of
        interval remainders over long horizons; ``None`` never.  The symbolic flow never
        re-frames: a value other than the default is refused there.
    enclosure_cells: the sets are bounded cell by cell, this many cells per axis of
        the model's domain (at most 64 cells in all; 1: one parallelotope and box).
    cutoff: coefficients with ``|c| * sup|monomial| < cutoff`` are moved into the remainder
        (Flow*'s cutoff) after each Picard polynomial and each time-point model; 0: none.
    symbolic_flow: carry the remainders across control periods as symbols (the module
        docstring, "Symbolic flow"): the state is ``x(xi) + L e``; each period's flow remainder
        and control remainder become new symbols, moved by the flow's rigorous sensitivity
        matrix (:mod:`engine.reach.sensitivity`) and passed through the network's layers,
        instead of boxed into the next model or a re-framed parallelotope (``reinit`` is then
        refused).  Only with an abstraction that passes the symbols through, the layer-wise
        one's symbolic remainders (with boxed ones the symbols would be boxed at the network's
        input every period, and the model, never re-framed, widens faster); with another the
        flow re-frames as with ``False`` (:attr:`uses_symbolic_flow` says which).  ``False``:
        the remainders stay intervals of the model.
    max_symbols: under ``symbolic_flow``, at most this many symbols; past it the smallest
        columns of ``L`` are boxed into the model's remainder (which becomes new symbols).
    time_pieces: each sub-step's flow model is re-expanded on this many equal pieces of its
        time interval (:func:`time_pieces`, the same function on each) and each piece gets its
        own set: a set over ``[0, h]`` bounds the terms in ``tau`` one by one, so where the state
        turns within a sub-step (``-30 tau + 500 tau^2``) it reaches past the states by their
        sum.  The pieces are checked one by one like sub-steps (their union encloses the
        period); the period's set is their hull.  Cheap next to a sub-step (no integration).
    model_jacobian: under ``symbolic_flow``, the sensitivity that moves the symbols bounds the
        plant's Jacobian also along the sub-step's flow model and the control's model (in
        Taylor-model arithmetic, :func:`engine.reach.sensitivity.model_jacobian`) and takes the
        intersection with the box's interval Jacobian: the states' and the control's correlation
        through ``xi`` is kept, so the Jacobian's spread, which the sensitivity's error (and the
        symbols' growth) is proportional to, is that over the set rather than over its box
        (Double Pendulum's first sub-step: +-4.4 against +-7.0 for ``d f_3 / d x_1``).  About one
        more evaluation of the plant's derivatives on models a sub-step.  ``False``: the box's
        Jacobian alone.
    """

    order: int = 4
    substeps: int = 1
    abstraction: NetworkAbstraction = LayerwiseAbstraction()
    refine: int = 1
    max_widen: int = 30
    counterexample: bool = True
    blowup: float = 1e3
    reinit: float | None = REFRAME
    enclosure_cells: int = 1
    max_step: float = 0.5
    cutoff: float = 0.0
    symbolic_flow: bool = True
    max_symbols: int = 200
    time_pieces: int = 1
    model_jacobian: bool = False

    def __post_init__(self):
        if self.order < 1 or self.substeps < 1:
            raise ValueError("order and substeps must be >= 1")
        if isinstance(self.time_pieces, bool) or not isinstance(self.time_pieces, (int, np.integer)) or self.time_pieces < 1:
            raise ValueError(f"time_pieces must be an integer >= 1, not {self.time_pieces!r}")
        if self.max_symbols < 1:
            raise ValueError(f"max_symbols must be >= 1, not {self.max_symbols!r}")
        if not (np.isfinite(self.cutoff) and self.cutoff >= 0):
            raise ValueError(f"cutoff must be a finite number >= 0, not {self.cutoff!r}")
        if not 0 < self.max_step <= 1:
            raise ValueError("max_step must be in (0, 1]")
        if not callable(getattr(self.abstraction, "abstract", None)):
            raise ValueError(
                f"abstraction must be an object with abstract(controller, tm), such as LayerwiseAbstraction(degree=3) "
                f"or BernsteinAbstraction(degree=2, grid=32), not {self.abstraction!r}"
            )
        if not isinstance(self.model_jacobian, (bool, np.bool_)):
            raise ValueError(f"model_jacobian must be True or False, not {self.model_jacobian!r}")
        if self.model_jacobian and not self.uses_symbolic_flow:
            raise ValueError("model_jacobian bounds the Jacobian of the symbolic flow's sensitivity: it needs "
                             "symbolic_flow=True with an abstraction that passes symbols (LayerwiseAbstraction(symbolic=True))")
        if self.uses_symbolic_flow and self.reinit != REFRAME:
            raise ValueError(
                f"reinit={self.reinit!r} does not apply: the symbolic flow never re-frames its models; "
                "re-framing needs symbolic_flow=False (or an abstraction without symbolic remainders)"
            )

    def reach(self, problem: ReachAvoidProblem, controller) -> "ReachResult":
        """The Taylor-model result for ``problem`` (:func:`reach_taylor` with these settings)."""
        return reach_taylor(problem, controller, self)

    @property
    def uses_symbolic_flow(self) -> bool:
        """Whether the flow carries its remainders as symbols: ``symbolic_flow`` with an
        abstraction that passes them through the network (``symbolic`` layer-wise remainders)."""
        # boxed at the network's input, the polynomial in the first frame widens faster than the
        # re-framed model (ACC's cells stopped)
        return self.symbolic_flow and bool(getattr(self.abstraction, "symbolic", False))

    def with_degree(self, degree) -> "TaylorReachOptions":
        """These options with the abstraction's polynomial degree ``degree`` (what a viewer's
        degree control changes): each activation's under the layer-wise abstraction, the
        global Bernstein polynomial's under that one."""
        change = getattr(self.abstraction, "with_degree", None)
        if change is None:
            raise ValueError(f"the network abstraction {self.abstraction!r} has no degree to change")
        return replace(self, abstraction=change(degree))


def flow_setup(problem: ReachAvoidProblem, options: TaylorReachOptions):
    """``(S, h, x0, sp, spt, x)``: the sub-steps a period (at least ``ceil(period / max_step)``), their
    length, X_0's box, the state's model space, the flow's space in ``(xi, tau)`` (one order more: the
    integral of a degree-K term in xi is kept, not truncated) and the initial model ``x(xi) = c + r xi``
    (shared by :func:`reach_taylor` and the gradient's re-run, :mod:`engine.gradient`)."""
    system = problem.system
    S = max(options.substeps, int(np.ceil(system.period / options.max_step)))
    h = system.period / S
    x0 = problem.x0 if isinstance(problem.x0, Box) else Box(*problem.x0.bounds())
    sp = space(system.n, options.order)
    spt = space(system.n, options.order + 1, h)
    return S, h, x0, sp, spt, sp.variables() * x0.radius + x0.center


def reach_taylor(problem: ReachAvoidProblem, controller, options: TaylorReachOptions = TaylorReachOptions()) -> ReachResult:
    """Flowpipe and verdict of ``problem`` under ``controller`` with Taylor models."""
    t_start = time.perf_counter()
    system = problem.system
    n, H, K = system.n, problem.horizon, options.order
    S, h, x0, sp, spt, x = flow_setup(problem, options)

    def f(state: TM, u: TM) -> TM:
        return system.rhs(state, u, TM_OPS)

    point_tms = [x]  # per instant, the state's model (its polynomial maps X_0 for the falsifiers)
    initial = Polytope(x0.vertices()) if isinstance(problem.x0, Box) else problem.x0
    reach_sets: list[ReachSet] = []  # per period: its sets, its sub-steps' (or time pieces') sets and models
    reframes: dict[int, tuple] = {}
    controls = []
    reason = ""
    abstraction = options.abstraction
    symbolic = options.uses_symbolic_flow  # the symbols pay off only where the network passes them through
    L = np.zeros((n, 0))  # symbolic flow: the state is x(xi) + L e
    period = contextlib.ExitStack()  # the stage "period k of H", for the checkpoints inside it
    try:
        for k in range(H):
            period.close()
            # a caller that no longer wants this flowpipe stops it here (engine.cancel)
            period.enter_context(stage("period", k + 1, H))
            if symbolic:
                u, Lu = control_symbolic(controller_at(controller, k), x, L, abstraction)
                u, Lu = to_symbols(u, Lu)  # the control's remainder: one new symbol per input
                L = np.hstack([L, np.zeros((n, Lu.shape[1] - L.shape[1]))])
                ur = box_symbols(u, Lu).range()
            else:
                u = control_model(controller_at(controller, k), x, abstraction)
                ur = u.range()
            if not np.all(np.isfinite(ur.lo) & np.isfinite(ur.hi)):
                raise Diverged("the control is not finite on the state set (the controller overflows)")
            controls.append(np.stack([ur.lo, ur.hi], axis=-1))
            period_sets, flows = [], []
            xs = x
            for _ in range(S):
                while True:
                    X0 = xs.with_time(spt)
                    U = u.with_time(spt)
                    # the cutoff (options.cutoff) on the Picard polynomial needs no remainder: J is
                    # validated for the polynomial as cut; on the time-point model it moves terms there
                    q = picard(f, X0, U, K + 1).cutoff(options.cutoff)
                    J = validate_remainder(f, X0, U, q, options.max_widen, options.refine, options.blowup)
                    flow = TM(spt, q.c, J)
                    carried = carry_symbols(system, flow, u, L, Lu, h, options.model_jacobian) if symbolic else None
                    if not symbolic or carried is not None:
                        break
                    # no a-priori box for the symbols' sensitivity: box them and redo the sub-step
                    xs, u = box_symbols(xs, L), box_symbols(u, Lu)
                    L, Lu = np.zeros((n, 0)), np.zeros((system.m, 0))
                if symbolic:
                    D, L, extra = carried
                    flow_all = TM(spt, flow.c, flow.rem + Interval._raw(-D, D))
                else:
                    flow_all = flow
                for piece in time_pieces(flow_all, options.time_pieces):
                    flows.append(piece)
                    period_sets.append(enclosure(piece, with_time=True, cells=options.enclosure_cells))
                xs = flow.at_time(h).truncate_remainder_to(K).drop_time(sp).cutoff(options.cutoff)
                if symbolic:
                    xs = TM(sp, xs.c, xs.rem + Interval._raw(-extra, extra))
            x = xs
            if symbolic:
                if L.shape[1] + n > options.max_symbols:  # box the smallest columns
                    order_ = np.argsort(np.abs(L).sum(axis=0))
                    drop = order_[: L.shape[1] + n - options.max_symbols]
                    x = box_symbols(x, L[:, drop])
                    L = np.delete(L, drop, axis=1)
                x, L = to_symbols(x, L)
            elif options.reinit is not None:
                framed = reframe(x, options.reinit)
                if framed is not None:
                    x_old = x
                    x, A, cnew = framed
                    reframes[k + 1] = (A, cnew, x_old.c)
            xb = box_symbols(x, L) if symbolic else x
            r = xb.range()
            if not np.all(np.isfinite(r.lo) & np.isfinite(r.hi)) or np.any(r.width > options.blowup):
                raise Diverged(f"the state set exceeds width {options.blowup:g}")
            hull = Polytope(np.concatenate([s.points for s in period_sets])) if len(period_sets) > 1 else period_sets[0]
            point_tms.append(x)
            reach_sets.append(ReachSet(hull, enclosure(xb, with_time=False, cells=options.enclosure_cells),
                                       tuple(period_sets), tuple(flows), xb))
            finished(reach_sets[-1])  # a caller watching the flowpipe grow sees the period (engine.cancel)
    except (Diverged, ZeroDivisionError, FloatingPointError) as exc:
        reason = f"the flowpipe stops after period {len(reach_sets)} of {H}: {exc}"
    finally:
        period.close()
    Hc = len(reach_sets)
    if problem.unsafe is None:
        meets = np.zeros(Hc, dtype=bool)
    else:
        # a period meets X_u when one of its sub-steps' sets does: their union encloses the
        # period's states (each sub-step's set its own time interval's), and is tighter than
        # the hull kept for drawing (a path turning around a corner of X_u)
        meets = np.array([any(intersects(s, problem.unsafe) for s in r.pieces) for r in reach_sets], dtype=bool)
    unsafe_step = int(np.argmax(meets)) if meets.any() else None
    ctrl_arr = np.array(controls) if controls else np.zeros((0, system.m, 2))
    flowpipe = Flowpipe.of(initial, reach_sets, ctrl_arr, system.period, meets, initial_model=point_tms[0])
    point_sets = flowpipe.time_point_sets
    # the enclosures' vertices are float sums: keep a relative margin to the goal's faces
    goal_step = next(
        (
            k
            for k in problem.goal_steps()
            if k < len(point_sets)
            and contains(problem.goal, point_sets[k], margin=1e-10 * (1 + np.abs(point_sets[k].points).max()))
        ),
        None,
    )
    # polynomial of each time-point model in its own frame; at a reframe the model
    # *before* it maps the previous frame's xi to the state, which the new frame takes over
    coeffs = np.stack([reframes[k][2] if k in reframes else t.c for k, t in enumerate(point_tms)])
    frames = {k: (v[0], v[1]) for k, v in reframes.items()}
    point_map = PolynomialPointMap(coeffs, sp.exps, x0.center, x0.radius, frames)
    verdict = decide_sets(problem, controller, flowpipe, point_map, x0, unsafe_step, goal_step, reason,
                          search=options.counterexample)
    # work (the budgets' unit): the periods enclosed, and the one the flowpipe stopped in
    info = {"order": K, "substeps": S, "work": Hc + (1 if reason else 0), "time_s": time.perf_counter() - t_start}
    if reason:  # why the flowpipe stopped (the automatic strategy reads it: more sub-steps or order)
        info["stopped"] = reason
    return ReachResult(flowpipe, verdict, point_map, info=info)


def decide_sets(problem: ReachAvoidProblem, controller, flowpipe: Flowpipe, point_map: PolynomialPointMap, x0: Box,
                unsafe_step, goal_step, stop_reason: str = "", search: bool = True, goal_miss: bool = False) -> Verdict:
    """The verdict of the Taylor-model verifier's sets, with its counterexample search.

    ``flowpipe`` (the part checks of a property that is not ``classic``), ``unsafe_step`` (the first
    period whose set meets X_u), ``goal_step`` (the first allowed instant whose set lies inside the
    goal) and ``stop_reason`` (why the flowpipe stopped, "" when it did not) decide proofs
    (:func:`decide_problem`, :func:`decide_property`); where they prove nothing, candidates from the
    box ``x0`` ranked by ``point_map`` are simulated densely (:mod:`engine.reach.falsify`), and only a
    confirmed run makes a violation.  ``search``: the verifier's own searches, an entry into X_u where a
    period's set meets it, a run missing the goal for a goal-only problem (over a complete flowpipe
    only: a diverged one often means a stiff closed loop, whose tight-tolerance rollouts would take
    minutes), a run violating some part for the other kinds.  ``goal_miss``: for a reach-avoid problem
    whose sets are safe over the horizon and miss the goal, a run that never reaches it too (the
    automatic strategy's search on its first and its best try: :func:`decide_problem`).  Called by
    :func:`reach_taylor` and by the strategy on a result already computed without the search (the
    flowpipe does not depend on it).
    """
    complete = flowpipe.horizon == problem.horizon
    if not problem.classic:
        return decide_property(
            problem, flowpipe, (lambda: property_counterexample(problem, controller, x0, point_map)) if search else None,
            stop_reason)
    goal = search if problem.unsafe is None else goal_miss
    return decide_problem(
        problem, flowpipe.horizon, unsafe_step, goal_step,
        (lambda: unsafe_counterexample(problem, controller, x0, point_map, unsafe_step)) if search else None,
        (lambda: goal_counterexample(problem, controller, x0, point_map)) if goal and complete else None,
        stop_reason)
