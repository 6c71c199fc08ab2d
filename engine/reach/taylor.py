"""Taylor-model flowpipes for nonlinear plants under zero-order-hold control (Flow* style).

The state at a sampling instant is a Taylor model ``x(xi) = p(xi) + I`` over the
normalised initial set ``xi in [-1, 1]^n`` (``x0 = c + r * xi``).  Each control
period (docs/design.md, principle 6):

1. the control is a TM ``u(xi)`` of the period's controller ``controller.at(k)``
   (a switched controller changes here): ``K x + b`` for an affine controller, else
   the Bernstein approximation ``B(x(xi)) + [-eps, eps]`` of the controller on the
   box enclosing the current set (:mod:`engine.bernstein`);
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
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..arith.interval import Interval
from ..arith.taylor import TM, TM_OPS, space
from ..bernstein import bernstein_approx
from ..controllers import controller_at
from ..problem import ReachAvoidProblem
from ..sets import Box, Polytope, contains, cube_corners, intersects
from ..simulate import first_entry
from .result import Flowpipe, ReachResult, decide

Array = NDArray[np.float64]

__all__ = ["TaylorReachOptions", "PolynomialPointMap", "reach_taylor"]


@dataclass(frozen=True)
class TaylorReachOptions:
    """Settings of the Taylor-model verifier.

    order: truncation order of the models (in xi and tau together).
    substeps: integration sub-steps per control period.
    bernstein_degree: degree per state of the controller's Bernstein approximation.
    bernstein_grid: grid points per axis for its sampled error.
    refine: extra Picard applications to shrink a validated remainder.
    max_widen: attempts to find a contracting remainder before giving up.
    counterexample: search and confirm a counterexample when the unsafe set is met.
    blowup: a set wider than this counts as diverged; the flowpipe stops there.
    reinit: at a sampling instant, when the remainder and nonlinear terms exceed this
        fraction of the linear extent, replace the model by an enclosing
        parallelotope aligned with its linear part (zero remainder).  This stops the
        wrapping effect of interval remainders over long horizons; ``None`` never.
    """

    order: int = 4
    substeps: int = 1
    bernstein_degree: int | tuple[int, ...] = 2
    bernstein_grid: int = 32
    refine: int = 1
    max_widen: int = 30
    counterexample: bool = True
    blowup: float = 1e3
    reinit: float | None = 1e-3

    def __post_init__(self):
        if self.order < 1 or self.substeps < 1:
            raise ValueError("order and substeps must be >= 1")


class _Diverged(Exception):
    pass


def _control(controller, x: TM, options: TaylorReachOptions) -> TM:
    """The control TM (shape (m,)) for a state TM x (shape (n,))."""
    if controller.is_affine:
        K, b = controller.K, controller.b
        rows = []
        for i in range(K.shape[0]):
            acc = x[0] * float(K[i, 0])
            for j in range(1, K.shape[1]):
                acc = acc + x[j] * float(K[i, j])
            rows.append(acc + float(b[i]))
        return TM.stack(rows)
    box = x.range()
    approx = bernstein_approx(controller, box.lo, box.hi, options.bernstein_degree, options.bernstein_grid)
    u = approx.compose(x)
    return TM(u.space, u.c, u.rem + Interval(-approx.eps, approx.eps))


def _picard(f, x0: TM, u: TM, order: int) -> TM:
    """Polynomial Picard iterates (remainders dropped): order iterations."""
    zero = Interval(np.zeros(x0.shape))
    base = TM(x0.space, x0.c, zero)
    uu = TM(u.space, u.c, Interval(np.zeros(u.shape)))
    q = base
    for _ in range(order):
        q = base + f(q, uu).integrate()
        q = TM(q.space, q.c, zero)
    return q


def _validate(f, x0: TM, u: TM, q: TM, options: TaylorReachOptions) -> Interval:
    """A remainder J with P(q + J) - q ⊆ J, refined (raises _Diverged if none is found)."""
    n = q.shape[0]

    def picard_rem(J: Interval) -> Interval:
        img = x0 + f(TM(q.space, q.c, J), u).integrate()
        diff = TM(q.space, img.c - q.c, img.rem)
        return diff.range()

    R = picard_rem(Interval(np.zeros(n)))
    J = Interval(R.lo - (np.abs(R.lo) + 1e-12), R.hi + (np.abs(R.hi) + 1e-12))
    for _ in range(options.max_widen):
        new = picard_rem(J)
        if np.all((new.lo > J.lo) & (new.hi < J.hi)) or np.all(new.subset(J)):
            J = new
            for _ in range(options.refine):
                J = picard_rem(J)
            return J
        U = J.hull(new)  # widen around the hull: twice its radius, same centre
        r = (U.hi - U.lo) + 1e-12  # twice the hull radius
        J = Interval(U.mid - r, U.mid + r)
        if np.any(J.width > options.blowup):
            break
    raise _Diverged("no contracting remainder (the flow may blow up or the step is too long)")


def _enclosure(t: TM, with_time: bool) -> Polytope:
    """Polytope enclosure of a TM vector: parallelotope of its linear part ⊕ box, clipped by its range."""
    sp = t.space
    n = t.shape[0]
    lin_idx = list(sp.linear) + ([sp.index[tuple(np.eye(sp.n_vars, dtype=int)[-1])]] if with_time else [])
    G = t.c[:, lin_idx]  # (n, g) generators
    rb = t.range_without(lin_idx)
    centre = t.c[:, 0]
    signs = cube_corners(G.shape[1])
    if with_time:  # tau in [0, h]: map the sign to [0, h]
        signs[:, -1] = np.where(signs[:, -1] > 0, sp.h, 0.0)
    box_pts = np.where(cube_corners(n) > 0, rb.hi, rb.lo)
    pts = centre + signs @ G.T
    pts = (pts[:, None, :] + box_pts[None, :, :]).reshape(-1, n)
    rng = t.range()
    if n == 2:
        from ..geometry import clip_polygons, hull_polygons

        clipped = clip_polygons(hull_polygons([pts]), (rng.lo, rng.hi))[0]
        if len(clipped) >= 3 and Polytope(clipped).volume > 0:
            return Polytope(clipped)
        return Box(rng.lo, rng.hi).to_polytope()
    # n-D: keep the parallelotope points, each clipped into the box (still an enclosure:
    # the clipped hull contains the intersection)
    return Polytope(np.clip(pts, rng.lo, rng.hi))


def _reframe(x: TM, tol: float):
    """A rotated box ``c' + Q diag(w) xi`` enclosing ``x`` (zero remainder), with the map state -> new xi.

    ``x = c + G xi + rest`` with ``rest`` in the box ``mid +- rad``.  ``Q`` comes from a
    pivoted QR of ``G`` (Lohner's method: the frame follows the flow, and a set that
    flattens stays thin instead of wrapping into a wide box).  With ``M = Q^T`` and
    the residual ``E = I - M Q``, ``|Q^-1 v| <= |M v| + delta |v|`` with
    ``delta = |E| / (1 - |E|) |M|`` (inf-norms), so
    ``Q^-1 (x - c - mid) in [-w, w]`` for ``w = |M G| 1 + |M| rad + delta (|G| + |rad|)``.
    Returns None when the remainder and nonlinear terms are below ``tol`` of the extent.
    """
    import scipy.linalg

    sp = x.space
    G = x.linear_part()
    rb = x.range_without(sp.linear)
    mid, rad = rb.mid, rb.rad + np.abs(rb.mid) * 1e-15
    extent = np.abs(G).sum(axis=1)
    if np.all(rad <= tol * np.maximum(extent, 1e-300)):
        return None
    Q, _, _ = scipy.linalg.qr(G, pivoting=True)
    M = Q.T
    E = np.eye(len(G)) - M @ Q
    e = np.abs(E).sum(axis=1).max()
    if not np.isfinite(e) or e >= 0.5:
        return None
    delta = e / (1 - e) * np.abs(M).sum(axis=1).max() * (np.abs(G).sum(axis=1).max() + rad.max())
    eps = np.finfo(float).eps
    MG = np.abs(M @ G).sum(axis=1)
    w = (MG + np.abs(M) @ rad + delta) * (1 + 8 * len(G) * eps) + 1e-300
    c_new = x.c[:, 0] + mid
    new = sp.constant(c_new)
    new.c[:, sp.linear] = Q * w[None, :]
    err = 4 * eps * (np.abs(c_new) + (np.abs(Q) * w).sum(axis=1))
    new = TM(sp, new.c, Interval(-err, err))
    A = M / w[:, None]  # xi_new = A (state - c_new)
    return new, A, c_new


def reach_taylor(problem: ReachAvoidProblem, controller, options: TaylorReachOptions = TaylorReachOptions()) -> ReachResult:
    """Flowpipe and verdict of ``problem`` under ``controller`` with Taylor models."""
    system = problem.system
    n, H, S, K = system.n, problem.horizon, options.substeps, options.order
    h = system.period / S
    x0 = problem.x0 if isinstance(problem.x0, Box) else Box(*problem.x0.bounds())
    sp = space(n, K)
    # One order more in (xi, tau): the integral of a degree-K term in xi is kept, not truncated.
    spt = space(n, K + 1, h)
    x = sp.variables() * x0.radius + x0.center  # x(xi) = c + r xi

    def f(state: TM, u: TM) -> TM:
        return system.dynamics(state, u, TM_OPS)

    point_tms = [x]
    point_sets = [Polytope(x0.vertices()) if isinstance(problem.x0, Box) else problem.x0]
    interval_sets: list[Polytope] = []
    reframes: dict[int, tuple] = {}
    controls = []
    reason = ""
    try:
        for k in range(H):
            u = _control(controller_at(controller, k), x, options)
            ur = u.range()
            controls.append(np.stack([ur.lo, ur.hi], axis=-1))
            period_sets = []
            xs = x
            for _ in range(S):
                X0 = xs.with_time(spt)
                U = u.with_time(spt)
                q = _picard(f, X0, U, K + 1)
                J = _validate(f, X0, U, q, options)
                flow = TM(spt, q.c, J)
                period_sets.append(_enclosure(flow, with_time=True))
                xs = flow.at_time(h).truncate_remainder_to(K).drop_time(sp)
            x = xs
            if options.reinit is not None:
                framed = _reframe(x, options.reinit)
                if framed is not None:
                    x_old = x
                    x, A, cnew = framed
                    reframes[k + 1] = (A, cnew, x_old.c)
            r = x.range()
            if not np.all(np.isfinite(r.lo) & np.isfinite(r.hi)) or np.any(r.width > options.blowup):
                raise _Diverged(f"the state set exceeds width {options.blowup:g}")
            pts = np.concatenate([s.points for s in period_sets])
            interval_sets.append(Polytope(pts) if S > 1 else period_sets[0])
            point_tms.append(x)
            point_sets.append(_enclosure(x, with_time=False))
    except (_Diverged, ZeroDivisionError, FloatingPointError) as exc:
        reason = f"the flowpipe stops after period {len(interval_sets)} of {H}: {exc}"
    Hc = len(interval_sets)
    meets = np.array([intersects(s, problem.unsafe) for s in interval_sets], dtype=bool)
    unsafe_step = int(np.argmax(meets)) if meets.any() else None
    # the enclosures' vertices are float sums: keep a relative margin to the goal's faces
    goal_step = next(
        (k for k, s in enumerate(point_sets) if contains(problem.goal, s, margin=1e-10 * (1 + np.abs(s.points).max()))),
        None,
    )
    # polynomial of each time-point model in its own frame; at a reframe the model
    # *before* it maps the previous frame's xi to the state, which the new frame takes over
    coeffs = np.stack([reframes[k][2] if k in reframes else t.c for k, t in enumerate(point_tms)])
    frames = {k: (v[0], v[1]) for k, v in reframes.items()}
    point_map = PolynomialPointMap(coeffs, sp.exps, x0.center, x0.radius, frames)
    verdict = decide(
        system.period,
        H,
        Hc,
        unsafe_step,
        goal_step,
        lambda: _counterexample(problem, controller, x0, point_map, unsafe_step) if options.counterexample else None,
        reason,
    )
    ctrl_arr = np.array(controls) if controls else np.zeros((0, system.m, 2))
    flowpipe = Flowpipe(point_sets, interval_sets, ctrl_arr, system.period, meets)
    return ReachResult(flowpipe, verdict, point_map, info={"order": K, "substeps": S})


@dataclass(frozen=True, eq=False)
class PolynomialPointMap:
    """The polynomial part of each time-point Taylor model, as a map of points of X_0.

    ``poly[k]`` (shape (steps, n, M)) is step ``k``'s polynomial over its own coordinates
    with monomial exponents ``exps`` (M, n); the first frame is
    ``xi = (x0 - center) / radius``, and at a step in ``reframes`` (``A, c``) the models
    after it use ``xi = A (state - c)``.  The remainder, tiny, is left out: pushed
    points serve the metrics and the counterexample search, not the proof.
    """

    poly: Array
    exps: NDArray[np.int_]
    center: Array
    radius: Array
    reframes: dict = field(default_factory=dict)

    def push(self, points: Array) -> Array:
        """Images of points of X_0 at every sampling instant, shape (steps, N, n)."""
        xi = (np.asarray(points, dtype=float) - self.center) / np.where(self.radius > 0, self.radius, 1.0)
        out = np.empty((len(self.poly), len(xi), self.poly.shape[1]))
        for k in range(len(self.poly)):
            mono = np.prod(xi[:, None, :] ** self.exps[None, :, :], axis=2)  # (N, M)
            out[k] = mono @ self.poly[k].T
            if k in self.reframes:
                A, c = self.reframes[k]
                xi = (out[k] - c) @ A.T
        return out


def _counterexample(problem, controller, x0: Box, point_map: PolynomialPointMap, unsafe_step: int):
    """Candidates: corners, centre and the samples whose images go deepest into X_u; confirmed by scipy."""
    unsafe = problem.unsafe
    samples = x0.sample(256, seed=7)
    images = point_map.push(samples)
    cands = [x0.vertices(), x0.center[None]]
    A, b = unsafe.halfspaces()
    for k in range(unsafe_step, min(unsafe_step + 2, len(images))):
        depth = (images[k] @ A.T - b).max(axis=1)
        cands.append(samples[np.argsort(depth)[:4]])
    return first_entry(problem, controller, np.vstack(cands), min(problem.horizon, unsafe_step + 2), method="scipy")
