"""ARCH-COMP VCAS (vertical collision avoidance): eight instances, a discrete-time plant under nine networks.

From the shared statement (``shared/benchmarks/README.md``, ``VCAS/Specifications.txt`` and
``planeDynamics.m``; the competition's documented model):

* state ``x = (h, hdot0, tau, adv)``: the intruder's altitude relative to the ownship (ft), the
  ownship's climb rate (ft/s), the seconds until horizontal separation is lost, the previous
  advisory (0..8: COC, DNC, DND, DES1500, CL1500, SDES1500, SCL1500, SDES2500, SCL2500);
* one step a second: ``h' = h - hdot0 - hddot / 2``, ``hdot0' = hdot0 + hddot``, ``tau' = tau - 1``,
  ``adv' = the new advisory`` (a discrete-time plant, inputs ``u = (adv', hddot)``);
* the controller (:class:`engine.controllers.ModeSwitchingController`): the network of the previous
  advisory scores the nine advisories on ``(h, hdot0, tau)`` normalised as
  ``(x - [0, 0, 20]) / [16000, 5000, 40]`` (folded into the first layer here); the new advisory is
  the argmax; the pilot's acceleration (g = 32.2 ft/s^2) is 0 when the advisory is unchanged and the
  climb rate ``60 hdot0`` (ft/min) already complies with it (DNC <= 0, DND >= 0, DES1500 and SDES1500
  <= -1500, CL1500 and SCL1500 >= 1500, SDES2500 <= -2500, SCL2500 >= 2500), else any of: COC
  {-g/8, 0, g/8}; DNC, DES1500 {-g/3, -7g/24, -g/4}; DND, CL1500 {g/4, 7g/24, g/3}; SDES1500,
  SDES2500 {-g/3}; SCL1500, SCL2500 {g/3};
* ``X_0``: ``h in [-133, -129]``, ``hdot0`` one of -19.5, -22.5, -25.5, -28.5, ``tau = 25``, COC;
  10 steps; safety: ``|h| > 100`` ft at every instant (the NMAC ``|h| <= 100`` is the unsafe set).

``middle`` instances: the pilot takes each set's middle value (one input a mode).  ``worst``
instances: the pilot may take *any* value of the set at every step, so a proof covers every
choice (the statement's "worst-case" pilot, the acceleration that brings the ownship nearest the
intruder, is one of them) and a counterexample names the accelerations taken.  Known outcomes
(2024 repeatability package, 2026 report): middle 19.5 and 22.5 verified, 25.5 and 28.5 violated;
worst 19.5 verified, 22.5, 25.5 and 28.5 violated.

The networks are the statement's ONNX files, copied unchanged to ``scenes/data/vcas/``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from engine.controllers import FixedTemplate, MLPController, ModeSwitchingController
from engine.formats import read_controller
from engine.problem import ReachAvoidProblem
from engine.reach import DiscreteReachOptions
from engine.scene import Scene
from engine.sets import Box
from engine.system import AffineForm, System

DATA = Path(__file__).with_name("data") / "vcas"
FREE = 1e6
G = 32.2
ADVISORIES = ("COC", "DNC", "DND", "DES1500", "CL1500", "SDES1500", "SCL1500", "SDES2500", "SCL2500")
ACCELERATIONS = (
    (-G / 8, 0.0, G / 8),
    (-G / 3, -7 * G / 24, -G / 4),
    (G / 4, 7 * G / 24, G / 3),
    (-G / 3, -7 * G / 24, -G / 4),
    (G / 4, 7 * G / 24, G / 3),
    (-G / 3,),
    (G / 3,),
    (-G / 3,),
    (G / 3,),
)
"""The pilot's accelerations (ft/s^2) under each new advisory, when it does not already comply."""
COMPLY = (None, (-FREE, 0.0), (0.0, FREE), (-FREE, -25.0), (25.0, FREE), (-FREE, -25.0), (25.0, FREE),
          (-FREE, -2500 / 60), (2500 / 60, FREE))
"""The climb rates (ft/s: the statement's ft/min over 60) that comply with each advisory; COC: none."""
RATES = (19.5, 22.5, 25.5, 28.5)
KINDS = ("middle", "worst")
NAMES = tuple(f"vcas-{kind}-{rate}" for kind in KINDS for rate in RATES)
"""Scene-name suffixes (``arch-vcas-middle-19.5`` ...)."""
KNOWN = {"vcas-middle-19.5": "verified", "vcas-middle-22.5": "verified", "vcas-middle-25.5": "violated",
         "vcas-middle-28.5": "violated", "vcas-worst-19.5": "verified", "vcas-worst-22.5": "violated",
         "vcas-worst-25.5": "violated", "vcas-worst-28.5": "violated"}
