"""The ARCH-COMP AINNCS scenes: networks against onnx's evaluator, sane simulations, sound flowpipes,
verdicts that agree with simulation, and `vitl suite arch-comp`.

The small instances are verified here (a few seconds each); the dense simulated runs
from X_0 (>= 500, corners included, 20 states a period) must lie in every
time-interval set, and a proof must not meet a simulated violation.
"""

import json

import numpy as np
import onnx
import pytest
from test_formats import reference  # onnx.reference in float64

from engine.reach import verify
from engine.simulate import property_violations, rollout
from engine.sets import intersects
from scenes import REGISTRY, get_scene
from scenes.arch import DATA, NAMES
from vitl_viz.cli import main

ISSUE_NAMES = {"acc", "airplane", "attitude", "cartpole", "double-pendulum-less", "double-pendulum-more", "nav-point", "nav-set",
               "quad", "single-pendulum", "tora", "tora-relu-tanh", "tora-sigmoid", "unicycle", "docking"}
ONNX_FILES = {
    "airplane": "airplane_controller.onnx", "attitude": "attitude_control_3_64_torch.onnx", "cartpole": "cartpole_model.onnx",
    "double-pendulum-less": "controller_double_pendulum_less_robust.onnx",
    "double-pendulum-more": "controller_double_pendulum_more_robust.onnx", "nav-point": "nn-nav-point.onnx",
    "nav-set": "nn-nav-set.onnx", "quad": "quad_controller_3_64_torch.onnx", "single-pendulum": "controller_single_pendulum.onnx",
    "tora": "tora_controllerTora.onnx", "unicycle": "unicycle_controllerB.onnx", "docking": "docking_model.onnx",
}


def _starts(box, n, seed):
    corners = box.vertices()
    if len(corners) > 256:
        corners = corners[np.random.default_rng(seed).choice(len(corners), 256, replace=False)]
    return np.vstack([corners, box.center[None], box.sample(n, seed=seed)])


def test_every_instance_is_registered_and_loads():
    assert set(NAMES) == ISSUE_NAMES
    for name in NAMES:
        assert f"arch-{name}" in REGISTRY
        sc = get_scene(f"arch-{name}")
        p = sc.problem
        assert sc.controller is not None and (sc.controller.n, sc.controller.m) == (p.system.n, p.system.m)
        assert len(set(sc.projection)) == 2 and max(sc.projection) < p.system.n
        assert np.allclose(sc.template.theta_of(sc.controller), sc.initial_theta)
        assert p.horizon * p.system.period == pytest.approx({"cartpole": 10.0, "acc": 5.0, "unicycle": 10.0, "tora": 20.0,
                                                              "quad": 5.0, "attitude": 3.0, "nav-point": 6.0, "nav-set": 6.0,
                                                              "airplane": 2.0, "tora-relu-tanh": 5.0, "tora-sigmoid": 5.0,
                                                              "single-pendulum": 1.0, "double-pendulum-less": 1.0,
                                                              "double-pendulum-more": 0.4, "docking": 40.0}[name])


@pytest.mark.parametrize("name", sorted(ONNX_FILES))
def test_network_matches_onnx_reference(name):
    sc = get_scene(f"arch-{name}")
    X = _starts(sc.problem.x0, 5, seed=1)[-6:]
    want = reference(onnx.load(DATA / ONNX_FILES[name]), X)
    np.testing.assert_allclose(sc.controller(X), want, rtol=1e-9, atol=1e-9)


