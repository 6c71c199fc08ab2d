"""Symbolic flow (remainders carried across control periods as symbols, issue 11 item 2's missing part).

* the interval Jacobian (forward-mode differentiation on intervals) contains the
  finite-difference Jacobians at dense points of the box;
* the flow sensitivity ``Phi(h) in E +- Er`` contains the exact fundamental matrix of
  constant matrices at the corners of ``[A]`` and of piecewise-constant matrices
  switching between them (the time-variation term is what admits those), and its
  ``D`` bounds ``|Phi(tau) Z| 1`` at every ``tau`` of a dense grid;
* the network passes the caller's symbols: ``controller(x(xi) + r + L e)`` lies in
  ``u(xi) + Lu e`` at corner, dense and remainder points, for the same ``e``;
* one sub-step: pairs of runs (centre, and ``L e`` away under a control ``Lu e`` away)
  differ by at most ``D`` and end within ``L_new e +- extra``, with a sampled excess that
  a bound without the error term would miss; the first period's time-interval models
  hold each run pointwise in ``(xi, tau)`` (without ``[-D, D]`` they do not);
* closed loops: the exact solution of a linear plant under a linear feedback lies in
  every time-point set and the symbolic flow is tighter than the re-framed one; the
  boxed fallback (a refused sensitivity) and the symbol cap stay sound on dense runs.
  TORA (Benchmark 9) and the Unicycle: tests/test_arch.py.
"""

import numpy as np
import pytest
import scipy.linalg
from test_abstraction import _net, _points, _tm_state
from test_reach_taylor import _starts

from engine.abstraction import LayerwiseAbstraction
from engine.arith.interval import Interval
from engine.controllers import LinearController
from engine.problem import ReachAvoidProblem
from engine.reach import TaylorReachOptions, verify
from engine.arith.taylor import TM, space
from engine.reach.sensitivity import flow_sensitivity, interval_jacobian, model_jacobian
from engine.sets import Box
from engine.simulate import rollout
from engine.system import FLOAT_OPS, System


def _dyn(x, u, ops):
    return ops.stack([
        x[..., 3] * ops.cos(x[..., 2]) + 0.5 * u[..., 0],
        x[..., 3] * ops.sin(x[..., 2]) / (1.0 + x[..., 0] ** 2),
        ops.exp(0.3 * x[..., 1]) * u[..., 1] - 2.0,
        ops.sqrt(x[..., 3]) * ops.tanh(u[..., 0]) - x[..., 0] * x[..., 1],
    ])


def _fd_jacobian(f, x, u, eps=1e-6):
    n, m = len(x), len(u)
    cols = []
    for j in range(n + m):
        d = np.zeros(n + m)
        d[j] = eps
        hi = f((x + d[:n])[None], (u + d[n:])[None], FLOAT_OPS)[0]
        lo = f((x - d[:n])[None], (u - d[n:])[None], FLOAT_OPS)[0]
        cols.append((hi - lo) / (2 * eps))
    return np.stack(cols, axis=1)


def test_interval_jacobian_contains_the_jacobian_at_dense_points():
    system = System(n=4, m=2, period=0.1, dynamics=_dyn)
    X = Interval(np.array([0.1, -0.2, 1.0, 2.0]), np.array([0.3, 0.1, 1.4, 2.5]))
    U = Interval(np.array([0.5, -1.0]), np.array([0.7, 1.0]))
    Ax, Bu = interval_jacobian(system, X, U)
    lo = np.hstack([Ax.lo, Bu.lo])
    hi = np.hstack([Ax.hi, Bu.hi])
    rng = np.random.default_rng(0)
    corners = np.array(np.meshgrid(*[[0.0, 1.0]] * 6)).reshape(6, -1).T
    for t in np.vstack([corners, rng.random((300, 6))]):
        x = X.lo + (X.hi - X.lo) * t[:4]
        u = U.lo + (U.hi - U.lo) * t[4:]
        J = _fd_jacobian(_dyn, x, u)
        assert np.all(J >= lo - 1e-6) and np.all(J <= hi + 1e-6)
    # and not vacuous: the entry d(x1')/d(x3) = -x4 sin x3 is bounded by its exact range
    assert -2.5 * np.sin(1.4) - 1e-9 <= Ax.lo[0, 2] and Ax.hi[0, 2] <= -2.0 * np.sin(1.0) + 1e-9


