"""Parameterised feedback controllers ``u = kappa_theta(x)``.

Every controller has a flat parameter vector ``theta`` (the variable that
Algorithm 1 perturbs) and a JSON form.  A *template* says which entries of a
controller are free: the ACC template ``kappa(s, v) = theta_1 s + theta_2 v`` is an
:class:`AffineTemplate` with no bias.

Controllers may change with the control period: ``controller.at(k)`` is the
stationary controller used in period ``k`` (itself, except for a
:class:`SwitchedController`); verifiers and rollouts ask for it period by period.

What every controller provides is the :class:`Controller` protocol (and every
template the :class:`Template` protocol): capabilities are stated (``is_affine``,
``is_network``), not guessed.  Controller JSON is read through one registry of
readers keyed by ``"type"`` (:data:`JSON_READERS`), strictly: unknown keys,
booleans and non-numbers are errors that name what is wrong.  Controller *files* in
every format are read by :func:`engine.formats.read_controller`, which builds on this module
(never the other way round).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

__all__ = [
    "Controller",
    "Template",
    "ControllerError",
    "LinearController",
    "AffineTemplate",
    "MLPController",
    "MLPTemplate",
    "SwitchedController",
    "SwitchedTemplate",
    "ModeSwitchingController",
    "FixedTemplate",
    "ACTIVATIONS",
    "controller_at",
    "controller_from_json",
    "JSON_READERS",
    "register_json_reader",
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


@runtime_checkable
class Controller(Protocol):
    """What every controller provides.

    ``n`` states in, ``m`` inputs out; ``at(k)`` is the stationary controller of period
    ``k``; calling it maps states (..., n) to inputs (..., m); ``is_affine`` says the exact
    affine verifier may take it (``u = K x + b`` in every period), ``is_network`` that it
    has network layers (the Bernstein degree applies); ``to_json`` is its JSON object and
    ``describe`` a one-line human form.
    """

    @property
    def n(self) -> int: ...

    @property
    def m(self) -> int: ...

    @property
    def is_affine(self) -> bool: ...

    @property
    def is_network(self) -> bool: ...

    def at(self, k: int) -> "Controller": ...

    def __call__(self, x: ArrayLike) -> Array: ...

    def to_json(self) -> dict: ...

    def describe(self, names: tuple[str, ...] = ()) -> str: ...


@runtime_checkable
class Template(Protocol):
    """``theta -> controller``: the free parameters of a family of controllers (``size`` of them)."""

    @property
    def n(self) -> int: ...

    @property
    def m(self) -> int: ...

    @property
    def size(self) -> int: ...

    @property
    def is_network(self) -> bool: ...

    def build(self, theta: ArrayLike) -> Controller: ...

    def theta_of(self, controller: Controller) -> Array: ...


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

    is_affine = True
    is_network = False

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
    is_network = False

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
    is_network = True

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
            cached = self.__dict__.get("_global_lipschitz")  # the layers do not change
            if cached is None:
                L = 1.0
                for W, _, act in self.layers:
                    L *= np.linalg.norm(W, 2) * ACTIVATIONS[act][1]
                cached = float(L) * (1 + 1e-9)
                object.__setattr__(self, "_global_lipschitz", cached)
            return cached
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
        local = float(np.linalg.svd(J, compute_uv=False).max()) * (1 + 1e-9) + 1e-300  # np.linalg.norm(J, 2)
        return min(local, self.lipschitz())  # both bound the constant; |J| can exceed prod |W_l|

    def describe(self, names: tuple[str, ...] = ()) -> str:
        """Human form, e.g. ``2-2-1 network (relu, tanh), 6 weights, no biases``.

        Biases are counted in the layers that have a nonzero one (a zero bias is no bias)."""
        sizes = [self.n] + [W.shape[0] for W, _, _ in self.layers]
        weights = sum(W.size for W, _, _ in self.layers)
        biases = sum(b.size for _, b, _ in self.layers if np.any(b != 0))
        acts = ", ".join(a for _, _, a in self.layers)
        tail = f"{weights} weights and {biases} biases" if biases else f"{weights} weights, no biases"
        return f"{'-'.join(map(str, sizes))} network ({acts}), {tail}"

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

        from .atomic import replacing

        with replacing(path) as tmp:
            torch.save({"state_dict": self.torch_module().state_dict(), "activations": [a for _, _, a in self.layers]}, tmp)

    @classmethod
    def load_state_dict(cls, path) -> "MLPController":
        import torch

        blob = torch.load(path, weights_only=True)
        sd, acts = blob["state_dict"], blob["activations"]
        keys = sorted({k.split(".")[0] for k in sd}, key=int)
        layers = [(sd[f"{k}.weight"].double().numpy(), sd[f"{k}.bias"].double().numpy(), a) for k, a in zip(keys, acts)]
        return cls(layers)


_FOUR_EPS = 4 * np.finfo(float).eps


def _interval_affine(W: Array, b: Array, z):
    """Enclosure of ``W z + b`` for an interval vector ``z`` (rounded outward)."""
    from .arith.interval import Interval

    mid = z.mid
    aW = np.abs(W)
    c = W @ mid + b
    r = aW @ np.maximum(z.hi - mid, mid - z.lo)
    slack = _FOUR_EPS * (aW @ np.abs(mid) + np.abs(b) + r) * W.shape[1]
    return Interval._raw(c - r - slack, c + r + slack)  # r, slack >= 0: lo <= hi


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

    def layer_slices(self) -> list[slice]:
        """Per layer (input side first), the slice of theta holding its ``W`` and then its ``b``."""
        out, k = [], 0
        for i, o in zip(self.sizes[:-1], self.sizes[1:]):
            step = o * i + (o if self.bias else 0)
            out.append(slice(k, k + step))
            k += step
        return out

    def bias_slices(self) -> list[slice]:
        """Per layer (input side first), the slice of theta holding its ``b`` (empty without biases)."""
        return [slice(sl.stop - (o if self.bias else 0), sl.stop) for sl, o in zip(self.layer_slices(), self.sizes[1:])]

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
            if not isinstance(part, Controller):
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
        return bool(self.first.is_affine and self.second.is_affine)

    @property
    def is_network(self) -> bool:
        return bool(self.first.is_network or self.second.is_network)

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


def _input_rows(rows, m: int, what: str) -> Array:
    a = _finite_array(rows, what)
    a = a.reshape(1, -1) if a.ndim == 1 else a
    if a.ndim != 2 or a.shape[1] != m or a.shape[0] < 1:
        raise ControllerError(f"{what} must be one or more rows of {m} inputs, got shape {a.shape}")
    return a


@dataclass(frozen=True, eq=False)
class ModeSwitchingController:
    """Networks switched by a discrete state, the argmax of their scores choosing the next mode,
    and for each mode a finite set of inputs any of which may be applied.

    The state ``x[mode_state]`` holds the previous mode ``q`` (an integer ``0..K-1``).  The
    network ``networks[q]`` maps the state to ``K`` scores; the new mode is
    ``a = argmax_j scores_j`` (the first maximum on ties, as ``numpy.argmax``).  The inputs
    then applied are any row of ``inputs[a]`` (shape (c_a, m)), a choice outside the
    controller (a pilot's, an environment's): a proof covers every row, a counterexample names
    the row taken at each step.  ``hold[a]``, when not None, is ``(region, rows)``: if the new
    mode equals the previous one and the state lies in ``region`` (a :class:`engine.sets.Box`),
    the inputs are those ``rows`` instead.  The plant writes the new mode into its state (it is
    one of the inputs, e.g. ``u_0 = a``).

    ``input_choices(x)`` gives every run's allowed inputs; calling the controller applies the
    first of them (``choice`` picks others in :func:`engine.simulate.rollout`).  Verified by
    :mod:`engine.reach.discrete`, which bounds each network's score differences on a set of
    states and branches on every mode that can win there.
    """

    networks: tuple
    mode_state: int
    inputs: tuple
    hold: tuple

    def __init__(self, networks, mode_state: int, inputs, hold=None):
        nets = tuple(networks)
        if not nets or not all(isinstance(net, MLPController) for net in nets):
            raise ControllerError("a mode-switching controller needs one network (an MLPController) per mode")
        K = len(nets)
        n = nets[0].n
        for q, net in enumerate(nets):
            if (net.n, net.m) != (n, K):
                raise ControllerError(f"network {q} maps {net.n} states to {net.m} scores; every network must map "
                                      f"{n} states to {K} scores (one per mode)")
        if isinstance(mode_state, bool) or not isinstance(mode_state, (int, np.integer)) or not 0 <= mode_state < n:
            raise ControllerError(f"mode_state must be a state index in 0..{n - 1}, got {mode_state!r}")
        inputs = tuple(inputs)
        if len(inputs) != K:
            raise ControllerError(f"inputs must list one set of inputs per mode ({K}), got {len(inputs)}")
        rows0 = _finite_array(inputs[0], "mode 0's inputs")
        m = rows0.shape[-1] if rows0.ndim else 1
        ins = tuple(_input_rows(r, m, f"mode {a}'s inputs") for a, r in enumerate(inputs))
        hold = (None,) * K if hold is None else tuple(hold)
        if len(hold) != K:
            raise ControllerError(f"hold must have one entry (None or (region, inputs)) per mode ({K}), got {len(hold)}")
        holds = []
        for a, h in enumerate(hold):
            if h is None:
                holds.append(None)
                continue
            region, rows = h
            from .sets import Box

            if not isinstance(region, Box) or region.dim != n:
                raise ControllerError(f"mode {a}'s hold region must be a {n}-dimensional Box")
            holds.append((region, _input_rows(rows, m, f"mode {a}'s hold inputs")))
        object.__setattr__(self, "networks", nets)
        object.__setattr__(self, "mode_state", int(mode_state))
        object.__setattr__(self, "inputs", ins)
        object.__setattr__(self, "hold", tuple(holds))

    @property
    def n(self) -> int:
        return self.networks[0].n

    @property
    def m(self) -> int:
        return self.inputs[0].shape[1]

    @property
    def modes(self) -> int:
        return len(self.networks)

    is_affine = False
    is_network = False  # its networks are not one controller's layers: only the discrete verifier takes it
    set_valued = True

    def at(self, k: int) -> "ModeSwitchingController":
        return self

    def mode_of(self, x: ArrayLike) -> NDArray[np.int64]:
        """The previous mode held in each state (rounded to the nearest integer)."""
        q = np.rint(np.asarray(x, dtype=float)[..., self.mode_state])
        if not np.all((q >= 0) & (q < self.modes)):
            raise ControllerError(f"state {self.mode_state} must hold a mode in 0..{self.modes - 1}")
        return q.astype(np.int64)

    def scores(self, x: ArrayLike) -> Array:
        """Each state's scores (..., K) from the network of its previous mode."""
        x = np.asarray(x, dtype=float)
        flat = x.reshape(-1, self.n)
        q = self.mode_of(flat)
        out = np.empty((flat.shape[0], self.modes))
        for mode in np.unique(q):
            sel = q == mode
            out[sel] = self.networks[mode](flat[sel])
        return out.reshape(x.shape[:-1] + (self.modes,))

    def advise(self, x: ArrayLike) -> NDArray[np.int64]:
        """The new mode of each state: the argmax of its scores."""
        return np.argmax(self.scores(x), axis=-1)

    def input_choices(self, x: ArrayLike) -> tuple[Array, NDArray[np.int64]]:
        """``(U, count)``: run ``i`` may apply any of ``U[i, :count[i]]`` (shape (N, C, m); the rows
        past ``count[i]`` repeat its first)."""
        x = np.asarray(x, dtype=float).reshape(-1, self.n)
        prev, new = self.mode_of(x), self.advise(x)
        sets = list(self.inputs) + [h[1] for h in self.hold if h is not None]
        C = max(r.shape[0] for r in sets)
        U = np.empty((x.shape[0], C, self.m))
        count = np.empty(x.shape[0], dtype=np.int64)

        def fill(sel, rows):
            U[sel] = np.vstack([rows] + [rows[:1]] * (C - rows.shape[0]))
            count[sel] = rows.shape[0]

        for a in np.unique(new):
            sel = new == a
            fill(sel, self.inputs[a])
            h = self.hold[a]
            if h is not None:
                fill(sel & (prev == a) & h[0].contains_points(x), h[1])
        return U, count

    def __call__(self, x: ArrayLike) -> Array:
        x = np.asarray(x, dtype=float)
        U, _ = self.input_choices(x)
        return U[:, 0].reshape(x.shape[:-1] + (self.m,))

    def to_json(self) -> dict:
        return {
            "type": "mode-switching",
            "mode_state": self.mode_state,
            "networks": [net.to_json() for net in self.networks],
            "inputs": [r.tolist() for r in self.inputs],
            "hold": [None if h is None else {"lo": h[0].lo.tolist(), "hi": h[0].hi.tolist(), "inputs": h[1].tolist()}
                     for h in self.hold],
        }

    def describe(self, names: tuple[str, ...] = ()) -> str:
        where = names[self.mode_state] if len(names) > self.mode_state else f"x{self.mode_state + 1}"
        return (f"{self.modes} networks ({self.networks[0].describe()}) switched by {where}, the argmax choosing the "
                f"next mode; up to {max(r.shape[0] for r in self.inputs)} inputs a mode")