def test_acc_network_reads_the_relative_inputs():
    sc = get_scene("arch-acc")
    X = _starts(sc.problem.x0, 5, seed=2)[-6:]
    Z = np.column_stack([np.full(len(X), 30.0), np.full(len(X), 1.4), X[:, 4], X[:, 0] - X[:, 3], X[:, 1] - X[:, 4]])
    want = reference(onnx.load(DATA / "acc_controller_5_20.onnx"), Z)
    np.testing.assert_allclose(sc.controller(X), want, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("name,acts", [("tora-relu-tanh", ("relu", "relu", "relu", "tanh")), ("tora-sigmoid", ("sigmoid",) * 4)])
def test_tora_text_network_by_hand(name, acts):
    """The text file's numbers evaluated directly: per neuron its weights then its bias, offset 0, scale 11."""
    nums = [float(v) for v in (DATA / f"nn_{name.replace('tora-', 'tora_').replace('-', '_')}.txt").read_text().split()]
    assert nums[:6] == [4, 1, 3, 20, 20, 20]
    pos, sizes, layers = 6, [4, 20, 20, 20, 1], []
    for i, o in zip(sizes[:-1], sizes[1:]):
        block = np.array(nums[pos : pos + o * (i + 1)]).reshape(o, i + 1)
        layers.append((block[:, :i], block[:, i]))
        pos += o * (i + 1)
    offset, scale = nums[pos:]
    f = {"relu": lambda z: np.maximum(z, 0), "tanh": np.tanh, "sigmoid": lambda z: 1 / (1 + np.exp(-z))}
    sc = get_scene(f"arch-{name}")
    X = _starts(sc.problem.x0, 5, seed=3)
    z = X
    for (W, b), a in zip(layers, acts):
        z = f[a](z @ W.T + b)
    np.testing.assert_allclose(sc.controller(X), scale * (z - offset), rtol=1e-12, atol=1e-12)


SANE = {  # (state, lo, hi) that every simulated run keeps: a wrong sign leaves these at once
    "single-pendulum": [(0, 0.5, 1.2)], "double-pendulum-less": [(0, 0.9, 2.0)], "tora": [(0, -2, 2), (1, -2, 2)],
    "tora-relu-tanh": [(0, -1, 1), (1, -1, 1)], "unicycle": [(0, 0.3, 9.6), (1, -4.6, 0.3)], "acc": [(5, -3, 1)],
    "nav-point": [(0, -1, 3.2), (1, -1, 3.2)], "nav-set": [(0, -1, 3.2), (1, -1, 3.2)], "attitude": [(0, -0.5, 0.5)],
    "cartpole": [(2, -0.2, 0.2)], "quad": [(2, -0.5, 1.5)], "docking": [(0, 50, 107), (1, 50, 107)],
}
END = {  # where the runs end (the competition's intent): goal regions and settled states
    "unicycle": ([-0.6, -0.2, -0.06, -0.3], [0.6, 0.2, 0.06, 0.3]), "tora-relu-tanh": ([-0.1, -0.9], [0.2, -0.6]),
    "nav-set": ([-0.5, -0.5], [0.5, 0.5]), "quad": ([-9, -9, 0.94], [9, 9, 1.06]), "cartpole": ([-0.001, -1, -0.001], [0.001, 1, 0.001]),
}


@pytest.mark.parametrize("name", sorted(SANE))
def test_simulated_runs_look_sane(name):
    sc = get_scene(f"arch-{name}")
    p = sc.problem
    traj = rollout(p.system, sc.controller, _starts(p.x0, 40, seed=4), p.horizon, substeps=4, method="scipy", rtol=1e-8, atol=1e-9)
    assert np.all(np.isfinite(traj.states))
    for i, lo, hi in SANE[name]:
        assert lo <= traj.states[:, :, i].min() and traj.states[:, :, i].max() <= hi, (i, traj.states[:, :, i].min(), traj.states[:, :, i].max())
    if name in END:
        lo, hi = END[name]
        end = traj.states[:, -1, : len(lo)]
        assert np.all((end >= lo) & (end <= hi)), end


# the small instances: verified here, with their verdicts under the shipped specifications
SMALL = {
    "single-pendulum": "proved",  # the README says violated; see the test below
    "tora-relu-tanh": "proved",
    "tora-sigmoid": "proved",  # 4 sub-steps a period, re-framed only past 10 % (at 1 sub-step the set widens past the goal)
    "nav-set": "proved",
    "attitude": "proved",
    "double-pendulum-more": "violated",
    "acc": "proved",  # 6 states: proved since symbolic remainders (the network's wrapping stopped it at period 6)
}


def _assert_inside(p, fp, traj, sub):
    """Every simulated state of each computed period (``sub`` states a period) lies in its time-interval set."""
    for k in range(fp.horizon):
        seg = traj.states[:, k * sub : (k + 1) * sub + 1].reshape(-1, p.system.n)
        s = fp.time_interval_sets[k]
        if p.system.n <= 4:
            inside = s.contains_points(seg, tol=1e-7)
        else:  # a hull in 6 or 12 dimensions has too many facets to build: its bounding box (what the box checks use)
            lo, hi = s.bounds()
            inside = np.all((seg >= lo - 1e-7) & (seg <= hi + 1e-7), axis=1)
        assert inside.all(), f"period {k}: {np.count_nonzero(~inside)} states outside the time-interval set"


def _dense_runs_agree(p, controller, res, n, seed):
    """``n`` dense runs from X_0 (its corners and centre too, 20 states a period) lie in every
    time-interval set of ``res`` and none violates the property; the runs."""
    traj = rollout(p.system, controller, _starts(p.x0, n, seed=seed), p.horizon, substeps=20, method="scipy",
                   rtol=1e-10, atol=1e-12)
    _assert_inside(p, res.flowpipe, traj, 20)
    assert not [v for v in property_violations(p, traj) if v is not None]
    return traj


# Double Pendulum (more robust) verifies the 16 cells of its grid (~13 s idle) before the split
# simulates X_0 and finds the violation: the second stage
_SLOW_SMALL = {"double-pendulum-more"}


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in _SLOW_SMALL else n for n in sorted(SMALL)])
def test_small_instance_verdict_and_dense_runs_inside(name):
    sc = get_scene(f"arch-{name}")
    p = sc.problem
    res = verify(p, sc.controller, sc.verify_options)
    got = "proved" if res.proved else ("violated" if res.violated else "unknown")
    assert got == SMALL[name], res.verdict.reason
    x0s = _starts(p.x0, 500, seed=5)
    sub = 20
    traj = rollout(p.system, sc.controller, x0s, p.horizon, substeps=sub, method="scipy", rtol=1e-10, atol=1e-12)
    _assert_inside(p, res.flowpipe, traj, sub)
    bad = [v for v in property_violations(p, traj) if v is not None]
    if got == "proved":
        assert not bad, bad[0]  # nothing proved that simulation violates
    else:
        x0 = res.verdict.counterexample
        assert x0 is not None and p.x0.contains_points(x0[None], tol=1e-12).all()
        again = rollout(p.system, sc.controller, x0[None], p.horizon, substeps=50, method="scipy", rtol=1e-11, atol=1e-12)
        assert property_violations(p, again)[0] is not None


