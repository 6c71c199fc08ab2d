"""How far a repaired network moved from the one it started from (theta_0, e.g. a shipped network).

Two distances, both in :func:`repair_report`:

* per layer ``k``, the relative Frobenius change of its weights and biases,

      rel_W = |W_k - W0_k|_F / |W0_k|_F,   rel_b = |b_k - b0_k|_2 / |b0_k|_2,
      rel   = |(W_k, b_k) - (W0_k, b0_k)|_F / |(W0_k, b0_k)|_F      (both together)

  (``None`` where the reference is zero; the absolute change is reported beside it);

* the largest change of the controller's output over X_0,

      D = max_{x in X_0} |u(x) - u0(x)|_inf,

  bracketed from both sides: a *sampled lower bound* (the largest change over scrambled
  Sobol points of X_0 and all its corners: each is a value the maximum is at least) and a
  *sound upper bound* (:func:`output_change_bound`), so that ``lower <= D <= upper``.

The upper bound propagates, layer by layer over a grid of cells of X_0, interval
enclosures of both networks' activations ``h0, h1`` and of their difference
``delta = h1 - h0``:

      z0 = W0 h0 + b0,   z1 = W h1 + b,   z1 - z0 = W delta + (W - W0) h0 + (b - b0)
      s(z1) - s(z0) = s'(xi) (z1 - z0)   for some xi between z0 and z1 (mean value theorem),

so the difference after an activation ``s`` lies in ``[s' over hull(z0, z1)] * [z1 - z0]``
(for ReLU the slope between two points lies in [0, 1], and is 1 / 0 where both
pre-activations are positive / negative), intersected with ``s(z1) - s(z0)`` from the two
enclosures.  Tracking ``delta`` itself (rather than subtracting two enclosures of the
outputs) keeps the bound small for a small change: it is 0 for theta = theta_0.  Matrix
products are enclosed with the mid-radius form and the a-priori floating-point error bound
of a dot product of length ``n`` (``gamma_{n+2} (|W| (|m| + r))``, ``gamma_k = k u / (1 - k u)``),
and the other operations round outward (:class:`engine.arith.interval.Interval`), so the
bound holds in floating point.
"""

from __future__ import annotations

import itertools

import numpy as np
from numpy.typing import NDArray

from .arith.interval import Interval
from .sets import Box

Array = NDArray[np.float64]

__all__ = ["layer_changes", "output_change_samples", "output_change_bound", "repair_report", "report_lines"]

_U = np.finfo(float).eps / 2


def _rel(delta: float, ref: float) -> float | None:
    return None if ref == 0.0 else float(delta / ref)


def layer_changes(controller0, controller1) -> list[dict]:
    """Per layer (numbered from 1): relative and absolute Frobenius changes of ``W``, ``b`` and both."""
    if len(controller0.layers) != len(controller1.layers):
        raise ValueError("the two networks have different numbers of layers")
    out = []
    for k, ((W0, b0, _), (W1, b1, _)) in enumerate(zip(controller0.layers, controller1.layers), start=1):
        if W0.shape != W1.shape:
            raise ValueError(f"layer {k}: weight shapes differ ({W0.shape} and {W1.shape})")
        dW, nW = float(np.linalg.norm(W1 - W0)), float(np.linalg.norm(W0))
        db, nb = float(np.linalg.norm(b1 - b0)), float(np.linalg.norm(b0))
        out.append({
            "layer": k,
            "relative_change": _rel(np.hypot(dW, db), np.hypot(nW, nb)),
            "weights_relative_change": _rel(dW, nW),
            "biases_relative_change": _rel(db, nb),
            "weights_change": dW,
            "biases_change": db,
        })
    return out


def output_change_samples(controller0, controller1, x0, n_samples: int = 4096, seed: int = 0) -> float:
    """``max |u(x) - u0(x)|_inf`` over ``n_samples`` Sobol points of ``x0`` and, for a box, its corners
    (up to 12 states): a lower bound on the largest change over X_0."""
    pts = [x0.sample(n_samples, seed=seed)]
    if isinstance(x0, Box) and x0.dim <= 12:
        pts.append(np.array(list(itertools.product(*zip(x0.lo, x0.hi))), dtype=float))
    x = np.concatenate(pts)
    return float(np.max(np.abs(controller1(x) - controller0(x))))


def _matvec(W: Array, x: Interval) -> Interval:
    """Enclosure of ``{W y : y in x}`` for a batch of interval vectors ``x`` (shape (C, i))."""
    m, r = x.mid, x.rad
    c = m @ W.T
    rad = r @ np.abs(W).T
    n = W.shape[1]
    gamma = (n + 2) * _U / (1 - (n + 2) * _U)
    err = gamma * ((np.abs(m) + r) @ np.abs(W).T) + np.finfo(float).tiny
    # the radius of a mid-radius split is itself rounded: widen by the same relative amount
    rad = rad * (1 + 4 * _U) + err
    return Interval(np.nextafter(c - rad, -np.inf), np.nextafter(c + rad, np.inf))


def _activation(act: str, z: Interval) -> Interval:
    if act == "relu":
        return z.relu()
    if act == "tanh":
        return z.tanh()
    if act == "sigmoid":
        return z.sigmoid()
    if act == "linear":
        return z
    raise ValueError(f"no interval form for activation {act!r}")


