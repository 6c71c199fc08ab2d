"""The POLAR / ReachNN text network format: reader and writer.

One token per line (blank lines are ignored)::

    n_inputs
    n_outputs
    n_hidden_layers                      L
    size of hidden layer 1 .. L          (one line each)
    activation of hidden layer 1 .. L, then of the output layer
                                         (ReLU, tanh, sigmoid, Affine)
    for every layer (hidden 1 .. L, then the output), for every neuron i:
        its weights w[i][0 .. fan_in - 1], then its bias b[i]
    offset
    scale

The control is ``u = scale * (net(x) - offset)``.  :func:`read_polar` folds the
offset and scale in exactly: they become trailing linear layers ``z - offset``
(identity weights) and ``scale * z`` (zero bias), each added only when it is not the
identity, so the controller computes the same floating-point numbers as the formula.
:func:`write_polar` recognises those layers again, so a file survives a round trip
unchanged, and writes any other :class:`MLPController` with offset 0 and scale 1.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..controllers import ControllerError, MLPController
from . import ControllerFormat

__all__ = ["read_polar", "write_polar", "parse_polar", "format_polar", "sniff_polar", "FORMAT"]

_ACT_IN = {"relu": "relu", "tanh": "tanh", "sigmoid": "sigmoid", "affine": "linear", "linear": "linear"}
_ACT_OUT = {"relu": "ReLU", "tanh": "tanh", "sigmoid": "sigmoid", "linear": "Affine"}


class _Tokens:
    """Non-blank lines with their line numbers, read front to back."""

    def __init__(self, text: str, where: str):
        self.items = [(i + 1, ln.strip()) for i, ln in enumerate(text.splitlines()) if ln.strip()]
        self.k = 0
        self.where = where

    def _next(self, what: str) -> tuple[int, str]:
        if self.k >= len(self.items):
            raise ControllerError(f"{self.where}: ends early, expected {what}")
        item = self.items[self.k]
        self.k += 1
        return item

    def integer(self, what: str, minimum: int) -> int:
        line, tok = self._next(what)
        try:
            v = int(tok)
        except ValueError:
            raise ControllerError(f"{self.where}: line {line}: expected {what} (an integer), got {tok[:40]!r}") from None
        if v < minimum:
            raise ControllerError(f"{self.where}: line {line}: {what} must be >= {minimum}, got {v}")
        return v

    def number(self, what: str) -> float:
        line, tok = self._next(what)
        try:
            v = float(tok)
        except ValueError:
            raise ControllerError(f"{self.where}: line {line}: expected {what} (a number), got {tok[:40]!r}") from None
        if not np.isfinite(v):
            raise ControllerError(f"{self.where}: line {line}: {what} must be finite, got {tok!r}")
        return v

    def numbers(self, count: int, what: str) -> np.ndarray:
        """``count`` numbers at once (the weights), with the same errors as :meth:`number`."""
        if self.k + count > len(self.items):
            raise ControllerError(f"{self.where}: ends early, expected {what} ({count} numbers)")
        chunk = self.items[self.k : self.k + count]
        try:
            vals = np.array([float(t) for _, t in chunk])
        except ValueError:
            for line, tok in chunk:
                try:
                    float(tok)
                except ValueError:
                    raise ControllerError(f"{self.where}: line {line}: expected {what} (a number), got {tok[:40]!r}") from None
        bad = ~np.isfinite(vals)
        if bad.any():
            line, tok = chunk[int(np.argmax(bad))]
            raise ControllerError(f"{self.where}: line {line}: {what} must be finite, got {tok!r}")
        self.k += count
        return vals

    def activation(self, what: str) -> str:
        line, tok = self._next(what)
        act = _ACT_IN.get(tok.lower())
        if act is None:
            raise ControllerError(f"{self.where}: line {line}: unknown activation {tok[:40]!r} for {what} (known: ReLU, tanh, sigmoid, Affine)")
        return act


def parse_polar(text: str, where: str = "POLAR network") -> MLPController:
    """The controller described by ``text`` (see the module docstring); errors are one-line :class:`ControllerError`."""
    t = _Tokens(text, where)
    n_in = t.integer("the number of inputs", 1)
    n_out = t.integer("the number of outputs", 1)
    n_hidden = t.integer("the number of hidden layers", 0)
    sizes = [n_in] + [t.integer(f"the size of hidden layer {i + 1}", 1) for i in range(n_hidden)] + [n_out]
    acts = [t.activation(f"hidden layer {i + 1}" if i < n_hidden else "the output layer") for i in range(n_hidden + 1)]
    layers = []
    for li, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        name = f"hidden layer {li + 1}" if li < n_hidden else "the output layer"
        block = t.numbers(fan_out * (fan_in + 1), f"the weights and biases of {name}").reshape(fan_out, fan_in + 1)
        layers.append((block[:, :fan_in], block[:, fan_in], acts[li]))
    offset = t.number("the output offset")
    scale = t.number("the output scale")
    if t.k < len(t.items):
        line, tok = t.items[t.k]
        raise ControllerError(f"{where}: line {line}: unexpected data after the scale: {tok[:40]!r}")
    eye = np.eye(n_out)
    if offset != 0.0:
        layers.append((eye, np.full(n_out, -offset), "linear"))
    if scale != 1.0:
        layers.append((eye * scale, np.zeros(n_out), "linear"))
    return MLPController(layers)


def read_polar(path: str | Path) -> MLPController:
    """Read a POLAR / ReachNN network file (``u = scale * (net(x) - offset)`` folded in exactly)."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ControllerError(f"cannot read network file {p}: {exc.strerror}") from exc
    except UnicodeDecodeError:
        raise ControllerError(f"network file {p} is not text") from None
    return parse_polar(text, f"POLAR network file {p}")


