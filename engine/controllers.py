"""Parameterised feedback controllers ``u = kappa_theta(x)``.

Every controller has a flat parameter vector ``theta`` (the variable that
Algorithm 1 perturbs) and a JSON form.  A *template* says which entries of a
controller are free: the ACC template ``kappa(s, v) = theta_1 s + theta_2 v`` is an
:class:`AffineTemplate` with no bias.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

__all__ = ["ControllerError", "LinearController", "AffineTemplate", "controller_from_json", "load_controller"]


class ControllerError(ValueError):
    """A controller or parameter vector is malformed."""


def _finite_array(x, what: str) -> Array:
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ControllerError(f"{what} must be numbers") from exc
    if not np.all(np.isfinite(a)):
        raise ControllerError(f"{what} must be finite, got {a.tolist()}")
    return a


@dataclass(frozen=True, eq=False)
class LinearController:
    """Affine state feedback ``u = K x + b``; ``K`` is (m, n), ``b`` is (m,)."""

    K: Array
    b: Array

    def __init__(self, K: ArrayLike, b: ArrayLike | None = None):
        K_a = _finite_array(K, "controller gain K")
        if K_a.ndim != 2:
            raise ControllerError(f"controller gain K must be a matrix (m x n), got shape {K_a.shape}")
        b_a = np.zeros(K_a.shape[0]) if b is None else _finite_array(b, "controller offset b").reshape(-1)
        if b_a.shape != (K_a.shape[0],):
            raise ControllerError(f"controller offset b must have {K_a.shape[0]} entries, got {b_a.size}")
        object.__setattr__(self, "K", K_a)
        object.__setattr__(self, "b", b_a)

    @property
    def n(self) -> int:
        return self.K.shape[1]

    @property
    def m(self) -> int:
        return self.K.shape[0]

    @property
    def is_affine(self) -> bool:
        return True

    def __call__(self, x: ArrayLike) -> Array:
        """``u = K x + b`` for ``x`` of shape (..., n)."""
        return np.asarray(x, dtype=float) @ self.K.T + self.b

    def to_json(self) -> dict:
        return {"type": "linear", "K": self.K.tolist(), "b": self.b.tolist()}

    def describe(self, names: tuple[str, ...] = ()) -> str:
        """Human form, e.g. ``u = 0.659 s - 2.377 v``."""
        names = names or tuple(f"x{i + 1}" for i in range(self.n))
        rows = []
        for i in range(self.m):
            terms = [f"{k:+.4g} {nm}" for k, nm in zip(self.K[i], names)]
            if self.b[i] != 0:
                terms.append(f"{self.b[i]:+.4g}")
            rows.append(" ".join(terms).lstrip("+"))
        lhs = "u" if self.m == 1 else "u_{i}"
        return "; ".join(f"{lhs.format(i=i + 1)} = {r}" for i, r in enumerate(rows))


@dataclass(frozen=True)
class AffineTemplate:
    """``theta -> LinearController``: the gain ``K`` (row-major), then ``b`` if ``bias``."""

    n: int
    m: int = 1
    bias: bool = False

    @property
    def size(self) -> int:
        return self.m * self.n + (self.m if self.bias else 0)

    def build(self, theta: ArrayLike) -> LinearController:
        t = _finite_array(theta, "theta").reshape(-1)
        if t.size != self.size:
            raise ControllerError(f"theta must have {self.size} entries for this controller, got {t.size}")
        K = t[: self.m * self.n].reshape(self.m, self.n)
        b = t[self.m * self.n :] if self.bias else np.zeros(self.m)
        return LinearController(K, b)

    def theta_of(self, controller: LinearController) -> Array:
        """Inverse of :meth:`build`; rejects controllers outside the template."""
        if controller.K.shape != (self.m, self.n):
            raise ControllerError(f"controller gain must be {self.m} x {self.n}, got {controller.K.shape}")
        if not self.bias and np.any(controller.b != 0):
            raise ControllerError("this template has no offset b")
        parts = [controller.K.reshape(-1)] + ([controller.b] if self.bias else [])
        return np.concatenate(parts)


def controller_from_json(obj: object) -> LinearController:
    """Build a controller from its JSON object (``{"type": "linear", "K": ..., "b": ...}``)."""
    if not isinstance(obj, dict):
        raise ControllerError("a controller must be a JSON object with a 'type' key")
    kind = obj.get("type")
    if kind == "linear":
        if "K" not in obj:
            raise ControllerError("a linear controller needs 'K'")
        unknown = set(obj) - {"type", "K", "b"}
        if unknown:
            raise ControllerError(f"unknown keys in linear controller: {sorted(unknown)}")
        return LinearController(obj["K"], obj.get("b"))
    raise ControllerError(f"unknown controller type {kind!r} (known: 'linear')")


def load_controller(path: str | Path) -> LinearController:
    """Read a controller JSON file; also accepts a ``vitl learn --out`` result file."""
    p = Path(path)
    try:
        obj = json.loads(p.read_text())
    except OSError as exc:
        raise ControllerError(f"cannot read controller file {p}: {exc.strerror}") from exc
    except json.JSONDecodeError as exc:
        raise ControllerError(f"controller file {p} is not valid JSON: {exc.msg} (line {exc.lineno})") from exc
    if isinstance(obj, dict) and "controller" in obj and "type" not in obj:
        obj = obj["controller"]
    try:
        return controller_from_json(obj)
    except ControllerError as exc:
        raise ControllerError(f"controller file {p}: {exc}") from exc
