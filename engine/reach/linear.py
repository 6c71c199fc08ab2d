"""Exact reachability for affine plants under affine feedback with zero-order hold.

Plant ``x' = A x + B u + c``, controller ``u = K x_k + b`` held over each period;
the gain may change from period to period (``controller.at(k)``, e.g. a switched
controller of two affine parts), every formula below then takes period ``k``'s.
Within a period, from a state ``x_k`` at its start,

    x(t_k + tau) = M(tau) x_k + m(tau),   M(tau) = Phi(tau) + Gamma(tau) B K,
                                          m(tau) = Gamma(tau) (B b + c),

with ``Phi(tau) = e^{A tau}`` and ``Gamma(tau) = int_0^tau e^{A s} ds``.  Hence every
time-point set ``X_{k+1} = M(delta) X_k + m(delta)`` is an exact affine image of the
polytope ``X_0`` (the paper's ``X_r[t+1] = (A_d + B_d theta) X_r[t]``), kept in
V-representation: the images of ``X_0``'s vertices.

Between sampling instants the reachable set is not convex in general, and the hull
of ``X_k`` and ``X_{k+1}`` does not enclose it.  Split the period into ``S`` sub-steps
of length ``h``.  Along one trajectory, each coordinate on ``[tau_j, tau_j + h]``
differs from the chord between its end points by at most ``h^2/8 max |x''|``
(linear interpolation error), and ``x''(tau_j + s) = A e^{A s} x'(tau_j)`` gives

    |x''| <= |A| e^{|A| h} |x'(tau_j)|      (elementwise; |.| of a matrix is entrywise)

where ``|x'(tau_j)|`` is an affine function's modulus over ``X_k``, maximal at a vertex.
The time-interval set of period ``k`` is therefore enclosed by

    T_k = conv{ M(tau_j) X_k + m(tau_j) : j = 0..S }  +  [-E_k, E_k]

which is what this module returns.  Floating point: every set is widened by
``rho_k = rounding * (1 + max |x|)`` (about 10^4 times the rounding error of the
vertex recursion), in the checks and in the sets returned: a time-point set is the
hull of the boxes ``P_k,v + [-rho_k, rho_k]^n`` around its vertex images, so that a
proof survives rounding and a state simulated in floating point lies inside.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..controllers import controller_at
from ..problem import ReachAvoidProblem
from ..sets import HalfSpace, Polytope, cube_corners, support_points
from ..sets import intersects
from ..simulate import dense_flow, first_entry
from .result import Flowpipe, ReachResult, decide

Array = NDArray[np.float64]

__all__ = ["AffineReachOptions", "AffinePointMap", "reach_affine"]


@dataclass(frozen=True)
class AffineReachOptions:
    """Settings of the exact affine verifier.

    substeps: sub-steps per period for the time-interval enclosure (error ~ 1/S^2).
    rounding: relative outward widening that absorbs floating-point error.
    counterexample: when a time-interval set meets the unsafe set, look for an
        initial state whose simulated trajectory enters it (verdict ``unsafe``).
    blowup: a state magnitude beyond which the closed loop counts as diverged; the
        flowpipe then stops at the last sampling instant below it (verdict ``unknown``
        unless a counterexample is found).
    """

    substeps: int = 4
    rounding: float = 1e-9
    counterexample: bool = True
    blowup: float = 1e9

    def __post_init__(self):
        if self.substeps < 1:
            raise ValueError("substeps must be >= 1")
        if not self.rounding >= 0:
            raise ValueError("rounding must be >= 0")

    @staticmethod
    def applies(problem: ReachAvoidProblem, controller) -> bool:
        """Whether the exact verifier decides ``problem`` under ``controller``: an affine plant and
        controller, a reach-avoid property with the goal at any step (else Taylor models do)."""
        return (problem.system.affine is not None and controller.is_affine and problem.unsafe is not None
                and problem.goal_at == "any-step" and problem.classic)

    def reach(self, problem: ReachAvoidProblem, controller) -> ReachResult:
        """The result for ``problem``: exact when plant and controller are affine and the property is
        reach-avoid with the goal at any step; anything else goes to Taylor models at their defaults
        with this ``counterexample`` setting.  The exact verifier's own settings (``substeps``,
        ``rounding``, ``blowup``) mean nothing there: other values than the defaults are refused."""
        if self.applies(problem, controller):
            return reach_affine(problem, controller, self)
        from .taylor import TaylorReachOptions

        default = AffineReachOptions()
        own = [f"{k}={getattr(self, k)!r}" for k in ("substeps", "rounding", "blowup") if getattr(self, k) != getattr(default, k)]
        if own:
            raise ValueError(
                f"the exact affine verifier's settings {', '.join(own)} do not apply: this closed loop is not affine (plant, controller or property), "
                "so Taylor models verify it; give TaylorReachOptions(...) for their settings"
            )
        return TaylorReachOptions(counterexample=self.counterexample).reach(problem, controller)


def reach_affine(problem: ReachAvoidProblem, controller, options: AffineReachOptions = AffineReachOptions()) -> ReachResult:
    """Flowpipe and verdict of ``problem`` under the affine ``controller`` (exact up to rounding)."""
    system = problem.system
    form = system.affine
    if form is None:
        raise ValueError("reach_affine needs an affine plant")
    A, B, c = form.A, form.B, form.c
    n, H, S = system.n, problem.horizon, options.substeps
    h = system.period / S

    # The gain of each period (a switched controller changes it): one flow per distinct gain.
    parts, which = _period_controllers(controller, H)
    Ks = np.stack([p.K for p in parts])  # (G, m, n)
    bs = np.stack([p.b for p in parts])  # (G, m)
    Phi, Gam = dense_flow(form, system.period, S)  # (S+1, n, n)
    Mg = Phi[None] + Gam[None] @ (B @ Ks)[:, None]  # (G, S+1, n, n)
    mg = np.einsum("jab,gb->gja", Gam, bs @ B.T + c)  # (G, S+1, n)
    M, m, Kk, bk = Mg[which], mg[which], Ks[which], bs[which]  # per period

    # Composed maps X_k = L_k X_0 + l_k.
    L = np.empty((H + 1, n, n))
    l = np.empty((H + 1, n))
    L[0], l[0] = np.eye(n), 0.0
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(H):
            L[k + 1] = M[k, -1] @ L[k]
            l[k + 1] = M[k, -1] @ l[k] + m[k, -1]
        V0 = support_points(problem.x0)  # (V, n): a box's corners, a polytope's own points (exact)
        P = np.einsum("kab,vb->kva", L, V0) + l[:, None, :]  # (H+1, V, n) time-point vertices
        size = np.abs(P).reshape(H + 1, -1).max(axis=1)
    diverged = ~(size <= options.blowup)
    H_full = H
    if diverged.any():
        # Keep the periods whose start and end states stay below the blow-up bound.
        H = max(0, int(np.argmax(diverged)) - 1)
        L, l, P = L[: H + 1], l[: H + 1], P[: H + 1]
    Pk = P[:-1]
    Q = np.einsum("kjab,kvb->kjva", M[:H], Pk) + m[:H, :, None, :]  # (H, S+1, V, n)
    U = np.einsum("kvb,kub->kvu", Pk, Kk[:H]) + bk[:H, None, :]  # (H, V, m_u)
    xdot = Q @ A.T + (U @ B.T + c)[:, None]  # x'(tau_j) per vertex
    from scipy.linalg import expm  # on first use: scipy.linalg is a third of the viewer's import time

    growth = np.abs(A) @ expm(np.abs(A) * h) * (1 + 1e-12)
    dmax = np.abs(xdot[:, :-1]).max(axis=2)  # (H, S, n)
    E = (h * h / 8.0) * np.einsum("ab,kjb->kja", growth, dmax).max(axis=1)  # (H, n)
    V = len(V0)
    scale = 1.0 + np.abs(Q).reshape(H, (S + 1) * V * n).max(axis=1, initial=0.0)
    rho_pt = options.rounding * (1.0 + size[: H + 1])
    r = E + (options.rounding * scale)[:, None]  # (H, n)

    corners = cube_corners(n)
    tube_pts = Q.reshape(H, (S + 1) * V, 1, n) + corners[None, None] * r[:, None, None, :]
    tube_pts = tube_pts.reshape(H, (S + 1) * V * len(corners), n)

    # outward rounding: the vertex images are float sums, so each time-point set is the hull
    # of its vertices' boxes of radius rho_k (the margin the goal check uses too); a state
    # simulated in floating point then lies inside, also where the set has become thin
    # (X_0 itself, k = 0, is exact)
    rho_set = np.r_[0.0, rho_pt[1:]]
    pt_pts = (P[:, :, None, :] + corners[None, None] * rho_set[:, None, None, None]).reshape(H + 1, -1, n)
    time_point_sets = [Polytope(pt_pts[k]) for k in range(H + 1)]
    time_interval_sets = [Polytope(tube_pts[k]) for k in range(H)]
    controls = np.stack([U.min(axis=1, initial=np.inf), U.max(axis=1, initial=-np.inf)], axis=-1)  # (H, m, 2)

    meets_unsafe = _unsafe_flags(problem.unsafe, tube_pts, time_interval_sets)
    unsafe_step = int(np.argmax(meets_unsafe)) if meets_unsafe.any() else None
    goal_step = _first_goal(problem.goal, P, rho_pt)

    verdict = decide(
        system.period,
        H_full,
        H,
        unsafe_step,
        goal_step,
        lambda: _counterexample(problem, controller, P, unsafe_step) if options.counterexample else None,
        f"the closed loop diverges: states exceed {options.blowup:.3g} after period {H} of {H_full}",
    )
    flowpipe = Flowpipe(time_point_sets, time_interval_sets, controls, system.period, meets_unsafe)
    return ReachResult(flowpipe, verdict, AffinePointMap(L, l), info={"error_radius": E, "substeps": S})


@dataclass(frozen=True, eq=False)
class AffinePointMap:
    """Each time-point set as the affine image ``maps[k] @ x0 + offsets[k]`` of X_0.

    ``maps`` has shape (steps, n, n), ``offsets`` (steps, n); exact up to rounding.
    """

    maps: Array
    offsets: Array

    def push(self, points: Array) -> Array:
        """Images of points of X_0 at every sampling instant, shape (steps, N, n)."""
        pts = np.asarray(points, dtype=float)
        return np.einsum("kab,nb->kna", self.maps, pts) + self.offsets[:, None, :]


def _period_controllers(controller, H: int):
    """The distinct affine controllers of periods ``0 .. H-1`` and each period's index into them."""
    parts: list = []
    which = np.empty(H, dtype=int)
    for k in range(H):
        ck = controller_at(controller, k)
        if not ck.is_affine:
            raise ValueError(f"reach_affine needs an affine controller in every period (period {k} is not)")
        j = next((i for i, p in enumerate(parts) if p is ck), None)
        if j is None:
            parts.append(ck)
            j = len(parts) - 1
        which[k] = j
    return parts, which


