"""Parameterised feedback controllers ``u = kappa_theta(x)``.

Every controller has a flat parameter vector ``theta`` (the variable that
Algorithm 1 perturbs) and a JSON form.  A *template* says which entries of a
controller are free: the ACC template ``kappa(s, v) = theta_1 s + theta_2 v`` is an
:class:`AffineTemplate` with no bias.

Controllers may change with the control period: ``controller.at(k)`` is the
stationary controller used in period ``k`` (itself, except for a
:class:`SwitchedController`); verifiers and rollouts ask for it period by period.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

__all__ = [
    "ControllerError",
    "LinearController",
    "AffineTemplate",
    "MLPController",
    "MLPTemplate",
    "SwitchedController",
    "SwitchedTemplate",
    "ACTIVATIONS",
    "controller_at",
    "controller_from_json",
    "load_controller",
]

ACTIVATIONS = {
    # name: (numpy function, Lipschitz constant)
    "relu": (lambda z: np.maximum(z, 0.0), 1.0),
    "tanh": (np.tanh, 1.0),
    "sigmoid": (lambda z: 0.5 * (1.0 + np.tanh(0.5 * z)), 0.25),
    "linear": (lambda z: z, 1.0),
}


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

    def at(self, k: int) -> "LinearController":
        """The controller of period ``k``: this one (stationary)."""
        return self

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


@dataclass(frozen=True, eq=False)
class MLPController:
    """Feed-forward network ``u = a_L(W_L ... a_1(W_1 x + b_1) ... + b_L)``.

    ``layers`` is a tuple of ``(W, b, activation)`` with ``W`` of shape (out, in).
    Evaluation is numpy (these networks are tiny); :meth:`torch_module` gives the
    same network as ``torch.nn.Sequential`` and :meth:`from_torch` reads one back.
    """

    layers: tuple

    def __init__(self, layers):
        checked = []
        prev = None
        for k, (W, b, act) in enumerate(layers):
            W = _finite_array(W, f"layer {k} weights")
            if W.ndim != 2:
                raise ControllerError(f"layer {k} weights must be a matrix, got shape {W.shape}")
            b = np.zeros(W.shape[0]) if b is None else _finite_array(b, f"layer {k} bias").reshape(-1)
            if b.shape != (W.shape[0],):
                raise ControllerError(f"layer {k} bias must have {W.shape[0]} entries, got {b.size}")
            if act not in ACTIVATIONS:
                raise ControllerError(f"layer {k}: unknown activation {act!r} (known: {', '.join(ACTIVATIONS)})")
            if prev is not None and W.shape[1] != prev:
                raise ControllerError(f"layer {k} takes {W.shape[1]} inputs but layer {k - 1} gives {prev}")
            prev = W.shape[0]
            checked.append((W, b, act))
        if not checked:
            raise ControllerError("a network needs at least one layer")
        object.__setattr__(self, "layers", tuple(checked))

    @property
    def n(self) -> int:
        return self.layers[0][0].shape[1]

    @property
    def m(self) -> int:
        return self.layers[-1][0].shape[0]

    is_affine = False

    def at(self, k: int) -> "MLPController":
        """The controller of period ``k``: this one (stationary)."""
        return self

    def __call__(self, x: ArrayLike) -> Array:
        z = np.asarray(x, dtype=float)
        for W, b, act in self.layers:
            z = ACTIVATIONS[act][0](z @ W.T + b)
        return z

    def lipschitz(self, lo: ArrayLike | None = None, hi: ArrayLike | None = None) -> float:
        """A 2-norm Lipschitz bound, on the box ``[lo, hi]`` when given.

        Global: ``prod_l |W_l|_2 slope(a_l)``.  On a box: interval propagation gives
        each activation's derivative range (a ReLU that is always off contributes 0,
        tanh saturates), the Jacobian lies in the interval matrix
        ``prod_l diag(a_l') W_l``, and the spectral norm of its entrywise magnitude
        bounds every member's.  Slightly inflated for rounding.
        """
        if lo is None:
            L = 1.0
            for W, _, act in self.layers:
                L *= np.linalg.norm(W, 2) * ACTIVATIONS[act][1]
            return float(L) * (1 + 1e-9)
        from .arith.interval import Interval

        z = Interval(np.asarray(lo, dtype=float), np.asarray(hi, dtype=float))
        J = None  # |Jacobian| bound so far, (out, n)
        for W, b, act in self.layers:
            pre = _interval_affine(W, b, z)
            if act == "relu":
                dmax = (pre.hi > 0).astype(float)
                z = pre.relu()
            elif act == "tanh":
                m = np.where((pre.lo <= 0) & (pre.hi >= 0), 0.0, np.minimum(np.abs(pre.lo), np.abs(pre.hi)))
                dmax = 1.0 - np.tanh(m) ** 2
                z = pre.tanh()
            elif act == "sigmoid":
                m = np.where((pre.lo <= 0) & (pre.hi >= 0), 0.0, np.minimum(np.abs(pre.lo), np.abs(pre.hi)))
                s = 1.0 / (1.0 + np.exp(-m))
                dmax = s * (1 - s)
                z = pre.sigmoid()
            else:
                dmax = np.ones(W.shape[0])
                z = pre
            layer = dmax[:, None] * np.abs(W)
            J = layer if J is None else layer @ J
        if not np.all(np.isfinite(J)):  # overflowing weights: no finite bound (and no SVD of inf)
            return float("inf")
        local = float(np.linalg.norm(J, 2)) * (1 + 1e-9) + 1e-300
        return min(local, self.lipschitz())  # both bound the constant; |J| can exceed prod |W_l|

    def describe(self, names: tuple[str, ...] = ()) -> str:
        """Human form, e.g. ``2-2-1 network (relu, tanh), 6 weights and biases``."""
        sizes = [self.n] + [W.shape[0] for W, _, _ in self.layers]
        count = sum(W.size + b.size for W, b, _ in self.layers)
        acts = ", ".join(a for _, _, a in self.layers)
        return f"{'-'.join(map(str, sizes))} network ({acts}), {count} weights and biases"

    def to_json(self) -> dict:
        return {
            "type": "mlp",
            "layers": [{"W": W.tolist(), "b": b.tolist(), "activation": act} for W, b, act in self.layers],
        }

    def torch_module(self):
        import torch

        mods = []
        for W, b, act in self.layers:
            lin = torch.nn.Linear(W.shape[1], W.shape[0])
            with torch.no_grad():
                lin.weight.copy_(torch.as_tensor(W))
                lin.bias.copy_(torch.as_tensor(b))
            mods.append(lin)
            mods.append({"relu": torch.nn.ReLU, "tanh": torch.nn.Tanh, "sigmoid": torch.nn.Sigmoid, "linear": torch.nn.Identity}[act]())
        return torch.nn.Sequential(*mods).double()

    @classmethod
    def from_torch(cls, module) -> "MLPController":
        """Read a ``torch.nn.Sequential`` of Linear layers, each optionally followed by an activation."""
        import torch

        names = {torch.nn.ReLU: "relu", torch.nn.Tanh: "tanh", torch.nn.Sigmoid: "sigmoid", torch.nn.Identity: "linear"}
        layers = []
        mods = list(module)
        k = 0
        while k < len(mods):
            lin = mods[k]
            if not isinstance(lin, torch.nn.Linear):
                raise ControllerError(f"expected a Linear layer at position {k}, got {type(lin).__name__}")
            act = "linear"
            if k + 1 < len(mods) and type(mods[k + 1]) in names:
                act = names[type(mods[k + 1])]
                k += 1
            b = lin.bias.detach().double().numpy() if lin.bias is not None else None
            layers.append((lin.weight.detach().double().numpy(), b, act))
            k += 1
        return cls(layers)

    def save_state_dict(self, path) -> None:
        """Save as a torch state dict plus the activations (``torch.load`` + :meth:`load_state_dict`)."""
        import torch

        torch.save({"state_dict": self.torch_module().state_dict(), "activations": [a for _, _, a in self.layers]}, path)

    @classmethod
    def load_state_dict(cls, path) -> "MLPController":
        import torch

        blob = torch.load(path, weights_only=True)
        sd, acts = blob["state_dict"], blob["activations"]
        keys = sorted({k.split(".")[0] for k in sd}, key=int)
        layers = [(sd[f"{k}.weight"].double().numpy(), sd[f"{k}.bias"].double().numpy(), a) for k, a in zip(keys, acts)]
        return cls(layers)


def _interval_affine(W: Array, b: Array, z):
    """Enclosure of ``W z + b`` for an interval vector ``z`` (rounded outward)."""
    from .arith.interval import Interval

    mid, rad = z.mid, z.hi - z.mid
    c = W @ mid + b
    r = np.abs(W) @ np.maximum(rad, z.mid - z.lo)
    slack = 4 * np.finfo(float).eps * (np.abs(W) @ np.abs(mid) + np.abs(b) + r) * W.shape[1]
    return Interval(c - r - slack, c + r + slack)


@dataclass(frozen=True)
class MLPTemplate:
    """``theta -> MLPController`` for layer sizes ``sizes`` (input first) and one activation per layer.

    theta lists each layer's ``W`` (row-major), then its ``b`` when ``bias``.
    """

    sizes: tuple[int, ...]
    activations: tuple[str, ...]
    bias: bool = True
    is_network = True

    def __post_init__(self):
        if len(self.activations) != len(self.sizes) - 1:
            raise ControllerError("one activation per layer")

    @property
    def n(self) -> int:
        return self.sizes[0]

    @property
    def m(self) -> int:
        return self.sizes[-1]

    @property
    def size(self) -> int:
        return sum(o * i + (o if self.bias else 0) for i, o in zip(self.sizes[:-1], self.sizes[1:]))

    def build(self, theta: ArrayLike) -> MLPController:
        t = _finite_array(theta, "theta").reshape(-1)
        if t.size != self.size:
            raise ControllerError(f"theta must have {self.size} entries for this network, got {t.size}")
        layers, k = [], 0
        for (i, o), act in zip(zip(self.sizes[:-1], self.sizes[1:]), self.activations):
            W = t[k : k + o * i].reshape(o, i)
            k += o * i
            b = None
            if self.bias:
                b = t[k : k + o]
                k += o
            layers.append((W, b, act))
        return MLPController(layers)

    def theta_of(self, controller: MLPController) -> Array:
        parts = []
        for W, b, _ in controller.layers:
            parts.append(W.reshape(-1))
            if self.bias:
                parts.append(b)
            elif np.any(b != 0):
                raise ControllerError("this template has no biases")
        return np.concatenate(parts)


def _check_switch(switch) -> int:
    if isinstance(switch, bool) or not isinstance(switch, (int, np.integer)) or switch < 1:
        raise ControllerError(f"the switch period must be an integer >= 1, got {switch!r}")
    return int(switch)


@dataclass(frozen=True, eq=False)
class SwitchedController:
    """``first`` in periods ``k < switch``, ``second`` from period ``switch`` on.

    ``second`` runs on its own clock: period ``k >= switch`` uses
    ``second.at(k - switch)``, so switched controllers nest into longer schedules.
    Calling it directly is an error: the control depends on the period, ask
    :meth:`at`.  ``is_affine`` holds when both parts are affine (the exact affine
    verifier then takes the period's gain).
    """

    first: object
    second: object
    switch: int

    def __init__(self, first, second, switch: int):
        for part, what in ((first, "first"), (second, "second")):
            if not callable(part) or not hasattr(part, "n") or not hasattr(part, "m"):
                raise ControllerError(f"the {what} part of a switched controller must be a controller")
        if (first.n, first.m) != (second.n, second.m):
            raise ControllerError(
                f"the parts of a switched controller disagree: {first.n} -> {first.m} and {second.n} -> {second.m}"
            )
        object.__setattr__(self, "first", first)
        object.__setattr__(self, "second", second)
        object.__setattr__(self, "switch", _check_switch(switch))

    @property
    def n(self) -> int:
        return self.first.n

    @property
    def m(self) -> int:
        return self.first.m

    @property
    def is_affine(self) -> bool:
        return bool(getattr(self.first, "is_affine", False) and getattr(self.second, "is_affine", False))

    def at(self, k: int) -> object:
        """The stationary controller of period ``k``."""
        if k < self.switch:
            return controller_at(self.first, k)
        return controller_at(self.second, k - self.switch)

    def __call__(self, x: ArrayLike) -> Array:
        raise TypeError("a switched controller depends on the period: call controller.at(k)(x)")

    def to_json(self) -> dict:
        return {"type": "switched", "switch": self.switch, "first": self.first.to_json(), "second": self.second.to_json()}

    def describe(self, names: tuple[str, ...] = ()) -> str:
        """Human form, e.g. ``periods 0-5: <first>; from period 6: <second>``."""
        return (
            f"periods 0-{self.switch - 1}: {self.first.describe(names)}; "
            f"from period {self.switch}: {self.second.describe(names)}"
        )


def controller_at(controller, k: int):
    """The stationary controller of period ``k`` (``controller.at(k)``; a plain callable is its own)."""
    at = getattr(controller, "at", None)
    return controller if at is None else at(k)


@dataclass(frozen=True)
class SwitchedTemplate:
    """``theta -> SwitchedController``: ``first``'s parameters, then ``second``'s."""

    first: object
    second: object
    switch: int

    def __post_init__(self):
        _check_switch(self.switch)
        if (self.first.n, self.first.m) != (self.second.n, self.second.m):
            raise ControllerError("the parts of a switched template disagree on their inputs or outputs")

    @property
    def n(self) -> int:
        return self.first.n

    @property
    def m(self) -> int:
        return self.first.m

    @property
    def is_network(self) -> bool:
        return bool(getattr(self.first, "is_network", False) or getattr(self.second, "is_network", False))

    @property
    def size(self) -> int:
        return self.first.size + self.second.size

    def split(self, theta: ArrayLike) -> tuple[Array, Array]:
        """``theta`` as (first's parameters, second's parameters)."""
        t = _finite_array(theta, "theta").reshape(-1)
        if t.size != self.size:
            raise ControllerError(f"theta must have {self.size} entries for this switched controller, got {t.size}")
        return t[: self.first.size], t[self.first.size :]

    def build(self, theta: ArrayLike) -> SwitchedController:
        a, b = self.split(theta)
        return SwitchedController(self.first.build(a), self.second.build(b), self.switch)

    def theta_of(self, controller: SwitchedController) -> Array:
        if not isinstance(controller, SwitchedController) or controller.switch != self.switch:
            raise ControllerError(f"expected a controller switching at period {self.switch}")
        return np.concatenate([self.first.theta_of(controller.first), self.second.theta_of(controller.second)])


def controller_from_json(obj: object) -> LinearController | MLPController | SwitchedController:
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
    if kind == "mlp":
        layers = obj.get("layers")
        if not isinstance(layers, list) or not layers:
            raise ControllerError("an mlp controller needs a non-empty 'layers' list")
        try:
            return MLPController([(L["W"], L.get("b"), L.get("activation", "linear")) for L in layers])
        except (KeyError, TypeError) as exc:
            raise ControllerError("each mlp layer needs 'W' (and optionally 'b', 'activation')") from exc
    if kind == "switched":
        missing = {"switch", "first", "second"} - set(obj)
        if missing:
            raise ControllerError(f"a switched controller needs {sorted(missing)}")
        unknown = set(obj) - {"type", "switch", "first", "second"}
        if unknown:
            raise ControllerError(f"unknown keys in switched controller: {sorted(unknown)}")
        return SwitchedController(controller_from_json(obj["first"]), controller_from_json(obj["second"]), obj["switch"])
    raise ControllerError(f"unknown controller type {kind!r} (known: 'linear', 'mlp', 'switched')")


def load_controller(path: str | Path) -> LinearController | MLPController | SwitchedController:
    """Read a controller JSON file; also accepts a ``vitl learn --out`` result file."""
    p = Path(path)
    try:
        obj = json.loads(p.read_text())
    except OSError as exc:
        raise ControllerError(f"cannot read controller file {p}: {exc.strerror}") from exc
    except json.JSONDecodeError as exc:
        raise ControllerError(f"controller file {p} is not valid JSON: {exc.msg} (line {exc.lineno})") from exc
    except RecursionError as exc:
        raise ControllerError(f"controller file {p} is nested too deeply to read") from exc
    if isinstance(obj, dict) and "controller" in obj and "type" not in obj:
        obj = obj["controller"]
    try:
        return controller_from_json(obj)
    except ControllerError as exc:
        raise ControllerError(f"controller file {p}: {exc}") from exc
