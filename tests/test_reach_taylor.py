"""The Taylor-model verifier against independent simulation, and the Bernstein error bound.

Soundness: thousands of trajectories (scipy RK45 at tight tolerances, 25 states
per period) lie in the time-interval sets, and sampling-instant states in the
time-point sets, for random network weights on the oscillator, for ACC (where
it must also contain the exact sets) and with the cross-check of a controller's
Bernstein abstraction.
"""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from engine.abstraction import BernsteinAbstraction, LayerwiseAbstraction
from engine.bernstein import bernstein_approx
from engine.controllers import LinearController, MLPController, MLPTemplate
from engine.reach import REACH_AVOID, UNKNOWN, UNSAFE, AffineReachOptions, PolynomialPointMap, TaylorReachOptions, verify
from engine.simulate import rollout
from scenes import get_scene
from scenes.acc import make_problem as acc_problem
from scenes.oscillator import TEMPLATE, make_problem as osc_problem

SIM_TOL = 1e-7


def _starts(box, n, seed):
    rng = np.random.default_rng(seed)
    corners = box.vertices()
    mids = 0.5 * (corners + np.roll(corners, 1, axis=0))
    return np.vstack([corners, mids, box.center[None], box.lo + rng.random((n, box.dim)) * (box.hi - box.lo)])


def _assert_enclosed(problem, fp, ctrl, x0s, substeps=25):
    H = fp.flowpipe.horizon
    traj = rollout(problem.system, ctrl, x0s, H, substeps=substeps, method="scipy", rtol=1e-10, atol=1e-12)
    for k in range(H):
        seg = traj.states[:, k * substeps : (k + 1) * substeps + 1].reshape(-1, problem.system.n)
        inside = fp.flowpipe.time_interval_sets[k].contains_points(seg, tol=SIM_TOL)
        assert inside.all(), f"period {k}: {np.count_nonzero(~inside)} states outside the time-interval set"
    for k in range(H + 1):
        inside = fp.flowpipe.time_point_sets[k].contains_points(traj.samples[:, k], tol=SIM_TOL)
        assert inside.all(), f"step {k}: {np.count_nonzero(~inside)} states outside the time-point set"


weights = st.lists(st.floats(-3.0, 3.0, allow_nan=False), min_size=6, max_size=6)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(weights, st.sampled_from([LayerwiseAbstraction, BernsteinAbstraction]), st.sampled_from([1, 2]), st.integers(3, 4))
def test_oscillator_random_networks_enclosed(theta, kind, degree, order):
    problem = osc_problem(8)
    ctrl = TEMPLATE.build(theta)
    fp = verify(problem, ctrl, TaylorReachOptions(order=order, abstraction=kind(degree=degree), counterexample=False))
    assert fp.flowpipe.horizon >= 1
    _assert_enclosed(problem, fp, ctrl, _starts(problem.x0, 1500, seed=int(abs(theta[0]) * 1000)))


def test_oscillator_tanh_and_sigmoid_networks_with_biases():
    problem = osc_problem(10)
    tpl = MLPTemplate((2, 3, 1), ("tanh", "sigmoid"), bias=True)
    rng = np.random.default_rng(3)
    for _ in range(3):
        ctrl = tpl.build(rng.uniform(-2, 2, tpl.size))
        fp = verify(problem, ctrl, TaylorReachOptions(counterexample=False))
        _assert_enclosed(problem, fp, ctrl, _starts(problem.x0, 1000, seed=1))


