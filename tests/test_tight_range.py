"""TM.tight_range (the polynomial bounded cell by cell) and the division that falls back on it.

Every bound must contain every value the model takes: dense samples, the domain's
corners, and worst points found by a local optimiser started from the best samples.
The Double Pendulum's denominator ``cos(d)^2 / 2 - 1`` (in [-1, -0.5]) is the case
that motivated it: its monomial-by-monomial range reaches 0, the cell-by-cell one
does not.
"""

import itertools

import numpy as np
import pytest
from scipy.optimize import minimize

from engine.arith.interval import Interval
from engine.arith.taylor import TM, space


def _domain_points(sp, n, seed):
    """Uniform points of the model's domain (xi in [-1, 1], tau in [0, h]) and its corners."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(-1.0, 1.0, (n, sp.n_vars))
    corners = np.array(list(itertools.product([-1.0, 1.0], repeat=sp.n_vars)))
    if sp.h is not None:
        z[:, -1] = rng.uniform(0.0, sp.h, n)
        corners[:, -1] = np.where(corners[:, -1] > 0, sp.h, 0.0)
    return np.vstack([corners, z])


def _extremes(f, sp, z, vals):
    """The smallest and largest values of ``f`` found: samples, then L-BFGS-B from the 4 best of each."""
    bounds = [(-1.0, 1.0)] * sp.n_xi + ([(0.0, sp.h)] if sp.h is not None else [])
    lo, hi = vals.min(), vals.max()
    for sign in (1.0, -1.0):
        for i in np.argsort(sign * vals)[:4]:
            res = minimize(lambda x: sign * f(x[None])[0], z[i], bounds=bounds, method="L-BFGS-B")
            lo, hi = min(lo, sign * res.fun), max(hi, sign * res.fun)
    return lo, hi


def _random_tm(sp, rng, scale=1.0):
    c = rng.normal(0.0, scale, sp.M) / (1.0 + sp.degree) ** 2
    return TM(sp, c, Interval(np.zeros(())))


@pytest.mark.parametrize("n_xi,order,h", [(2, 4, None), (3, 3, 0.05), (4, 5, 0.05), (1, 6, None)])
def test_tight_range_contains_every_value_and_is_inside_the_monomial_bound(n_xi, order, h):
    sp = space(n_xi, order, h)
    rng = np.random.default_rng(n_xi * 10 + order)
    z = _domain_points(sp, 4000, seed=order)
    for _ in range(5):
        t = _random_tm(sp, rng)
        f = lambda pts, t=t: t.eval_poly(pts)
        vals = f(z)
        lo, hi = _extremes(f, sp, z, vals)
        r, cheap = t.tight_range(), t.range()
        assert r.lo <= lo and hi <= r.hi, (r, lo, hi)
        assert cheap.lo <= r.lo and r.hi <= cheap.hi


def test_tight_range_adds_the_remainder_and_works_elementwise():
    sp = space(2, 3)
    rng = np.random.default_rng(3)
    c = rng.normal(0, 1, (3, sp.M))
    rem = Interval(np.array([-0.1, 0.0, -1e-3]), np.array([0.2, 0.0, 1e-3]))
    t = TM(sp, c, rem)
    r = t.tight_range()
    assert r.shape == (3,)
    for i in range(3):
        one = TM(sp, c[i], Interval(np.zeros(()))).tight_range()
        assert r.lo[i] == pytest.approx(one.lo + rem.lo[i], abs=1e-15)
        assert r.hi[i] == pytest.approx(one.hi + rem.hi[i], abs=1e-15)


def test_tight_range_of_an_interior_extremum_is_close():
    """``-(a . xi)^2`` on [-1, 1]^3: the monomial bound counts each cross term, the cells do not."""
    sp = space(3, 2)
    v = sp.variables()
    lin = v[0] * 0.5 + v[1] * (-0.3) + v[2] * 0.2
    t = -(lin * lin)
    true_lo, true_hi = -1.0, 0.0
    cheap, r = t.range(), t.tight_range(max_cells=256)
    assert cheap.hi >= 0.3  # 2 (0.15 + 0.1 + 0.06): the cross terms' magnitudes
    assert r.lo <= true_lo and true_hi <= r.hi
    assert r.hi < 0.05 and r.lo > -1.05


def _dp_denominator(sp, a, t_coef):
    """The Double Pendulum's ``cos(d)^2 / 2 - 1`` with ``d`` linear in (xi, tau), as a TM and as a float function."""
    v = sp.variables()
    d = v[0] * a[0]
    for i in range(1, sp.n_xi):
        d = d + v[i] * a[i]
    d = d + sp.time() * t_coef
    cd = d.cos()
    den = cd * cd / 2.0 - 1.0

    def exact(z):
        dz = z[:, : sp.n_xi] @ a + z[:, -1] * t_coef
        return np.cos(dz) ** 2 / 2.0 - 1.0

    return den, exact


