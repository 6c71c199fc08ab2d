"""The fast paths of the Taylor-model and interval arithmetic against the straightforward code.

The fast paths (scalar remainders in Python floats, products summed by ``np.bincount``,
the fused remainder of ``integrate``, the Bernstein sampled error on the grid's axes)
promise the *same* numbers as the plain array code, not merely enclosures: a learning
run is then the same run, iteration for iteration.  Here each is checked bit for bit
against a reference written the plain way (the code before the fast paths), on random
models with zero, tiny, huge and infinite entries, and the product is also checked for
containment in exact rational arithmetic.
"""

from fractions import Fraction

import numpy as np
import pytest
import scipy.sparse

from engine.arith.interval import Interval
from engine.arith.taylor import EPS, TM, TMSpace, space

SPACES = [(1, 3, None), (2, 4, None), (2, 5, 0.05), (3, 3, 0.5), (2, 2, 1.0)]


def _random_tm(sp, rng, shape=(), zeros=0.3, rem_scale=1e-6):
    """A model with coefficients of mixed magnitude, some exactly zero, and a random remainder."""
    c = rng.normal(size=shape + (sp.M,)) * 10.0 ** rng.integers(-12, 2, size=shape + (sp.M,))
    c[rng.random(c.shape) < zeros] = 0.0
    kind = rng.integers(4)
    if kind == 0:
        lo = hi = np.zeros(shape)
    elif kind == 1:
        lo = -rng.uniform(0, rem_scale, shape)
        hi = rng.uniform(0, rem_scale, shape)
    elif kind == 2:
        lo = hi = rng.normal(size=shape) * rem_scale
    else:
        lo, hi = -rng.uniform(0, 1e3, shape), rng.uniform(0, 1e3, shape)
    return TM(sp, c, Interval(lo, hi))


def _as_rows(t: TM) -> TM:
    """The same scalar model as a vector of one: its interval arithmetic takes the array code."""
    return TM(t.space, t.c[None], Interval._raw(np.atleast_1d(t.rem.lo).copy(), np.atleast_1d(t.rem.hi).copy()))


def _poly_range_ref(t: TM) -> Interval:
    sp, c = t.space, t.c
    a, b = c * sp.mono_lo, c * sp.mono_hi
    lo, hi = np.minimum(a, b).sum(axis=-1), np.maximum(a, b).sum(axis=-1)
    slack = (sp.M + 1) * EPS * np.abs(c).sum(axis=-1)
    return Interval._raw(lo - slack, hi + slack)


def _product_ref(p: TM, q: TM) -> TM:
    """The straightforward product: every kept pair, summed by a sparse scatter matrix; the
    truncated pairs by degree class; the remainder by Interval arithmetic."""
    sp = p.space
    a, b = p.c, q.c
    scatter = scipy.sparse.csr_matrix((np.ones(sp.ptarget.size), (sp.ptarget, np.arange(sp.ptarget.size))), shape=(sp.M, sp.ptarget.size))
    prod = a[..., sp.pI] * b[..., sp.pJ]
    lead = prod.shape[:-1]
    c = np.asarray(scatter @ prod.reshape(-1, prod.shape[-1]).T).T.reshape(lead + (sp.M,))
    A = np.add.reduceat(np.abs(a) * sp.mono_mag, sp.deg_starts, axis=-1)
    B = np.add.reduceat(np.abs(b) * sp.mono_mag, sp.deg_starts, axis=-1)
    A, B = np.broadcast_arrays(A, B)
    trunc = np.einsum("...d,de,...e->...", A, sp.trunc_mask, B)
    err = (sp.terms_per_coeff + 2) * EPS * np.abs(prod).sum(axis=-1) * 1.01 + trunc * (1 + 4 * (sp.M + 2) * EPS)
    ra, rb = _poly_range_ref(p), _poly_range_ref(q)
    rem = ra * q.rem + p.rem * rb + p.rem * q.rem + Interval._raw(-err, err)
    return TM(sp, c, rem)


def _integrate_ref(t: TM) -> TM:
    sp = t.space
    coef = t.c / (sp.t_exp + 1)
    c = np.zeros_like(t.c)
    ok = sp.int_target >= 0
    c[..., sp.int_target[ok]] += coef[..., ok]
    trunc = np.abs(coef[..., ~ok] * sp.int_mag[~ok]).sum(axis=-1) if (~ok).any() else np.zeros(t.shape)
    err = 2 * EPS * np.abs(coef).sum(axis=-1) + trunc * (1 + 4 * EPS)
    r = t.rem
    rem = Interval(np.minimum(0.0, r.lo * sp.h), np.maximum(0.0, r.hi * sp.h)) * Interval(1.0, 1.0 + 4 * EPS)
    return TM(sp, c, rem + Interval._raw(-err, err))


