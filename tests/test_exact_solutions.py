"""The Taylor-model verifier and arithmetic against closed-form solutions, at low orders.

Each test is built to catch a class of defect that has broken other Taylor-model
libraries (issue 11): a Picard remainder that drops the truncation interval when a
right-hand side is a bare variable (``x''' = 1`` at order 2 must enclose
``x(0.5) = 1/48``), elementary-function coefficients (``sin``/``cos`` divided by
``k`` instead of ``k!``), and flows with a known solution (constant input, the
harmonic oscillator).  A point enclosure must contain the exact value, and must
not be vacuous (its width is bounded too).
"""

import math

import numpy as np
import pytest

from engine.arith.interval import Interval
from engine.arith.taylor import TM_OPS, space
from engine.controllers import LinearController
from engine.problem import ReachAvoidProblem
from engine.reach import TaylorReachOptions
from engine.reach.taylor import reach_taylor
from engine.sets import Box
from engine.system import System


def _problem(n, dynamics, x0_lo, x0_hi, period, horizon=1):
    system = System(n=n, m=1, period=period, dynamics=dynamics)
    far = np.full(n, 1e3)
    return ReachAvoidProblem(
        system=system, x0=Box(x0_lo, x0_hi), unsafe=Box(far, far + 1), goal=Box(-far, far), horizon=horizon
    )


def _bounds(fp, k):
    pts = fp.flowpipe.time_point_sets[k].points
    return pts.min(axis=0), pts.max(axis=0)


def _triple_integrator(x, u, ops):
    return ops.stack([x[..., 1], x[..., 2], x[..., 0] * 0.0 + 1.0])


@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_triple_integrator_encloses_the_cubic(order):
    """x''' = 1 from 0: x(t) = t^3 / 6, x'(t) = t^2 / 2, x''(t) = t (the bare-variable right-hand sides)."""
    eps = 1e-9
    p = _problem(3, _triple_integrator, [-eps] * 3, [eps] * 3, 0.5)
    fp = reach_taylor(p, LinearController([[0.0, 0.0, 0.0]]), TaylorReachOptions(order=order, counterexample=False))
    lo, hi = _bounds(fp, 1)
    exact = np.array([0.5**3 / 6, 0.5**2 / 2, 0.5])  # x(0.5) = 0.0208333...
    assert np.all(lo <= exact + 2e-9) and np.all(exact - 2e-9 <= hi), (order, lo, hi, exact)
    assert np.all(hi - lo < 0.05)
    # every state of the period is in the time-interval set
    t = np.linspace(0, 0.5, 51)
    curve = np.column_stack([t**3 / 6, t**2 / 2, t])
    assert fp.flowpipe.time_interval_sets[0].contains_points(curve, tol=1e-12).all()


def test_triple_integrator_order_2_over_two_periods():
    """Long enough for the truncation to matter: order 2, two periods of 0.5 (x(1) = 1/6)."""
    p = _problem(3, _triple_integrator, [-1e-9] * 3, [1e-9] * 3, 0.5, horizon=2)
    fp = reach_taylor(p, LinearController([[0.0, 0.0, 0.0]]), TaylorReachOptions(order=2, counterexample=False))
    lo, hi = _bounds(fp, 2)
    exact = np.array([1 / 6, 0.5, 1.0])
    assert np.all(lo <= exact) and np.all(exact <= hi), (lo, hi)


@pytest.mark.parametrize("order", [1, 2, 3])
def test_constant_input_double_integrator(order):
    """x'' = u with u = K x + b = 0.7 held: x(t) = x0 + v0 t + 0.35 t^2 over a box of starts."""
    p = _problem(2, lambda x, u, ops: ops.stack([x[..., 1], u[..., 0]]), [0.1, -0.2], [0.2, -0.1], 0.4, horizon=3)
    ctrl = LinearController([[0.0, 0.0]], [0.7])
    fp = reach_taylor(p, ctrl, TaylorReachOptions(order=order, counterexample=False))
    corners = p.x0.vertices()
    for k in range(4):
        t = 0.4 * k
        exact = np.column_stack([corners[:, 0] + corners[:, 1] * t + 0.35 * t * t, corners[:, 1] + 0.7 * t])
        assert fp.flowpipe.time_point_sets[k].contains_points(exact, tol=1e-12).all(), (order, k)
    lo, hi = _bounds(fp, 3)
    assert np.all(hi - lo < np.array([0.1 + 0.1 * 1.2, 0.1]) * 1.05)  # the exact set's widths, near enough