def test_division_by_the_double_pendulum_denominator_keeps_its_sign_and_encloses_1_over_it():
    """The old bound (monomial by monomial) reaches 0 and the division raised; the new one is
    negative, the division goes through, and the quotient's model encloses ``1 / den`` (the
    true function, not only its polynomial) on samples, corners and worst points."""
    sp = space(4, 5, 0.05)
    a, tc = np.array([0.3, -0.25, 0.2, 0.15]), 2.0
    den, exact = _dp_denominator(sp, a, tc)
    assert den.range().lo < 0 < den.range().hi  # the old bound has no sign
    r = den.tight_range()
    assert r.hi < 0  # the new one has
    z = _domain_points(sp, 20000, seed=1)
    lo, hi = _extremes(exact, sp, z, exact(z))
    assert r.lo <= lo and hi <= r.hi and hi < -0.5 + 1e-9 and lo > -1.0
    q = 1.0 / den  # raised ZeroDivisionError before
    qz = q.eval_poly(z)
    want = 1.0 / exact(z)
    assert np.all(qz + q.rem.lo <= want) and np.all(want <= qz + q.rem.hi)
    # worst points of the enclosure: where 1/den - poly is extreme
    gap = lambda pts: 1.0 / exact(pts) - q.eval_poly(pts)
    glo, ghi = _extremes(gap, sp, z, gap(z))
    assert q.rem.lo <= glo and ghi <= q.rem.hi


def test_division_still_refuses_a_model_whose_values_reach_zero():
    """``(xi1 - xi2)^2 / 4`` takes 0 on the diagonal: no bound may exclude it, and the division raises."""
    sp = space(2, 4)
    v = sp.variables()
    t = (v[0] - v[1]) * (v[0] - v[1]) * 0.25
    r = t.tight_range()
    assert r.lo <= 0.0 <= r.hi
    with pytest.raises(ZeroDivisionError):
        t.reciprocal()
    shifted = t + 0.05  # positive, by less than the monomial bound's overestimate (0.5)
    assert shifted.range().lo < 0 < shifted.tight_range().lo
    z = _domain_points(sp, 2000, seed=3)
    q = shifted.reciprocal()
    want = 1.0 / (0.25 * (z[:, 0] - z[:, 1]) ** 2 + 0.05)
    qz = q.eval_poly(z)
    assert np.all(qz + q.rem.lo <= want) and np.all(want <= qz + q.rem.hi)


def test_tight_range_under_rounding_with_a_large_constant():
    """A constant of 1e8 with terms of 1e-6: the rounding bounds must still cover the values."""
    sp = space(3, 3, 0.5)
    rng = np.random.default_rng(11)
    t = _random_tm(sp, rng, scale=1e-6)
    t.c[0] = 1e8
    z = _domain_points(sp, 5000, seed=2)
    vals = t.eval_poly(z)
    r = t.tight_range()
    assert r.lo <= vals.min() and vals.max() <= r.hi
    assert r.hi - r.lo < 1e-4


def test_tight_range_of_a_model_with_non_finite_coefficients_claims_nothing():
    sp = space(2, 3)
    t = TM(sp, np.array([1.0, np.inf] + [0.0] * (sp.M - 2)), Interval(np.zeros(())))
    r = t.tight_range()
    assert not (np.isfinite(r.lo) and np.isfinite(r.hi))
    with pytest.raises(ZeroDivisionError):
        t.reciprocal()