def test_acc_cross_check_contains_exact_sets():
    """On ACC the Taylor-model flowpipe contains the exact affine sets and is nearly as tight."""
    problem = acc_problem()
    ctrl = LinearController([[0.868, -3.035]])
    exact = verify(problem, ctrl)
    tm = verify(problem, ctrl, TaylorReachOptions(order=3))
    assert tm.flowpipe.horizon == exact.flowpipe.horizon == 120
    assert tm.verdict.kind == exact.verdict.kind == REACH_AVOID
    # the exact images of X_0's vertices (the exact verifier's own sets are rounded outward by
    # ~1e-7 on top, which the Taylor sets need not hold)
    images = exact.push(problem.x0.vertices())
    for k in range(0, 121):
        assert tm.flowpipe.time_point_sets[k].contains_points(images[k], tol=1e-9).all(), k
    # nearly as tight: sampling-instant sets within 1 %, period sets within 6 % once past
    # the fast braking transient of the first periods (24 % in period 1 with one sub-step)
    for k in (1, 10, 60, 119):
        ratio_pt = np.ptp(tm.flowpipe.time_point_sets[k].points, axis=0) / np.ptp(exact.flowpipe.time_point_sets[k].points, axis=0)
        ratio_iv = np.ptp(tm.flowpipe.time_interval_sets[k].points, axis=0) / np.ptp(exact.flowpipe.time_interval_sets[k].points, axis=0)
        assert ratio_pt.max() <= 1.01, (k, ratio_pt)
        assert ratio_iv.max() <= (1.3 if k < 10 else 1.06), (k, ratio_iv)
    _assert_enclosed(problem.with_horizon(30), verify(problem.with_horizon(30), ctrl, TaylorReachOptions(order=3)), ctrl,
                     _starts(problem.x0, 1500, seed=0))


def test_acc_network_controller_goes_through_the_taylor_verifier():
    """A network controller on the affine plant: the front door picks Taylor models."""
    problem = acc_problem(20)
    ctrl = MLPController([(np.array([[0.05, -0.3]]), np.array([0.0]), "tanh"), (np.array([[30.0]]), np.array([0.0]), "linear")])
    fp = verify(problem, ctrl)
    assert isinstance(fp.point_map, PolynomialPointMap)  # a Taylor-model flowpipe
    _assert_enclosed(problem, fp, ctrl, _starts(problem.x0, 1000, seed=2))


def test_affine_options_hand_a_non_affine_loop_to_taylor_models_with_their_counterexample_setting():
    """Full throttle from a network (relu(30)) on ACC: the affine options' ``counterexample`` reaches the
    Taylor verifier they hand the loop to; their own settings, meaningless there, are refused."""
    problem = acc_problem(5)
    net = MLPController([(np.zeros((1, 2)), np.array([30.0]), "relu")])
    for search, kind in ((True, UNSAFE), (False, UNKNOWN)):
        got = AffineReachOptions(counterexample=search).reach(problem, net)
        want = TaylorReachOptions(counterexample=search).reach(problem, net)
        assert got.verdict.kind == want.verdict.kind == kind, got.verdict.reason
        assert (got.verdict.counterexample is None) == (not search)
        if search:
            assert np.array_equal(got.verdict.counterexample, want.verdict.counterexample)
        assert all(np.array_equal(a.points, b.points) for a, b in zip(got.flowpipe.time_interval_sets, want.flowpipe.time_interval_sets))
    for setting in ({"substeps": 8}, {"rounding": 0.0}, {"blowup": 1e6}):
        name = next(iter(setting))
        with pytest.raises(ValueError, match=f"settings {name}=.* do not apply: this closed loop is not affine"):
            AffineReachOptions(**setting).reach(problem, net)
        # where the loop is affine they apply
        assert AffineReachOptions(**setting).reach(problem, LinearController([[0.0, 0.0]], [30.0])).verdict.kind == UNSAFE


def test_reinit_applies_only_where_the_flow_is_not_symbolic():
    """ReachNN #4 (ReLU): the re-framed flow re-frames at every instant past ``reinit``, never with
    ``None``; the symbolic flow never re-frames, and a ``reinit`` other than the default is refused there."""
    from dataclasses import replace

    sc = get_scene("reachnn-b4-relu")
    base = replace(sc.verify_options, counterexample=False)
    framed = replace(base, symbolic_flow=False)
    assert not framed.uses_symbolic_flow and framed.reinit == 1e-3
    assert len(verify(sc.problem, sc.controller, framed).point_map.reframes) == sc.problem.horizon
    assert len(verify(sc.problem, sc.controller, replace(framed, reinit=None)).point_map.reframes) == 0
    assert base.uses_symbolic_flow and len(verify(sc.problem, sc.controller, base).point_map.reframes) == 0
    for value in (0.1, None):
        with pytest.raises(ValueError, match=f"reinit={value!r} does not apply: the symbolic flow never re-frames"):
            replace(base, reinit=value)
        with pytest.raises(ValueError, match="does not apply"):
            replace(framed, reinit=value, symbolic_flow=True)
    # with an abstraction that passes no symbols the flow re-frames, and reinit applies
    assert replace(base, abstraction=BernsteinAbstraction(), reinit=0.1).reinit == 0.1