@pytest.mark.parametrize("order", [2, 3, 4, 5])
def test_sine_of_a_clock(order):
    """z' = 1, y' = sin(z): y(t) = y0 + cos(z0) - cos(z0 + t) (sin's Taylor coefficients in the flow)."""
    p = _problem(2, lambda x, u, ops: ops.stack([x[..., 0] * 0.0 + 1.0, ops.sin(x[..., 0])]), [0.3, 0.0], [0.3 + 1e-9, 1e-9], 1.0)
    fp = reach_taylor(p, LinearController([[0.0, 0.0]]), TaylorReachOptions(order=order, counterexample=False))
    lo, hi = _bounds(fp, 1)
    exact = math.cos(0.3) - math.cos(1.3)
    assert lo[1] <= exact <= hi[1], (order, lo, hi, exact)
    assert hi[1] - lo[1] < 0.3 / math.factorial(order)  # the truncation at this order, not a vacuous box


@pytest.mark.parametrize("order", [2, 3, 4])
def test_harmonic_oscillator_cos_sin(order):
    """x' = y, y' = -x from (1, 0): (cos t, -sin t) over two periods of 0.5."""
    p = _problem(2, lambda x, u, ops: ops.stack([x[..., 1], -x[..., 0]]), [1.0, 0.0], [1.0 + 1e-9, 1e-9], 0.5, horizon=2)
    fp = reach_taylor(p, LinearController([[0.0, 0.0]]), TaylorReachOptions(order=order, counterexample=False))
    t = np.linspace(0, 1.0, 101)
    curve = np.column_stack([np.cos(t), -np.sin(t)])
    for k in range(2):
        seg = curve[k * 50 : (k + 1) * 50 + 1]
        assert fp.flowpipe.time_interval_sets[k].contains_points(seg, tol=1e-12).all()
    lo, hi = _bounds(fp, 2)
    assert lo[0] <= math.cos(1.0) <= hi[0] and lo[1] <= -math.sin(1.0) <= hi[1]


@pytest.mark.parametrize("order", [3, 4, 5, 6, 7])
@pytest.mark.parametrize("fn", ["sin", "cos", "exp"])
def test_tm_elementary_coefficients_are_the_series(order, fn):
    """sin/cos/exp of c + r xi: coefficient k is f^(k)(c) r^k / k! (not / k), and the remainder is the Lagrange term."""
    sp = space(1, order)
    c, r = 0.4, 0.5
    x = sp.variables()[0] * r + c
    y = getattr(x, fn)()
    derivs = {
        "sin": [math.sin(c), math.cos(c), -math.sin(c), -math.cos(c)],
        "cos": [math.cos(c), -math.sin(c), -math.cos(c), math.sin(c)],
        "exp": [math.exp(c)] * 4,
    }[fn]
    want = np.array([derivs[k % 4] * r**k / math.factorial(k) for k in range(order + 1)])
    got = np.array([y.c[sp.index[(k,)]] for k in range(order + 1)])
    assert np.allclose(got, want, rtol=1e-12, atol=1e-15), (got, want)
    # the enclosure holds and is as tight as the Lagrange bound says
    xi = np.linspace(-1, 1, 2001)
    f = getattr(np, fn)(c + r * xi)
    p = y.eval_poly(xi[:, None])
    assert np.all(f >= p + y.rem.lo) and np.all(f <= p + y.rem.hi)
    sup = math.exp(c + r) if fn == "exp" else 1.0  # sup |f^(K+1)| on the range
    assert (y.rem.hi - y.rem.lo) <= 2 * sup * r ** (order + 1) / math.factorial(order + 1) * (1 + 1e-6)


