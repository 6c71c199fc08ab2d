"""Float rollouts of the closed loop under zero-order hold, and the paper's rates.

The same ``System`` the verifiers read is integrated here on floats: either
exactly (affine plants: matrix exponentials at every dense instant) or with
scipy's ``solve_ivp`` on all runs stacked into one ODE, one call per control
period.  Trajectories are recorded ``substeps`` times per period so that the
safety check sees the states *between* sampling instants too.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .controllers import controller_at
from .problem import ReachAvoidProblem
from .system import AffineForm, System

Array = NDArray[np.float64]

__all__ = ["Trajectories", "SimulationResult", "SimulationSummary", "rollout", "simulate", "check_trajectories", "first_entry"]


@dataclass(frozen=True, eq=False)
class Trajectories:
    """``states[i, j]`` is run ``i`` at ``times[j]``; sampling instants are every ``substeps``-th time."""

    times: Array
    states: Array
    substeps: int

    @property
    def samples(self) -> Array:
        """States at the sampling instants, shape (N, horizon+1, n)."""
        return self.states[:, :: self.substeps]


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """The paper's 500-simulation figures: fractions of runs that stay safe / reach the goal."""

    safe_rate: float
    goal_rate: float
    safe: NDArray[np.bool_]
    goal: NDArray[np.bool_]
    trajectories: Trajectories

    @property
    def n(self) -> int:
        return int(self.safe.size)

    def to_json(self) -> dict:
        return {"safe_rate": self.safe_rate, "goal_rate": self.goal_rate, "n": self.n}


@dataclass(frozen=True)
class SimulationSummary:
    """The rates of ``n`` simulations as a result document records them (no trajectories)."""

    safe_rate: float
    goal_rate: float
    n: int

    def to_json(self) -> dict:
        return {"safe_rate": self.safe_rate, "goal_rate": self.goal_rate, "n": self.n}


@lru_cache(maxsize=64)
def _dense_flow(A_bytes: bytes, n: int, period: float, substeps: int) -> tuple[Array, Array]:
    A = np.frombuffer(A_bytes).reshape(n, n)
    form = AffineForm(A, np.zeros((n, 1)), np.zeros(n))
    mats = [form.flow_matrices(period * j / substeps) for j in range(substeps + 1)]
    return np.stack([m[0] for m in mats]), np.stack([m[1] for m in mats])


def dense_flow(form: AffineForm, period: float, substeps: int) -> tuple[Array, Array]:
    """``Phi(tau_j), Gamma(tau_j)`` for ``tau_j = j * period / substeps``, j = 0..substeps (cached)."""
    return _dense_flow(np.ascontiguousarray(form.A).tobytes(), form.A.shape[0], float(period), int(substeps))


def rollout(
    system: System,
    controller,
    x0s: ArrayLike,
    horizon: int,
    substeps: int = 20,
    method: str = "auto",
    rtol: float = 1e-10,
    atol: float = 1e-10,
) -> Trajectories:
    """Integrate ``len(x0s)`` closed-loop runs for ``horizon`` periods.

    Period ``k`` holds ``controller.at(k)`` (a switched controller changes at its switch).

    ``method``: ``"exact"`` (affine plants only), ``"scipy"`` (``solve_ivp``, RK45 with
    the given tolerances) or ``"auto"`` (exact when the plant is affine).
    """
    x = np.array(x0s, dtype=float, ndmin=2)
    N, n = x.shape
    if method == "auto":
        method = "exact" if system.affine is not None else "scipy"
    if method == "exact" and system.affine is None:
        raise ValueError("exact rollouts need an affine plant")
    dt = system.period / substeps
    out = np.empty((N, horizon * substeps + 1, n))
    out[:, 0] = x
    with np.errstate(over="ignore", invalid="ignore"):
        _integrate(system, controller, x, out, horizon, substeps, method, rtol, atol)
    times = dt * np.arange(horizon * substeps + 1)
    return Trajectories(times=times, states=out, substeps=substeps)