def test_unsafe_counterexample_is_real():
    """An unsafe box on the free oscillator's path: the verdict is unsafe and scipy confirms the witness."""
    from dataclasses import replace

    from engine.sets import Box

    base = osc_problem(15)
    ctrl = TEMPLATE.build([0, 0, 0, 0, 0, 0])  # u = 0
    centre = rollout(base.system, ctrl, base.x0.center[None], 6, substeps=10, method="scipy").states[0, 55]
    problem = replace(base, unsafe=Box(centre - 0.01, centre + 0.01), unsafe_bounded=None)
    fp = verify(problem, ctrl)
    assert fp.verdict.kind == UNSAFE, fp.verdict.reason
    assert problem.x0.contains_points(fp.verdict.counterexample[None])[0]
    traj = rollout(problem.system, ctrl, fp.verdict.counterexample[None], problem.horizon, substeps=100, method="scipy")
    assert problem.unsafe.contains_points(traj.states[0]).any()


def test_a_goal_miss_is_searched_only_where_asked_and_where_the_sets_are_safe_and_miss_the_goal(monkeypatch):
    """The paper's network on the oscillator over 15 periods: safe sets that miss the goal.  The verifier
    does not search the goal (its verdict is unknown, the search never called); the same sets decided
    with ``goal_miss`` give ``violated`` by a run that is outside the goal at every instant (densely
    simulated again here); a set meeting X_u, a stopped flowpipe or a proof never call the search."""
    import engine.reach.taylor as taylor
    from engine.reach.result import decide_problem
    from scenes.oscillator import PAPER_NETWORK

    sc = get_scene("oscillator")
    p = sc.problem.with_horizon(15)
    searched = []
    real = taylor.goal_counterexample
    monkeypatch.setattr(taylor, "goal_counterexample", lambda *a: searched.append(1) or real(*a))
    res = verify(p, PAPER_NETWORK, sc.verify_options)
    assert res.verdict.kind == UNKNOWN and res.verdict.unsafe_step is None and res.verdict.goal_step is None
    assert res.flowpipe.horizon == 15 and not searched
    v = taylor.decide_sets(p, PAPER_NETWORK, res.flowpipe, res.point_map, p.x0, None, None, goal_miss=True)
    assert v.kind == "violated" and searched == [1] and "outside the goal at every allowed instant" in v.reason
    x0 = np.asarray(v.counterexample)
    assert p.x0.contains_points(x0[None]).all()
    run = rollout(p.system, PAPER_NETWORK, x0[None], 15, substeps=40, method="scipy", rtol=1e-11, atol=1e-12).samples[0]
    assert not p.goal.contains_points(run).any()
    # the goal's search is not called where a set meets X_u, the flowpipe stopped, or the sets prove it
    never = lambda: pytest.fail("the goal's search ran")  # noqa: E731
    assert decide_problem(p, 15, 4, None, lambda: None, never).kind == UNKNOWN
    assert decide_problem(p, 14, None, None, lambda: None, never, "stopped").reason == "stopped"
    assert decide_problem(p, 15, None, 9, lambda: None, never).kind == REACH_AVOID


# ------------------------------------------------------------- Bernstein bound