def _is_eye(W, scale: float = 1.0) -> bool:
    return W.shape[0] == W.shape[1] and np.array_equal(W, np.eye(W.shape[0]) * scale)


def format_polar(controller: MLPController) -> str:
    """The POLAR text of a network (inverse of :func:`parse_polar`)."""
    layers = list(getattr(controller, "layers", ()))
    if not layers:
        raise ControllerError("the POLAR format holds feed-forward networks (an MLPController)")
    offset, scale = 0.0, 1.0
    # trailing scale and offset layers, as parse_polar writes them
    if len(layers) > 1:
        W, b, act = layers[-1]
        if act == "linear" and W.shape[0] == W.shape[1] and not np.any(b) and W[0, 0] != 1.0 and _is_eye(W, W[0, 0]):
            scale = float(W[0, 0])
            layers.pop()
    if len(layers) > 1:
        W, b, act = layers[-1]
        if act == "linear" and _is_eye(W) and b[0] != 0.0 and np.all(b == b[0]):
            offset = -float(b[0])
            layers.pop()
    sizes = [W.shape[0] for W, _, _ in layers]
    lines = [str(controller.n), str(sizes[-1]), str(len(layers) - 1)]
    lines += [str(s) for s in sizes[:-1]]
    lines += [_ACT_OUT[act] for _, _, act in layers]
    for W, b, _ in layers:
        for i in range(W.shape[0]):
            lines += [repr(float(w)) for w in W[i]]
            lines.append(repr(float(b[i])))
    lines += [repr(offset), repr(scale)]
    return "\n".join(lines) + "\n"


def write_polar(controller: MLPController, path: str | Path) -> None:
    """Write ``controller`` as a POLAR / ReachNN network file."""
    Path(path).write_text(format_polar(controller))


def sniff_polar(head: bytes) -> bool:
    """Do these first bytes look like a POLAR network (integer header, then activation names)?"""
    try:
        lines = [ln.strip() for ln in head.decode("ascii").splitlines() if ln.strip()]
        n_hidden = int(lines[2])
        if int(lines[0]) < 1 or int(lines[1]) < 1 or n_hidden < 0:
            return False
        for i in range(n_hidden):
            if int(lines[3 + i]) < 1:
                return False
        acts = lines[3 + n_hidden : 4 + 2 * n_hidden]
        return len(acts) == n_hidden + 1 and all(a.lower() in _ACT_IN for a in acts)
    except (UnicodeDecodeError, ValueError, IndexError):
        return False


FORMAT = ControllerFormat(name="polar", extensions=(".polar",), read=read_polar, write=write_polar, sniff=sniff_polar)
