"""Network abstractions against the networks they enclose, and trying hard to break them.

The 1-D activation polynomials: dense and adversarial samples (end points, the ReLU
kink, the worst points of a fine grid refined by a bounded local search) lie in
``p + [e_lo, e_hi]``.  The layer-wise abstraction of whole networks: the network at
dense, corner and optimised worst points of the Taylor model's domain (and of its
remainder) lies in the abstraction's polynomial + remainder.  Closed loops under the
layer-wise default: dense simulated trajectories inside every time-interval set.
"""

import numpy as np
import pytest
from scipy.optimize import minimize, minimize_scalar
from test_reach_taylor import _assert_enclosed, _starts  # dense simulated runs inside every set

from engine.abstraction import (
    BernsteinAbstraction,
    LayerwiseAbstraction,
    activation_polynomial,
)
from engine.arith.interval import Interval
from engine.arith.taylor import TM, space
from engine.controllers import ACTIVATIONS, MLPController
from engine.reach import TaylorReachOptions, verify
from scenes import get_scene
from scenes.oscillator import PAPER_NETWORK

FUNCS = {"relu": ACTIVATIONS["relu"][0], "tanh": np.tanh, "sigmoid": ACTIVATIONS["sigmoid"][0]}


def _intervals(rng, kind):
    out = [(-0.3, 0.5), (-1e-9, 1e-9), (2.0, 2.0 + 1e-13), (-5.0, 3.0), (-40.0, 35.0), (0.1, 0.1000001)]
    for _ in range(25):
        c = rng.uniform(-4, 4)
        w = 10 ** rng.uniform(-6, 1)
        out.append((c - w, c + rng.uniform(0.1, 2) * w))
    if kind == "relu":  # only mixed-sign ranges reach the polynomial
        out = [(lo, hi) for lo, hi in out if lo < 0 < hi] + [(-1e-3, 5.0), (-5.0, 1e-3), (-2.0, 2.0)]
    return np.array(out, dtype=float)


@pytest.mark.parametrize("kind", ["tanh", "sigmoid", "relu"])
@pytest.mark.parametrize("degree", [1, 2, 3, 4])
def test_activation_polynomial_encloses_dense_and_worst_points(kind, degree):
    rng = np.random.default_rng(degree)
    iv = _intervals(rng, kind)
    lo, hi = iv[:, 0], iv[:, 1]
    a, c, r, elo, ehi = activation_polynomial(kind, lo, hi, degree)
    assert np.all(elo <= ehi)
    f = FUNCS[kind]
    for i in range(len(lo)):
        p = np.polynomial.Polynomial(a[i])

        def err(y):
            return f(np.asarray(y, dtype=float)) - p((np.asarray(y) - c[i]) / r[i])

        ys = np.concatenate([np.linspace(lo[i], hi[i], 20001), [lo[i], hi[i], 0.0 if lo[i] < 0 < hi[i] else lo[i]]])
        ys = ys[(ys >= lo[i]) & (ys <= hi[i])]
        e = err(ys)
        # refine the extreme samples by a bounded scalar search in their neighbourhood
        step = (hi[i] - lo[i]) / 20000
        for j in (np.argmax(e), np.argmin(e)):
            a_, b_ = max(lo[i], ys[j] - 2 * step), min(hi[i], ys[j] + 2 * step)
            if b_ > a_:
                for sign in (1, -1):
                    res = minimize_scalar(lambda y: -sign * err(y), bounds=(a_, b_), method="bounded", options={"xatol": 1e-14})
                    e = np.append(e, err(res.x))
        assert e.max() <= ehi[i] and e.min() >= elo[i], (kind, lo[i], hi[i], e.min(), e.max(), elo[i], ehi[i])


