"""``.nnet`` controllers (the ACAS Xu text format of Julian et al., Stanford 2016), read only.

The file, line by line (commas separate values; a trailing comma is allowed):

1. header comments, each beginning with ``//``;
2. ``L, n, m, s``: number of layers (hidden + output), inputs, outputs, largest layer size;
3. the layer sizes ``n, h_1, ..., h_{L-1}, m`` (entries after these ``L + 1`` are ignored:
   the ARCH-COMP files repeat the output size);
4. an unused flag;
5. input minima ``lo`` (n values) and 6. input maxima ``hi`` (n values);
7. means ``mu`` (n values for the inputs, then one for every output);
8. ranges ``r`` (likewise);
9. for each layer: one line per neuron with its ``fan_in`` weights, then one line per neuron
   with its bias.

Hidden layers are ReLU, the output layer is linear, and the network computes

    x_c = clip(x, lo, hi),  x_n = (x_c - mu_in) / r_in,  y = r_out N(x_n) + mu_out.

Both affine maps fold exactly into the first and last layers:
``W_1' = W_1 diag(1/r_in)``, ``b_1' = b_1 - W_1 (mu_in / r_in)``, ``W_L' = r_out W_L``,
``b_L' = r_out b_L + mu_out``.  The clip is a ReLU layer of its own, exactly:
``clip(x, lo, hi) = lo + relu(x - lo) - relu(x - hi)`` (``lo <= hi``), whose outputs
combine linearly into the first layer.  A normalisation line holding the single value 0
where n (or n + 1) values belong is the placeholder of writers that have no normalisation
(ControllerFormats.jl writes five such lines, and the ARCH-COMP files have them): no clip,
mean 0, range 1; so are minima and maxima that are all 0 (a clip of every input to 0).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..controllers import ControllerError, MLPController
from . import ControllerFormat


def _numbers(line: str, where: str) -> list[float]:
    parts = [p.strip() for p in line.split(",")]
    if parts and parts[-1] == "":
        parts = parts[:-1]
    try:
        return [float(p) for p in parts]
    except ValueError:
        raise ControllerError(f"{where}: expected comma-separated numbers, got {line.strip()[:60]!r}") from None


def _sizes(line: str, where: str) -> list[int]:
    vals = _numbers(line, where)
    if any(not math.isfinite(v) or v != int(v) or v < 1 for v in vals):
        raise ControllerError(f"{where}: sizes must be positive integers, got {line.strip()[:60]!r}")
    return [int(v) for v in vals]


def _normalisation(line: str, what: str, count: int) -> np.ndarray | None:
    """The ``count`` values of a normalisation line; ``None`` for the one-zero placeholder."""
    vals = _numbers(line, what)
    if len(vals) == count:
        return np.array(vals)
    if vals == [0.0]:
        return None
    raise ControllerError(f"{what} has {len(vals)} values; expected {count} (or a single 0 for none)")


def read(path: Path) -> MLPController:
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise ControllerError("not a text file (.nnet)") from None
    lines = [(k + 1, ln) for k, ln in enumerate(text.splitlines()) if ln.strip() != ""]
    lines = [(k, ln) for k, ln in lines if not ln.lstrip().startswith("//")]
    pos = 0

    def take(what: str) -> tuple[str, str]:
        nonlocal pos
        if pos >= len(lines):
            raise ControllerError(f"the file ends before {what}")
        k, ln = lines[pos]
        pos += 1
        return ln, f"line {k} ({what})"

    ln, where = take("the line 'layers, inputs, outputs, largest layer'")
    head = _sizes(ln, where)
    if len(head) != 4:
        raise ControllerError(f"{where} must hold 4 numbers, got {len(head)}")
    L, n, m, _widest = head  # the largest layer size is informational
    ln, where = take("the layer sizes")
    sizes = _sizes(ln, where)
    if len(sizes) < L + 1:
        raise ControllerError(f"{where} has {len(sizes)} sizes; {L} layers need {L + 1}")
    sizes = sizes[: L + 1]
    if sizes[0] != n or sizes[-1] != m:
        raise ControllerError(f"{where}: sizes {sizes} disagree with the {n} inputs and {m} outputs of the line before")
    declared = sum(a * b + b for a, b in zip(sizes[:-1], sizes[1:])) + 4 * (n + 1)
    if declared > len(text) // 2:  # every number takes at least two characters ("0,")
        raise ControllerError(f"the layer sizes {sizes[:4]}{'...' if len(sizes) > 4 else ''} declare {declared:,} numbers; "
                              f"the file ({len(text):,} characters) cannot hold them")
    take("the unused flag")
    lo = _normalisation(*take("the input minima"), n)
    hi = _normalisation(*take("the input maxima"), n)
    mu = _normalisation(*take("the means"), n + 1)
    r = _normalisation(*take("the ranges"), n + 1)
    if lo is not None and hi is not None and not lo.any() and not hi.any():
        lo = hi = None  # clipping every input to 0 is the placeholder too (one input: "0" fits either reading)
    if (lo is None) != (hi is None):
        raise ControllerError("give both the input minima and maxima, or neither")
    if lo is not None and np.any(lo > hi):
        raise ControllerError(f"an input minimum exceeds its maximum: {lo.tolist()} > {hi.tolist()}")
    if r is not None and np.any(r == 0):
        raise ControllerError(f"the ranges must not be 0 (they divide): {r.tolist()}")
    mu = np.zeros(n + 1) if mu is None else mu
    r = np.ones(n + 1) if r is None else r

    layers = []
    for k, (fan_in, out) in enumerate(zip(sizes[:-1], sizes[1:])):
        W = np.empty((out, fan_in))
        for i in range(out):
            ln, where = take(f"layer {k + 1} weights of neuron {i + 1}")
            row = _numbers(ln, where)
            if len(row) != fan_in:
                raise ControllerError(f"{where} has {len(row)} weights; the layer sizes say {fan_in}")
            W[i] = row
        b = np.empty(out)
        for i in range(out):
            ln, where = take(f"layer {k + 1} bias of neuron {i + 1}")
            val = _numbers(ln, where)
            if len(val) != 1:
                raise ControllerError(f"{where} has {len(val)} numbers; a bias line holds one")
            b[i] = val[0]
        layers.append([W, b, "relu" if k < L - 1 else "linear"])
    if pos < len(lines):
        k, ln = lines[pos]
        raise ControllerError(f"line {k}: more numbers after the last layer than the layer sizes say ({ln.strip()[:40]!r})")

    # input normalisation into the first layer, output scaling into the last
    W1, b1 = layers[0][0], layers[0][1]
    layers[0][0], layers[0][1] = W1 / r[:n], b1 - W1 @ (mu[:n] / r[:n])
    layers[-1][0], layers[-1][1] = r[n] * layers[-1][0], r[n] * layers[-1][1] + mu[n]
    if lo is not None:
        # x_c = lo + relu(x - lo) - relu(x - hi): a ReLU layer [I; I] x - [lo; hi], then x_c = [I, -I] z + lo
        eye = np.eye(n)
        W, b = layers[0][0], layers[0][1]
        layers[0][0], layers[0][1] = np.hstack([W, -W]), b + W @ lo
        layers.insert(0, [np.vstack([eye, eye]), -np.concatenate([lo, hi]), "relu"])
    return MLPController([tuple(layer) for layer in layers])


FORMAT = ControllerFormat("nnet", (".nnet",), read, None, sniff=None)
