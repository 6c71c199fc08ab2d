"""Symbolic remainders, the coefficient cutoff and the sparse product (issue 11, items 2 and 3).

* symbolic against boxed remainders: on a chain of affine layers (and one-signed
  ReLUs) the symbolic enclosure is ``|W2 W1| rad`` where the boxed one is
  ``|W2| |W1| rad``, never wider; on random networks both enclose dense, corner and
  optimised worst points;
* defect class (c) of issue 11 (a rescaled, truncated or cut-off model whose dropped
  terms were lost from the symbolic form): cases built so that leaving the interval
  part out of the symbolic form excludes exact values, which our enclosures contain;
* the cutoff moves what it drops into the remainder; the sparse product is the
  dense one; the basis enumeration is the filtered product of exponents;
* closed loops with symbolic remainders: dense simulations inside every set
  (the 24 ReachNN cases run with them in tests/test_reachnn.py, where they are the
  default; here the boxed form keeps being checked too), and arch-acc, whose
  flowpipe only reaches the horizon with them.
"""

from dataclasses import replace
from itertools import product
from math import comb

import numpy as np
import pytest
from test_abstraction import NETS, _assert_optimised_worst_inside, _net, _points, _tm_state, _violation
from test_reach_taylor import _starts

from engine.abstraction import BernsteinAbstraction, LayerwiseAbstraction
from engine.arith.interval import Interval
from engine.arith.taylor import TM, _exponents, space
from engine.controllers import MLPController
from engine.reach import TaylorReachOptions, verify
from scenes import get_scene

SYM = LayerwiseAbstraction(symbolic=True)
BOX = LayerwiseAbstraction(symbolic=False)


def _boxed(options: TaylorReachOptions) -> TaylorReachOptions:
    """``options`` with the layer-wise abstraction's remainders boxed at each neuron (its degree kept)."""
    return replace(options, abstraction=replace(options.abstraction, symbolic=False))


def _linear_chain(rng, sizes, relu_on=False):
    """Affine layers (optionally ReLUs kept on by biases above the inputs' bound: exact identities)."""
    layers = []
    bound = np.ones(sizes[0])  # |x| <= 1 on the models used below
    for i, o in zip(sizes[:-1], sizes[1:]):
        W = rng.normal(0, 1.0, (o, i))
        b = np.abs(W) @ bound + 1.0 if relu_on else rng.normal(0, 0.1, o)
        bound = np.abs(W) @ bound + np.abs(b)
        layers.append((W, b, "relu" if relu_on else "linear"))
    layers.append((rng.normal(0, 1.0, (1, sizes[-1])), np.zeros(1), "linear"))
    return MLPController(layers)


@pytest.mark.parametrize("relu_on", [False, True])
def test_symbolic_never_looser_than_boxed_on_a_linear_chain(relu_on):
    """A remainder pushed through affine maps: |W3 W2 W1| rad (symbolic) <= |W3| |W2| |W1| rad (boxed).

    Symbols from the state's remainder pass every layer exactly, so the symbolic width is the
    exact width of the image of the remainder box (up to rounding) and the boxed one wraps."""
    rng = np.random.default_rng(3 + relu_on)
    for trial in range(5):
        ctrl = _linear_chain(rng, (3, 8, 8), relu_on)
        sp = space(3, 2)
        rad = rng.uniform(1e-3, 1e-2, 3)
        x = sp.variables() * 0.01 + np.array([0.1, -0.2, 0.3])
        x = TM(sp, x.c, Interval(-rad, rad))
        us, ub = SYM.abstract(ctrl, x), BOX.abstract(ctrl, x)
        assert np.allclose(us.c, ub.c, rtol=1e-12, atol=1e-12)  # the same polynomial
        ws, wb = us.rem.width[0], ub.rem.width[0]
        assert ws <= wb, (trial, ws, wb)
        # the exact image of the remainder box: |W_total| rad
        Wt = np.eye(3)
        for W, _, _ in ctrl.layers:
            Wt = W @ Wt
        exact = 2 * np.abs(Wt) @ rad
        assert exact[0] <= ws <= exact[0] * (1 + 1e-9) + 1e-12, (ws, exact)
        assert ws < 0.9 * wb  # the boxed form wraps (8-wide layers with random signs)
        # both enclose the network at dense samples of the domain and of the remainder box
        xi, state = _points(x, rng, 3000)
        assert _violation(us, ctrl, xi, state) <= 0.0 and _violation(ub, ctrl, xi, state) <= 0.0


