"""The ARCH-COMP AINNCS benchmarks (2025 category, 2024's set) under their shipped networks.

Scene ``arch-<name>`` is one instance; its network is copied into
``scenes/data/arch/`` (README there names each file's source), and the dynamics
below are written from the benchmark's ``.m`` file and specification (states
``x1..xn`` in the files' order, 0-based here).  Every scene's ``controller`` is the
shipped network, so ``vitl verify arch-<name>`` verifies it.

Properties, in :class:`engine.problem.ReachAvoidProblem`'s parts (coordinates a
set leaves free get the bounds ``+-1e6``):

=====================  ===========================================================
acc                    stay inside ``x1 - x4 >= 10 + 1.4 x5`` (a half-space), 5 s
airplane               stay inside ``x2, x7, x8, x9 in [-1, 1]``, 2 s
attitude               avoid the 6-D box X_u, 3 s
cartpole               ``x1, x3, x4 in [-0.001, 0.001]`` for ``t in [8, 10]``
double-pendulum-less   stay inside ``[-1.7, 2]^4``, 20 x 0.05 s
double-pendulum-more   stay inside ``[-1.5, 1.5]^4``, 20 x 0.02 s
nav-point, nav-set     goal ``|x1|, |x2| <= 0.5`` at t = 6 s, avoid ``[1, 2]^2`` always
quad                   goal ``x3 in [0.94, 1.06]`` at t = 5 s
single-pendulum        ``x1 in [0, 1]`` for ``t in [0.5, 1]``
tora                   stay inside ``[-2, 2]^4``, 20 x 1 s
tora-relu-tanh, -sigm  goal ``x1 in [-0.1, 0.2], x2 in [-0.9, -0.6]`` at t = 5 s
unicycle               goal box at t = 10 s
=====================  ===========================================================

and

docking                ``sqrt(x3^2 + x4^2) <= 0.2 + 2 n sqrt(x1^2 + x2^2)`` always (a
                       :class:`engine.problem.Constraint`, checked on each period's box,
                       else on its Taylor models in the squared form), 40 x 1 s;
                       unknown on X_0 whole, proved cell by cell by :data:`DOCKING_PROOF`

Known outcomes (the shared README): Single_Pendulum, both
Double_Pendulum and Airplane are violated; the others listed are verified by the
best tools.

``projection`` is the pair of states the competition's figures plot (its
reports; a plot over time uses the plotted state and its rate).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from engine.abstraction import LayerwiseAbstraction
from engine.controllers import MLPController, MLPTemplate
from engine.formats import read_controller
from engine.learn import LearnOptions
from engine.formats.polar import parse_polar
from engine.problem import GOAL_LAST_STEP, INSIDE, Condition, Constraint, ReachAvoidProblem
from engine.reach import AdaptiveSplitOptions, SplitReachOptions, TaylorReachOptions
from engine.scene import Scene, ScratchDefaults
from engine.sets import Box, HalfSpace
from engine.system import AffineForm, System

from . import vcas as _vcas

DATA = Path(__file__).with_name("data") / "arch"
FREE = 1e6


def _box(bounds: dict[int, tuple[float, float]], n: int) -> Box:
    """A box with the given bounds on some coordinates and ``+-FREE`` on the rest."""
    lo, hi = np.full(n, -FREE), np.full(n, FREE)
    for i, (a, b) in bounds.items():
        lo[i], hi[i] = a, b
    return Box(lo, hi)


# ------------------------------------------------------------------ dynamics


def _acc(x, u, ops):
    """dynamicsACC.m: lead car (x1..x3) brakes with a_lead = -2, ego car (x4..x6) driven by u; mu = 1e-4."""
    mu, a_lead = 0.0001, -2.0
    return ops.stack([
        x[..., 1], x[..., 2], -2.0 * x[..., 2] + 2.0 * a_lead - mu * x[..., 1] * x[..., 1],
        x[..., 4], x[..., 5], -2.0 * x[..., 5] + 2.0 * u[..., 0] - mu * x[..., 4] * x[..., 4],
    ])


def _airplane(s, a, ops):
    """Airplane/dynamics.m (m = I = g = 1): states x y z u v w phi theta psi r p q, inputs Fx Fy Fz Mx My Mz."""
    u, v, w = s[..., 3], s[..., 4], s[..., 5]
    phi, theta, psi = s[..., 6], s[..., 7], s[..., 8]
    r, p, q = s[..., 9], s[..., 10], s[..., 11]
    Fx, Fy, Fz, Mx, My, Mz = (a[..., i] for i in range(6))
    cf, sf, ct, st, cp, sp = ops.cos(phi), ops.sin(phi), ops.cos(theta), ops.sin(theta), ops.cos(psi), ops.sin(psi)
    # mat_1 = T_psi T_theta T_phi applied to (u, v, w)
    dx = cp * ct * u + (cp * st * sf - sp * cf) * v + (cp * st * cf + sp * sf) * w
    dy = sp * ct * u + (sp * st * sf + cp * cf) * v + (sp * st * cf - cp * sf) * w
    dz = -st * u + ct * sf * v + ct * cf * w
    # mat_2 / cos(theta) applied to (p, q, r)
    sec = 1.0 / ct
    dphi = (ct * p + st * sf * q + st * cf * r) * sec
    dtheta = (ct * cf * q - ct * sf * r) * sec
    dpsi = (sf * q + cf * r) * sec
    du = -st + Fx - q * w + r * v
    dv = ct * sf + Fy - r * u + p * w
    dw = ct * cf + Fz - p * v + q * u
    return ops.stack([dx, dy, dz, du, dv, dw, dphi, dtheta, dpsi, Mz, Mx, My])


def _attitude(x, u, ops):
    """Attitude-Control/dynamics.m: rigid body, angular velocities x1..x3, Rodrigues parameters x4..x6."""
    x1, x2, x3, x4, x5, x6 = (x[..., i] for i in range(6))
    sq = x4 * x4 + x5 * x5 + x6 * x6
    return ops.stack([
        0.25 * (u[..., 0] + x2 * x3),
        0.5 * (u[..., 1] - 3.0 * x1 * x3),
        u[..., 2] + 2.0 * x1 * x2,
        0.5 * (x2 * (sq - x6) + x3 * (sq + x5) + x1 * (sq + 1.0)),
        0.5 * (x1 * (sq + x6) + x3 * (sq - x4) + x2 * (sq + 1.0)),
        0.5 * (x1 * (sq - x5) + x2 * (sq + x4) + x3 * (sq + 1.0)),
    ])


def _cartpole(x, f, ops):
    """CartPole/dynamics.m: cart position/velocity x1, x2, pole angle/rate x3, x4 (0 upright)."""
    fo = f[..., 0]
    th = x[..., 2]
    return ops.stack([
        x[..., 1],
        2.0 * fo,
        x[..., 3],
        (0.08 * 0.41 * (9.8 * ops.sin(th) - 2.0 * fo * ops.cos(th)) - 0.0021 * x[..., 3]) / 0.0105,
    ])


def _docking(x, F, ops):
    """Docking/dynamics.m: Clohessy-Wiltshire relative motion, m = 12, n = 0.001027; inputs Fx, Fy."""
    m, n = 12.0, 0.001027
    return ops.stack([
        x[..., 2],
        x[..., 3],
        2.0 * n * x[..., 3] + 3.0 * n * n * x[..., 0] + F[..., 0] / m,
        -2.0 * n * x[..., 2] + F[..., 1] / m,
    ])


def docking_affine():
    """:func:`_docking` as ``x' = A x + B F`` (the plant is linear): exact rollouts between the
    sampling instants (``engine.simulate.rollout(method="exact")``) for the falsification in
    ``benchmarks/bench_docking.py``; the scene's own system keeps the Taylor-model path."""
    m, n = 12.0, 0.001027
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [3 * n * n, 0, 0, 2 * n], [0, 0, -2 * n, 0]], dtype=float)
    B = np.array([[0, 0], [0, 0], [1 / m, 0], [0, 1 / m]])
    return AffineForm(A, B, np.zeros(4))


