"""LQR around the goal's equilibrium (the paper's ACC baseline, Table 1).

For an affine plant ``x' = A x + B u + c`` and a target state ``x*`` in the goal,
the equilibrium input solves ``A x* + B u* + c = 0`` (least squares).  The
continuous-time algebraic Riccati equation ``A'P + PA - P B R^-1 B' P + Q = 0``
gives ``K_lqr = R^-1 B' P`` and the affine controller

    u = u* - K_lqr (x - x*)  =  -K_lqr x + (u* + K_lqr x*).

With ``Q = I``, ``R = 10`` and ``x*`` the centre of ACC's goal this reproduces the
paper's ``u = 0.3162 s - 0.6789 v - 12.3``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import solve_continuous_are

from ..controllers import LinearController
from ..problem import ReachAvoidProblem

__all__ = ["lqr_controller"]


def lqr_controller(
    problem: ReachAvoidProblem,
    Q: ArrayLike | None = None,
    R: ArrayLike | None = None,
    target: ArrayLike | None = None,
) -> LinearController:
    """The LQR controller of an affine plant about ``target`` (default: the goal's centre)."""
    form = problem.system.affine
    if form is None:
        raise ValueError("the LQR baseline needs an affine plant")
    n, m = form.B.shape
    Q = np.eye(n) if Q is None else np.atleast_2d(np.asarray(Q, dtype=float))
    R = 10.0 * np.eye(m) if R is None else np.atleast_2d(np.asarray(R, dtype=float))
    if target is None:
        lo, hi = problem.goal.bounds()
        target = 0.5 * (lo + hi)
    x_star = np.asarray(target, dtype=float)
    # u* with B u* = -(A x* + c); for ACC exact (u* = 8).
    u_star, *_ = np.linalg.lstsq(form.B, -(form.A @ x_star + form.c), rcond=None)
    P = solve_continuous_are(form.A, form.B, Q, R)
    K = np.linalg.solve(R, form.B.T @ P)
    return LinearController(-K, u_star + K @ x_star)