def _relu_net(rng):
    return MLPController([(rng.uniform(-6, 6, (4, 2)), rng.uniform(-1, 1, 4), "relu"), (rng.uniform(-3, 3, (1, 4)), None, "tanh")])


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_bernstein_error_bound_holds_near_kinks(degree):
    rng = np.random.default_rng(degree)
    for _ in range(20):
        net = _relu_net(rng)
        lo = rng.uniform(-1, 1, 2)
        hi = lo + rng.uniform(0.01, 0.5, 2)
        approx = bernstein_approx(net, lo, hi, degree, grid=10)
        pts = lo + rng.random((4000, 2)) * (hi - lo)
        # adversarial points: on every hidden ReLU's kink line inside the box, and the corners
        W, b, _ = net.layers[0]
        kinks = []
        for i in range(W.shape[0]):
            xs = np.linspace(lo[0], hi[0], 200)
            if abs(W[i, 1]) > 1e-9:
                ys = -(W[i, 0] * xs + b[i]) / W[i, 1]
                ok = (ys >= lo[1]) & (ys <= hi[1])
                kinks.append(np.column_stack([xs[ok], ys[ok]]))
        # and the points where the sampled error is worst, refined by a local search
        grid = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], 60), np.linspace(lo[1], hi[1], 60)), -1).reshape(-1, 2)
        err_grid = np.abs(net(grid) - approx(grid))[:, 0]
        worst = grid[np.argsort(err_grid)[-20:]]
        local = (worst[:, None, :] + rng.normal(0, 0.002, (20, 50, 2)) * (hi - lo)).reshape(-1, 2)
        probe = np.clip(np.vstack([pts, *kinks, local, np.array([lo, hi, [lo[0], hi[1]], [hi[0], lo[1]]])]), lo, hi)
        err = np.abs(net(probe) - approx(probe))[:, 0]
        assert err.max() <= approx.eps[0], (err.max(), approx.eps)


def test_bernstein_reproduces_polynomials_of_its_degree():
    """Degree-1 Bernstein is exact for affine functions: the sampled error is ~0."""

    class Affine:
        def __call__(self, x):
            return x @ np.array([[2.0], [-1.0]]) + 0.5

        def lipschitz(self):
            return float(np.sqrt(5.0))

    a = bernstein_approx(Affine(), np.array([0.0, 0.0]), np.array([1.0, 2.0]), 1, grid=5)
    assert a.sampled_error[0] < 1e-12
    x = np.random.default_rng(0).random((100, 2)) * [1, 2]
    assert np.allclose(a(x), Affine()(x))


def test_local_lipschitz_is_sound_and_tighter():
    rng = np.random.default_rng(5)
    for _ in range(20):
        net = _relu_net(rng)
        lo = rng.uniform(-1, 1, 2)
        hi = lo + 0.2
        L_local = net.lipschitz(lo, hi)
        assert L_local <= net.lipschitz() + 1e-12
        p = lo + rng.random((3000, 2)) * (hi - lo)
        q = np.clip(p + rng.normal(0, 1e-3, p.shape), lo, hi)
        ratio = np.abs(net(p) - net(q))[:, 0] / np.maximum(np.linalg.norm(p - q, axis=1), 1e-15)
        assert ratio.max() <= L_local * (1 + 1e-6)


def test_reachnn1_shipped_network_is_proved_and_flowpipes_enclose():
    from scenes.reachnn1 import TEMPLATE as R_TEMPLATE
    from scenes.reachnn1 import make_scene, shipped_controller
    from engine.simulate import simulate

    sc = make_scene()
    ctrl = shipped_controller()
    fp = verify(sc.problem, ctrl, sc.verify_options)
    assert fp.verdict.kind == REACH_AVOID, fp.verdict.reason
    sim = simulate(sc.problem, ctrl, n=500)
    assert sim.safe_rate == 1.0 and sim.goal_rate == 1.0
    _assert_enclosed(sc.problem, fp, ctrl, _starts(sc.problem.x0, 800, seed=4))
    # perturbed weights: still enclosed (whatever the verdict)
    theta = R_TEMPLATE.theta_of(ctrl)
    rng = np.random.default_rng(0)
    other = R_TEMPLATE.build(theta + rng.normal(0, 0.1, theta.size))
    problem = sc.problem.with_horizon(15)
    fp2 = verify(problem, other, sc.verify_options)
    _assert_enclosed(problem, fp2, other, _starts(problem.x0, 800, seed=5))