def test_activation_polynomial_is_tight():
    """The remainders are those of a good polynomial, not just sound."""
    for kind in ("tanh", "sigmoid"):
        lo, hi = np.array([-0.1, 0.4, -2.0, 1e-3]), np.array([0.1, 0.6, 2.0, 1e-3 + 1e-5])
        a, c, r, elo, ehi = activation_polynomial(kind, lo, hi, 3)
        for i in range(len(lo)):
            y = np.linspace(lo[i], hi[i], 100001)
            e = FUNCS[kind](y) - np.polynomial.Polynomial(a[i])((y - c[i]) / r[i])
            # within 2 % (+ the sampling term's 1e-12) of the true error range
            assert ehi[i] - elo[i] <= 1.02 * np.ptp(e) + 1e-12, (kind, i, ehi[i] - elo[i], np.ptp(e))
    # and a cubic on a width-0.2 range of tanh is good to a few 1e-6
    a, c, r, elo, ehi = activation_polynomial("tanh", np.array([-0.1, 0.4]), np.array([0.1, 0.6]), 3)
    assert np.all(ehi - elo < 5e-6), ehi - elo
    # tight ReLU form: BP(0) of the degree-1 Bernstein (the chord) is -l u / (u - l)
    a, c, r, elo, ehi = activation_polynomial("relu", np.array([-1.0]), np.array([3.0]), 1)
    assert np.isclose(ehi[0] - elo[0], 0.75, rtol=1e-9)
    a2, _, _, elo2, ehi2 = activation_polynomial("relu", np.array([-1.0]), np.array([3.0]), 2)
    # degree 2: BP(0) = 2 y0 (1 - y0) relu(1) + y0^2 * 3 at y0 = 1/4, i.e. 0.5625
    assert np.isclose(ehi2[0] - elo2[0], 0.5625, rtol=1e-9)


def _tm_state(n, order, rng, nonlinear=True):
    """A state TM of shape (n,): an affine image of the box, with quadratic terms and a remainder."""
    sp = space(n, order)
    x = sp.variables() * rng.uniform(0.02, 0.3, n) + rng.uniform(-1, 1, n)
    if nonlinear:
        x = x + (x[0] * x[-1]) * 0.3 - x[0] * x[0] * 0.2
    r = rng.uniform(0, 1e-3, n)
    return TM(sp, x.c, x.rem + Interval(-r, 0.5 * r))


def _net(rng, sizes, acts):
    layers = []
    for (i, o), act in zip(zip(sizes[:-1], sizes[1:]), acts):
        layers.append((rng.normal(0, 1.5 / np.sqrt(i), (o, i)), rng.normal(0, 0.5, o), act))
    return MLPController(layers)


def _points(x: TM, rng, N):
    """Domain points xi with the state values x(xi) + rem: corners, dense random, and remainder corners."""
    n = x.space.n_xi
    corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * n)).reshape(n, -1).T
    xi = np.vstack([corners, np.zeros((1, n)), rng.uniform(-1, 1, (N, n))])
    offs = rng.uniform(0, 1, (len(xi), n))
    offs[: len(corners)] = 0.0
    offs[len(corners) : 2 * len(corners)] = 1.0 if len(xi) > 2 * len(corners) else 0.0
    state = x.eval_poly(xi) + x.rem.lo + offs * (x.rem.hi - x.rem.lo)
    return xi, state


def _violation(u: TM, ctrl, xi, state):
    val = ctrl(state)
    poly = u.eval_poly(xi)
    return np.maximum(val - (poly + u.rem.hi), (poly + u.rem.lo) - val).max()


def _assert_optimised_worst_inside(u: TM, ctrl, x: TM, xi, state, worst: int, rem_points, trial) -> None:
    """Optimised worst points: from the ``worst`` samples of largest excess over the enclosure
    ``u``, L-BFGS-B maximises the excess above and below, with the state's remainder at each
    of ``rem_points``; none may leave the enclosure."""
    val, poly = ctrl(state), u.eval_poly(xi)
    excess = np.maximum(val - (poly + u.rem.hi), (poly + u.rem.lo) - val).max(axis=1)
    n = x.space.n_vars  # the domain of the models
    for j in np.argsort(excess)[-worst:]:
        for side in (0, 1):
            for rem_pt in rem_points:

                def neg(z, side=side, rem_pt=rem_pt):
                    st = x.eval_poly(z[None])[0] + rem_pt
                    v, p = ctrl(st[None])[0], u.eval_poly(z[None])[0]
                    return -((v - (p + u.rem.hi)).max() if side == 0 else ((p + u.rem.lo) - v).max())

                res = minimize(neg, xi[j], bounds=[(-1, 1)] * n, method="L-BFGS-B")
                assert -res.fun <= 0.0, (trial, side, res.x, -res.fun)