def docking_speed_limit(x, ops):
    """Docking's property as ``g(x) <= 0``: ``|v| - (0.2 + 2 n |r|)`` (speed against distance)."""
    return ops.sqrt(x[..., 2] ** 2 + x[..., 3] ** 2) - (0.2 + 2.0 * 0.001027 * ops.sqrt(x[..., 0] ** 2 + x[..., 1] ** 2))


def docking_speed_limit_squared(x, ops):
    """The same sign as :func:`docking_speed_limit` at every state: ``|v|^2 - (0.2 + 2 n |r|)^2``.

    With ``a = |v| >= 0`` and ``b = 0.2 + 2 n |r| > 0``, ``a <= b`` iff ``a^2 <= b^2``, and
    ``a^2 - b^2 = (a - b)(a + b)`` has the sign of ``a - b`` (``a + b > 0``).  Taylor
    models need it: ``sqrt(x3^2 + x4^2)`` cannot be expanded where the speed reaches 0;
    ``|r|`` (70 m and more) can.
    """
    limit = 0.2 + 2.0 * 0.001027 * ops.sqrt(x[..., 0] ** 2 + x[..., 1] ** 2)
    return x[..., 2] ** 2 + x[..., 3] ** 2 - limit * limit


DOCKING_CELL_OPTIONS = TaylorReachOptions(order=3, substeps=2, abstraction=LayerwiseAbstraction(degree=2, grid=65))
"""Docking's settings for a cell of X_0 (docs/benchmarks.md, "Docking"): the plant is linear, so
order and sub-steps change nothing; what stops a cell is the network's abstraction, whose control
box jumps to [-1, 1] (and the flowpipe with it) when the cell is too wide.  Each activation's
polynomial of degree 2 (degree 3 blows up at period 18 on the corner cell of DOCKING_GRID, degree
2 proves it); 65 samples of its error bound instead of 257 (the sets change in the fourth digit,
the time halves)."""