def test_model_jacobian_contains_the_jacobian_along_the_models_and_is_tighter_than_the_box():
    """``model_jacobian`` on a state model over ``(xi, tau)`` and a control model correlated with it:
    the finite-difference Jacobian at ``(x(z) + r, u(z) + r')`` for dense points ``z`` of the domain
    (its corners too) and ``r``, ``r'`` at the remainders' ends and inside lies in it; and it is
    tighter than the box Jacobian of the models' ranges where the dependence on ``xi`` cancels."""
    rng = np.random.default_rng(3)
    sp = space(4, 3, 0.1)
    lin = np.zeros((4, sp.M))
    for i in range(4):
        lin[i, sp.linear[i]] = 1.0
    c = np.zeros((4, sp.M))
    c[:, 0] = [0.2, -0.05, 1.2, 2.2]
    c += lin * np.array([0.1, 0.15, 0.2, 0.25])[:, None]
    c[0, sp.linear[1]] = 0.05  # x1 and x2 correlated through xi_2
    c[2, sp.linear[0]] = -0.1
    tau = sp.index[(0, 0, 0, 0, 1)]
    c[:, tau] = [0.3, -0.2, 0.5, 0.4]
    sq = sp.index[(2, 0, 0, 0, 0)]
    c[1, sq] = 0.02
    x = TM(sp, c, Interval(np.full(4, -1e-3), np.full(4, 2e-3)))
    cu = np.zeros((2, sp.M))
    cu[:, 0] = [0.6, 0.1]
    cu[0, sp.linear[0]], cu[0, sp.linear[3]] = -0.05, 0.04  # the control follows the state
    cu[1, sp.linear[2]] = 0.5
    u = TM(sp, cu, Interval(np.full(2, -1e-3), np.full(2, 1e-3)))
    Mx, Mu = model_jacobian(System(n=4, m=2, period=0.1, dynamics=_dyn), x, u)
    lo, hi = np.hstack([Mx.lo, Mu.lo]), np.hstack([Mx.hi, Mu.hi])
    corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * 4 + [[0.0, 0.1]])).reshape(5, -1).T
    pts = np.vstack([corners, np.column_stack([rng.uniform(-1, 1, (300, 4)), rng.uniform(0, 0.1, 300)])])
    for j, z in enumerate(pts):
        pick = (lambda iv: iv.lo if j % 3 == 0 else iv.hi if j % 3 == 1 else iv.lo + (iv.hi - iv.lo) * rng.random(iv.lo.shape))
        xs = x.eval_poly(z[None])[0] + pick(x.rem)
        us = u.eval_poly(z[None])[0] + pick(u.rem)
        J = _fd_jacobian(_dyn, xs, us)
        assert np.all(J >= lo - 1e-6) and np.all(J <= hi + 1e-6), j
    Bx, Bu = interval_jacobian(System(n=4, m=2, period=0.1, dynamics=_dyn), x.range(), u.range())
    box_w = np.hstack([Bx.hi - Bx.lo, Bu.hi - Bu.lo])
    assert np.all(np.isfinite(hi - lo)) and np.min((hi - lo)[box_w > 0] / box_w[box_w > 0]) < 0.8


def _aug(A, B):
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    return M