def _integrate(system, controller, x, out, horizon, substeps, method, rtol, atol) -> None:
    """Fill ``out[:, 1:]`` period by period (see :func:`rollout`)."""
    N, n = x.shape
    if method == "exact":
        form = system.affine
        Phi, Gam = dense_flow(form, system.period, substeps)
        for k in range(horizon):
            w = controller_at(controller, k)(x) @ form.B.T + form.c  # (N, n): B u + c, held over the period
            seg = np.einsum("jab,nb->nja", Phi[1:], x) + np.einsum("jab,nb->nja", Gam[1:], w)
            out[:, k * substeps + 1 : (k + 1) * substeps + 1] = seg
            x = seg[:, -1]
    else:
        from scipy.integrate import solve_ivp

        t_eval = system.period / substeps * np.arange(1, substeps + 1)
        t_eval[-1] = system.period
        for k in range(horizon):
            u = controller_at(controller, k)(x)

            def rhs(_t, y, u=u):
                return system.f(y.reshape(N, n), u).reshape(-1)

            sol = solve_ivp(rhs, (0.0, system.period), x.reshape(-1), t_eval=t_eval, rtol=rtol, atol=atol)
            if not sol.success:
                raise RuntimeError(f"integration failed in period {k}: {sol.message}")
            seg = sol.y.T.reshape(substeps, N, n).transpose(1, 0, 2)
            out[:, k * substeps + 1 : (k + 1) * substeps + 1] = seg
            x = seg[:, -1]


def first_entry(problem: ReachAvoidProblem, controller, x0s: ArrayLike, periods: int, method: str = "auto"):
    """The first of ``x0s`` whose dense rollout (40 states a period) enters the unsafe set, and when.

    Returns ``(x0, t)`` or None: the verifiers' confirmation of a counterexample.
    """
    x0s = np.array(x0s, dtype=float, ndmin=2)
    traj = rollout(problem.system, controller, x0s, periods, substeps=40, method=method, rtol=1e-9, atol=1e-10)
    inside = problem.unsafe.contains_points(traj.states)  # (N, T)
    hit = np.flatnonzero(inside.any(axis=1))
    if hit.size == 0:
        return None
    i = hit[0]
    return x0s[i], float(traj.times[np.argmax(inside[i])])


def check_trajectories(problem: ReachAvoidProblem, traj: Trajectories) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Per run: (never in the unsafe set at any recorded time, in the goal at some recorded time).

    A run whose states overflow (a diverging closed loop) counts as neither: nothing
    can be said of it after that.
    """
    finite = np.all(np.isfinite(traj.states), axis=(1, 2))
    safe = ~np.any(problem.unsafe.contains_points(traj.states), axis=1) & finite
    goal = np.any(problem.goal.contains_points(traj.states), axis=1) & finite
    return safe, goal


def simulate(
    problem: ReachAvoidProblem,
    controller,
    n: int = 500,
    seed: int = 0,
    substeps: int = 20,
    method: str = "auto",
) -> SimulationResult:
    """Safe-control and goal-reaching rates of ``n`` random runs from ``X_0`` (paper, Section 4).

    Initial states: scrambled Sobol points (seeded, uniform on ``X_0``).  A run is safe
    when no recorded state (``substeps`` per period) lies in ``X_u``, and reaches the goal
    when some recorded state lies in ``X_g`` (the paper's definition: some ``t' <= T``).
    """
    if n < 1:
        raise ValueError("need at least one simulation")
    x0s = problem.x0.sample(n, seed=seed)
    traj = rollout(problem.system, controller, x0s, problem.horizon, substeps=substeps, method=method)
    safe, goal = check_trajectories(problem, traj)
    return SimulationResult(float(safe.mean()), float(goal.mean()), safe, goal, traj)