NETS = [
    ((2, 20, 20, 1), ("relu", "relu", "relu")),
    ((2, 20, 20, 1), ("relu", "relu", "tanh")),
    ((2, 20, 20, 1), ("sigmoid", "sigmoid", "sigmoid")),
    ((3, 20, 20, 1), ("tanh", "tanh", "tanh")),
    ((3, 30, 30, 30, 2), ("relu", "relu", "relu", "linear")),
    ((4, 10, 1), ("tanh", "sigmoid")),
]


@pytest.mark.parametrize("sizes,acts", NETS)
@pytest.mark.parametrize("order", [2, 4])
def test_layerwise_encloses_networks_dense_and_optimised(sizes, acts, order):
    rng = np.random.default_rng(sum(sizes) + order)
    for trial in range(3):
        ctrl = _net(rng, sizes, acts)
        x = _tm_state(sizes[0], order, rng, nonlinear=trial > 0)
        u = LayerwiseAbstraction().abstract(ctrl, x)
        assert u.shape == (sizes[-1],)
        xi, state = _points(x, rng, 6000)
        assert _violation(u, ctrl, xi, state) <= 0.0
        _assert_optimised_worst_inside(u, ctrl, x, xi, state, worst=4, rem_points=(x.rem.mid,), trial=trial)


def test_layerwise_near_relu_kinks():
    """Points on every first-layer ReLU kink of a 2-input network lie in the enclosure."""
    rng = np.random.default_rng(11)
    for _ in range(5):
        ctrl = _net(rng, (2, 16, 16, 1), ("relu", "relu", "tanh"))
        sp = space(2, 3)
        x = sp.variables() * np.array([0.4, 0.3]) + rng.uniform(-0.3, 0.3, 2)
        u = LayerwiseAbstraction().abstract(ctrl, x)
        W, b, _ = ctrl.layers[0]
        pts = []
        for i in range(W.shape[0]):  # W (c + r xi) + b = 0 on the xi square
            c, r = x.c[:, 0], x.c[np.arange(2), sp.linear]
            xi0 = np.linspace(-1, 1, 400)
            if abs(W[i, 1] * r[1]) > 1e-12:
                xi1 = -(W[i, 0] * (c[0] + r[0] * xi0) + W[i, 1] * c[1] + b[i]) / (W[i, 1] * r[1])
                ok = np.abs(xi1) <= 1
                for eps in (0.0, 1e-9, -1e-9):
                    pts.append(np.column_stack([xi0[ok], xi1[ok] + eps]))
        xi = np.clip(np.vstack(pts + [np.zeros((1, 2))]), -1, 1)
        assert _violation(u, ctrl, xi, x.eval_poly(xi)) <= 0.0


def test_layerwise_relu_exact_on_one_signed_ranges():
    """A ReLU network whose neurons never change sign is abstracted exactly (remainder: rounding only)."""
    sp = space(2, 4)
    x = sp.variables() * 0.01 + np.array([1.0, 2.0])
    ctrl = MLPController([(np.array([[1.0, 1.0], [-1.0, -1.0]]), np.array([0.0, 0.0]), "relu"), (np.array([[2.0, 3.0]]), None, "linear")])
    u = LayerwiseAbstraction().abstract(ctrl, x)
    assert np.abs(u.rem.hi - u.rem.lo).max() < 1e-13  # |u| ~ 6: a few dozen ulps
    assert np.allclose(u.linear_part(), [[0.02, 0.02]]) and np.isclose(u.c[0, 0], 6.0)