@dataclass(frozen=True)
class FixedTemplate:
    """A controller with nothing to learn (``size`` 0): ``build`` returns it."""

    controller: object

    @property
    def n(self) -> int:
        return self.controller.n

    @property
    def m(self) -> int:
        return self.controller.m

    @property
    def is_network(self) -> bool:
        return bool(self.controller.is_network)

    size = 0

    def build(self, theta: ArrayLike) -> object:
        if np.asarray(theta).size:
            raise ControllerError("this controller has no parameters to learn")
        return self.controller

    def theta_of(self, controller) -> Array:
        return np.zeros(0)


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
        return bool(self.first.is_network or self.second.is_network)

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


def _numbers(x, what: str):
    """``x`` (nested lists of JSON numbers) unchanged; booleans, strings and nulls are errors."""
    if isinstance(x, list):
        return [_numbers(v, what) for v in x]
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise ControllerError(f"{what} must be numbers, got {x!r}")
    return x


def _keys(obj: dict, what: str, required: set[str], allowed: set[str]) -> None:
    """Reject missing and unknown keys of a controller object; ``"note"`` (free text: where it came from) is always allowed."""
    allowed = allowed | {"note"}
    if not isinstance(obj.get("note", ""), str):
        raise ControllerError(f"{what}: 'note' must be text")
    missing = sorted(required - set(obj))
    if missing:
        raise ControllerError(f"{what} needs {', '.join(repr(k) for k in missing)}")
    unknown = sorted(set(obj) - allowed, key=str)
    if unknown:
        raise ControllerError(
            f"{what}: unknown key{'s' if len(unknown) > 1 else ''} {', '.join(repr(k) for k in unknown)} "
            f"(allowed: {', '.join(sorted(allowed))})"
        )


