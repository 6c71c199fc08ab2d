"""Interval and Taylor-model enclosures contain the true function on many points.

Points are drawn across the whole domain and pinned to its edges and corners,
where remainders are tightest against the truth.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from engine.arith.interval import Interval
from engine.arith.taylor import TM, space

finite = st.floats(-5, 5, allow_nan=False, allow_infinity=False)


@st.composite
def intervals(draw, lo=-5.0, hi=5.0):
    a = draw(st.floats(lo, hi))
    b = draw(st.floats(lo, hi))
    return Interval(min(a, b), max(a, b))


def _points(iv: Interval, n=64):
    t = np.r_[0.0, 1.0, np.linspace(0, 1, n)]
    return np.clip(iv.lo + t * (iv.hi - iv.lo), iv.lo, iv.hi)  # points of the interval, ends included


@settings(max_examples=200, deadline=None)
@given(intervals(), intervals())
def test_interval_binary_ops_enclose(a, b):
    xa, xb = np.meshgrid(_points(a, 16), _points(b, 16))
    for op in (np.add, np.subtract, np.multiply):
        r = {np.add: a + b, np.subtract: a - b, np.multiply: a * b}[op]
        v = op(xa, xb)
        assert np.all((r.lo <= v) & (v <= r.hi))
    if not (b.lo <= 0 <= b.hi):
        r = a / b
        v = xa / xb
        assert np.all((r.lo <= v) & (v <= r.hi))


@settings(max_examples=200, deadline=None)
@given(intervals(-20, 20), st.integers(0, 5))
def test_interval_functions_enclose(a, k):
    x = _points(a, 200)
    cases = [(a.sin(), np.sin(x)), (a.cos(), np.cos(x)), (a.tanh(), np.tanh(x)), (a.sigmoid(), 1 / (1 + np.exp(-x))),
             (a**k, x**k), (a.relu(), np.maximum(x, 0))]
    if a.hi < 30:
        cases.append((a.exp(), np.exp(x)))
    for r, v in cases:
        assert np.all((r.lo <= v) & (v <= r.hi)), (r, v.min(), v.max())


def test_interval_cos_extrema_are_exact():
    r = Interval(-0.1, 0.1).cos()
    assert r.hi == 1.0 and r.lo == pytest.approx(np.cos(0.1))
    r = Interval(3.0, 3.3).cos()
    assert r.lo == -1.0
    assert Interval(0, 7).cos().lo == -1.0 and Interval(0, 7).cos().hi == 1.0


# ---------------------------------------------------------------- Taylor models


def _tm_points(sp, n, seed):
    """Random points of the domain plus its corners (xi in [-1,1]^n, tau in [0, h])."""
    rng = np.random.default_rng(seed)
    lo = np.r_[-np.ones(sp.n_xi), [0.0] * (sp.h is not None)]
    hi = np.r_[np.ones(sp.n_xi), [sp.h] * (sp.h is not None)]
    corners = np.array(np.meshgrid(*[[a, b] for a, b in zip(lo, hi)], indexing="ij")).reshape(len(lo), -1).T
    return np.clip(np.vstack([corners, lo + rng.random((n, len(lo))) * (hi - lo)]), lo, hi)


def _assert_encloses(tm: TM, truth: np.ndarray, pts):
    err = truth - tm.eval_poly(pts)
    assert np.all(tm.rem.lo <= tm.rem.hi)
    bad = (err < tm.rem.lo) | (err > tm.rem.hi)
    assert not bad.any(), f"{bad.sum()} points outside: err in [{err.min()}, {err.max()}], rem {tm.rem}"
    r = tm.range()
    assert np.all((r.lo <= truth) & (truth <= r.hi))


coef = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(st.lists(coef, min_size=6, max_size=6), st.integers(2, 5), st.sampled_from([None, 0.1, 0.5]), st.integers(0, 10**6))
def test_tm_arithmetic_encloses(cs, order, h, seed):
    sp = space(2, order, h)
    v = sp.variables()
    x, y = v[0], v[1]
    a, b, c, d, e, f = cs
    pts = _tm_points(sp, 300, seed)
    X, Y = pts[:, 0], pts[:, 1]
    if h is not None:
        t = sp.time()
        T = pts[:, 2]
    else:
        t, T = 0.0, 0.0
    p = a + b * x + c * y * x + d * x**3 - e * t
    P = a + b * X + c * Y * X + d * X**3 - e * T
    q = f * y - 0.5 + 0.2 * x * x
    Q = f * Y - 0.5 + 0.2 * X * X
    _assert_encloses(p * q, P * Q, pts)
    _assert_encloses(p - q * 3.0, P - Q * 3.0, pts)
    _assert_encloses((p * q) ** 2, (P * Q) ** 2, pts)
    _assert_encloses((0.3 * p).sin(), np.sin(0.3 * P), pts)
    _assert_encloses((0.3 * p).cos(), np.cos(0.3 * P), pts)
    _assert_encloses((0.5 * q).exp(), np.exp(0.5 * Q), pts)
    _assert_encloses((2.0 * p).tanh(), np.tanh(2.0 * P), pts)
    _assert_encloses((2.0 * p).sigmoid(), 1 / (1 + np.exp(-2.0 * P)), pts)
    # division by an interval bounded away from 0, and by a model
    _assert_encloses(p / Interval(2.0, 2.5), P / 2.0, pts)
    _assert_encloses(p / Interval(2.0, 2.5), P / 2.5, pts)
    _assert_encloses(p / (q * 0.1 + 3.0), P / (Q * 0.1 + 3.0), pts)


def test_tm_with_interval_remainders_and_integration():
    sp = space(2, 4, 0.2)
    v = sp.variables()
    # g(xi, tau) = xi_0 + [-0.1, 0.1] : any function in that band; take the extremes
    g = v[0] + Interval(-0.1, 0.1)
    gi = (g * g).integrate()
    pts = _tm_points(sp, 500, 1)
    for off in (-0.1, 0.0, 0.1):
        truth = (pts[:, 0] + off) ** 2 * pts[:, 2]  # int_0^tau (xi + off)^2 ds
        _assert_encloses(gi, truth, pts)
    at = gi.at_time(0.2)
    for off in (-0.1, 0.1):
        truth = (pts[:, 0] + off) ** 2 * 0.2
        err = truth - at.eval_poly(pts)
        assert np.all((at.rem.lo <= err) & (err <= at.rem.hi))


def test_tm_vector_shapes_and_ranges():
    sp = space(2, 3)
    v = sp.variables()
    stacked = TM.stack([v[0] * 2.0, v[1] - 1.0])
    assert stacked.shape == (2,)
    r = stacked.range()
    assert np.allclose(r.lo, [-2, -2], atol=1e-12) and np.allclose(r.hi, [2, 0], atol=1e-12)
    assert np.allclose(stacked.linear_part(), [[2, 0], [0, 1]])
    with pytest.raises(ZeroDivisionError):
        v[0].reciprocal()


FUNCTIONS = {
    "exp": np.exp, "sin": np.sin, "cos": np.cos, "tanh": np.tanh,
    "sigmoid": lambda v: 1.0 / (1.0 + np.exp(-v)), "sqrt": np.sqrt, "reciprocal": lambda v: 1.0 / v,
}


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
@pytest.mark.parametrize("order", [1, 2, 4])
@pytest.mark.parametrize("rem", [(1.0, 1.5), (0.3, 0.31), (-0.2, -0.05)])
def test_functions_of_a_model_whose_remainder_excludes_zero_enclose_every_value(name, order, rem):
    """The expansion point c0 = p(0) need not be a value of p + r when r excludes 0 (a saturated
    neuron, a cut-off constant): the Lagrange term must still be bounded where zeta lies.  Before
    the remainder was centred, exp and tanh of 0 + [1, 1.5] claimed values above e^1 and tanh(1)."""
    sp = space(2, order)
    x = sp.variables()
    p = 0.6 + 0.2 * x[0] - 0.1 * x[0] * x[1] if name in ("sqrt", "reciprocal") else 0.2 * x[0] - 0.1 * x[1] * x[1]
    f = TM(sp, p.c, Interval(*rem))
    g = getattr(f, name)()
    z = np.stack(np.meshgrid(np.linspace(-1, 1, 21), np.linspace(-1, 1, 21)), axis=-1).reshape(-1, 2)
    pz = p.eval_poly(z)
    gz = g.eval_poly(z)
    for r in np.linspace(rem[0], rem[1], 7):
        true = FUNCTIONS[name](pz + r)
        assert np.all(gz + g.rem.lo <= true + 1e-12) and np.all(true <= gz + g.rem.hi + 1e-12), (name, r)


def test_centring_keeps_the_set_and_puts_the_constant_term_in_the_range():
    sp = space(2, 3)
    x = sp.variables()
    f = TM(sp, (0.5 * x[0] + x[0] * x[1]).c, Interval(2.0, 3.0))
    c = f.centred()
    assert c.rem.contains(0.0) and f.range().subset(c.range().hull(f.range()))
    assert abs(c.constant_term() - 2.5) < 1e-15 and c.rem.lo <= -0.5 and c.rem.hi >= 0.5
    assert c.range().contains(c.constant_term())
    z = np.random.default_rng(0).uniform(-1, 1, (500, 2))
    for r in (2.0, 2.5, 3.0):  # every function of the old model is one of the new
        v = f.eval_poly(z) + r
        assert np.all(c.eval_poly(z) + c.rem.lo <= v) and np.all(v <= c.eval_poly(z) + c.rem.hi)


def _exact_reexpand(sp, c, v, m, w):
    """``reexpand`` in rationals: every float input is a rational, so this is the exact substitution."""
    from fractions import Fraction
    from math import comb

    m, w = Fraction(float(m)), Fraction(float(w))
    out = [Fraction(0)] * sp.M
    for s, e in enumerate(sp.exps):
        j = int(e[v])
        for k in range(j + 1):
            tgt = e.copy()
            tgt[v] = k
            out[sp.index[tuple(tgt)]] += Fraction(float(c[s])) * comb(j, k) * m ** (j - k) * w**k
    return out


@pytest.mark.parametrize("order, nv, v, m, w", [(3, 2, 0, -0.75, 0.25), (5, 3, 2, 0.3, 0.1), (4, 1, 0, 0.5, 1.0),
                                                (6, 2, 1, 1.0 / 3.0, 1.0 / 7.0)])
def test_reexpansion_onto_a_sub_domain_keeps_its_error_bound_in_exact_arithmetic(order, nv, v, m, w):
    """The one re-expansion (cells, time pieces, branch and bound): its bound on the summed error of
    the coefficients holds against the exact rational substitution, on coefficients chosen to hurt
    it (alternating huge terms that cancel, tiny ones beside them, powers of thirds), one row at a
    time and in a batch of cells with their own shifts; an input error passed in is carried."""
    from fractions import Fraction

    from engine.arith.taylor import reexpand

    sp = space(nv, order)
    rng = np.random.default_rng(order * 10 + nv)
    rows = [rng.normal(0, 1, sp.M), np.where(np.arange(sp.M) % 2 == 0, 1e16, -1e16) * (1 + rng.uniform(0, 1e-8, sp.M)),
            rng.normal(0, 1, sp.M) * 10.0 ** rng.integers(-12, 12, sp.M), np.full(sp.M, 1.0 / 3.0)]
    for c in rows:
        out, bound = reexpand(sp, c, v, m, w)
        exact = _exact_reexpand(sp, c, v, m, w)
        err = sum(abs(Fraction(float(o)) - e) for o, e in zip(out, exact))
        assert err <= Fraction(float(bound)), (err, bound)
    # a batch: rows x cells, each cell its own (m, w); an input error carried by max(1, |m| + |w|)^order
    C = np.array(rows)
    ms, ws = np.array([m, -m, m / 2, 0.0]), np.array([w, w, 2 * w, 1.0])
    out, bound = reexpand(sp, C, v, ms, ws, err=np.full(4, 1e-12))
    for i in range(4):
        exact = _exact_reexpand(sp, C[i], v, ms[i], ws[i])
        err = sum(abs(Fraction(float(o)) - e) for o, e in zip(out[i], exact))
        carried = Fraction(1e-12) * Fraction(max(1.0, abs(ms[i]) + abs(ws[i]))) ** order
        assert err + carried <= Fraction(float(bound[i])), i
        assert bound[i] >= 1e-12 * max(1.0, abs(ms[i]) + abs(ws[i])) ** order


def test_time_pieces_and_cells_enclose_the_model_at_exact_points():
    """A sub-step model cut into time pieces and cells: at dyadic sample points (where the change of
    variables is exact in floats, so no tolerance is needed) the exact value of the original
    polynomial lies in each piece's polynomial (evaluated in rationals) plus its remainder, and in
    each cell's constant + linear part + rest bounds (the enclosure code's two uses)."""
    from fractions import Fraction

    from engine.reach.enclosure import cell_models, time_pieces

    h, K, k = 0.5, 4, 4
    sp = space(2, K, h)
    rng = np.random.default_rng(5)
    c = rng.normal(0, 1, (2, sp.M)) * np.where(sp.degree >= 2, 30.0, 1.0)
    t = TM(sp, c, Interval(np.zeros(2)))

    def value(coef, exps, z):
        return sum(Fraction(float(a)) * np.prod([Fraction(float(zz)) ** int(p) for zz, p in zip(z, e)]) for a, e in zip(coef, exps))

    def dyadic(lo, hi, size):
        return rng.integers(int(lo * 256), int(hi * 256) + 1, size) / 256.0

    for j, piece in enumerate(time_pieces(t, k)):
        for _ in range(30):
            xi, s = dyadic(-1, 1, 2), float(dyadic(0, h / k, 1)[0])
            tau = j * h / k + s  # exact: all dyadic
            for i in range(2):
                truth = value(c[i], sp.exps, [xi[0], xi[1], tau])
                got = value(piece.c[i], piece.space.exps, [xi[0], xi[1], s])
                assert Fraction(float(piece.rem.lo[i])) <= truth - got <= Fraction(float(piece.rem.hi[i])), (j, i)
    const, lin, rlo, rhi = cell_models(t, True, 2)
    for cell in range(const.shape[0]):
        idx = np.unravel_index(cell, (2, 2, 2))
        for _ in range(20):
            eta = dyadic(-1, 1, 3)
            z = [-0.5 + idx[0] + eta[0] / 2, -0.5 + idx[1] + eta[1] / 2, h * (2 * idx[2] + 1) / 4 + h / 4 * eta[2]]
            for i in range(2):
                truth = value(c[i], sp.exps, z)
                affine = Fraction(float(const[cell, i])) + sum(Fraction(float(a)) * Fraction(float(e)) for a, e in zip(lin[cell, i], eta))
                assert Fraction(float(rlo[cell, i])) <= truth - affine <= Fraction(float(rhi[cell, i])), (cell, i)