def test_layerwise_is_much_tighter_than_bernstein_on_a_relu_tanh_net():
    rng = np.random.default_rng(2)
    ctrl = _net(rng, (2, 20, 20, 1), ("relu", "relu", "tanh"))
    x = space(2, 4).variables() * 0.01 + np.array([0.3, -0.2])
    lw = LayerwiseAbstraction().abstract(ctrl, x)
    bz = BernsteinAbstraction(2, 32).abstract(ctrl, x)
    assert (lw.rem.hi - lw.rem.lo)[0] < 1e-3 * (bz.rem.hi - bz.rem.lo)[0]  # no kink inside: ~1e-10 against ~1e-3
    # a box wide enough for kinks inside: ReLU relaxations, still narrower
    x = space(2, 4).variables() * 0.05 + np.array([0.3, -0.2])
    lw = LayerwiseAbstraction().abstract(ctrl, x)
    bz = BernsteinAbstraction(2, 32).abstract(ctrl, x)
    assert lw.range().width[0] < bz.range().width[0] and (lw.rem.hi - lw.rem.lo)[0] < 0.5 * (bz.rem.hi - bz.rem.lo)[0]


def test_abstraction_is_an_options_object_with_only_its_own_settings():
    assert TaylorReachOptions().abstraction == LayerwiseAbstraction(degree=3, grid=257, symbolic=True, saturate=True)
    assert TaylorReachOptions(abstraction=BernsteinAbstraction(degree=3, grid=16)).abstraction.degree == 3
    assert BernsteinAbstraction(degree=[2, np.int64(3)]).degree == (2, 3) and type(BernsteinAbstraction(np.int64(2)).degree) is int
    # the flat settings are gone; a setting of the other abstraction cannot be written
    for name, value in [("network_abstraction", "bernstein"), ("activation_degree", 3), ("bernstein_degree", 2),
                        ("bernstein_grid", 32), ("symbolic_remainders", False)]:
        with pytest.raises(TypeError, match=name):
            TaylorReachOptions(**{name: value})
    with pytest.raises(TypeError, match="symbolic"):
        BernsteinAbstraction(degree=2, symbolic=True)
    with pytest.raises(TypeError, match="saturate"):
        BernsteinAbstraction(saturate=False)
    with pytest.raises(ValueError, match="abstraction must be an object with abstract.*not 'bernstein'"):
        TaylorReachOptions(abstraction="bernstein")
    # validated on construction, frozen
    for kind, kw, needle in [
        (LayerwiseAbstraction, {"degree": 0}, "degree .* must be an integer >= 1, not 0"),
        (LayerwiseAbstraction, {"degree": 2.5}, "degree"),
        (LayerwiseAbstraction, {"degree": True}, "degree"),
        (LayerwiseAbstraction, {"grid": 2}, "grid .* >= 3"),
        (LayerwiseAbstraction, {"symbolic": "no"}, "symbolic must be True or False"),
        (LayerwiseAbstraction, {"saturate": 1}, "saturate must be True or False"),
        (BernsteinAbstraction, {"degree": 0}, "degree must be an integer >= 1"),
        (BernsteinAbstraction, {"degree": (2, 0)}, "each degree must be an integer >= 1, not 0"),
        (BernsteinAbstraction, {"degree": "2"}, "degree"),
        (BernsteinAbstraction, {"grid": 1}, "grid .* >= 2"),
    ]:
        with pytest.raises(ValueError, match=needle):
            kind(**kw)
    import dataclasses

    with pytest.raises(dataclasses.FrozenInstanceError):
        LayerwiseAbstraction().degree = 4
    # the options print their abstraction with its settings (scene descriptions, logs)
    assert "abstraction=BernsteinAbstraction(degree=2, grid=32)" in repr(get_scene("oscillator").learning_verifier)
    assert get_scene("oscillator").verify_options.abstraction == LayerwiseAbstraction()  # verification: the tight default


def test_activation_degree_is_capped_at_the_order():
    """A degree above the models' order gives the same flowpipe, bit for bit, as the order itself."""
    from scenes.oscillator import make_problem

    problem = make_problem(4)
    sets = [
        np.concatenate([s.points for s in verify(problem, PAPER_NETWORK, TaylorReachOptions(
            order=3, abstraction=LayerwiseAbstraction(degree=d), counterexample=False)).flowpipe.time_interval_sets])
        for d in (3, 7)
    ]
    assert np.array_equal(sets[0], sets[1])
    two = verify(problem, PAPER_NETWORK, TaylorReachOptions(order=3, abstraction=LayerwiseAbstraction(degree=2), counterexample=False))
    assert not np.array_equal(np.concatenate([s.points for s in two.flowpipe.time_interval_sets]), sets[0])

    class Constant:
        """A third abstraction needs no change to the verifier: u = 0 exactly (for u = 0 networks)."""

        calls = 0

        def abstract(self, controller, x):
            Constant.calls += 1
            return x.space.constant(np.zeros(controller.m))

    from scenes.oscillator import TEMPLATE, make_problem

    fp = verify(make_problem(3), TEMPLATE.build(np.zeros(6)), TaylorReachOptions(abstraction=Constant(), counterexample=False))
    assert Constant.calls == 3 and fp.flowpipe.horizon == 3