def _linear_from_json(obj: dict) -> LinearController:
    _keys(obj, "a linear controller", {"K"}, {"type", "K", "b"})
    b = obj.get("b")
    return LinearController(_numbers(obj["K"], "controller gain K"), None if b is None else _numbers(b, "controller offset b"))


def _mlp_from_json(obj: dict) -> MLPController:
    _keys(obj, "an mlp controller", {"layers"}, {"type", "layers"})
    layers = obj["layers"]
    if not isinstance(layers, list) or not layers:
        raise ControllerError("an mlp controller needs a non-empty 'layers' list")
    out = []
    for k, L in enumerate(layers):
        if not isinstance(L, dict):
            raise ControllerError(f"mlp layer {k} must be an object with 'W' (and optionally 'b', 'activation')")
        _keys(L, f"mlp layer {k}", {"W"}, {"W", "b", "activation"})
        act = L.get("activation", "linear")
        if not isinstance(act, str):
            raise ControllerError(f"mlp layer {k}: 'activation' must be one name ({', '.join(ACTIVATIONS)}), got {act!r}")
        b = L.get("b")
        out.append((_numbers(L["W"], f"layer {k} weights"), None if b is None else _numbers(b, f"layer {k} bias"), act))
    return MLPController(out)


def _switched_from_json(obj: dict) -> SwitchedController:
    _keys(obj, "a switched controller", {"switch", "first", "second"}, {"type", "switch", "first", "second"})
    return SwitchedController(controller_from_json(obj["first"]), controller_from_json(obj["second"]), obj["switch"])