def test_flow_sensitivity_contains_constant_and_switching_matrices():
    rng = np.random.default_rng(1)
    n, m, h = 3, 1, 0.5
    Am = rng.normal(0, 1, (n, n))
    Bm = rng.normal(0, 1, (n, m))
    Ar = 0.05 * np.abs(rng.normal(0, 1, (n, n)))
    Br = 0.05 * np.abs(rng.normal(0, 1, (n, m)))
    Z = rng.normal(0, 0.1, (n + m, 5))
    sens = flow_sensitivity(Interval(Am - Ar, Am + Ar), Interval(Bm - Br, Bm + Br), h, Z)
    lo, hi = sens.E - sens.Er, sens.E + sens.Er
    # the midpoint matrix's exponential, to rounding
    exact = scipy.linalg.expm(_aug(Am, Bm) * h)
    assert np.all(exact >= lo) and np.all(exact <= hi)

    def pick():
        s = rng.choice([-1.0, 1.0], (n, n + m))
        return Am + s[:, :n] * Ar, Bm + s[:, n:] * Br

    taus = np.linspace(0, h, 41)
    worst_gap = 0.0
    for trial in range(40):
        # piecewise constant A(t), switching among corner matrices 1 to 8 times
        pieces = int(rng.integers(1, 9))
        cuts = np.sort(rng.uniform(0, h, pieces - 1))
        edges = np.concatenate([[0.0], cuts, [h]])
        mats = [_aug(*pick()) for _ in range(pieces)]
        Phi = np.eye(n + m)
        for M, a, b in zip(mats, edges[:-1], edges[1:]):
            Phi = scipy.linalg.expm(M * (b - a)) @ Phi
        assert np.all(Phi >= lo) and np.all(Phi <= hi), trial
        worst_gap = max(worst_gap, float(np.max(np.abs(Phi - sens.E) / sens.Er)))
        # D bounds |Phi(tau) Z e| over the sub-step
        for tau in taus:
            P = np.eye(n + m)
            for M, a, b in zip(mats, edges[:-1], edges[1:]):
                if tau <= a:
                    break
                P = scipy.linalg.expm(M * (min(b, tau) - a)) @ P
            assert np.all(np.abs(P @ Z).sum(axis=1)[:n] <= sens.D), (trial, tau)
    # the error term is needed: corner matrices reach a good part of it (a bound that dropped
    # the time-variation term would exclude them)
    assert worst_gap > 0.1


def test_flow_sensitivity_refuses_a_too_long_step():
    A = Interval(np.full((2, 2), 40.0))
    assert flow_sensitivity(A, Interval(np.zeros((2, 1))), 1.0, np.ones((3, 1))) is None


@pytest.mark.parametrize("sizes,acts", [((3, 20, 20, 1), ("relu", "relu", "linear")), ((3, 16, 16, 2), ("tanh", "relu", "sigmoid"))])
def test_network_passes_the_callers_symbols(sizes, acts):
    rng = np.random.default_rng(5)
    ctrl = _net(rng, sizes, acts)
    ab = LayerwiseAbstraction(degree=3)
    for trial in range(4):
        x = _tm_state(3, 3, rng)
        L = rng.normal(0, 0.02, (3, 6))
        u, Lu = ab.abstract_with_symbols(ctrl, x, L)
        assert Lu.shape == (sizes[-1], 6)
        xi, state = _points(x, rng, 300)
        signs = np.array(np.meshgrid(*[[-1.0, 1.0]] * 6)).reshape(6, -1).T
        es = np.vstack([signs, rng.uniform(-1, 1, (len(xi) - len(signs) if len(xi) > len(signs) else 1, 6))])[: len(xi)]
        st = state + es @ L.T
        val = ctrl(st)
        enc = u.eval_poly(xi) + es @ Lu.T
        assert np.all(val <= enc + u.rem.hi + 1e-12) and np.all(val >= enc + u.rem.lo - 1e-12), trial
        # the symbols are used: boxing them (the same e for all points) would be wider
        assert np.abs(Lu).sum() > 0