# ------------------------------------------------------------- closed loops




def test_oscillator_paper_network_layerwise_enclosed_and_tighter():
    from scenes.oscillator import make_problem

    problem = make_problem()
    fp = verify(problem, PAPER_NETWORK, TaylorReachOptions(counterexample=False))
    assert fp.flowpipe.horizon == 15
    _assert_enclosed(problem, fp, PAPER_NETWORK, _starts(problem.x0, 600, seed=3))
    old = verify(problem, PAPER_NETWORK, TaylorReachOptions(abstraction=BernsteinAbstraction(), counterexample=False))
    assert np.ptp(fp.flowpipe.last.points, axis=0)[0] < np.ptp(old.flowpipe.last.points, axis=0)[0]


@pytest.mark.parametrize("acts", [("relu", "relu", "tanh"), ("sigmoid", "sigmoid", "linear")])
def test_oscillator_random_20_20_networks_layerwise_enclosed(acts):
    from scenes.oscillator import make_problem

    problem = make_problem(8)
    rng = np.random.default_rng(len(acts[0]))
    ctrl = _net(rng, (2, 20, 20, 1), acts)
    fp = verify(problem, ctrl, TaylorReachOptions(counterexample=False))
    assert fp.flowpipe.horizon >= 1
    _assert_enclosed(problem, fp, ctrl, _starts(problem.x0, 600, seed=9))


def test_reachnn1_layerwise_proves_and_encloses():
    from scenes.reachnn1 import make_scene, shipped_controller

    sc = make_scene()
    ctrl = shipped_controller()
    fp = verify(sc.problem, ctrl, sc.verify_options)
    assert sc.verify_options.abstraction == LayerwiseAbstraction()
    assert fp.proved, fp.verdict.reason
    _assert_enclosed(sc.problem, fp, ctrl, _starts(sc.problem.x0, 600, seed=6))


def test_cell_enclosures_contain_the_polynomial_image():
    """The subdivided box and polygon of a strongly nonlinear model contain its image, and are tighter."""
    from engine.reach.enclosure import enclosure as _enclosure, subdivided_box as _subdivided_box

    rng = np.random.default_rng(4)
    for with_time in (False, True):
        sp = space(2, 4, 0.2 if with_time else None)
        v = sp.variables()
        x = v * np.array([0.3, 0.2]) + np.array([0.5, -0.1])
        x = x + (v[0] * v[1]) * 0.2 + (v[0] * v[0] * v[0]) * 0.1
        if with_time:
            x = x + sp.time() * np.array([1.0, -2.0]) + (sp.time() * v[0]) * 0.5
        x = TM(sp, x.c, x.rem + Interval(np.full(2, -1e-4), np.full(2, 2e-4)))
        z = rng.uniform(-1, 1, (20000, sp.n_vars))
        if with_time:
            z[:, -1] = rng.uniform(0, 0.2, 20000)
        img = x.eval_poly(z) + x.rem.lo + rng.uniform(0, 1, (20000, 2)) * (x.rem.hi - x.rem.lo)
        lo, hi = _subdivided_box(x, with_time, 4)
        assert np.all(img >= lo) and np.all(img <= hi)
        r = x.range()
        assert np.all(hi - lo <= r.hi - r.lo + 1e-12) and np.any(hi - lo < r.hi - r.lo - 1e-2)
        poly = _enclosure(x, with_time, cells=4)
        assert poly.contains_points(img, tol=1e-12).all()
        assert poly.volume < _enclosure(x, with_time, cells=1).volume