# the instances left unknown (the flowpipe stops before the horizon, or Docking's
# constraint is not proved on its sets): whatever the verifier computed must still
# enclose every run.  (Airplane's flowpipe stops before its first period: the suite's
# verdict there is simulation's; a cell of it is checked below.)
PARTIAL = ("docking", "cartpole")


@pytest.mark.parametrize("name", PARTIAL)
def test_what_the_verifier_computes_encloses_dense_runs_on_the_other_instances(name):
    """Not proved (or violated), but sound: 500 runs and X_0's corners, 20 states a period,
    inside every time-interval set the verifier computed before it stopped."""
    from dataclasses import replace

    sc = get_scene(f"arch-{name}")
    p = sc.problem
    res = verify(p, sc.controller, replace(sc.verify_options, counterexample=False))  # the sets, not the search
    assert not res.proved and res.flowpipe.horizon >= 1, res.verdict.reason  # what the suite reports
    corners = p.x0.vertices() if p.system.n <= 6 else p.x0.vertices()[:: 2 ** (p.system.n - 6)]
    x0s = np.vstack([corners, p.x0.sample(500, seed=13)])
    traj = rollout(p.system, sc.controller, x0s, res.flowpipe.horizon, substeps=20, method="scipy", rtol=1e-10, atol=1e-12)
    _assert_inside(p, res.flowpipe, traj, 20)


def test_double_pendulum_dynamics_solve_the_solvers_equations():
    """The scene's accelerations (one reciprocal of ``den``) equal dynamics_dp.m's two divisions
    and solve double_pendulum_solver.m's equations ex1 = ex2 = 0 (m = l = 0.5, g = 1, c = 0)."""
    from engine.system import FLOAT_OPS
    from scenes.arch import _double_pendulum

    rng = np.random.default_rng(21)
    x, T = rng.uniform(-3, 3, (500, 4)), rng.uniform(-2, 2, (500, 2))
    dx = _double_pendulum(x, T, FLOAT_OPS)
    th1, th2, u1, u2 = x.T
    T1, T2 = T.T
    s, c = np.sin(th1 - th2), np.cos(th1 - th2)
    inner = s * u1**2 + 8 * T2 + 2 * np.sin(th2) - c * (-(s * u2**2) / 2 + 4 * T1 + 2 * np.sin(th1))
    file3 = 4 * T1 + 2 * np.sin(th1) - (u2**2 * s) / 2 + (c * inner) / (2 * (c**2 / 2 - 1))
    file4 = -inner / (c**2 / 2 - 1)
    np.testing.assert_allclose(dx, np.column_stack([u1, u2, file3, file4]), rtol=1e-12, atol=1e-12)
    m, g, l = 0.5, 1.0, 0.5
    a1, a2 = dx[:, 2], dx[:, 3]
    ex1 = 2 * a1 + a2 * np.cos(th2 - th1) - u2**2 * np.sin(th2 - th1) - 2 * g / l * np.sin(th1) - T1 / (m * l**2)
    ex2 = a1 * np.cos(th2 - th1) + a2 + u1**2 * np.sin(th2 - th1) - g / l * np.sin(th2) - T2 / (m * l**2)
    np.testing.assert_allclose(ex1, 0, atol=1e-11)
    np.testing.assert_allclose(ex2, 0, atol=1e-11)


@pytest.mark.parametrize("name", ["double-pendulum-less", "double-pendulum-more"])
def test_double_pendulum_flowpipe_passes_the_division(name, monkeypatch):
    """On X_0 whole, the second period's denominator model has a monomial-by-monomial range
    that reaches 0: with that bound alone the flowpipe stops at the division (what it did
    before TM.tight_range); with the cell-by-cell bound it goes on, and stops later, on the
    Picard remainder (the control's remainder, amplified by the network and by 16 T2)."""
    from dataclasses import replace

    from engine.arith.taylor import TM

    sc = get_scene(f"arch-{name}")
    from engine.reach import TaylorReachOptions

    base = TaylorReachOptions(order=4, substeps=1, counterexample=False)  # X_0 whole (the scene splits it)
    res = verify(sc.problem, sc.controller, base)
    assert "division" not in res.verdict.reason and res.flowpipe.horizon >= 1, res.verdict.reason
    # the re-framed flow's second-period model is the one whose monomial-by-monomial range
    # reaches 0 for both networks (under the symbolic flow, the less robust one's does not)
    opts = replace(base, symbolic_flow=False)
    res = verify(sc.problem, sc.controller, opts)
    assert "division" not in res.verdict.reason and res.flowpipe.horizon >= 1, res.verdict.reason
    with monkeypatch.context() as m:
        m.setattr(TM, "tight_range", lambda self, *a, **k: self.range())
        old = verify(sc.problem, sc.controller, opts)
    assert "division by a model whose range contains 0" in old.verdict.reason