def _linear_loop():
    A = np.array([[0.0, 1.0], [-1.0, -0.2]])
    B = np.array([[0.0], [1.0]])
    K = np.array([[-0.8, -0.6]])
    sys_ = System(n=2, m=1, period=0.5, dynamics=lambda x, u, ops: ops.stack([x[..., 1], -x[..., 0] - 0.2 * x[..., 1] + u[..., 0]]))
    p = ReachAvoidProblem(system=sys_, x0=Box([0.9, -0.1], [1.1, 0.1]), unsafe=Box([5.0, 5.0], [6.0, 6.0]), goal=None, horizon=12)
    return p, LinearController(K, np.zeros(1)), A, B, K


def test_exact_solution_of_a_linear_loop_inside_and_tighter_than_reframing():
    p, ctrl, A, B, K = _linear_loop()
    E = scipy.linalg.expm(_aug(A, B) * 0.5)
    step = E[:2, :2] + E[:2, 2:] @ K  # x_{k+1} = (Phi + Gamma K) x_k under the held control
    res = {}
    for sym in (True, False):
        r = verify(p, ctrl, TaylorReachOptions(order=4, substeps=1, symbolic_flow=sym, counterexample=False))
        assert r.flowpipe.horizon == p.horizon
        x = p.x0.vertices()
        for k in range(p.horizon + 1):
            assert r.flowpipe.time_point_sets[k].contains_points(x, tol=1e-9).all(), (sym, k)
            x = x @ step.T
        res[sym] = np.ptp(r.flowpipe.last.points, axis=0)
    x = p.x0.vertices()
    for _ in range(p.horizon):
        x = x @ step.T
    exact = np.ptp(x, axis=0)
    assert np.all(res[True] <= res[False] * (1 + 1e-9))
    assert np.all(res[True] <= exact * 1.05), (res[True], exact)


def _assert_dense_inside(p, ctrl, fp, seed=2, n=500, sub=20):
    traj = rollout(p.system, ctrl, _starts(p.x0, n, seed), fp.horizon, substeps=sub, method="scipy", rtol=1e-10, atol=1e-12)
    for k in range(fp.horizon):
        seg = traj.states[:, k * sub : (k + 1) * sub + 1].reshape(-1, p.system.n)
        assert fp.time_interval_sets[k].contains_points(seg, tol=1e-7).all(), k
        assert fp.time_point_sets[k + 1].contains_points(traj.states[:, (k + 1) * sub], tol=1e-7).all(), k


def _pendulum_net_problem(dynamics):
    rng = np.random.default_rng(11)
    ctrl = _net(rng, (2, 16, 16, 1), ("relu", "relu", "linear"))
    sys_ = System(n=2, m=1, period=0.1, dynamics=dynamics)
    p = ReachAvoidProblem(system=sys_, x0=Box([0.4, -0.05], [0.5, 0.05]), unsafe=Box([5.0, 5.0], [6.0, 6.0]), goal=None, horizon=15)
    return p, ctrl


def test_symbol_cap_and_dense_runs():
    p, ctrl = _pendulum_net_problem(lambda x, u, ops: ops.stack([x[..., 1], -ops.sin(x[..., 0]) + 0.3 * u[..., 0]]))
    wide = verify(p, ctrl, TaylorReachOptions(order=3, counterexample=False))
    capped = verify(p, ctrl, TaylorReachOptions(order=3, counterexample=False, max_symbols=4))
    assert wide.flowpipe.horizon == capped.flowpipe.horizon == p.horizon
    for r in (wide, capped):
        _assert_dense_inside(p, ctrl, r.flowpipe)


def test_model_jacobian_flow_encloses_dense_runs_and_needs_the_symbolic_flow():
    """The symbolic flow with its sensitivity's Jacobian bounded along the models
    (``model_jacobian=True``) over the horizon: 500 dense runs and the corners inside every
    time-interval and time-point set; the setting is refused where there are no symbols."""
    p, ctrl = _pendulum_net_problem(lambda x, u, ops: ops.stack([x[..., 1], -ops.sin(x[..., 0]) * x[..., 1] + 0.3 * u[..., 0]]))
    r = verify(p, ctrl, TaylorReachOptions(order=3, counterexample=False, model_jacobian=True))
    assert r.flowpipe.horizon == p.horizon
    _assert_dense_inside(p, ctrl, r.flowpipe)
    with pytest.raises(ValueError, match="model_jacobian"):
        TaylorReachOptions(model_jacobian=True, symbolic_flow=False)
    with pytest.raises(ValueError, match="model_jacobian"):
        TaylorReachOptions(model_jacobian=1)