def _mode_switching_from_json(obj: dict) -> ModeSwitchingController:
    from .sets import Box

    _keys(obj, "a mode-switching controller", {"mode_state", "networks", "inputs"}, {"type", "mode_state", "networks", "inputs", "hold"})
    nets = obj["networks"]
    if not isinstance(nets, list) or not nets:
        raise ControllerError("a mode-switching controller needs a non-empty 'networks' list")
    hold = obj.get("hold")
    holds = None
    if hold is not None:
        if not isinstance(hold, list):
            raise ControllerError("'hold' must be a list with one entry (null or {lo, hi, inputs}) per mode")
        holds = []
        for a, h in enumerate(hold):
            if h is not None:
                if not isinstance(h, dict):
                    raise ControllerError(f"hold entry {a} must be null or an object with 'lo', 'hi', 'inputs'")
                _keys(h, f"hold entry {a}", {"lo", "hi", "inputs"}, {"lo", "hi", "inputs"})
                h = (Box(_numbers(h["lo"], "hold region bounds"), _numbers(h["hi"], "hold region bounds")), _numbers(h["inputs"], "hold inputs"))
            holds.append(h)
    return ModeSwitchingController([_mlp_from_json(net) for net in nets], obj["mode_state"],
                                   [_numbers(r, "inputs") for r in obj["inputs"]], holds)


JSON_READERS: dict[str, Callable[[dict], Controller]] = {
    "linear": _linear_from_json,
    "mlp": _mlp_from_json,
    "switched": _switched_from_json,
    "mode-switching": _mode_switching_from_json,
}
"""Controller JSON ``"type"`` -> reader; :func:`register_json_reader` adds one."""


def register_json_reader(kind: str, reader: Callable[[dict], Controller]) -> None:
    """Make ``{"type": kind, ...}`` readable by :func:`controller_from_json`."""
    JSON_READERS[kind] = reader


def controller_from_json(obj: object) -> Controller:
    """Build a controller from its JSON object (``{"type": "linear", "K": ..., "b": ...}``)."""
    if not isinstance(obj, dict):
        raise ControllerError("a controller must be a JSON object with a 'type' key")
    kind = obj.get("type")
    reader = JSON_READERS.get(kind) if isinstance(kind, str) else None
    if reader is None:
        raise ControllerError(f"unknown controller type {kind!r} (known: {', '.join(repr(k) for k in JSON_READERS)})")
    return reader(obj)