DOCKING_GRID = (4, 4, 8, 8)
"""The grid of X_0 on whose cells DOCKING_CELL_OPTIONS proves the speed limit (a quarter of each
position's range, an eighth of each velocity's: 9 m x 9 m x 0.07 x 0.07 m/s); twice as wide along
any one axis at X_0's corner (70, 70, 0.28, 0.28), the limit is not proved from period 8, 9 or 13 on."""

DOCKING_PROOF = AdaptiveSplitOptions(DOCKING_CELL_OPTIONS, cells=DOCKING_GRID, max_depth=2, max_cells=8192)
"""The settings that prove Docking (``benchmarks/bench_docking.py`` runs them one grid cell at a time;
``benchmarks/docking_proof.json`` holds them for ``vitl verify arch-docking --settings``): 1,024 cells
of 1-3 s each, tens of minutes on one core, so not the scene's own settings (the suite's); room for
every grid cell to be bisected twice, 7 verifications each (``max_cells``: the default 512 is less than
the grid)."""


def _double_pendulum(x, T, ops):
    """dynamics_dp.m (m = L = 0.5, c = 0, g = 1): angles x1, x2, angular velocities x3, x4, torques T1, T2.

    The file divides twice by ``den = cos(d)^2 / 2 - 1`` (``d = x1 - x2``); here ``1 / den`` is
    computed once and multiplied (one Taylor-model reciprocal a right-hand side instead of two:
    half the time on Taylor models; on floats the same values to ~1e-14).  ``den`` lies in
    ``[-1, -0.5]`` for every state, but its model's monomial-by-monomial range can reach 0 on a
    wide set: :meth:`engine.arith.taylor.TM.reciprocal` then bounds it cell by cell.
    """
    th1, th2, u1, u2 = (x[..., i] for i in range(4))
    T1, T2 = T[..., 0], T[..., 1]
    d = th1 - th2
    sd, cd = ops.sin(d), ops.cos(d)
    a = -(sd * u2 * u2) / 2.0 + 4.0 * T1 + 2.0 * ops.sin(th1)
    b = sd * u1 * u1 + 8.0 * T2 + 2.0 * ops.sin(th2) - cd * a
    inv = 1.0 / (cd * cd / 2.0 - 1.0)
    return ops.stack([
        u1,
        u2,
        4.0 * T1 + 2.0 * ops.sin(th1) - (u2 * u2 * sd) / 2.0 + (cd * b) * (inv / 2.0),
        -b * inv,
    ])