def test_refused_sensitivity_falls_back_to_boxes(monkeypatch):
    """Where no sensitivity is found (a step too long for the series, a Jacobian that cannot be
    bounded) the symbols are boxed into the model and the sub-step is redone: still sound."""
    import engine.reach.sensitivity as sens

    p, ctrl = _pendulum_net_problem(lambda x, u, ops: ops.stack([x[..., 1], -ops.sin(x[..., 0]) + 0.3 * u[..., 0]]))
    calls = []
    real = sens.flow_sensitivity

    def refuse_odd(*args):
        calls.append(1)
        return None if len(calls) % 2 else real(*args)

    monkeypatch.setattr(sens, "flow_sensitivity", refuse_odd)
    r = verify(p, ctrl, TaylorReachOptions(order=3, counterexample=False))
    assert r.flowpipe.horizon == p.horizon and len(calls) >= p.horizon
    _assert_dense_inside(p, ctrl, r.flowpipe)


def test_first_period_models_hold_each_run_pointwise():
    """The time-interval models of the first period, as functions of ``(xi, tau)``, hold the run
    from ``x0 = c + r xi`` under the network's exact control (the symbols' ``[-D, D]`` included:
    the control's remainder is a symbol, so the centre flowpipe alone follows the control's
    polynomial, not the network)."""
    from scipy.integrate import solve_ivp

    rng = np.random.default_rng(4)
    ctrl = _net(rng, (2, 16, 16, 1), ("relu", "relu", "linear"))
    sys_ = System(n=2, m=1, period=0.5, dynamics=lambda x, u, ops: ops.stack([x[..., 1], 0.1 * ops.sin(x[..., 0]) + u[..., 0]]))
    p = ReachAvoidProblem(system=sys_, x0=Box([-0.3, -0.3], [0.3, 0.3]), unsafe=Box([5.0, 5.0], [6.0, 6.0]), goal=None, horizon=1)
    res = verify(p, ctrl, TaylorReachOptions(order=3, substeps=2, counterexample=False))
    flows = res.flowpipe.models(0)  # the time-interval models, as the verifier bounds them
    assert len(flows) == 2
    h = 0.25
    corners = np.array([[-1, -1], [-1, 1], [1, -1], [1, 1.0]])
    xis = np.vstack([corners, rng.uniform(-1, 1, (150, 2))])
    taus = np.linspace(0, h, 11)
    worst = 0.0
    for xi in xis:
        x0 = p.x0.center + p.x0.radius * xi
        u = float(np.asarray(ctrl(x0[None])).ravel()[0])
        sol = solve_ivp(lambda t, x: [x[1], 0.1 * np.sin(x[0]) + u], (0, 2 * h), x0, t_eval=np.concatenate([taus, h + taus[1:]]),
                        rtol=1e-11, atol=1e-12)
        for j, flow in enumerate(flows):
            ys = sol.y.T[j * 10 : j * 10 + 11]
            z = np.column_stack([np.tile(xi, (11, 1)), taus])
            model = flow.eval_poly(z)
            lo, hi = model + flow.rem.lo, model + flow.rem.hi
            assert np.all(ys >= lo - 1e-9) and np.all(ys <= hi + 1e-9), (xi, j)
            worst = max(worst, float(np.max(np.maximum(ys - model, model - ys))))
    # the symbols' part matters here: the runs stray from the polynomial by more than rounding
    assert worst > 1e-4