@pytest.mark.parametrize("symbolic", [True, False])
@pytest.mark.parametrize("sizes,acts", NETS)
@pytest.mark.parametrize("order", [2, 4])
def test_both_forms_enclose_networks_dense_and_optimised(sizes, acts, order, symbolic):
    """Symbolic and boxed (tests/test_abstraction.py runs the default, symbolic, too)."""
    rng = np.random.default_rng(100 + sum(sizes) + order)
    for trial in range(2):
        ctrl = _net(rng, sizes, acts)
        x = _tm_state(sizes[0], order, rng, nonlinear=trial > 0)
        u = (SYM if symbolic else BOX).abstract(ctrl, x)
        assert u.shape == (sizes[-1],)
        xi, state = _points(x, rng, 6000)
        assert _violation(u, ctrl, xi, state) <= 0.0
        # the remainder's corners too: the state's remainder enters through symbols
        _assert_optimised_worst_inside(u, ctrl, x, xi, state, worst=3, rem_points=(x.rem.lo, x.rem.hi), trial=trial)


def test_symbolic_is_tighter_on_deep_networks():
    """Where the remainders wrap (several hidden layers), the symbols buy a factor: measured
    3-700x on random 3-hidden-layer networks; asserted: at least 2x, and never looser here."""
    rng = np.random.default_rng(0)
    gains = []
    for act in ("relu", "tanh", "sigmoid"):
        sizes = (4, 50, 50, 50)
        layers = [(rng.normal(0, np.sqrt(2 / i), (o, i)), rng.normal(0, 0.1, o), act) for i, o in zip(sizes[:-1], sizes[1:])]
        layers.append((rng.normal(0, 1 / np.sqrt(50), (1, 50)), np.zeros(1), "linear"))
        ctrl = MLPController(layers)
        x = space(4, 3).variables() * 0.05 + rng.uniform(-0.5, 0.5, 4)
        us, ub = SYM.abstract(ctrl, x), BOX.abstract(ctrl, x)
        gains.append(ub.rem.width[0] / us.rem.width[0])
        xi, state = _points(x, rng, 3000)
        assert _violation(us, ctrl, xi, state) <= 0.0
    assert min(gains) >= 2.0, gains


# ------------------------------------------------------------------ defect class (c)