def test_double_pendulum_more_cell_flowpipe_over_the_horizon_encloses_dense_runs():
    """The more robust network on the cell [1.25, 1.3]^4 (X_0's top corner): the flowpipe covers
    all 20 periods; 500 dense runs and the cell's corners lie in every time-interval set, and
    the verdict agrees with them."""
    from dataclasses import replace

    from engine.sets import Box

    sc = get_scene("arch-double-pendulum-more")
    p = sc.problem.with_x0(Box([1.25] * 4, [1.3] * 4))
    res = verify(p, sc.controller, replace(sc.verify_options.base, counterexample=False))
    assert res.flowpipe.horizon == p.horizon, res.verdict.reason
    traj = rollout(p.system, sc.controller, _starts(p.x0, 500, seed=15), p.horizon, substeps=20, method="scipy",
                   rtol=1e-10, atol=1e-12)
    _assert_inside(p, res.flowpipe, traj, 20)
    bad = [v for v in property_violations(p, traj) if v is not None]
    assert not (res.proved and bad)


def test_airplane_cell_flowpipe_encloses_dense_runs():
    """Airplane's flowpipe on X_0 whole stops before its first period (the control's box is ~20x
    the simulated spread: 3 ReLU layers over six unit-wide states), so the suite's verdict there
    is simulation's; under the re-framed flow even cells of 1/32 of X_0 stopped after 2-5 periods.  What the verifier computes
    on the central such cell (12 states, the plant's trigonometry and its 1 / cos(theta)) must
    enclose 500 dense runs and 256 of the cell's corners."""
    from dataclasses import replace

    from engine.sets import Box

    sc = get_scene("arch-airplane")
    p = sc.problem
    whole = verify(p, sc.controller, replace(sc.verify_options, counterexample=False))
    assert whole.flowpipe.horizon == 0
    w = (p.x0.hi - p.x0.lo) / 32
    cell = Box(p.x0.center - w / 2, p.x0.center + w / 2)
    pc = p.with_x0(cell)
    res = verify(pc, sc.controller, replace(sc.verify_options, counterexample=False))
    # the re-framed flow stopped after 5 periods here; the symbolic flow covers all 20 and proves the cell
    assert res.flowpipe.horizon >= 3, res.verdict.reason
    traj = rollout(pc.system, sc.controller, _starts(cell, 500, seed=14), res.flowpipe.horizon, substeps=20, method="scipy",
                   rtol=1e-10, atol=1e-12)
    _assert_inside(pc, res.flowpipe, traj, 20)
    bad = [v for v in property_violations(pc, traj) if v is not None]
    assert not (res.proved and bad)


def test_unicycle_is_proved_on_x0_whole_and_encloses_dense_runs():
    """Benchmark 10 under the symbolic flow (the remainders carried across periods as symbols):
    X_0 whole, no split (the re-framed flow needed ~20 cells of an adaptive split); 500 runs,
    X_0's corners and centre, 20 states a period, inside every time-interval set."""
    sc = get_scene("arch-unicycle")
    p = sc.problem
    res = verify(p, sc.controller, sc.verify_options)
    assert res.proved, res.verdict.reason
    x0s = _starts(p.x0, 500, seed=9)
    sub = 20
    traj = rollout(p.system, sc.controller, x0s, p.horizon, substeps=sub, method="scipy", rtol=1e-10, atol=1e-12)
    _assert_inside(p, res.flowpipe, traj, sub)
    assert all(v is None for v in property_violations(p, traj))


def test_tora_benchmark9_is_proved_and_each_cell_encloses_dense_runs():
    """Benchmark 9 (POLAR's 2022 run: unknown), stay inside [-2, 2]^4 for 20 s: proved by the
    symbolic flow on the cells of an adaptive split of X_0 (two halves along x1).  Each leaf,
    verified again alone, holds 250 runs from it with its corners and centre (over 500 from
    X_0 in all), 20 states a period, in every time-interval set."""
    from engine.reach import PROVED

    sc = get_scene("arch-tora")
    p = sc.problem
    res = verify(p, sc.controller, sc.verify_options)
    assert res.proved, res.verdict.reason
    leaves = res.info["leaves"]
    assert all(kind == PROVED for _, kind in leaves)
    assert sum(np.prod(c.hi - c.lo) for c, _ in leaves) == pytest.approx(np.prod(p.x0.hi - p.x0.lo), rel=1e-9)
    sub = 20
    for i, (cell, _) in enumerate(leaves):
        q = p.with_x0(cell)
        r = verify(q, sc.controller, sc.verify_options.base)
        assert r.proved, r.verdict.reason
        traj = rollout(q.system, sc.controller, _starts(cell, 250, seed=20 + i), q.horizon, substeps=sub, method="scipy", rtol=1e-10, atol=1e-12)
        _assert_inside(q, r.flowpipe, traj, sub)
        assert all(v is None for v in property_violations(q, traj))


def test_docking_speed_limit_on_floats_and_boxes():
    from engine.arith.interval import Interval
    from engine.system import FLOAT_OPS, INTERVAL_OPS
    from scenes.arch import docking_speed_limit

    x = np.array([[70.0, 70.0, -0.28, -0.28], [100.0, 0.0, 0.0, 0.5]])
    np.testing.assert_allclose(docking_speed_limit(x, FLOAT_OPS),
                               [np.hypot(0.28, 0.28) - 0.2 - 2 * 0.001027 * np.hypot(70, 70), 0.5 - 0.2 - 0.2054])
    box = docking_speed_limit(Interval(np.array([70.0, 70, -0.1, -0.1]), np.array([106.0, 106, 0.1, 0.1])), INTERVAL_OPS)
    assert box.lo <= -0.2 - 2 * 0.001027 * np.hypot(106, 106) and box.hi >= np.hypot(0.1, 0.1) - 0.2 - 2 * 0.001027 * np.hypot(70, 70)