def _unsafe_flags(unsafe, tube_pts: Array, tube_sets: list[Polytope]) -> NDArray[np.bool_]:
    """Per period: whether its enclosure meets ``unsafe`` (vectorised where the set allows)."""
    if isinstance(unsafe, HalfSpace):
        return (tube_pts @ unsafe.a).min(axis=1, initial=np.inf) <= unsafe.b
    lo, hi = unsafe.bounds()
    flags = np.all((tube_pts.max(axis=1, initial=-np.inf) >= lo) & (tube_pts.min(axis=1, initial=np.inf) <= hi), axis=1)
    for k in np.flatnonzero(flags):
        flags[k] = intersects(tube_sets[k], unsafe)
    return flags


def _first_goal(goal, P: Array, rho: Array) -> int | None:
    """First sampling instant at which every vertex lies in ``goal`` with margin ``rho``."""
    A, b = goal.halfspaces()
    norms = np.linalg.norm(A, axis=1)
    slack = b[None, None, :] - P @ A.T - rho[:, None, None] * norms  # (H+1, V, rows)
    ok = np.all(slack >= 0, axis=(1, 2))
    idx = np.flatnonzero(ok)
    return int(idx[0]) if idx.size else None


def _counterexample(problem, controller, P, unsafe_step: int, fine: int = 8):
    """An initial state whose simulated trajectory enters the unsafe set, with the time it does.

    Candidates: along a fine grid in each flagged period, the state of ``X_0`` that goes
    deepest into the unsafe set (a vertex for a half-space, a linear program otherwise,
    both exact because the state at a fixed time is affine in the initial state).  Each
    candidate is then confirmed by an independent dense simulation: first of the three
    periods from the first flagged one; when that finds no entry, the deepest vertex of
    every later period too, and the vertices of ``X_0``, over the whole horizon (a
    trajectory may enter X_u periods later; simulating is cheap next to "unknown").
    """
    from scipy.optimize import linprog

    system, unsafe = problem.system, problem.unsafe
    H = problem.horizon
    V0 = support_points(problem.x0)  # states of X_0 (a polytope's hull vertices may lie outside it)
    Phi, Gam = dense_flow(system.affine, system.period, fine)
    A_u, b_u = unsafe.halfspaces()
    A_u = A_u / np.linalg.norm(A_u, axis=1, keepdims=True)
    b_u = b_u / np.linalg.norm(unsafe.halfspaces()[0], axis=1)

    def deepest_vertex(k):
        """Points of every vertex trajectory at fine times of period k, and the deepest vertex's depth."""
        ck = controller_at(controller, k)
        Mf = Phi + Gam @ (system.affine.B @ ck.K)
        mf = Gam @ (system.affine.B @ ck.b + system.affine.c)
        pts = np.einsum("jab,vb->jva", Mf, P[k]) + mf[:, None, :]  # (fine+1, V, n)
        depth = (pts @ A_u.T - b_u).max(axis=2)  # (fine+1, V): < 0 means inside
        j, v = np.unravel_index(np.argmin(depth), depth.shape)
        return pts, v, depth[j, v]

    candidates: list[Array] = []
    for k in range(unsafe_step, min(H, unsafe_step + 3)):
        pts, v, d = deepest_vertex(k)
        if d < 0:
            candidates.append(V0[v])
            break
        if isinstance(unsafe, HalfSpace):
            continue
        for j in range(fine + 1):
            # min t  s.t.  A_u (sum_v w_v pts[j, v]) - b_u <= t,  w in the simplex.
            Vj = pts[j]
            nv = len(Vj)
            cobj = np.r_[np.zeros(nv), 1.0]
            A_ub = np.hstack([A_u @ Vj.T, -np.ones((len(b_u), 1))])
            res = linprog(
                cobj, A_ub=A_ub, b_ub=b_u, A_eq=np.r_[np.ones(nv), 0.0][None], b_eq=[1.0],
                bounds=[(0, None)] * nv + [(None, None)], method="highs",
            )
            if res.status == 0 and res.x[-1] < 0:
                candidates.append(res.x[:nv] @ V0)
                break
        if candidates:
            break
    short = min(H, unsafe_step + 3)
    if candidates:
        found = first_entry(problem, controller, np.array(candidates), short)
        if found is not None or short >= H:
            return found
    with np.errstate(over="ignore", invalid="ignore"):
        later = [V0[v] for v, d in (deepest_vertex(k)[1:] for k in range(short, len(P) - 1)) if d < 0]
    return first_entry(problem, controller, np.unique(np.array(candidates + later + list(V0)), axis=0), H)