def test_defect_c_truncation_of_the_rescaled_model_stays_in_the_symbolic_form():
    """Order 2, tanh (degree 2) on a quadratic model: Horner on the rescaled ``s = (y - c) / r``
    makes degree-3 and -4 terms, truncated into the activation's remainder, which becomes new
    symbols.  Keeping only the polynomial, the state's symbols carried through and the
    activation's own 1-D error (what dropping the truncation from the symbolic form leaves)
    excludes exact network values; our enclosure holds them."""
    from engine.abstraction import _Symbolic, activation_polynomial

    rng = np.random.default_rng(7)
    sp = space(2, 2)
    v = sp.variables()
    # a narrow input range: the quadratic's 1-D error (~ r^3) is below its truncation (~ r^2)
    x = (v * np.array([0.6, 0.5]) + (v[0] * v[1]) * 0.4 + (v[0] * v[0]) * 0.3) * 0.1 + np.array([0.4, -0.1])
    x = TM(sp, x.c, Interval(np.full(2, -1e-6), np.full(2, 1e-6)))
    W1, b1 = np.array([[1.5, -1.0], [0.7, 1.2]]), np.array([0.1, -0.2])
    W2 = np.array([[1.0, -0.8]])
    ctrl = MLPController([(W1, b1, "tanh"), (W2, np.zeros(1), "linear")])
    sym = LayerwiseAbstraction(degree=2, symbolic=True)
    z = sym.activation_symbolic("tanh", _Symbolic.of(x).affine(W1, b1)).affine(W2, np.zeros(1))  # the layer's remainder as symbols
    u = z.boxed()
    assert np.allclose(u.c, sym.abstract(ctrl, x).c) and u.rem.width[0] <= sym.abstract(ctrl, x).rem.width[0] * (1 + 1e-9)
    xi, state = _points(x, rng, 20000)
    val = ctrl(state)[:, 0]
    poly = z.tm.eval_poly(xi)[:, 0]
    assert np.all(val >= poly + u.rem.lo[0]) and np.all(val <= poly + u.rem.hi[0])
    # the defect: the first layer's 1-D activation error kept, its truncation dropped
    y = _Symbolic.of(x).affine(W1, b1)
    rng_y = y.tm.range() + Interval(-y.spread(), y.spread())
    _, _, _, elo, ehi = activation_polynomial("tanh", rng_y.lo, rng_y.hi, 2)
    n_in = _Symbolic.of(x).L.shape[1]
    kept = np.abs(z.L[0, :n_in]).sum() + z.tm.rem.mag[0] + (np.abs(W2) @ np.maximum(-elo, ehi))[0]
    lost = (val > poly + kept) | (val < poly - kept)
    assert lost.any(), "the case must need the truncated terms"
    assert u.rem.mag[0] < 3 * np.abs(val - poly).max()  # and the enclosure is not vacuous


def test_defect_c_cutoff_moves_the_dropped_terms_into_the_remainder():
    """A model with many small terms cut at 1e-6: the exact polynomial value lies in the cut
    model, and outside the cut polynomial with the old remainder (what dropping the cutoff's
    interval would give)."""
    rng = np.random.default_rng(1)
    sp = space(3, 4, 0.5)
    c = np.zeros((2, sp.M))
    c[:, 0] = [1.0, -2.0]
    c[:, sp.linear] = [[0.3, 0.1, -0.2], [0.05, 0.4, 0.1]]
    c[:, 4:] = rng.choice([-1, 1], (2, sp.M - 4)) * 4e-7  # |c| * sup|m| < 1e-6 (tau's powers shrink them further)
    x = TM(sp, c, Interval(np.full(2, -1e-9), np.full(2, 1e-9)))
    y = x.cutoff(1e-6)
    assert np.count_nonzero(y.c) == 2 * 4  # constant and linear terms kept
    z = rng.uniform(-1, 1, (5000, 4))
    z[:, 3] = rng.uniform(0, 0.5, 5000)
    z = np.vstack([z, [[1.0, 1.0, 1.0, 0.5], [-1.0, -1.0, -1.0, 0.0]]])
    exact = x.eval_poly(z)
    kept = y.eval_poly(z)
    assert np.all(exact >= kept + y.rem.lo) and np.all(exact <= kept + y.rem.hi)
    lost = (exact > kept + x.rem.hi) | (exact < kept + x.rem.lo)
    assert lost.mean() > 0.5  # the dropped terms (~1e-5 at a point) dwarf the old remainder (1e-9)
    # threshold 0 is the model itself
    assert x.cutoff(0.0) is x