SCALE_MEAN = np.array([0.0, 0.0, 20.0])
SCALE_RANGE = np.array([16000.0, 5000.0, 40.0])


def step(x, u, ops):
    """planeDynamics.m with T = 1: the next state from ``x = (h, hdot0, tau, adv)``, ``u = (adv', hddot)``."""
    return ops.stack([x[..., 0] - x[..., 1] - 0.5 * u[..., 1], x[..., 1] + u[..., 1], x[..., 2] - 1.0, u[..., 0]])


AFFINE = AffineForm(np.array([[1.0, -1, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 0]]),
                    np.array([[0.0, -0.5], [0, 1], [0, 0], [1, 0]]), np.array([0.0, 0.0, -1.0, 0.0]))
"""The same step as ``x' = A x + B u + c``."""


def system() -> System:
    return System(n=4, m=2, period=1.0, dynamics=step, affine=AFFINE, discrete=True,
                  state_names=("h", "hdot0", "tau", "adv"), state_units=("ft", "ft/s", "s", ""))


@lru_cache(maxsize=None)
def networks() -> tuple[MLPController, ...]:
    """The nine networks (previous advisory COC ... SCL2500), reading the plant's 4 states: the
    normalisation ``(x[:3] - mean) / range`` folded into the first layer, 0 weight on ``adv``."""
    out = []
    for i in range(1, 10):
        net = read_controller(DATA / f"VertCAS_noResp_pra0{i}_v9_20HU_200.onnx")
        (W, b, act), rest = net.layers[0], list(net.layers[1:])
        P = np.zeros((3, 4))
        P[np.arange(3), np.arange(3)] = 1.0 / SCALE_RANGE
        out.append(MLPController([(W @ P, b - W @ (SCALE_MEAN / SCALE_RANGE), act)] + rest))
    return tuple(out)


def controller(kind: str) -> ModeSwitchingController:
    """The advisory networks with the pilot's accelerations of ``kind`` (``middle`` or ``worst``)."""
    if kind not in KINDS:
        raise ValueError(f"unknown VCAS pilot {kind!r} (known: {', '.join(KINDS)})")
    inputs = []
    for a, acc in enumerate(ACCELERATIONS):
        vals = (acc[len(acc) // 2],) if kind == "middle" else acc
        inputs.append([[float(a), v] for v in vals])
    hold = [None if c is None else (Box([-FREE, c[0], -FREE, -FREE], [FREE, c[1], FREE, FREE]), [[float(a), 0.0]])
            for a, c in enumerate(COMPLY)]
    return ModeSwitchingController(networks(), 3, inputs, hold)


def problem(rate: float) -> ReachAvoidProblem:
    """``X_0`` with ``hdot0 = -rate``, 10 steps, the NMAC ``|h| <= 100`` to avoid."""
    x0 = Box([-133.0, -rate, 25.0, 0.0], [-129.0, -rate, 25.0, 0.0])
    nmac = Box([-100.0, -FREE, -FREE, -FREE], [100.0, FREE, FREE, FREE])
    return ReachAvoidProblem(system=system(), x0=x0, unsafe=nmac, goal=None, horizon=10)


@dataclass(frozen=True)
class VcasInstance:
    """One VCAS instance in the suite's table (:data:`scenes.arch.INSTANCES`): its name, title and known outcome."""

    name: str
    kind: str
    rate: float
    known: str
    source: str = "VCAS"

    @property
    def title(self) -> str:
        return f"VCAS ({self.kind} pilot, climb rate -{self.rate} ft/s)"

    def network(self) -> ModeSwitchingController:
        return controller(self.kind)

    def problem(self) -> ReachAvoidProblem:
        return problem(self.rate)


INSTANCES = {f"vcas-{k}-{r}": VcasInstance(f"vcas-{k}-{r}", k, r, KNOWN[f"vcas-{k}-{r}"]) for k in KINDS for r in RATES}


def make_scene(name: str = "vcas-middle-19.5") -> Scene:
    """The scene ``arch-<name>``."""
    if name not in INSTANCES:
        raise ValueError(f"unknown VCAS instance {name!r} (known: {', '.join(NAMES)})")
    inst = INSTANCES[name]
    ctrl = inst.network()
    prob = inst.problem()
    return Scene(
        name=f"arch-{name}",
        title=f"ARCH-COMP {inst.title}",
        problem=prob,
        template=FixedTemplate(ctrl),
        verify_options=DiscreteReachOptions(),
        description=f"ARCH-COMP AINNCS VCAS: nine advisory networks switched by the previous advisory, the "
                    f"{inst.kind} pilot, 10 steps of 1 s, |h| > 100 ft (known outcome: {inst.known}).",
        controller=ctrl,
        projection=(2, 0),
    )