def test_carried_symbols_hold_pairs_of_runs_and_the_error_term_is_needed():
    """One sub-step of a nonlinear plant: a centre run from ``x(xi)`` under ``b`` and a true run from
    ``x(xi) + L e`` under ``b + Lu e`` differ by at most ``D`` at every instant and by
    ``L_new e +- extra`` at the end; the sampled excess over ``L_new e`` is nonzero (the plant is
    not linear), so a bound without ``extra`` (the sensitivity's ``Er``) would exclude these runs."""
    from scipy.integrate import solve_ivp

    from engine.arith.taylor import TM, TM_OPS, space
    from engine.reach.flow import carry_symbols as _carry_symbols, picard as _picard, validate_remainder as _validate

    dyn = lambda x, u, ops: ops.stack([x[..., 1], -ops.sin(2.0 * x[..., 0]) + u[..., 0]])
    system = System(n=2, m=1, period=0.25, dynamics=dyn)
    h, K = 0.25, 3
    sp, spt = space(2, K), space(2, K + 1, h)
    x = sp.variables() * np.array([0.1, 0.1]) + np.array([0.3, -0.2])
    u = sp.constant(np.array([0.2]))
    rng = np.random.default_rng(8)
    L = rng.normal(0, 0.03, (2, 3))
    Lu = rng.normal(0, 0.3, (1, 3))
    f = lambda s, v: system.rhs(s, v, TM_OPS)
    X0, U = x.with_time(spt), u.with_time(spt)
    q = _picard(f, X0, U, K + 1)
    flow = TM(spt, q.c, _validate(f, X0, U, q))
    D, L_new, extra = _carry_symbols(system, flow, u, L, Lu, h)
    taus = np.linspace(0, h, 21)
    signs = np.array(np.meshgrid(*[[-1.0, 1.0]] * 5)).reshape(5, -1).T
    excess = 0.0
    for t in np.vstack([signs, rng.uniform(-1, 1, (100, 5))]):
        xi, e = t[:2], t[2:]
        c0 = np.array([0.3, -0.2]) + 0.1 * xi
        rhs = lambda uu: (lambda _, s: [s[1], -np.sin(2.0 * s[0]) + uu])
        c = solve_ivp(rhs(0.2), (0, h), c0, t_eval=taus, rtol=1e-12, atol=1e-13).y.T
        y = solve_ivp(rhs(0.2 + float((Lu @ e)[0])), (0, h), c0 + L @ e, t_eval=taus, rtol=1e-12, atol=1e-13).y.T
        assert np.all(np.abs(y - c) <= D + 1e-10)
        gap = np.abs(y[-1] - c[-1] - L_new @ e)
        assert np.all(gap <= extra + 1e-10), (gap, extra)
        excess = max(excess, float(gap.max()))
    assert excess > 1e-6


def test_every_scenes_dynamics_differentiates_on_intervals():
    """The symbolic flow needs the plant's interval Jacobian: every registered scene's dynamics
    gives a finite one over X_0 (and controls in [-0.1, 0.1]) that contains the finite-difference
    Jacobian at X_0's centre and at two random points (a scene it failed on would be boxed)."""
    from scenes import REGISTRY, get_scene

    rng = np.random.default_rng(0)
    for name in sorted(REGISTRY):
        p = get_scene(name).problem
        s = p.system
        lo, hi = p.x0.bounds()
        X, U = Interval(lo, hi), Interval(np.full(s.m, -0.1), np.full(s.m, 0.1))
        Ax, Bu = interval_jacobian(s, X, U)
        J_lo, J_hi = np.hstack([Ax.lo, Bu.lo]), np.hstack([Ax.hi, Bu.hi])
        assert np.all(np.isfinite(J_lo) & np.isfinite(J_hi)), name
        for t in (np.full(s.n + s.m, 0.5), rng.random(s.n + s.m), rng.random(s.n + s.m)):
            x = lo + (hi - lo) * t[: s.n]
            u = -0.1 + 0.2 * t[s.n :]
            J = _fd_jacobian(s.dynamics, x, u)
            tol = 1e-5 * (1 + np.abs(J))
            assert np.all(J >= J_lo - tol) and np.all(J <= J_hi + tol), name