def test_cutoff_in_the_flowpipe_keeps_the_exact_solution():
    """The triple integrator x''' = 1 (issue 11's defect (a) case) with a cutoff far above the
    terms it drops: the exact x(0.5) = 1/48 is still enclosed."""
    from test_exact_solutions import _bounds, _problem, _triple_integrator

    from engine.controllers import LinearController

    p = _problem(3, _triple_integrator, [-1e-9] * 3, [1e-9] * 3, 0.5, horizon=2)
    for cutoff in (1e-12, 1e-3):
        fp = verify(p, LinearController([[0.0, 0.0, 0.0]]), TaylorReachOptions(order=2, cutoff=cutoff, counterexample=False))
        lo, hi = _bounds(fp, 1)
        exact = np.array([0.5**3 / 6, 0.5**2 / 2, 0.5])
        assert np.all(lo <= exact) and np.all(exact <= hi), (cutoff, lo, hi)
        lo, hi = _bounds(fp, 2)
        assert np.all(lo <= [1 / 6, 0.5, 1.0]) and np.all([1 / 6, 0.5, 1.0] <= hi), (cutoff, lo, hi)
    with pytest.raises(ValueError, match="cutoff must be"):
        TaylorReachOptions(cutoff=-1.0)


# ------------------------------------------------------------------ the basis and the product


@pytest.mark.parametrize("nv,order", [(1, 3), (3, 2), (4, 4), (5, 3)])
def test_basis_enumeration_is_the_filtered_product(nv, order):
    want = sorted(e for e in product(range(order + 1), repeat=nv) if sum(e) <= order)
    assert sorted(_exponents(nv, order)) == want and len(want) == comb(nv + order, order)


def test_twelve_states_at_order_five_build_and_multiply():
    """The basis of 12 states and tau at order 5 (M = 8,568): only the kept pairs are enumerated
    (the M x M table would be 73 million entries); a product agrees with the monomials' values."""
    sp = space(12, 5, 0.1)
    assert sp.M == comb(18, 5)
    cnt = [comb(12 + d, d) for d in range(6)]
    assert sp.pI.size == sum(cnt[d] * sum(cnt[: 5 - d + 1]) for d in range(6))
    rng = np.random.default_rng(0)
    v = sp.variables()
    a = v[0] * 0.3 + v[5] * v[7] * 0.2 + 1.0
    b = v[11] * v[11] * 0.5 - v[0] * 0.1 + sp.time() * 0.4
    ab = a * b
    z = rng.uniform(-1, 1, (200, 13))
    z[:, -1] = rng.uniform(0, 0.1, 200)
    exact = a.eval_poly(z) * b.eval_poly(z)  # degree 4: nothing truncated
    assert np.allclose(ab.eval_poly(z), exact, rtol=1e-13, atol=1e-14)
    assert np.all(ab.rem.hi - ab.rem.lo < 1e-13)


@pytest.mark.parametrize("sparse", [True, False])
def test_sparse_product_is_the_dense_product(sparse):
    """The product on the monomials present (taken when under half the pairs are) equals the
    full scatter, coefficients and remainder, and encloses the exact product."""
    rng = np.random.default_rng(2)
    sp = space(3, 4, 0.5)
    dens = 0.1 if sparse else 1.0
    a = TM(sp, rng.normal(size=(2, sp.M)) * (rng.random((2, sp.M)) < dens), Interval(np.full(2, -1e-6), np.full(2, 1e-6)))
    b = TM(sp, rng.normal(size=(2, sp.M)) * (rng.random((2, sp.M)) < dens), Interval(np.zeros(2)))
    ab = a * b
    # reference: every pair of the dense tables
    ref = np.zeros((2, sp.M))
    for i, j, t in zip(sp.pI, sp.pJ, sp.ptarget):
        ref[:, t] += a.c[:, i] * b.c[:, j]
    assert np.allclose(ab.c, ref, rtol=1e-13, atol=1e-15)
    z = rng.uniform(-1, 1, (3000, 4))
    z[:, 3] = rng.uniform(0, 0.5, 3000)
    for lo_hi in (a.rem.lo, a.rem.hi):
        exact = (a.eval_poly(z) + lo_hi) * b.eval_poly(z)
        got = ab.eval_poly(z)
        assert np.all(exact >= got + ab.rem.lo) and np.all(exact <= got + ab.rem.hi)