def _same(x: TM, y: TM):
    """Equal coefficients (a zero's sign aside) and bit-identical remainder bounds."""
    assert np.array_equal(x.c.reshape(-1), y.c.reshape(-1))
    for u, v in ((x.rem.lo, y.rem.lo), (x.rem.hi, y.rem.hi)):
        u, v = np.asarray(u, dtype=float).reshape(-1), np.asarray(v, dtype=float).reshape(-1)
        assert u.tobytes() == v.tobytes() or np.array_equal(u, v), (u, v)


@pytest.mark.parametrize("n, order, h", SPACES)
def test_scalar_product_equals_the_straightforward_one_bit_for_bit(n, order, h):
    sp = space(n, order, h)
    rng = np.random.default_rng(order * 10 + n)
    for _ in range(60):
        p, q = _random_tm(sp, rng), _random_tm(sp, rng)
        ref = _product_ref(_as_rows(p), _as_rows(q))
        _same(p * q, ref)
        _same(p * p, _product_ref(_as_rows(p), _as_rows(p)))  # the squaring path (one range, one class sum)
        # and the vector path (arrays throughout) on the same models
        _same((_as_rows(p) * _as_rows(q)), ref)


@pytest.mark.parametrize("n, order, h", SPACES)
def test_vector_products_equal_the_straightforward_one(n, order, h):
    sp = space(n, order, h)
    rng = np.random.default_rng(7 + n + order)
    for shape in [(2,), (3, 2)]:
        p, q = _random_tm(sp, rng, shape), _random_tm(sp, rng, shape)
        _same(p * q, _product_ref(p, q))
        _same(p * q[..., :1], _product_ref(p, q[..., :1]))  # broadcasting factors


def test_sparse_and_dense_products_agree():
    """A space large enough for the present-pairs test, forced both ways, on cut-off models."""
    sp = TMSpace(4, 5, 0.1)
    assert not sp.dense_products
    rng = np.random.default_rng(3)
    for zeros in (0.95, 0.2):
        p, q = _random_tm(sp, rng, (2,), zeros=zeros), _random_tm(sp, rng, (2,), zeros=zeros)
        sparse = p * q
        sp.dense_products = True
        try:
            dense = p * q
        finally:
            sp.dense_products = False
        _same(sparse, dense)
        _same(dense, _product_ref(p, q))


@pytest.mark.parametrize("n, order, h", SPACES)
def test_scalar_sums_and_scalings_equal_the_interval_code(n, order, h):
    sp = space(n, order, h)
    rng = np.random.default_rng(11 + n)
    for _ in range(40):
        p, q = _random_tm(sp, rng), _random_tm(sp, rng)
        k = float(rng.normal() * 10.0 ** rng.integers(-3, 3))
        P, Q = _as_rows(p), _as_rows(q)
        _same(p + q, P + Q)
        _same(p - q, P - Q)
        _same(p * k, P * k)
        _same(k * p, P * np.float64(k))
        _same(1.5 - p, 1.5 - P)
        _same(p + k, P + k)


@pytest.mark.parametrize("n, order, h", [s for s in SPACES if s[2] is not None])
def test_integrate_equals_the_straightforward_one(n, order, h):
    sp = space(n, order, h)
    rng = np.random.default_rng(5)
    for shape in [(), (2,)]:
        for _ in range(20):
            t = _random_tm(sp, rng, shape)
            _same(t.integrate(), _integrate_ref(t))


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # 1e308 * 1e308
def test_scalar_interval_fast_paths_equal_the_array_code():
    rng = np.random.default_rng(0)
    specials = [0.0, -0.0, 1e-310, -1e-310, 1e308, -1e308, np.inf, -np.inf, 1.0, -3.5]
    pairs = [tuple(sorted(rng.normal(size=2) * 10.0 ** rng.integers(-8, 8))) for _ in range(300)]
    pairs += [tuple(sorted((a, b))) for a in specials for b in specials]
    for (al, ah), (bl, bh) in zip(pairs, pairs[::-1]):
        x, y = Interval(np.array(al), np.array(ah)), Interval(np.array(bl), np.array(bh))
        X, Y = Interval(np.array([al]), np.array([ah])), Interval(np.array([bl]), np.array([bh]))
        for fast, slow in ((x + y, X + Y), (x * y, X * Y)):
            assert fast.lo.shape == () and fast.hi.shape == ()
            assert np.array_equal(fast.lo.reshape(1), slow.lo, equal_nan=True)
            assert np.array_equal(fast.hi.reshape(1), slow.hi, equal_nan=True)


def test_the_fast_product_encloses_in_exact_arithmetic():
    """For f = p_a + i, g = p_b + j (i, j ends of the remainders), f g at points of the domain
    lies in the product model, evaluated in rationals."""
    sp = space(2, 3, 0.5)
    rng = np.random.default_rng(9)

    def exact_poly(t, z):
        return sum(Fraction(float(ck)) * np.prod([Fraction(float(zv)) ** int(e) for zv, e in zip(z, ex)])
                   for ck, ex in zip(t.c, sp.exps))

    for _ in range(12):
        p, q = _random_tm(sp, rng, rem_scale=1e-3), _random_tm(sp, rng, rem_scale=1e-3)
        r = p * q
        for z in [rng.uniform(-1, 1, 3) * [1, 1, 0.5] + [0, 0, 0.25] for _ in range(4)] + [np.array([1.0, -1.0, 0.5])]:
            for i in (p.rem.lo, p.rem.hi):
                for j in (q.rem.lo, q.rem.hi):
                    f = (exact_poly(p, z) + Fraction(float(i))) * (exact_poly(q, z) + Fraction(float(j)))
                    d = f - exact_poly(r, z)
                    assert Fraction(float(r.rem.lo)) <= d <= Fraction(float(r.rem.hi))