def test_docking_squared_form_has_the_same_sign_and_expands_on_taylor_models():
    from engine.arith.taylor import space
    from engine.problem import Constraint
    from engine.properties import _constraint_holds_on_model, constraint_holds as _constraint_holds
    from engine.sets import Box
    from engine.system import FLOAT_OPS
    from scenes.arch import docking_speed_limit, docking_speed_limit_squared

    rng = np.random.default_rng(0)
    x = np.column_stack([rng.uniform(-120, 120, (20000, 2)), rng.uniform(-0.6, 0.6, (20000, 2))])
    g, g2 = docking_speed_limit(x, FLOAT_OPS), docking_speed_limit_squared(x, FLOAT_OPS)
    assert np.all(np.sign(g) == np.sign(g2)) and (g > 0).any() and (g < 0).any()
    con = get_scene("arch-docking").problem.constraints[0]
    assert con.g_models is docking_speed_limit_squared
    # a model of a box whose speeds surround 0: the sqrt form cannot be expanded there, the squared one is,
    # (on a model of a box it proves what the box check proves)
    box = Box([95.0, 95.0, -0.1, -0.1], [100.0, 100.0, 0.1, 0.1])
    tm = space(4, 3).variables() * box.radius + box.center
    assert not _constraint_holds_on_model(Constraint(docking_speed_limit), tm)
    assert _constraint_holds_on_model(con, tm) and _constraint_holds(con, box.to_polytope())
    # speed tied to distance (v = 0.33 + 0.002 (x1 - 75), x1 in [60, 90], x2 = 0): the limit
    # 0.2 + 2n x1 stays above it, but the box pairs the largest speed with the smallest distance
    sp = space(1, 3)
    xi = sp.variables()[0]
    line = type(tm).stack([xi * 15.0 + 75.0, sp.constant(np.zeros(1))[0], xi * 0.03 + 0.33, sp.constant(np.zeros(1))[0]])
    assert _constraint_holds_on_model(con, line)
    lo, hi = line.range().lo, line.range().hi
    assert not _constraint_holds(con, Box(lo, hi).to_polytope())
    s = np.linspace(-1, 1, 2001)
    pts = np.column_stack([75 + 15 * s, 0 * s, 0.33 + 0.03 * s, 0 * s])
    assert docking_speed_limit(pts, FLOAT_OPS).max() < 0


def _docking_cell(lo01, v):
    """The cell of :data:`scenes.arch.DOCKING_GRID` whose positions start at ``lo01`` and whose
    velocities are the eighth of X_0's range at the sign ``v`` (+1: ends at 0.28, -1: starts at -0.28)."""
    from engine.reach import SplitReachOptions
    from scenes.arch import DOCKING_CELL_OPTIONS, DOCKING_GRID

    p = get_scene("arch-docking").problem
    boxes = SplitReachOptions(DOCKING_CELL_OPTIONS, DOCKING_GRID).boxes(p.x0)
    edge = [(b.hi[2:] if v > 0 else b.lo[2:]) for b in boxes]
    return next(b for b, e in zip(boxes, edge) if np.allclose(b.lo[:2], lo01) and np.allclose(e, 0.28 * v))


def _docking_cell_proved_and_enclosing(cell, n, periods=40):
    """``cell`` proved by the proof's cell settings over its first ``periods``; ``n`` dense runs and its
    corners (20 states a period) inside every time-interval set, none violating; the squared limit's
    bound on each period's models at least the largest value of it on those runs (the bound encloses
    what it proves)."""
    from dataclasses import replace

    from engine.arith.taylor import TM_OPS
    from engine.system import FLOAT_OPS
    from scenes.arch import DOCKING_CELL_OPTIONS, docking_speed_limit_squared

    sc = get_scene("arch-docking")
    p = replace(sc.problem.with_x0(cell), horizon=periods)
    res = verify(p, sc.controller, DOCKING_CELL_OPTIONS)
    assert res.proved, res.verdict.reason
    traj = _dense_runs_agree(p, sc.controller, res, n, seed=21)
    g = docking_speed_limit_squared(traj.states, FLOAT_OPS)  # (runs, instants)
    for k in range(p.horizon):
        bound = max(float(docking_speed_limit_squared(tm, TM_OPS).range().hi.max()) for tm in res.flowpipe.models(k))
        assert g[:, k * 20 : (k + 1) * 20 + 1].max() <= bound, k
    return traj


