"""LQR around the goal's equilibrium (the paper's ACC baseline, Table 1).

For an affine plant ``x' = A x + B u + c`` and a target state ``x*`` in the goal,
the equilibrium input solves ``A x* + B u* + c = 0`` (least squares).  The
continuous-time algebraic Riccati equation ``A'P + PA - P B R^-1 B' P + Q = 0``
gives ``K_lqr = R^-1 B' P`` and the affine controller

    u = u* - K_lqr (x - x*)  =  -K_lqr x + (u* + K_lqr x*).

With ``Q = I``, ``R = 10`` and ``x*`` the centre of ACC's goal this reproduces the
paper's ``u = 0.3162 s - 0.6789 v - 12.3``.

A nonlinear plant is linearised at ``(x*, u*)`` first: ``u*`` makes ``x*`` an
equilibrium of ``f(x*, u*) = 0`` (least squares over a few Gauss-Newton steps) and
``A, B`` are central-difference Jacobians of the scene's own dynamics.  The
controller is then only locally good; our verifier says how good.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import solve_continuous_are

from ..controllers import LinearController
from ..problem import ReachAvoidProblem

__all__ = ["lqr_controller", "linearise"]


def lqr_controller(
    problem: ReachAvoidProblem,
    Q: ArrayLike | None = None,
    R: ArrayLike | None = None,
    target: ArrayLike | None = None,
) -> LinearController:
    """The LQR controller of an affine plant about ``target`` (default: the goal's centre)."""
    form = problem.system.affine
    n, m = problem.system.n, problem.system.m
    Q = np.eye(n) if Q is None else np.atleast_2d(np.asarray(Q, dtype=float))
    R = 10.0 * np.eye(m) if R is None else np.atleast_2d(np.asarray(R, dtype=float))
    if target is None:
        if problem.goal is None or not problem.goal.bounded:
            raise ValueError("the LQR baseline is taken about the goal's centre, and this problem has no bounded goal set")
        lo, hi = problem.goal.bounds()
        target = 0.5 * (lo + hi)
    x_star = np.asarray(target, dtype=float)
    if form is not None:
        A, B = form.A, form.B
        # u* with B u* = -(A x* + c); for ACC exact (u* = 8).
        u_star, *_ = np.linalg.lstsq(B, -(A @ x_star + form.c), rcond=None)
    else:
        A, B, u_star = linearise(problem.system, x_star)
    P = solve_continuous_are(A, B, Q, R)
    K = np.linalg.solve(R, B.T @ P)
    return LinearController(-K, u_star + K @ x_star)


def _jacobians(system, x: np.ndarray, u: np.ndarray, h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    n, m = x.size, u.size
    A = np.empty((n, n))
    B = np.empty((n, m))
    for i in range(n):
        e = np.zeros(n)
        e[i] = h
        A[:, i] = (system.f(x + e, u) - system.f(x - e, u)) / (2 * h)
    for j in range(m):
        e = np.zeros(m)
        e[j] = h
        B[:, j] = (system.f(x, u + e) - system.f(x, u - e)) / (2 * h)
    return A, B


def linearise(system, x_star: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A, B, u*)``: ``u*`` the least-squares equilibrium input at ``x*`` (``f(x*, u*) = 0`` as nearly as
    the inputs can make it, Gauss-Newton from 0) and the Jacobians ``A, B`` of ``f`` there."""
    x_star = np.asarray(x_star, dtype=float)
    u = np.zeros(system.m)
    for _ in range(20):
        _, B = _jacobians(system, x_star, u)
        du, *_ = np.linalg.lstsq(B, -system.f(x_star, u), rcond=None)
        u = u + du
        if np.linalg.norm(du) < 1e-12 * (1 + np.linalg.norm(u)):
            break
    A, B = _jacobians(system, x_star, u)
    return A, B, u
