"""The ``ops`` namespaces a dynamics function (or a constraint's ``g``) is evaluated with.

A scene writes ``f(x, u, ops)`` against :class:`Ops`; each number type the engine
evaluates it on brings its namespace: floats (:data:`FLOAT_OPS`), intervals
(:data:`INTERVAL_OPS`, scalar functions only), Taylor models
(:data:`engine.arith.taylor.TM_OPS`) and the sensitivity's interval duals, the last two
through :class:`MethodOps`.  They live here, with the number types, so that nothing in
:mod:`engine.arith` imports from the rest of the engine.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any, Iterable, Protocol, runtime_checkable

import numpy as np

from .interval import Interval

__all__ = ["Ops", "OPS_NAMES", "MethodOps", "FLOAT_OPS", "INTERVAL_OPS", "interval_sqrt"]


@runtime_checkable
class Ops(Protocol):
    """The contract a dynamics function is written against: elementwise functions and ``stack``.

    Every number type a verifier evaluates ``f`` on offers all of these: numpy arrays
    (:data:`FLOAT_OPS`), Taylor models (:data:`engine.arith.taylor.TM_OPS`).
    Arithmetic (``+ - * /``, integer powers) comes from the numbers themselves.
    ``stack(items)`` builds the state derivative from its components (last axis).
    """

    def sin(self, x: Any) -> Any: ...

    def cos(self, x: Any) -> Any: ...

    def exp(self, x: Any) -> Any: ...

    def tanh(self, x: Any) -> Any: ...

    def sqrt(self, x: Any) -> Any: ...

    def stack(self, items: Iterable[Any]) -> Any: ...


OPS_NAMES = ("sin", "cos", "exp", "tanh", "sqrt", "stack")
"""The names of :class:`Ops`."""


class MethodOps:
    """An :class:`Ops` for a number type that offers the elementwise functions as its own
    methods (``x.sin()``, ...): Taylor models, the sensitivity's interval duals.  A subclass
    gives ``stack``."""

    @staticmethod
    def sin(x):
        return x.sin()

    @staticmethod
    def cos(x):
        return x.cos()

    @staticmethod
    def exp(x):
        return x.exp()

    @staticmethod
    def tanh(x):
        return x.tanh()

    @staticmethod
    def sqrt(x):
        return x.sqrt()


FLOAT_OPS = SimpleNamespace(
    sin=np.sin, cos=np.cos, exp=np.exp, tanh=np.tanh, sqrt=np.sqrt, stack=lambda items: np.stack(list(items), axis=-1)
)
"""Numeric namespace for float evaluation of a dynamics function."""


def interval_sqrt(x):
    """sqrt on the part of ``x`` in its domain: the argument of a well-defined function is >= 0,
    so a lower bound below 0 (rounding of a sum of squares) is cut at 0, soundly."""
    return Interval(np.maximum(x.lo, 0.0), np.maximum(x.hi, 0.0)).sqrt()


INTERVAL_OPS = SimpleNamespace(
    sin=MethodOps.sin, cos=MethodOps.cos, exp=MethodOps.exp, tanh=MethodOps.tanh, sqrt=interval_sqrt, stack=None,
)
"""Interval namespace for scalar functions of the state (a constraint's ``g``); no ``stack``."""