def test_docking_corner_cell_is_proved_and_its_sets_enclose_dense_runs():
    """The cell of the proof's grid at X_0's corner (70, 70, 0.28, 0.28), where the speed limit's
    margin is least (0.0074 m/s at t = 0, X_0's own corner; 0.0169 or more after 0.5 s, from
    benchmarks/bench_docking.py --falsify): proved over its first 10 periods (the runs' controls
    spread 0.35 (of 2) at t = 5 s against 0.03 at t = 0; the 40 periods are the slow test's), and sound
    on 48 dense runs and its corners."""
    from engine.system import FLOAT_OPS
    from scenes.arch import docking_speed_limit

    cell = _docking_cell((70.0, 70.0), +1)
    np.testing.assert_allclose(cell.hi - cell.lo, [9.0, 9.0, 0.07, 0.07])
    traj = _docking_cell_proved_and_enclosing(cell, 48, periods=10)
    margin = -docking_speed_limit(traj.states, FLOAT_OPS)
    assert margin.min() == pytest.approx(0.2 + 2 * 0.001027 * np.hypot(70, 70) - np.hypot(0.28, 0.28), abs=1e-12)
    assert margin[:, 10:].min() > 0.015  # after 0.5 s the runs keep twice that margin


def test_docking_proof_settings_file_matches_the_scene_module():
    """benchmarks/docking_proof.json (for `vitl verify arch-docking --settings`) holds DOCKING_PROOF."""
    from pathlib import Path

    from engine.reach.strategy import VerifierChoice, settings_from_json
    from scenes.arch import DOCKING_CELL_OPTIONS, DOCKING_GRID, DOCKING_PROOF

    doc = VerifierChoice.read_settings(str(Path(__file__).resolve().parents[1] / "benchmarks" / "docking_proof.json"))
    assert settings_from_json(doc) == DOCKING_PROOF
    assert DOCKING_PROOF.base == DOCKING_CELL_OPTIONS and DOCKING_PROOF.cells == DOCKING_GRID


@pytest.mark.slow  # about 30 s: the second stage (make test-slow)
@pytest.mark.parametrize("lo01", [(70.0, 70.0), (97.0, 97.0), (70.0, 97.0)], ids=["near", "far", "near-far"])
@pytest.mark.parametrize("v", [+1, -1], ids=["outward", "inward"])
def test_docking_cells_at_the_fastest_speeds_are_proved_and_enclose_dense_runs(lo01, v):
    """Cells of the proof's grid at X_0's nearest and farthest positions with its largest speeds
    (velocities all outward or all inward): each proved over the 40 periods, its sets enclosing 64
    dense runs."""
    _docking_cell_proved_and_enclosing(_docking_cell(lo01, v), 64)


def test_single_pendulum_margin_under_the_shipped_specification():
    """The README lists Single_Pendulum as violated; under its specification file (x1 in [0, 1]
    for t in [0.5, 1], X_0 = [1, 1.175] x [0, 0.2]) the worst corner peaks at x1 = 0.989 in
    the window, so the proof is right: the margin is what is asserted here."""
    sc = get_scene("arch-single-pendulum")
    p = sc.problem
    traj = rollout(p.system, sc.controller, _starts(p.x0, 500, seed=6), p.horizon, substeps=40, method="scipy", rtol=1e-10, atol=1e-12)
    on = (traj.times >= 0.5) & (traj.times <= 1.0)
    peak = traj.states[:, on, 0].max()
    assert 0.985 < peak < 0.99


def test_suite_command(tmp_path, capsys):
    out = tmp_path / "s"
    code = main(["suite", "arch-comp", "--only", "tora-relu-tanh,double-pendulum-more", "--out", str(out), "--falsify", "64"])
    text, err = capsys.readouterr()
    assert code == 0, err
    assert "| tora-relu-tanh | proved |" in text and "| double-pendulum-more | violated |" in text
    rec = json.loads((out / "runs" / "arch-double-pendulum-more.json").read_text())
    assert rec["verdict"] == "violated" and rec["verify_s"] == 0.0 and "falsified by simulation" in rec["reason"]
    assert rec["known"] == "violated"
    # the libraries' first import is the worker's start-up, timed apart from the instance
    assert rec["setup_s"] >= 0 and rec["time_s"] == pytest.approx(rec["falsify_s"] + rec["verify_s"])
    proved = json.loads((out / "runs" / "arch-tora-relu-tanh.json").read_text())
    assert len(proved["interval_sets"]) == 10 and proved["verify_s"] > 0
    csv_lines = (out / "suite.csv").read_text().splitlines()
    assert csv_lines[0].startswith("instance,verdict,time_s") and len(csv_lines) == 3
    # beside each instance the field's best published time (the table in scenes/arch_published.py) and the ratio
    import csv

    from scenes.arch_published import PUBLISHED

    rows = {r["instance"]: r for r in csv.DictReader((out / "suite.csv").open())}
    tool, best, _, _ = PUBLISHED["arch-tora-relu-tanh"]
    assert (rows["tora-relu-tanh"]["best_tool"], float(rows["tora-relu-tanh"]["best_s"])) == (tool, best) == ("JuliaReach", 0.115)
    assert float(rows["tora-relu-tanh"]["ratio"]) == pytest.approx(proved["time_s"] / 0.115, rel=1e-2)
    assert "0.115 (JuliaReach)" in text and "faster than the best published time:" in text and "ARCH-COMP 2026" in text
    assert (out / "arch-tora-relu-tanh.png").stat().st_size > 1000
    # a second run without --resume refuses; with it, nothing is recomputed
    assert main(["suite", "arch-comp", "--only", "tora-relu-tanh", "--out", str(out)]) == 2
    capsys.readouterr()
    assert main(["suite", "arch-comp", "--only", "tora-relu-tanh,double-pendulum-more", "--out", str(out), "--falsify", "64", "--resume"]) == 0
    assert "already done" in capsys.readouterr().err
    assert main(["suite", "arch-comp", "--only", "nope", "--out", str(tmp_path / "t")]) == 2
    assert "unknown instance 'nope'" in capsys.readouterr().err


