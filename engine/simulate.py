"""Float rollouts of the closed loop under zero-order hold, and the paper's rates.

The same ``System`` the verifiers read is integrated here on floats: either
exactly (affine plants: matrix exponentials at every dense instant) or with
scipy's ``solve_ivp`` on all runs stacked into one ODE, one call per control
period.  Trajectories are recorded ``substeps`` times per period so that the
safety check sees the states *between* sampling instants too.  A discrete-time
plant (``System(discrete=True)``) is iterated exactly, ``x_{k+1} = F(x_k, u_k)``, and
recorded at the sampling instants only (its state is constant in between).  A
controller with a set of inputs (``input_choices``: a pilot's choices) applies the
choice ``choices[i, k]`` of run ``i`` at step ``k`` (the first allowed input when not
given).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .controllers import controller_at
from .problem import ReachAvoidProblem
from .properties import outside_depth
from .system import AffineForm, System

Array = NDArray[np.float64]

__all__ = [
    "Trajectories",
    "SimulationResult",
    "SimulationSummary",
    "rollout",
    "simulate",
    "check_trajectories",
    "first_entry",
    "goal_miss",
    "outside_depth",
    "property_violations",
    "property_miss",
]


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

    @property
    def diverged(self) -> NDArray[np.bool_]:
        """Per run: some recorded state is not finite (the closed loop blew up; neither safe nor goal)."""
        return ~np.all(np.isfinite(self.trajectories.states), axis=(1, 2))

    def to_json(self) -> dict:
        return {"safe_rate": self.safe_rate, "goal_rate": self.goal_rate, "n": self.n, "diverged": int(self.diverged.sum())}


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
    choices: ArrayLike | None = None,
) -> Trajectories:
    """Integrate ``len(x0s)`` closed-loop runs for ``horizon`` periods.

    Period ``k`` holds ``controller.at(k)`` (a switched controller changes at its switch).

    ``method``: ``"exact"`` (affine plants only), ``"scipy"`` (``solve_ivp``, RK45 with
    the given tolerances) or ``"auto"`` (exact when the plant is affine).  A discrete-time
    plant is iterated (``substeps``, ``method`` and the tolerances do not apply; the result
    has one state a period).  ``choices`` (N, horizon) integers: for a controller with a set
    of inputs, run ``i`` applies allowed input ``choices[i, k] mod count`` at step ``k``
    (:meth:`engine.controllers.ModeSwitchingController.input_choices`); default 0.
    """
    x = np.array(x0s, dtype=float, ndmin=2)
    N, n = x.shape
    if system.discrete:
        return _iterate(system, controller, x, horizon, choices)
    if choices is not None:
        raise ValueError("input choices apply to controllers with a set of inputs on discrete-time plants")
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


def step_inputs(controller, x: Array, choice: ArrayLike | None = None) -> Array:
    """The inputs (N, m) the runs ``x`` apply: the controller's, or for a controller with a set of
    inputs the allowed input ``choice[i] mod count`` of run ``i`` (the first when ``choice`` is None)."""
    pick = getattr(controller, "input_choices", None)
    if pick is None:
        return np.asarray(controller(x), dtype=float).reshape(x.shape[0], -1)
    U, count = pick(x)
    c = np.zeros(x.shape[0], dtype=np.int64) if choice is None else np.asarray(choice, dtype=np.int64).reshape(-1) % count
    return U[np.arange(x.shape[0]), c]


def _iterate(system, controller, x, horizon, choices) -> Trajectories:
    """Discrete-time runs: ``x_{k+1} = F(x_k, u_k)`` for ``k < horizon`` (see :func:`rollout`)."""
    N, n = x.shape
    if choices is not None:
        choices = np.asarray(choices, dtype=np.int64).reshape(N, -1)
        if choices.shape[1] < horizon:
            raise ValueError(f"choices must give one choice per run and step ({horizon} steps), got {choices.shape[1]}")
    out = np.full((N, horizon + 1, n), np.nan)
    out[:, 0] = x
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(horizon):
            alive = np.flatnonzero(np.all(np.isfinite(x), axis=1) & (np.abs(x).max(axis=1, initial=0.0) <= BLOWUP))
            nxt = np.full_like(x, np.nan)
            if alive.size:
                c = None if choices is None else choices[alive, k]
                u = step_inputs(controller_at(controller, k), x[alive], c)
                nxt[alive] = system.f(x[alive], u)
            out[:, k + 1] = nxt
            x = nxt
    return Trajectories(times=system.period * np.arange(horizon + 1), states=out, substeps=1)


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
        t_eval = system.period / substeps * np.arange(1, substeps + 1)
        t_eval[-1] = system.period
        alive = np.all(np.isfinite(x), axis=1)
        for k in range(horizon):
            seg = np.full((N, substeps, n), np.nan)
            idx = np.flatnonzero(alive)
            if idx.size:
                u = np.asarray(controller_at(controller, k)(x[idx]), dtype=float).reshape(idx.size, -1)
                idx = idx[np.all(np.isfinite(u), axis=1)]  # a non-finite control: the run diverged
                u = u[np.all(np.isfinite(u), axis=1)]
            if idx.size:
                seg[idx] = _period_scipy(system, x[idx], u, t_eval, rtol, atol)
            out[:, k * substeps + 1 : (k + 1) * substeps + 1] = seg
            x = seg[:, -1]
            alive = np.all(np.isfinite(x), axis=1)


BLOWUP = 1e9
"""A state beyond this magnitude counts as escaped to infinity (the run diverged), as in the affine verifier."""


class _Stop(Exception):
    def __init__(self, why: str):
        self.why = why


def _solve(system, x, u, t_eval, rtol, atol):
    """One stacked ``solve_ivp`` over a period: ``(states (N, S, n) or None, status)``.

    status: ``"ok"``; ``"failed"`` (scipy gave up, the states it reached are kept, NaN
    after them); ``"escaped"`` (a state beyond :data:`BLOWUP` or a derivative that is not
    finite: scipy would loop on NaN forever).
    """
    from scipy.integrate import solve_ivp

    N, n = x.shape
    def rhs(_t, y):
        dy = system.f(y.reshape(N, n), u).reshape(-1)
        if not (np.all(np.isfinite(dy)) and np.abs(y).max(initial=0.0) <= BLOWUP):
            raise _Stop("escaped")
        return dy

    try:
        sol = solve_ivp(rhs, (0.0, t_eval[-1]), x.reshape(-1), t_eval=t_eval, rtol=rtol, atol=atol)
    except _Stop as stop:
        return None, stop.why
    seg = np.full((N, len(t_eval), n), np.nan)
    seg[:, : sol.y.shape[1]] = sol.y.T.reshape(-1, N, n).transpose(1, 0, 2)
    return seg, "ok" if sol.success else "failed"


def _period_scipy(system, x, u, t_eval, rtol, atol) -> Array:
    """States of the runs ``x`` (N, n) at ``t_eval`` under the held controls ``u``, (N, S, n).

    All runs are one stacked ODE.  When it cannot be integrated (a run escapes to
    infinity within the period, i.e. beyond :data:`BLOWUP`, or its derivative is not
    finite), each run is first integrated loosely (``rtol = 1e-3``: an escape takes
    ~25x fewer steps than at 1e-10) to see whether it escapes; the others are integrated
    again at the given tolerances.  A run that escapes gets NaN for the whole period (it
    diverged: neither safe nor goal-reaching, see :func:`check_trajectories`; nothing
    is claimed of it, so nothing loosely computed is kept); one on which scipy gives up
    keeps the states it reached.
    """
    N, n = x.shape
    seg, status = _solve(system, x, u, t_eval, rtol, atol)
    if status == "ok" or N == 1:
        return seg if seg is not None else np.full((N, len(t_eval), n), np.nan)
    out = np.full((N, len(t_eval), n), np.nan)
    escapes = np.array([_solve(system, x[i : i + 1], u[i : i + 1], t_eval, 1e-3, 1e-3)[1] == "escaped" for i in range(N)])
    rest = np.flatnonzero(~escapes)
    if 0 < rest.size < N:
        out[rest] = _period_scipy(system, x[rest], u[rest], t_eval, rtol, atol)
    elif rest.size == N:  # none escapes loosely, yet together they failed: one by one, accurately
        for i in range(N):
            out[i] = _period_scipy(system, x[i : i + 1], u[i : i + 1], t_eval, rtol, atol)[0]
    return out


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


def goal_miss(problem: ReachAvoidProblem, controller, x0s: ArrayLike, method: str = "auto"):
    """The run from ``x0s`` farthest outside the goal at every instant of ``problem.goal_steps()``, or None.

    Dense rollouts (40 states a period, tight tolerances); a run counts when, at
    every allowed sampling instant, it is outside the goal by more than 1e-9 of the
    state's scale (so integration error cannot fake it).  Returns ``(x0, t, x_t)``
    with ``t`` the allowed instant where the run is nearest the goal.
    """
    x0s = np.array(x0s, dtype=float, ndmin=2)
    steps = list(problem.goal_steps())
    traj = rollout(problem.system, controller, x0s, steps[-1], substeps=40, method=method, rtol=1e-11, atol=1e-12)
    A, b = problem.goal.halfspaces()
    at = traj.samples[:, steps]  # (N, S, n)
    depth = (at @ A.T - b).max(axis=2)  # > 0: outside
    margin = 1e-9 * (1.0 + np.abs(at).max(axis=2))
    finite = np.all(np.isfinite(at), axis=(1, 2))
    miss = np.all(depth > margin, axis=1) & finite
    if not miss.any():
        return None
    score = np.where(miss, depth.min(axis=1), -np.inf)
    i = int(np.argmax(score))
    j = int(np.argmin(depth[i]))
    return x0s[i], float(steps[j] * problem.system.period), at[i, j]


def property_violations(problem: ReachAvoidProblem, traj: Trajectories) -> list:
    """Per run: the first confirmed violation of any part of ``problem``'s property, or None.

    A run violates a part when some recorded state (at its time ``t``) is, by more
    than ``1e-9 (1 + |x|)`` (so that integration error cannot fake it): inside the
    unsafe set; outside the safe set; inside an ``avoid`` condition's region or
    outside an ``inside`` condition's region at a time of its window; or, at every
    allowed sampling instant, outside the goal.  Runs that overflow count as no
    violation (nothing can be said of them).  Each entry is ``(what, t, x_t)``.
    """
    X, times = traj.states, traj.times
    N = X.shape[0]
    margin = 1e-9 * (1.0 + np.abs(X).max(axis=-1))  # (N, T)
    finite = np.all(np.isfinite(X), axis=(1, 2))
    out: list = [None] * N
    best_t = np.full(N, np.inf)
    parts = problem.parts
    with np.errstate(invalid="ignore"):
        for part in parts:
            if not part.safety:
                continue
            m = part.violated(problem, X, times, margin)
            hit = m.any(axis=1) & finite
            for i in np.flatnonzero(hit):
                j = int(np.argmax(m[i]))
                if times[j] < best_t[i]:
                    best_t[i] = times[j]
                    out[i] = (part.what, float(times[j]), X[i, j])
    for part in parts:
        if not part.safety:
            for i, miss in enumerate(part.misses(problem, traj)):
                if out[i] is None and miss is not None:
                    out[i] = miss
    return out


def property_miss(problem: ReachAvoidProblem, controller, x0s: ArrayLike, method: str = "auto", choices: ArrayLike | None = None):
    """The first of ``x0s`` whose dense run (40 states a period, tight tolerances) violates the property.

    Returns ``(x0, what, t, x_t)`` (see :func:`property_violations`) or None: the
    confirmation of a counterexample for any property kind.  ``choices``: the input choices
    of each run (discrete-time plants, :func:`rollout`).
    """
    x0s = np.array(x0s, dtype=float, ndmin=2)
    traj = rollout(problem.system, controller, x0s, problem.horizon, substeps=40, method=method, rtol=1e-10, atol=1e-11,
                   choices=choices)
    for i, v in enumerate(property_violations(problem, traj)):
        if v is not None:
            return (x0s[i],) + v
    return None


def check_trajectories(problem: ReachAvoidProblem, traj: Trajectories) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Per run: (never in the unsafe set at any recorded time, in the goal at some recorded time).

    Without an unsafe set every finite run is safe.  "Safe" covers every safety part
    of the property (the safe set, windowed conditions); without a goal every finite
    run counts as reaching it.  A goal restricted to sampling
    instants (``problem.goal_at`` other than ``"any-step"``) is checked at those.
    A run whose states overflow (a diverging closed loop) counts as neither: nothing
    can be said of it after that.
    """
    finite = np.all(np.isfinite(traj.states), axis=(1, 2))
    safe, goal = finite.copy(), finite.copy()
    with np.errstate(invalid="ignore"):
        for part in problem.parts:
            if part.safety:
                safe &= ~np.any(part.rate_bad(problem, traj.states, traj.times), axis=1)
            else:
                goal &= part.reached(problem, traj)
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