def _nav(x, u, ops):
    """NAV/dynamics.m: position x1, x2, speed x3, heading x4; inputs acceleration and turn rate."""
    return ops.stack([x[..., 2] * ops.cos(x[..., 3]), x[..., 2] * ops.sin(x[..., 3]), u[..., 0], u[..., 1]])


def _quad(x, u, ops):
    """QUAD/dynamics.m as published (g = 9.81, m = 1.4, Jx = Jy = 0.054, Jz = 0.104, tau_psi = 0).

    The file's fourth equation reads ``x12 x5 * x11 x6 - g sin(x8)`` (a product where
    the physics has a difference); the competition's dynamics are the file's, kept here.
    """
    g, m, Jx, Jy, Jz, tz = 9.81, 1.4, 0.054, 0.054, 0.104, 0.0
    x4, x5, x6, x7, x8, x9, x10, x11, x12 = (x[..., i] for i in range(3, 12))
    c7, s7, c8, s8, c9, s9 = ops.cos(x7), ops.sin(x7), ops.cos(x8), ops.sin(x8), ops.cos(x9), ops.sin(x9)
    t8 = s8 / c8
    return ops.stack([
        c8 * c9 * x4 + (s7 * s8 * c9 - c7 * s9) * x5 + (c7 * s8 * c9 + s7 * s9) * x6,
        c8 * s9 * x4 + (s7 * s8 * s9 - c7 * c9) * x5 + (c7 * s8 * s9 + s7 * c9) * x6,
        s8 * x4 - s7 * c8 * x5 - c7 * c8 * x6,
        x12 * x5 * x11 * x6 - g * s8,
        x10 * x6 - x11 * x6 - g * s8,
        x11 * x4 - x10 * x5 + g * c8 * c7 - g - u[..., 0] / m,
        x10 + s7 * t8 * x11 + c7 * t8 * x12,
        c7 * x11 - s7 * x12,
        s7 * x11 / c8 - c7 * x12 / c8,
        x11 * x12 * ((Jy - Jz) / Jx) + u[..., 1] / Jx,
        ((Jz - Jx) / Jy) * x10 * x12 + u[..., 2] / Jy,
        ((Jx - Jy) / Jz) * x10 * x11 + tz / Jz,
    ])


def _single_pendulum(x, a, ops):
    """dynamics_sp.m (l = 0.5, m = 0.5, g = 1, c = 0): x1' = x2, x2' = g/l sin x1 + (a - c x2)/(m l^2)."""
    return ops.stack([x[..., 1], 2.0 * ops.sin(x[..., 0]) + 8.0 * a[..., 0]])


def _tora_shifted(x, u, ops):
    """dynamics9.m: TORA with the network's output shifted, x4' = u - 10."""
    return ops.stack([x[..., 1], -x[..., 0] + 0.1 * ops.sin(x[..., 2]), x[..., 3], u[..., 0] - 10.0])


def _tora(x, u, ops):
    """dynamicsTora.m: TORA, x4' = u."""
    return ops.stack([x[..., 1], -x[..., 0] + 0.1 * ops.sin(x[..., 2]), x[..., 3], u[..., 0]])


def _unicycle(x, u, ops):
    """dynamics10.m: x1' = x4 cos x3, x2' = x4 sin x3, x3' = u2 - 20, x4' = u1 - 20 (the file's disturbance term is absent)."""
    return ops.stack([x[..., 3] * ops.cos(x[..., 2]), x[..., 3] * ops.sin(x[..., 2]), u[..., 1] - 20.0, u[..., 0] - 20.0])


# ------------------------------------------------------------------ networks


def _onnx(name: str):
    def load():
        return read_controller(DATA / name)

    return load


def _tora_text(name: str, activations: tuple[str, ...]):
    """The heterogeneous TORA files: POLAR's text format without its activation lines (the
    specification names them), the same weights as ReachNN #6's; the lines are put back."""

    def load():
        lines = (DATA / name).read_text().split("\n")
        head = 3 + int(lines[2])
        return parse_polar("\n".join(lines[:head] + list(activations) + lines[head:]), f"network file {DATA / name}")

    return load