# ------------------------------------------------------------------ closed loops


def test_options_select_symbolic_remainders():
    assert TaylorReachOptions().abstraction == SYM and LayerwiseAbstraction().symbolic is True
    assert _boxed(TaylorReachOptions(abstraction=LayerwiseAbstraction(degree=2))).abstraction == LayerwiseAbstraction(degree=2, symbolic=False)
    # the symbolic flow needs symbols the network passes through: which flow runs is the options' to say
    assert TaylorReachOptions().uses_symbolic_flow
    assert not TaylorReachOptions(abstraction=BOX).uses_symbolic_flow
    assert not TaylorReachOptions(abstraction=BernsteinAbstraction()).uses_symbolic_flow
    assert not TaylorReachOptions(symbolic_flow=False).uses_symbolic_flow



@pytest.mark.parametrize("case", ["b1-tanh", "b3-relu_sigmoid", "b6-relu"])
def test_reachnn_boxed_remainders_still_sound(case):
    """The boxed form (no longer the default) on three ReachNN cases: dense runs inside every set."""
    from test_reachnn import _starts as rnn_starts

    from engine.simulate import rollout

    sc = get_scene(f"reachnn-{case}")
    p, ctrl = sc.problem, sc.controller
    fp = verify(p, ctrl, _boxed(sc.verify_options))
    assert fp.flowpipe.horizon == p.horizon
    traj = rollout(p.system, ctrl, rnn_starts(p.x0, 500, seed=1), p.horizon, substeps=20, method="scipy", rtol=1e-10, atol=1e-12)
    for k in range(p.horizon):
        seg = traj.states[:, k * 20 : (k + 1) * 20 + 1].reshape(-1, p.system.n)
        assert fp.flowpipe.time_interval_sets[k].contains_points(seg, tol=1e-7).all(), k


def test_arch_acc_reaches_the_horizon_with_symbolic_remainders_and_encloses():
    """arch-acc (6 states, 5 x 20 ReLU layers): boxed remainders wrap layer after layer (the control's
    width 7.6 in period 1, of which 7.4 remainder) and the flowpipe stops within 10 periods; with
    symbolic remainders the control is 0.38 wide and every period is reached.  Dense simulations
    lie in every set's bounding box (a 6-D polytope test of these sets' 8,192 points ran out of
    memory; the box is their hull's, so a run outside it is outside the set)."""
    sc = get_scene("arch-acc")
    p, ctrl = sc.problem, sc.controller
    opts = replace(sc.verify_options, counterexample=False)
    boxed = verify(p, ctrl, _boxed(opts))
    assert boxed.flowpipe.horizon < 10, boxed.flowpipe.horizon
    sym = verify(p, ctrl, replace(opts, abstraction=SYM))
    assert sym.flowpipe.horizon == p.horizon, sym.verdict.reason
    from engine.simulate import rollout

    sub = 20
    traj = rollout(p.system, ctrl, _starts(p.x0, 300, seed=11), p.horizon, substeps=sub, method="scipy", rtol=1e-10, atol=1e-12)
    for k in range(p.horizon):
        seg = traj.states[:, k * sub : (k + 1) * sub + 1].reshape(-1, p.system.n)
        pts = sym.flowpipe.time_interval_sets[k].points
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        assert np.all(seg >= lo - 1e-7) and np.all(seg <= hi + 1e-7), k
        end = traj.samples[:, k + 1]
        pts = sym.flowpipe.time_point_sets[k + 1].points
        assert np.all(end >= pts.min(axis=0) - 1e-7) and np.all(end <= pts.max(axis=0) + 1e-7), k
    # and not vacuous: the last box's widths summed over the states within 3x the simulated hull's
    # (2.0x measured; per state 1.3x for the lead's position, the widest, up to 84x for the
    # accelerations, narrow in the runs)
    ratio = np.ptp(pts, axis=0).sum() / np.ptp(end, axis=0).sum()
    assert ratio <= 3.0, ratio