def test_mlp_json_and_torch_round_trips(tmp_path):
    from engine.controllers import controller_from_json

    rng = np.random.default_rng(1)
    tpl = MLPTemplate((2, 4, 3, 1), ("relu", "sigmoid", "tanh"), bias=True)
    theta = rng.normal(size=tpl.size)
    ctrl = tpl.build(theta)
    assert np.array_equal(tpl.theta_of(ctrl), theta)
    x = rng.normal(size=(50, 2))
    back = controller_from_json(ctrl.to_json())
    assert np.allclose(back(x), ctrl(x))
    mod = ctrl.torch_module()
    import torch

    with torch.no_grad():
        assert np.allclose(mod(torch.as_tensor(x)).numpy(), ctrl(x))
    assert np.allclose(MLPController.from_torch(mod)(x), ctrl(x))
    f = tmp_path / "net.pt"
    ctrl.save_state_dict(f)
    assert np.allclose(MLPController.load_state_dict(f)(x), ctrl(x))


def test_time_pieces_are_the_same_function_on_shorter_intervals():
    """Each piece, evaluated at s = tau - j h / k, gives the model's polynomial at (xi, tau) within
    the remainder the piece adds (the re-expansion's rounding), at the pieces' ends too; the
    original remainder is kept.  Coefficients of 1e3 in high powers of tau stress the rounding."""
    from engine.arith.interval import Interval
    from engine.arith.taylor import TM, space
    from engine.reach.enclosure import time_pieces as _time_pieces

    rng = np.random.default_rng(3)
    sp = space(2, 5, 0.4)
    c = rng.normal(size=(3, sp.M)) * (1.0 + 1e3 * (sp.exps[:, -1] >= 3))
    t = TM(sp, c, Interval([-1e-3, 0.0, -2e-3], [1e-3, 1e-3, 0.0]))
    k = 4
    pieces = _time_pieces(t, k)
    assert len(pieces) == k and all(q.space.h == pytest.approx(0.1) and q.space.n_xi == 2 for q in pieces)
    xi = rng.uniform(-1, 1, (3000, 2))
    tau = np.concatenate([rng.uniform(0, 0.4, 2990), [0.0, 0.1, 0.2, 0.3, 0.4] * 2])
    v = t.eval_poly(np.column_stack([xi, tau]))
    for j, q in enumerate(pieces):
        on = (tau >= j * 0.1) & (tau <= (j + 1) * 0.1)
        w = q.eval_poly(np.column_stack([xi[on], tau[on] - j * 0.1]))
        extra_lo, extra_hi = q.rem.lo - t.rem.lo, q.rem.hi - t.rem.hi
        assert np.all(extra_lo <= 0) and np.all(extra_hi >= 0) and np.all(extra_hi < 1e-8)
        d = v[on] - w
        assert np.all(d >= -extra_hi) and np.all(d <= -extra_lo), np.abs(d).max()
    assert _time_pieces(t, 1) == [t]