def test_ops_of_the_taylor_verifier_match_floats():
    """TM_OPS offers the elementary functions the plants use, and agrees with numpy at points."""
    sp = space(2, 5)
    v = sp.variables() * np.array([0.1, 0.2]) + np.array([0.3, -0.4])
    xi = np.random.default_rng(0).uniform(-1, 1, (500, 2))
    pts = np.array([0.3, -0.4]) + xi * np.array([0.1, 0.2])
    for name in ("sin", "cos", "exp", "tanh"):
        out = getattr(TM_OPS, name)(v)
        val = getattr(np, name)(pts)
        poly = out.eval_poly(xi)
        assert np.all(val >= poly + out.rem.lo - 1e-15) and np.all(val <= poly + out.rem.hi + 1e-15), name
    assert isinstance(v.range(), Interval)


def test_every_float_op_exists_on_taylor_models_and_meets_the_protocol():
    from engine.system import FLOAT_OPS, OPS_NAMES, Ops

    assert isinstance(FLOAT_OPS, Ops) and isinstance(TM_OPS, Ops)
    for name in OPS_NAMES:
        assert callable(getattr(FLOAT_OPS, name)) and callable(getattr(TM_OPS, name)), name
    assert set(vars(FLOAT_OPS)) <= set(OPS_NAMES)


@pytest.mark.parametrize("order", [1, 2, 4, 6])
def test_tm_sqrt_encloses_and_matches_the_series(order):
    sp = space(2, order)
    v = sp.variables()
    x = v[0] * 0.3 + v[1] * 0.1 + 1.2  # range [0.8, 1.6]
    y = x.sqrt()
    z = np.random.default_rng(0).uniform(-1, 1, (5000, 2))
    z = np.vstack([z, [[1, 1], [-1, -1], [1, -1], [-1, 1]]])
    f = np.sqrt(1.2 + 0.3 * z[:, 0] + 0.1 * z[:, 1])
    p = y.eval_poly(z)
    assert np.all(f >= p + y.rem.lo) and np.all(f <= p + y.rem.hi)
    # the linear coefficients are d sqrt at 1.2 times the radii
    assert np.allclose(y.linear_part(), [0.3 / (2 * math.sqrt(1.2)), 0.1 / (2 * math.sqrt(1.2))], rtol=1e-12)
    assert y.rem.hi - y.rem.lo < 0.5 ** order
    with pytest.raises(ValueError, match="reaches 0"):
        (v[0] * 2.0).sqrt()


def test_picard_remainder_found_for_a_chain_fed_by_an_interval_input():
    """x0' = x1, ..., x3' = u with u only known to lie in [-0.007, 0.007] (an abstraction's remainder):
    a remainder is found period after period, and the sets enclose the extreme runs."""
    from engine.arith.taylor import TM

    class Band:
        def abstract(self, controller, x):
            return TM(x.space, np.zeros((1, x.space.M)), Interval(np.array([-0.007]), np.array([0.007])))

    chain = lambda x, u, ops: ops.stack([x[..., 1], x[..., 2], x[..., 3], u[..., 0] + x[..., 0] * 0.0])  # noqa: E731
    p = _problem(4, chain, [-0.01] * 4, [0.01] * 4, 0.5, horizon=3)

    class Net:  # not affine: goes through the abstraction
        n, m, is_affine, is_network = 4, 1, False, True

        def at(self, k):
            return self

        def __call__(self, x):
            return np.zeros((len(x), 1))

    fp = reach_taylor(p, Net(), TaylorReachOptions(order=3, substeps=5, abstraction=Band(), counterexample=False))
    assert fp.flowpipe.horizon == 3, fp.verdict.reason
    t = np.linspace(0, 1.5, 301)[:, None]
    for u in (-0.007, 0.007):  # exact runs from the corner (0.01, ..., 0.01) under a constant u
        x0 = 0.01
        run = np.hstack([x0 + x0 * t + x0 * t**2 / 2 + x0 * t**3 / 6 + u * t**4 / 24,
                         x0 + x0 * t + x0 * t**2 / 2 + u * t**3 / 6, x0 + x0 * t + u * t**2 / 2, x0 + u * t])
        for k in range(3):
            seg = run[k * 100 : (k + 1) * 100 + 1]
            assert fp.flowpipe.time_interval_sets[k].contains_points(seg, tol=1e-12).all(), (u, k)