def test_bernstein_sampled_error_on_the_grid_axes_equals_the_pointwise_evaluation():
    from engine.bernstein import _bernstein_to_centered, _unit_grid, bernstein_approx
    from engine.controllers import MLPController

    rng = np.random.default_rng(1)
    for n, deg, G in [(2, 2, 32), (3, (1, 2, 3), 7), (1, 4, 9)]:
        lo = rng.normal(size=n)
        hi = lo + rng.uniform(0.01, 1, n)
        net = MLPController([(rng.normal(size=(4, n)), rng.normal(size=4), "tanh"), (rng.normal(size=(2, 4)), None, "relu")])
        ap = bernstein_approx(net, lo, hi, deg, G)
        w = hi - lo
        axes = [lo[i] + np.linspace(0, 1, G) * w[i] for i in range(n)]
        gx = lo + _unit_grid(G, n) * w
        assert np.array_equal(np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, n), gx)
        assert np.array_equal(ap.on_grid(axes), ap(gx))
    with pytest.raises(ValueError):  # the cached tables are shared: read-only
        _bernstein_to_centered(2)[0, 0] = 1.0


@pytest.mark.parametrize("n, order, h", [s for s in SPACES if s[2] is not None])
def test_at_time_equals_the_sparse_substitution(n, order, h):
    """tau = value by np.bincount against the substitution matrix it replaced."""
    sp = space(n, order, h)
    sub = scipy.sparse.csr_matrix((np.ones(sp.M), (np.arange(sp.M), sp.sub_target)), shape=(sp.M, sp.M))
    rng = np.random.default_rng(2)
    for shape in [(), (2,), (2, 3)]:
        for value in (0.0, h / 3, h):
            t = _random_tm(sp, rng, shape)
            scaled = t.c * float(value) ** sp.t_exp
            ref = np.asarray(scaled.reshape(-1, sp.M) @ sub).reshape(scaled.shape)
            err = (sp.order + 2) * EPS * np.abs(scaled).sum(axis=-1)
            got = t.at_time(value)
            assert np.array_equal(got.c, ref)
            _same(got, TM(sp, ref, t.rem + Interval._raw(-err, err)))


def test_deferred_remainders_equal_the_eager_ones_at_any_depth():
    """Remainders are computed on first read: a long chain read only at the end (past the
    deferral limit, no deep recursion) equals the chain read at every step, bit for bit."""
    import pickle

    sp = space(2, 4, 0.1)
    rng = np.random.default_rng(4)
    x, y = _random_tm(sp, rng, (2,)), _random_tm(sp, rng)
    eager = lazy = x[..., 0]
    for k in range(300):
        eager = eager * y * 0.5 - x[..., k % 2] + 0.125
        assert eager.rem is not None  # read: computed now
        lazy = lazy * y * 0.5 - x[..., k % 2] + 0.125
    _same(lazy, eager)
    s = TM.stack([lazy, eager]).integrate()
    t = pickle.loads(pickle.dumps(s))  # pickling reads the remainder
    _same(t, s)
    assert s[..., 0].rem.lo == s.rem.lo[0] and s[..., 1].rem.hi == s.rem.hi[1]


def test_single_polygon_rings_equal_the_batched_ones():
    """The one-geometry path of the hull/clip rings (a verifier's enclosure) gives the batch's rings."""
    from engine.polygons import _ccw_rings, clip_polygons, hull_polygons
    from engine.sets import hulls_2d

    rng = np.random.default_rng(8)
    for t in range(300):
        pts = rng.normal(size=(int(rng.integers(1, 20)), 2)) * 10.0 ** rng.integers(-8, 3)
        if t % 5 == 0:
            pts[:, 1] = 2 * pts[:, 0]  # flat: a line string
        if t % 7 == 0:
            pts[:] = pts[0]  # a point
        g = hulls_2d([pts])
        for keep in (True, False):
            one, batch = _ccw_rings(g, keep)[0], _ccw_rings(np.array([g[0], g[0]], dtype=object), keep)[0]
            assert one.shape == batch.shape and np.array_equal(one, batch)
        lo, hi = pts.min(0) - 0.1, pts.max(0) - 0.3 * np.ptp(pts, 0) + 0.01
        if np.all(hi > lo):
            one, batch = clip_polygons(hull_polygons([pts]), (lo, hi))[0], clip_polygons(hull_polygons([pts, pts]), (lo, hi))[0]
            assert one.shape == batch.shape and np.array_equal(one, batch)