def _acc_network():
    """The 5-input ACC network fed (v_set, T_gap, v_ego, D_rel, v_rel) = (30, 1.4, x5, x1 - x4, x2 - x5).

    The input map ``z = P x + q`` is folded into the first layer (``W P``, ``W q + b``),
    so the controller reads the plant's six states.
    """
    net = read_controller(DATA / "acc_controller_5_20.onnx")
    P = np.zeros((5, 6))
    q = np.array([30.0, 1.4, 0.0, 0.0, 0.0])
    P[2, 4] = 1.0
    P[3, 0], P[3, 3] = 1.0, -1.0
    P[4, 1], P[4, 4] = 1.0, -1.0
    (W, b, act), rest = net.layers[0], list(net.layers[1:])
    return MLPController([(W @ P, W @ q + b, act)] + rest)


# ------------------------------------------------------------------ instances


@dataclass(frozen=True)
class Instance:
    """One ARCH-COMP instance: plant, X_0, horizon, property parts, network, settings, known outcome."""

    name: str
    title: str
    n: int
    m: int
    period: float
    steps: int
    dynamics: object
    x0: tuple
    network: object
    known: str  # "violated", "verified" or "open"
    projection: tuple[int, int] = (0, 1)
    unsafe: object = None
    safe: object = None
    goal: object = None
    conditions: tuple = ()
    constraints: tuple = ()
    options: object = field(default_factory=TaylorReachOptions)
    source: str = ""
    repair: dict = field(default_factory=dict)  # this instance's changes to REPAIR_DEFAULTS (e.g. which parameters learn)
    scratch: ScratchDefaults = ScratchDefaults()  # how `vitl learn arch-<name> --from-scratch` learns it

    def problem(self) -> ReachAvoidProblem:
        system = System(n=self.n, m=self.m, period=self.period, dynamics=self.dynamics)
        return ReachAvoidProblem(
            system=system,
            x0=Box(*self.x0),
            unsafe=self.unsafe,
            goal=self.goal,
            horizon=self.steps,
            goal_at=GOAL_LAST_STEP,
            safe=self.safe,
            conditions=self.conditions,
            constraints=self.constraints,
        )


SCRATCH_DEFAULTS = {
    "geometric": LearnOptions(alpha=2.0, perturbation=0.01, perturbation_kind="sign", max_step=0.3, max_iter=300, backtrack=3),
    "wasserstein": LearnOptions(metric="wasserstein", alpha=0.5, beta=0.5, perturbation=0.01, perturbation_kind="sign",
                                max_step=0.3, max_iter=300, backtrack=3),
}
"""``vitl learn arch-* --from-scratch``: SPSA with a trust region (as the repair), an update that throws theta
off a cliff undone and halved (``backtrack``: TORA's seed 2 fell off one at iteration 53 without it and never
came back), no simulated runs past a flowpipe that stops (on TORA they cost twice the three verifications
of an iteration); an instance adds its curriculum (:func:`_scratch`)."""


def _scratch(template: str, verify, **changes) -> ScratchDefaults:
    """From-scratch settings: ``template`` from the trim init, :data:`SCRATCH_DEFAULTS` with ``changes``,
    the learning iterations verified with ``verify``."""
    return ScratchDefaults(template, "trim", {k: v.replace(**changes) for k, v in SCRATCH_DEFAULTS.items()}, verify)