def _slope(act: str, z: Interval) -> Interval:
    """An enclosure of the slopes ``(s(a) - s(b)) / (a - b)`` for ``a, b`` in ``z`` (the range of ``s'``)."""
    lo, hi = z.lo, z.hi
    if act == "linear":
        return Interval(np.ones_like(lo), np.ones_like(hi))
    if act == "relu":
        return Interval(np.where(lo > 0, 1.0, 0.0), np.where(hi < 0, 0.0, 1.0))
    # tanh' = 1 - tanh^2, sigmoid' = s (1 - s): even, largest at 0, decreasing in |z|
    near = np.where((lo <= 0) & (hi >= 0), 0.0, np.minimum(np.abs(lo), np.abs(hi)))
    far = np.maximum(np.abs(lo), np.abs(hi))
    if act == "tanh":
        d = lambda t: 1.0 - np.tanh(t) ** 2  # noqa: E731
        top = 1.0
    elif act == "sigmoid":
        d = lambda t: 0.25 / np.cosh(0.5 * t) ** 2  # noqa: E731
        top = 0.25
    else:
        raise ValueError(f"no slope bound for activation {act!r}")
    rel = 16 * _U
    return Interval(np.maximum(d(far) * (1 - rel) - np.finfo(float).tiny, 0.0), np.minimum(d(near) * (1 + rel), top))


def _intersect(a: Interval, b: Interval) -> Interval:
    return Interval(np.maximum(a.lo, b.lo), np.minimum(a.hi, b.hi))


def output_change_bound(controller0, controller1, x0: Box, max_cells: int = 4096) -> float:
    """A sound upper bound on ``max_{x in x0} |u(x) - u0(x)|_inf`` (module docstring), over a grid of
    at most ``max_cells`` equal cells of ``x0``."""
    n = x0.dim
    k = max(1, int(np.floor(max_cells ** (1.0 / n) + 1e-9)))
    edges = [np.linspace(lo, hi, k + 1) for lo, hi in zip(x0.lo, x0.hi)]
    for e, hi in zip(edges, x0.hi):
        e[-1] = hi
    idx = np.array(list(itertools.product(range(k), repeat=n)))
    lo = np.stack([edges[i][idx[:, i]] for i in range(n)], axis=1)
    hi = np.stack([edges[i][idx[:, i] + 1] for i in range(n)], axis=1)
    h0 = h1 = Interval(lo, hi)
    delta = Interval(np.zeros_like(lo), np.zeros_like(hi))
    for (W0, b0, act0), (W1, b1, act1) in zip(controller0.layers, controller1.layers):
        if act0 != act1:
            raise ValueError("the two networks' activations differ")
        z0 = _matvec(W0, h0) + b0
        z1 = _matvec(W1, h1) + b1
        dz = _intersect(_matvec(W1, delta) + _matvec(W1 - W0, h0) + (Interval.point(b1) - Interval.point(b0)), z1 - z0)
        h0, h1 = _activation(act0, z0), _activation(act1, z1)
        hull = Interval(np.minimum(z0.lo, z1.lo), np.maximum(z0.hi, z1.hi))
        delta = _intersect(_slope(act0, hull) * dz, h1 - h0)
    return float(np.max(np.maximum(np.abs(delta.lo), np.abs(delta.hi))))


def repair_report(template, theta0, theta, x0: Box, iterations: int | None = None, time_s: float | None = None,
                  layers: tuple[int, ...] | None = None, proved: bool | None = None, n_samples: int = 4096,
                  biases_only: bool = False) -> dict:
    """The ``"repair"`` entry of a result document: how far ``theta`` moved from ``theta0``.

    Keys: ``proved`` (the final theta's verdict is a proof), ``layers`` (:func:`layer_changes`),
    ``trained_layers`` (None: all), ``trained_biases_only`` (only those layers' biases were learned),
    ``theta_relative_change`` (``|theta - theta0| / |theta0|``),
    ``max_output_change_over_x0`` (``{"sampled_lower_bound", "upper_bound", "samples"}``),
    ``iterations``, ``time_s``.
    """
    c0, c1 = template.build(theta0), template.build(theta)
    t0, t1 = np.asarray(theta0, dtype=float), np.asarray(theta, dtype=float)
    upper = output_change_bound(c0, c1, x0) if isinstance(x0, Box) else None
    return {
        "proved": proved,
        "layers": layer_changes(c0, c1),
        "trained_layers": None if layers is None else list(layers),
        "trained_biases_only": bool(biases_only),
        "theta_relative_change": _rel(float(np.linalg.norm(t1 - t0)), float(np.linalg.norm(t0))),
        "max_output_change_over_x0": {
            "sampled_lower_bound": output_change_samples(c0, c1, x0, n_samples),
            "upper_bound": upper,
            "samples": n_samples,
        },
        "iterations": iterations,
        "time_s": time_s,
    }


def report_lines(rep: dict) -> list[str]:
    """A :func:`repair_report` as lines of text (``vitl learn`` prints them, the viewer's repair panel
    shows them): the relative change of theta, the bracket on ``max |u - u0|`` over X_0, then one line
    per layer marked ``[frozen]`` or ``[biases only]`` where the repair did not train it all."""
    def num(v):
        return "n/a" if v is None else f"{v:.4g}"

    out = rep.get("max_output_change_over_x0") or {}
    lines = [f"distance from the scene's network: |theta - theta0| / |theta0| = {num(rep.get('theta_relative_change'))}; "
             f"max |u - u0| over X_0 in [{num(out.get('sampled_lower_bound'))}, {num(out.get('upper_bound'))}] "
             f"(sampled lower bound over {out.get('samples')} points and the corners, sound upper bound)"]
    trained = rep.get("trained_layers")
    for layer in rep.get("layers", []):
        frozen = trained is not None and layer["layer"] not in trained
        lines.append(f"  layer {layer['layer']}: relative change {num(layer['relative_change'])} "
                     f"(weights {num(layer['weights_relative_change'])}, biases {num(layer['biases_relative_change'])})"
                     + ("  [frozen]" if frozen else "  [biases only]" if rep.get("trained_biases_only") else ""))
    return lines
