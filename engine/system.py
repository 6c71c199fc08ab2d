"""Plants under zero-order-hold control.

A plant is ``x' = f(x, u)`` with the control held constant over each period
``[k delta, (k+1) delta]``.  ``f`` is written once against a numeric namespace
``ops`` (docs/design.md, principle 2): :data:`FLOAT_OPS` evaluates it on numpy arrays
(simulation); the verifiers pass their own number types.  A plant that is affine,
``x' = A x + B u + c``, says so with :class:`AffineForm`; the exact verifier uses
it, everything else uses ``f``.

A *discrete-time* plant (``System(discrete=True)``) is ``x_{k+1} = F(x_k, u_k)``: ``dynamics``
returns the next state, not a derivative, and ``period`` is the time one step stands for.
Its state is constant between sampling instants; the simulator iterates it
(:func:`engine.simulate.rollout`), the verifier is :mod:`engine.reach.discrete` and
the falsifiers run it the same way.  Its ``affine`` form, when given, is the step map
``x_{k+1} = A x_k + B u_k + c``.
"""

from __future__ import annotations

import traceback
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Callable

import numpy as np
from numpy.typing import NDArray

# the ops namespaces live with the number types; scene authors find them here too
from .arith.ops import FLOAT_OPS, INTERVAL_OPS, OPS_NAMES, MethodOps, Ops  # noqa: F401

Array = NDArray[np.float64]

Dynamics = Callable[[Array, Array, SimpleNamespace], Array]


class DynamicsError(ValueError):
    """The plant's dynamics function raised, or returned the wrong shape: an error in the scene.

    The message names the file and line of the scene's code where it happened.
    """


def _where(fn, exc: BaseException) -> str:
    """``file, line N`` of the deepest frame of ``exc`` in the file that defines ``fn`` (else the deepest frame)."""
    frames = traceback.extract_tb(exc.__traceback__)
    home = getattr(getattr(fn, "__code__", None), "co_filename", None)
    mine = [f for f in frames if f.filename == home] or frames[-1:]
    return f"{mine[-1].filename}, line {mine[-1].lineno}" if mine else "the dynamics function"


def _ops_names(ops) -> str:
    return ", ".join(sorted(k for k in dir(ops) if not k.startswith("_")))


@dataclass(frozen=True)
class AffineForm:
    """``x' = A x + B u + c``."""

    A: Array
    B: Array
    c: Array

    def __post_init__(self):
        A = np.atleast_2d(np.asarray(self.A, dtype=float))
        B = np.asarray(self.B, dtype=float).reshape(A.shape[0], -1)
        c = np.asarray(self.c, dtype=float).reshape(A.shape[0])
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "c", c)

    def flow_matrices(self, t: float) -> tuple[Array, Array]:
        """``(Phi(t), Gamma(t))`` with ``Phi = e^{A t}``, ``Gamma = int_0^t e^{A s} ds``.

        The state after time ``t`` from ``x`` under constant input ``w = B u + c`` is
        ``Phi x + Gamma w``.  Both come from one exponential of the augmented matrix
        ``[[A, I], [0, 0]] t``.
        """
        n = self.A.shape[0]
        aug = np.zeros((2 * n, 2 * n))
        aug[:n, :n] = self.A
        aug[:n, n:] = np.eye(n)
        from scipy.linalg import expm  # on first use: scipy.linalg is a third of the viewer's import time

        E = expm(aug * t)
        return E[:n, :n], E[:n, n:]


@dataclass(frozen=True)
class System:
    """A plant: state dimension ``n``, input dimension ``m``, control period ``period``.

    ``dynamics(x, u, ops)`` takes ``x`` of shape (..., n) and ``u`` of shape (..., m)
    and returns ``x'`` of shape (..., n): the derivative, or with ``discrete`` the state
    one period later (module docstring).
    """

    n: int
    m: int
    period: float
    dynamics: Dynamics
    affine: AffineForm | None = None
    state_names: tuple[str, ...] = field(default=())
    state_units: tuple[str, ...] = field(default=())
    discrete: bool = False

    def __post_init__(self):
        if not isinstance(self.discrete, bool):
            raise ValueError(f"discrete must be True or False, got {self.discrete!r}")
        for name in ("n", "m"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"the plant's {name} must be a whole number >= 1, got {v!r}")
        if isinstance(self.period, bool) or not isinstance(self.period, (int, float, np.number)) or not (
            np.isfinite(self.period) and self.period > 0
        ):
            raise ValueError(f"control period must be a finite number > 0, got {self.period!r}")
        if not self.state_names:
            object.__setattr__(self, "state_names", tuple(f"x{i + 1}" for i in range(self.n)))
        if not self.state_units:
            object.__setattr__(self, "state_units", ("",) * self.n)

    def f(self, x: Array, u: Array) -> Array:
        """Float evaluation of the dynamics (a discrete-time plant's next state)."""
        return self.rhs(np.asarray(x, dtype=float), np.asarray(u, dtype=float), FLOAT_OPS)

    def rhs(self, x, u, ops):
        """``dynamics(x, u, ops)`` for any number type, checked: the result has ``x``'s shape.

        An exception raised by the scene's code (other than an arithmetic one of the
        verifier's own number types, e.g. a Taylor-model division by a range that
        contains 0, which ends that flowpipe) becomes a :class:`DynamicsError` naming the
        scene's file and line.
        """
        try:
            dx = self.dynamics(x, u, ops)
        except Exception as exc:
            if isinstance(exc, ArithmeticError) and ops is not FLOAT_OPS:
                raise
            hint = ""
            if isinstance(exc, AttributeError) or (ops is not FLOAT_OPS and isinstance(exc, TypeError)):
                hint = (f" (the verifier evaluates the dynamics on Taylor models: use arithmetic and "
                        f"ops.{_ops_names(ops).replace(', ', ', ops.')} only, not numpy functions)")
            raise DynamicsError(f"the dynamics raised {type(exc).__name__}: {exc} at {_where(self.dynamics, exc)}{hint}") from exc
        shape = tuple(getattr(dx, "shape", ()))
        if shape != tuple(getattr(x, "shape", ())):
            raise DynamicsError(
                f"the dynamics must return {self.n} derivatives (shape {tuple(getattr(x, 'shape', ()))}) for "
                f"{self.n} states, got shape {shape}"
            )
        return dx

    @property
    def labels(self) -> tuple[str, ...]:
        """Axis labels such as ``s [m]``."""
        return tuple(f"{n} [{u}]" if u else n for n, u in zip(self.state_names, self.state_units))