def _instances() -> dict[str, Instance]:
    out = [
        Instance("single-pendulum", "Single Pendulum", 2, 1, 0.05, 20, _single_pendulum,
                 ([1.0, 0.0], [1.175, 0.2]), _onnx("controller_single_pendulum.onnx"), "violated",
                 conditions=(Condition(INSIDE, _box({0: (0.0, 1.0)}, 2), 0.5, 1.0),),
                 options=SplitReachOptions(TaylorReachOptions(order=4, substeps=1), (2, 2)), source="Single_Pendulum"),
        Instance("tora-relu-tanh", "TORA heterogeneous (ReLU hidden, tanh output)", 4, 1, 0.5, 10, _tora,
                 ([-0.77, -0.45, 0.51, -0.3], [-0.75, -0.43, 0.54, -0.28]),
                 _tora_text("nn_tora_relu_tanh.txt", ("ReLU", "ReLU", "ReLU", "tanh")), "verified",
                 goal=_box({0: (-0.1, 0.2), 1: (-0.9, -0.6)}, 4),
                 options=TaylorReachOptions(order=4, substeps=1), source="Tora_Heterogeneous"),
        Instance("tora-sigmoid", "TORA heterogeneous (sigmoid)", 4, 1, 0.5, 10, _tora,
                 ([-0.77, -0.45, 0.51, -0.3], [-0.75, -0.43, 0.54, -0.28]),
                 _tora_text("nn_tora_sigmoid.txt", ("sigmoid",) * 4), "verified",
                 goal=_box({0: (-0.1, 0.2), 1: (-0.9, -0.6)}, 4),
                 options=TaylorReachOptions(order=4, substeps=4), source="Tora_Heterogeneous"),
        Instance("tora", "TORA (Benchmark 9, 4-100-100-100-1 ReLU)", 4, 1, 1.0, 20, _tora_shifted,
                 ([0.6, -0.7, -0.4, 0.5], [0.7, -0.6, -0.3, 0.6]), _onnx("tora_controllerTora.onnx"), "verified",
                 safe=Box([-2.0] * 4, [2.0] * 4),
                 # symbolic flow (the default) on two halves of X_0 along x1, four sub-steps a 1 s period;
                 # an adaptive split in case a half is not proved
                 options=AdaptiveSplitOptions(TaylorReachOptions(order=4, substeps=4, refine=3), cells=(2, 1, 1, 1), max_depth=6),
                 source="Benchmark9-Tora",
                 # from scratch: a 4-16-1 ReLU network about the trim input u* = 10, learned on 5, then 10,
                 # then 20 periods, each iteration verified on X_0 whole (the proof: the split above)
                 scratch=_scratch("4-16-1", TaylorReachOptions(order=4, substeps=4, counterexample=False), curriculum=(5, 10))),
        Instance("double-pendulum-less", "Double Pendulum (less robust controller)", 4, 2, 0.05, 20, _double_pendulum,
                 ([1.0] * 4, [1.3] * 4), _onnx("controller_double_pendulum_less_robust.onnx"), "violated",
                 safe=Box([-1.7] * 4, [2.0] * 4),
                 # X_0 whole stops at period 2-3, its halves at 7-8 (the symbols' growth: the sensitivity's error,
                 # the Jacobian's spread over the set and the symbols' own reach); the Jacobian bounded along
                 # the models proves most cells of 1/4 x 1/4 x 1/4 x 1/2 of X_0 (JuliaReach splits it too)
                 options=AdaptiveSplitOptions(TaylorReachOptions(order=3, substeps=2, model_jacobian=True), cells=(4, 4, 4, 2),
                                              max_depth=8, max_cells=2048),
                 source="Double_Pendulum"),
        Instance("double-pendulum-more", "Double Pendulum (more robust controller)", 4, 2, 0.02, 20, _double_pendulum,
                 ([1.0] * 4, [1.3] * 4), _onnx("controller_double_pendulum_more_robust.onnx"), "violated",
                 safe=Box([-1.5] * 4, [1.5] * 4),
                 # the shipped network is violated; a repaired one is proved on cells of 1/2 to 1/8 of X_0's width
                 options=AdaptiveSplitOptions(TaylorReachOptions(order=3, substeps=1, time_pieces=4), cells=(2, 2, 2, 2),
                                              max_depth=6, max_cells=1024),
                 # the repair learns the two output biases (SPSA along 827 weights finds no descent here)
                 source="Double_Pendulum", repair={"train_layers": (3,), "train_biases": True}),
        Instance("acc", "Adaptive Cruise Control (6 states)", 6, 1, 0.1, 50, _acc,
                 ([90, 32, 0, 10, 30, 0], [110, 32.2, 0, 11, 30.2, 0]), _acc_network, "verified", projection=(0, 3),
                 safe=HalfSpace([-1.0, 0.0, 0.0, 1.0, 1.4, 0.0], -10.0),
                 options=TaylorReachOptions(order=3, substeps=1), source="ACC"),
        Instance("unicycle", "Unicycle (Benchmark 10, 4-500-2 ReLU)", 4, 2, 0.2, 50, _unicycle,
                 ([9.5, -4.5, 2.1, 1.5], [9.55, -4.45, 2.11, 1.51]), _onnx("unicycle_controllerB.onnx"), "verified",
                 goal=Box([-0.6, -0.2, -0.06, -0.3], [0.6, 0.2, 0.06, 0.3]),
                 options=TaylorReachOptions(order=3, substeps=1),  # symbolic flow (the default): X_0 whole, no split
                 source="Benchmark10-Unicycle",
                 # from scratch: not proved within 10 minutes (README, "Learning from scratch")
                 scratch=_scratch("4-16-2", TaylorReachOptions(order=3, substeps=1, counterexample=False))),
        Instance("nav-point", "NAV (point-trained network)", 4, 2, 0.2, 30, _nav,
                 ([2.9, 2.9, 0.0, 0.0], [3.1, 3.1, 0.0, 0.0]), _onnx("nn-nav-point.onnx"), "verified",
                 unsafe=_box({0: (1.0, 2.0), 1: (1.0, 2.0)}, 4), goal=_box({0: (-0.5, 0.5), 1: (-0.5, 0.5)}, 4),
                 # runs pass 0.016 from X_u's corner (2, 1), turning: two sub-steps (each checked on its own
                 # set) and cells of X_0 down to 1/8 x 1/8 near that pass (about 90 cells)
                 options=AdaptiveSplitOptions(TaylorReachOptions(order=3, substeps=2), cells=(2, 2, 1, 1), max_depth=10),
                 source="NAV"),
        Instance("nav-set", "NAV (set-trained network)", 4, 2, 0.2, 30, _nav,
                 ([2.9, 2.9, 0.0, 0.0], [3.1, 3.1, 0.0, 0.0]), _onnx("nn-nav-set.onnx"), "verified",
                 unsafe=_box({0: (1.0, 2.0), 1: (1.0, 2.0)}, 4), goal=_box({0: (-0.5, 0.5), 1: (-0.5, 0.5)}, 4),
                 options=SplitReachOptions(TaylorReachOptions(order=3, substeps=1), (2, 2, 1, 1)), source="NAV"),
        Instance("attitude", "Attitude Control (6 states, sigmoid)", 6, 3, 0.1, 30, _attitude,
                 ([-0.45, -0.55, 0.65, -0.75, 0.85, -0.65], [-0.44, -0.54, 0.66, -0.74, 0.86, -0.64]),
                 _onnx("attitude_control_3_64_torch.onnx"), "verified",
                 unsafe=Box([-0.2, -0.5, 0.0, -0.7, 0.7, -0.4], [0.0, -0.4, 0.2, -0.6, 0.8, -0.2]),
                 options=TaylorReachOptions(order=3, substeps=1), source="Attitude-Control"),
        Instance("cartpole", "CartPole (500 periods)", 4, 1, 0.02, 500, _cartpole,
                 ([-0.1, -0.05, -0.1, -0.05], [0.1, 0.05, 0.1, 0.05]), _onnx("cartpole_model.onnx"), "open", projection=(0, 2),
                 conditions=(Condition(INSIDE, _box({0: (-0.001, 0.001), 2: (-0.001, 0.001), 3: (-0.001, 0.001)}, 4), 8.0, 10.0),),
                 options=TaylorReachOptions(order=3, substeps=1), source="CartPole"),
        Instance("docking", "Spacecraft docking (4-256-256-2 tanh)", 4, 2, 1.0, 40, _docking,
                 ([70.0, 70.0, -0.28, -0.28], [106.0, 106.0, 0.28, 0.28]), _onnx("docking_model.onnx"), "open",
                 constraints=(Constraint(docking_speed_limit, "sqrt(x3^2 + x4^2) <= 0.2 + 2n sqrt(x1^2 + x2^2)",
                                          g_models=docking_speed_limit_squared),),
                 options=TaylorReachOptions(order=3, substeps=2), source="Docking"),
        Instance("quad", "Quadrotor (12 states, sigmoid)", 12, 3, 0.1, 50, _quad,
                 ([-0.4] * 6 + [0.0] * 6, [0.4] * 6 + [0.0] * 6), _onnx("quad_controller_3_64_torch.onnx"), "verified",
                 projection=(2, 5), goal=_box({2: (0.94, 1.06)}, 12),
                 # four sub-steps a period under the symbolic flow: the last set's x3 is [0.978, 1.004]
                 # (simulated [0.987, 0.994]); one or two sub-steps stop at period 16 or 29
                 options=TaylorReachOptions(order=3, substeps=4), source="QUAD"),
        Instance("airplane", "Airplane (12 states)", 12, 6, 0.1, 20, _airplane,
                 ([0, 0, 0] + [0.0] * 6 + [0, 0, 0], [0, 0, 0] + [1.0] * 6 + [0, 0, 0]), _onnx("airplane_controller.onnx"),
                 "violated", projection=(1, 6), safe=_box({1: (-1.0, 1.0), 6: (-1.0, 1.0), 7: (-1.0, 1.0), 8: (-1.0, 1.0)}, 12),
                 options=TaylorReachOptions(order=2, substeps=1), source="Airplane"),
    ]
    return {i.name: i for i in out}