def test_verify_cli_uses_the_shipped_network(capsys):
    assert main(["verify", "arch-tora-relu-tanh", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["proved"] is True and doc["violated"] is False and doc["time_s"] > 0 and doc["verdict"] == "reached"


def test_suite_table_is_the_same_inline_on_two_workers_and_on_dask(tmp_path, capsys):
    """The suite's verdicts and reasons do not depend on where the jobs run (times do)."""
    distributed = pytest.importorskip("distributed")
    only = ["--only", "tora-relu-tanh,double-pendulum-more", "--falsify", "64"]

    def table(folder):
        import csv

        with open(folder / "suite.csv", newline="") as fh:
            return [(r["instance"], r["verdict"], r["known"], r["reason"]) for r in csv.DictReader(fh)]

    assert main(["suite", "arch-comp", *only, "--out", str(tmp_path / "inline")]) == 0
    assert main(["suite", "arch-comp", *only, "--workers", "2", "--out", str(tmp_path / "pool")]) == 0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        assert main(["suite", "arch-comp", *only, "--scheduler", cluster.scheduler_address, "--out", str(tmp_path / "dask")]) == 0
    err = capsys.readouterr().err
    assert "2 local processes" in err and "Dask cluster at" in err
    inline = table(tmp_path / "inline")
    assert [r[:2] for r in inline] == [("tora-relu-tanh", "proved"), ("double-pendulum-more", "violated")]
    assert table(tmp_path / "pool") == inline and table(tmp_path / "dask") == inline


def test_the_unsafe_check_uses_each_sub_steps_set_and_each_encloses_its_own_runs():
    """With several sub-steps a period's states lie in the union of the sub-steps' sets (each over
    its own time interval), which the unsafe check uses instead of their hull: NAV's runs pass
    0.016 from X_u's corner (2, 1) at t = 2.14 s, turning.  On a cell of X_0 the point-in-set test
    for every run state is made against the sub-step set of its instant, and a period that meets
    X_u by the union also meets it by the hull."""
    from engine.reach import TaylorReachOptions
    from engine.sets import Box

    sc = get_scene("arch-nav-point")
    p = sc.problem.with_x0(Box([3.05, 3.05, 0.0, 0.0], [3.1, 3.1, 0.0, 0.0]))
    S, sub = 4, 20
    res = verify(p, sc.controller, TaylorReachOptions(order=3, substeps=S, counterexample=False))
    fp = res.flowpipe
    assert fp.horizon >= 12 and all(len(fp.pieces(k)) == S for k in range(fp.horizon)), res.verdict.reason
    traj = rollout(p.system, sc.controller, _starts(p.x0, 500, seed=16), fp.horizon, substeps=sub, method="scipy",
                   rtol=1e-10, atol=1e-12)
    hull_meets = 0
    for k in range(fp.horizon):
        sets = fp.pieces(k)
        assert all(fp.time_interval_sets[k].contains_points(s.points, tol=1e-9).all() for s in sets), k
        for i in range(sub + 1):  # instant i of the period lies in sub-step min(i // 5, 3)'s time interval
            states = traj.states[:, k * sub + i]
            inside = sets[min(i * S // sub, S - 1)].contains_points(states, tol=1e-7)
            assert inside.all(), f"period {k}, instant {i}: {np.count_nonzero(~inside)} states outside their sub-step's set"
        union = any(intersects(s, p.unsafe) for s in sets)
        assert union == bool(fp.meets_unsafe[k])
        hull_meets += intersects(fp.time_interval_sets[k], p.unsafe)
        assert not union or intersects(fp.time_interval_sets[k], p.unsafe)
    assert hull_meets >= int(np.count_nonzero(fp.meets_unsafe[: fp.horizon]))


@pytest.mark.parametrize("lo", [(2.9, 2.9), (3.075, 3.075)])
def test_nav_point_leaf_cells_are_proved_and_enclose_dense_runs(lo):
    """NAV (point network) is proved by its adaptive split of X_0 (about 90 cells, 176
    verifications, 1-2 minutes: benchmarks/bench_arch.py runs it); here two leaf cells of
    1/8 x 1/8 of X_0, at opposite corners, with the split's base settings over the horizon."""
    from engine.sets import Box

    sc = get_scene("arch-nav-point")
    p = sc.problem.with_x0(Box([lo[0], lo[1], 0.0, 0.0], [lo[0] + 0.025, lo[1] + 0.025, 0.0, 0.0]))
    res = verify(p, sc.controller, sc.verify_options.base)
    assert res.proved, res.verdict.reason
    _dense_runs_agree(p, sc.controller, res, 500, 17)


@pytest.mark.slow  # minutes: the second stage (make test-slow)
def test_quad_is_proved_and_encloses_dense_runs():
    """QUAD (12 states, sigmoid network) under the symbolic flow with four sub-steps a period:
    every state in x3 in [0.94, 1.06] at t = 5 s; 300 runs, 256 of X_0's corners and its centre,
    20 states a period, inside every time-interval set's box (a 12-D hull has too many facets),
    and every run ends in the goal."""
    sc = get_scene("arch-quad")
    p = sc.problem
    res = verify(p, sc.controller, sc.verify_options)
    assert res.proved, res.verdict.reason
    traj = _dense_runs_agree(p, sc.controller, res, 300, 18)
    lo, hi = res.flowpipe.time_point_sets[-1].bounds()
    end = traj.samples[:, -1]
    assert np.all((end >= lo - 1e-7) & (end <= hi + 1e-7))


@pytest.mark.parametrize("cell", [([1.0, 1.0, 1.0, 1.0], [1.075, 1.075, 1.075, 1.15]),
                                  ([1.225, 1.225, 1.225, 1.225], [1.3, 1.3, 1.3, 1.3])])
def test_double_pendulum_less_leaf_cells_are_proved_and_enclose_dense_runs(cell):
    """Double Pendulum (less robust network) is proved by its adaptive split of X_0 (about 140
    cells from a grid of 4 x 4 x 4 x 2, the sensitivity's Jacobian bounded along the models; minutes:
    benchmarks/bench_arch.py runs it; X_0 whole stops at period 2-3); here two leaf cells of that
    split, at opposite corners of X_0, with the split's base settings (``model_jacobian=True``)."""
    from engine.sets import Box

    sc = get_scene("arch-double-pendulum-less")
    p = sc.problem.with_x0(Box(*cell))
    res = verify(p, sc.controller, sc.verify_options.base)
    assert res.proved, res.verdict.reason
    _dense_runs_agree(p, sc.controller, res, 500, 18)


@pytest.mark.slow  # minutes: the second stage (make test-slow)
@pytest.mark.xdist_group("dp_more_repair")  # on the worker of the other test that reads the repair
@pytest.mark.timeout(1800)  # ~2 min idle, its work bounded (10 updates at most): the limit only catches a hang
def test_double_pendulum_more_is_repaired_by_its_output_biases_to_a_proof(dp_more_repair):
    """The shipped more robust network is violated (a confirmed run leaves [-1.5, 1.5]^4);
    ``vitl learn`` repairs it in a few updates with the scene's choice of parameters (those of
    ``--train-layers last --biases-only``; its probes on the split's 16-cell grid, its proof by
    the adaptive split).  The repaired network:
    weights bit for bit the shipped ones, proved, and 1,000 dense runs plus X_0's corners keep
    the property and lie in the flowpipe's sets."""
    from engine.controllers import controller_from_json

    sc = get_scene("arch-double-pendulum-more")
    p = sc.problem  # the shipped network's violation: test_small_instance_verdict_and_dense_runs_inside
    code, out, stderr = dp_more_repair  # `vitl learn arch-double-pendulum-more --out` (shared with the browser's test)
    assert code == 0, stderr
    doc = json.loads(out.read_text())
    assert doc["verdict"] == "proved", doc["verdict"]
    rep = doc["repair"]
    assert rep["proved"] and rep["trained_biases_only"] and rep["trained_layers"] == [3] and rep["iterations"] <= 10
    fixed = controller_from_json(doc["controller"])
    for (W, b, _), (W0, b0, _) in zip(fixed.layers, sc.controller.layers):
        assert W.tobytes() == W0.tobytes()
    assert fixed.layers[0][1].tobytes() == sc.controller.layers[0][1].tobytes()
    # a shift of the output biases changes the output by exactly that shift everywhere (b - b0 is
    # exact in floats here: Sterbenz); the sound bound is at least it, the samples within rounding
    shift = float(np.abs(fixed.layers[-1][1] - sc.controller.layers[-1][1]).max())
    lo, hi = rep["max_output_change_over_x0"]["sampled_lower_bound"], rep["max_output_change_over_x0"]["upper_bound"]
    assert shift > 0 and hi >= shift and abs(lo - shift) <= 1e-12 and hi <= shift * (1 + 1e-9)
    res = verify(p, fixed, sc.verify_options)
    assert res.proved, res.verdict.reason
    _dense_runs_agree(p, fixed, res, 1000, 19)


@pytest.mark.slow  # minutes: the second stage (make test-slow)
def test_double_pendulum_less_split_of_a_corner_of_x0_is_proved_and_its_flowpipe_encloses_dense_runs():
    """The scene's own verifier (the adaptive split) on the corner [1, 1.15]^4 of X_0 (1/16 of it),
    from the grid cells the scene uses on X_0 (1/4 x 1/4 x 1/4 x 1/2 of its width: 2 x 2 x 2 x 1
    here): proved on at least those 8 cells; the split's flowpipe (the cells' hull per period)
    encloses 500 dense runs and the corners, none of which leaves [-1.7, 2]^4."""
    from dataclasses import replace

    from engine.sets import Box

    sc = get_scene("arch-double-pendulum-less")
    p = sc.problem.with_x0(Box([1.0] * 4, [1.15] * 4))
    res = verify(p, sc.controller, replace(sc.verify_options, cells=(2, 2, 2, 1)))
    assert res.proved and res.info["proved_cells"] >= 8, res.verdict.reason
    _dense_runs_agree(p, sc.controller, res, 500, 20)