def test_time_pieces_tighten_the_sets_and_still_enclose_dense_runs():
    """Double Pendulum (more robust network) on a cell: the state turns within each period, and
    the sets over a whole period reach past it by the sum of the tau terms; four pieces a period
    cut that (period 0's x4 bound falls from ~1.59 to ~1.39; the runs start at <= 1.3).  Dense runs
    lie in the piece set of their instant, and the period's set (the hull) encloses them."""
    from engine.sets import Box

    sc = get_scene("arch-double-pendulum-more")
    p = sc.problem.with_x0(Box([1.15] * 4, [1.3] * 4))
    one = verify(p, sc.controller, TaylorReachOptions(order=3, substeps=1, counterexample=False))
    four = verify(p, sc.controller, TaylorReachOptions(order=3, substeps=1, time_pieces=4, counterexample=False))
    assert one.flowpipe.horizon == four.flowpipe.horizon == p.horizon
    hi1, hi4 = one.flowpipe.time_interval_sets[0].bounds()[1], four.flowpipe.time_interval_sets[0].bounds()[1]
    assert hi4[3] < hi1[3] - 0.15 and hi4[3] < 1.42, (hi1, hi4)
    assert all(len(four.flowpipe.pieces(k)) == len(four.flowpipe.models(k)) == 4 for k in range(p.horizon))
    sub = 20
    starts = np.vstack([p.x0.vertices(), p.x0.sample(300, seed=21)])
    traj = rollout(p.system, sc.controller, starts, p.horizon, substeps=sub, method="scipy", rtol=1e-10, atol=1e-12)
    for kk in range(p.horizon):
        sets = four.flowpipe.pieces(kk)
        hull = four.flowpipe.time_interval_sets[kk]
        assert all(hull.contains_points(s.points, tol=1e-9).all() for s in sets), kk  # the period's set holds its pieces
        for i in range(sub + 1):  # instant i lies in piece min(i // 5, 3)'s time interval
            states = traj.states[:, kk * sub + i]
            assert sets[min(i * 4 // sub, 3)].contains_points(states, tol=1e-7).all(), (kk, i)


def test_cell_enclosure_in_n_dimensions_holds_every_value():
    """``enclosure_cells`` in 3+ dimensions: the cells' box cuts the parallelotope; the set is their
    intersection, not the hull of the points clipped into the box (which left (0.25, -0.125, 0)
    of ``(xi1, -xi1 + 2 xi1^2, xi2)`` outside: the clipped vertex (1, -0.125) pulls the lower edge up)."""
    from engine.arith.interval import Interval
    from engine.arith.taylor import TM, space
    from engine.reach.enclosure import enclosure as _enclosure

    sp = space(2, 2)
    c = np.zeros((3, sp.M))
    c[0, sp.index[(1, 0)]] = 1.0
    c[1, sp.index[(1, 0)]], c[1, sp.index[(2, 0)]] = -1.0, 2.0
    c[2, sp.index[(0, 1)]] = 1.0
    t = TM(sp, c, Interval(np.zeros(3)))
    xi = np.linspace(-1, 1, 4001)
    xi2 = np.random.default_rng(0).uniform(-1, 1, xi.size)
    vals = np.column_stack([xi, -xi + 2 * xi**2, xi2])
    one, four = _enclosure(t, False, cells=1), _enclosure(t, False, cells=4)
    assert one.contains_points(vals, tol=1e-12).all() and four.contains_points(vals, tol=1e-12).all()
    assert four.bounds()[0][1] == pytest.approx(-0.125, abs=1e-6) and one.bounds()[0][1] == pytest.approx(-1.0)
    # random cubic models in 3-D: dense values inside the cell enclosure
    rng = np.random.default_rng(1)
    sp3 = space(2, 3)
    for _ in range(20):
        t = TM(sp3, rng.normal(size=(3, sp3.M)), Interval(np.zeros(3)))
        z = rng.uniform(-1, 1, (3000, 2))
        assert _enclosure(t, False, cells=4).contains_points(t.eval_poly(z), tol=1e-9).all()


def test_each_period_is_one_reach_set_record_and_a_record_kept_for_long_drops_its_models():
    """The Taylor verifier's flowpipe holds one record per period (its set, its end instant's set,
    its sub-steps' sets and models, the end state's model); the lists the flowpipe shows are those
    records' sets, and without_models keeps every set while dropping every model (what learning keeps)."""
    from engine.reach import ReachSet

    sc = get_scene("reachnn-b1-relu")
    res = verify(sc.problem, sc.controller, TaylorReachOptions(order=3, substeps=2, counterexample=False))
    fp = res.flowpipe
    assert len(fp.reach_sets) == fp.horizon == sc.problem.horizon
    for k, r in enumerate(fp.reach_sets):
        assert r.interval is fp.time_interval_sets[k] and r.point is fp.time_point_sets[k + 1]
        assert len(r.pieces) == len(r.models) == 2 and r.point_model is fp.point_model(k + 1)
        assert all(m.space.h is not None for m in r.models)  # each a model in (xi, tau)
    assert fp.point_model(0) is fp.initial_model is not None
    lean = res.without_models()
    assert lean.without_models() is lean and lean.verdict is res.verdict
    assert all(not r.models and r.point_model is None for r in lean.flowpipe.reach_sets) and lean.flowpipe.initial_model is None
    assert all(a is b for a, b in zip(lean.flowpipe.time_interval_sets, fp.time_interval_sets))
    assert all(len(r.pieces) == 2 for r in lean.flowpipe.reach_sets)
    with pytest.raises(ValueError, match="pair up"):
        ReachSet(fp.time_interval_sets[0], fp.time_point_sets[1], fp.reach_sets[0].pieces[:1], fp.reach_sets[0].models)