INSTANCES = _instances()
NAMES = tuple(INSTANCES)
"""Scene-name suffixes of this module's instances, small instances first."""

INSTANCES.update(_vcas.INSTANCES)
"""The suite's table (``vitl suite arch-comp``: name -> instance with its ``known`` outcome): the
instances above, then VCAS's eight (:mod:`scenes.vcas`, a discrete-time plant; its scenes are that
module's)."""


REPAIR_DEFAULTS = {
    # repair from the shipped weights: small sign perturbations (SPSA) and a trust region keep the
    # network near theta_0; d_u = s |s| has a slope that vanishes at the boundary, hence the large alpha
    "geometric": LearnOptions(alpha=2.0, perturbation=0.01, perturbation_kind="sign", max_step=0.3, max_iter=200,
                              runs_beyond=32),
    "wasserstein": LearnOptions(metric="wasserstein", alpha=0.5, beta=0.5, perturbation=0.01, perturbation_kind="sign",
                                max_step=0.3, max_iter=200, runs_beyond=32),
}
"""``vitl learn arch-*``: learning starts from the shipped network (``initial_theta``) and repairs it."""


def network(name: str):
    """The shipped controller of instance ``name``."""
    return INSTANCES[name].network()


def make_scene(name: str = "single-pendulum") -> Scene:
    """The scene ``arch-<name>`` (VCAS's from :func:`scenes.vcas.make_scene`)."""
    if name in _vcas.INSTANCES:
        return _vcas.make_scene(name)
    if name not in INSTANCES:
        raise ValueError(f"unknown ARCH-COMP instance {name!r} (known: {', '.join(INSTANCES)})")
    inst = INSTANCES[name]
    ctrl = inst.network()
    sizes = (ctrl.n,) + tuple(W.shape[0] for W, _, _ in ctrl.layers)
    template = MLPTemplate(sizes=sizes, activations=tuple(a for _, _, a in ctrl.layers), bias=True)
    problem = inst.problem()
    return Scene(
        name=f"arch-{name}",
        title=f"ARCH-COMP {inst.title}",
        problem=problem,
        template=template,
        verify_options=inst.options,
        description=f"ARCH-COMP AINNCS {inst.source} under its shipped network: {problem.kind} "
                    f"over {inst.steps} x {inst.period:g} s (known outcome: {inst.known}).",
        initial_theta=tuple(template.theta_of(ctrl)),
        learn_defaults={k: v.replace(**inst.repair) for k, v in REPAIR_DEFAULTS.items()},
        controller=ctrl,
        projection=inst.projection,
        scratch=inst.scratch,
    )
