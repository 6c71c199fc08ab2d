"""Reverse-mode gradients of the learning metrics through the flowpipe (``LearnOptions(gradient="autodiff")``).

The metrics (:mod:`engine.metrics`) are functions of the verifier's sets, and the sets are
functions of ``theta`` through the controller, its network abstraction and the flow.  Here the
verifier's *floating-point* computations are evaluated again in torch (float64), so that one
backward pass gives ``d s_u / d theta`` and ``d s_g / d theta`` for every parameter at once:

* the exact affine verifier (:mod:`engine.reach.linear`): the period maps
  ``M = Phi + Gamma B K``, ``m = Gamma (B b + c)``, their products over the horizon, the
  vertex images of X_0 at the sampling instants and the sub-steps;
* Taylor-model flowpipes (:mod:`engine.reach.taylor`, the flow without symbols): every
  polynomial coefficient of the state's and the control's models (sums, products with the
  verifier's kept monomial pairs, integrals in tau, substitutions), the control's model under
  an affine controller or the global Bernstein abstraction (the network evaluated at the
  Bernstein nodes of the state's range box, the change to the centred basis, the composition
  with the state's model), the Picard iterates, the re-framed parallelotopes (QR of the
  linear part, the frame's widths), and each set's enclosure (the corners of the linear
  part's parallelotope plus the box of the rest, their hull clipped by the range box);
* the geometric metric on those polygons (2-D): the union of the tube's overlaps with X_u
  (Green's theorem on the uncovered pieces of the polygons' edges), the squared distance
  between convex polygons (vertex-edge pairs), the goal's overlap area or fraction.

**The remainders are frozen.**  Every interval quantity is taken from the sound numpy
computation at ``theta`` and held constant: the validated Picard remainder ``J`` of each
sub-step, the Bernstein error ``eps``, the remainders the Taylor-model arithmetic accumulates
(truncation, rounding), the affine verifier's interpolation error and rounding pads.  The
discrete choices are frozen too (how many periods the flowpipe reaches, where it re-frames,
QR's pivoting).  The gradient is that of the metric with these held fixed: exact for that
function (the tests compare it with central differences of it, remainders frozen at the
same ``theta``), and close to the metric's own slope where the remainders are small next
to the sets (the oscillator's are ~1e-8).  It only steers learning: every ``theta`` is
still verified by the numpy verifier, and a proof is only ever that verifier's.

One evaluation runs the numpy flowpipe alongside (the remainders come from it: about one
verification without counterexample searches) plus the torch graph, then one backward
pass per score.  Not supported (:class:`Unsupported`, the learner says so and the CLI
refuses ``--gradient autodiff``): the layer-wise network abstraction and the symbolic
flow, elementary functions in the plant (only ``+ - *``), time pieces, enclosure cells,
plants other than 2-D, property parts other than avoid / reach, ``runs_beyond`` and the
Wasserstein metric.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arith.interval import Interval
from .arith.ops import MethodOps
from .arith.taylor import TM, TM_OPS
from .controllers import AffineTemplate, MLPTemplate
from .sets import Box, HalfSpace, cube_corners, intersects

__all__ = ["Unsupported", "Tape", "supports", "autodiff_scores", "score_function"]


class Unsupported(ValueError):
    """The torch re-evaluation does not cover this scene's verifier path (the message says what)."""


def _torch():
    import torch

    return torch


class _one_thread:
    """Torch on one thread while the graph is built and run: its ops here are on tensors of a few
    dozen numbers, where a second thread's hand-over costs (on a loaded machine) a hundred times the op."""

    def __enter__(self):
        torch = _torch()
        self._n = torch.get_num_threads()
        torch.set_num_threads(1)

    def __exit__(self, *exc):
        _torch().set_num_threads(self._n)


class Tape:
    """The frozen quantities of one evaluation, in the order they are read.

    Recording (``Tape()``): each :meth:`take` computes its value (from the numpy flowpipe) and
    keeps it.  Replaying (``Tape(recorded.items)``): each :meth:`take` returns the next kept
    value, so that the same function (remainders and choices frozen at the recorded theta) can
    be evaluated at another theta (what the tests' central differences do)."""

    def __init__(self, recorded: "Tape | None" = None):
        self.record = recorded is None
        self.items: list = [] if recorded is None else list(recorded.items)
        self.meta: dict = {} if recorded is None else dict(recorded.meta)  # e.g. the periods reached
        self._i = 0

    def take(self, compute):
        if self.record:
            v = compute()
            self.items.append(v)
            return v
        v = self.items[self._i]
        self._i += 1
        return v


# ----------------------------------------------------------------- Taylor models, coefficients in torch


class DualTM:
    """A Taylor model's polynomial in torch (``c``) beside its numpy model (``tm``, with the sound
    remainder; None when replaying or where no remainder is read).  The remainder is read only
    through the tape (:meth:`rem`), frozen."""

    __slots__ = ("space", "c", "tm", "tape")

    def __init__(self, sp, c, tm, tape: Tape):
        self.space, self.c, self.tm, self.tape = sp, c, tm, tape

    def _new(self, c, tm_fn, *others) -> "DualTM":
        ok = self.tape.record and self.tm is not None and all(o.tm is not None for o in others)
        return DualTM(self.space, c, tm_fn() if ok else None, self.tape)

    @property
    def shape(self):
        return tuple(self.c.shape[:-1])

    def __len__(self):
        return self.shape[0]

    def __getitem__(self, idx):
        if isinstance(idx, tuple) and len(idx) and idx[0] is Ellipsis:
            idx = idx[1:] if len(idx) > 1 else ()
            idx = idx[0] if len(idx) == 1 else idx
        return self._new(self.c[idx], lambda: self.tm[idx])

    @staticmethod
    def stack(items):
        items = list(items)
        torch = _torch()
        first = items[0]
        ok = all(t.tm is not None for t in items)
        tm = TM.stack([t.tm for t in items]) if first.tape.record and ok else None
        return DualTM(first.space, torch.stack([t.c for t in items]), tm, first.tape)

    def _const_vector(self, v):
        """``v`` (a number or a tensor of the model's shape) times the constant monomial."""
        torch = _torch()
        e0 = torch.zeros(self.space.M, dtype=torch.float64)
        e0[0] = 1.0
        return torch.as_tensor(v, dtype=torch.float64)[..., None] * e0

    def __neg__(self):
        return self._new(-self.c, lambda: -self.tm)

    def __add__(self, other):
        if isinstance(other, DualTM):
            return self._new(self.c + other.c, lambda: self.tm + other.tm, other)
        return self._new(self.c + self._const_vector(other), lambda: self.tm + _plain(other))

    __radd__ = __add__

    def __sub__(self, other):
        return self + (-other)

    def __rsub__(self, other):
        return (-self) + other

    def __mul__(self, other):
        torch = _torch()
        sp = self.space
        if isinstance(other, DualTM):
            a, b = self.c, other.c
            if a.shape != b.shape:
                a, b = torch.broadcast_tensors(a, b)
            prod = a[..., sp.pI] * b[..., sp.pJ]
            c = torch.zeros(prod.shape[:-1] + (sp.M,), dtype=torch.float64).index_add(-1, _index(sp.ptarget), prod)
            return self._new(c, lambda: self.tm * other.tm, other)
        k = torch.as_tensor(other, dtype=torch.float64)
        c = self.c * (k[..., None] if k.ndim else k)
        return self._new(c, lambda: self.tm * _plain(other))

    __rmul__ = __mul__

    def integrate(self):
        sp = self.space
        return self._new(self.c @ _matrix(sp, "integrate"), lambda: self.tm.integrate())

    def at_time(self, value: float, target=None):
        sp = self.space
        torch = _torch()
        scaled = self.c * torch.as_tensor(float(value) ** sp.t_exp, dtype=torch.float64)
        c = torch.zeros(scaled.shape, dtype=torch.float64).index_add(-1, _index(sp.sub_target), scaled)
        out = DualTM(sp, c, self.tm.at_time(value) if self.tape.record and self.tm is not None else None, self.tape)
        return out.drop_time(target) if target is not None else out

    def drop_time(self, target):
        idx = self.space._embedding(target)[0]
        return DualTM(target, self.c[..., _index(idx)], self.tm.drop_time(target) if self.tm is not None else None, self.tape)

    def with_time(self, target):
        torch = _torch()
        idx = target._embedding(self.space)[0]
        c = torch.zeros(self.c.shape[:-1] + (target.M,), dtype=torch.float64).index_copy(-1, _index(idx), self.c)
        return DualTM(target, c, self.tm.with_time(target) if self.tm is not None else None, self.tape)

    def truncate_remainder_to(self, order: int):
        torch = _torch()
        keep = torch.as_tensor((self.space.degree <= order).astype(float), dtype=torch.float64)
        return self._new(self.c * keep, lambda: self.tm.truncate_remainder_to(order))

    def polynomial(self):
        """The polynomial alone (a zero remainder), as :func:`engine.reach.flow.picard` uses it."""
        return self._new(self.c, lambda: TM(self.space, self.tm.c, Interval(np.zeros(self.shape))))

    def rem(self):
        """The remainder ``(lo, hi)``, frozen: the numpy model's, through the tape."""
        return self.tape.take(lambda: (self.tm.rem.lo.copy(), self.tm.rem.hi.copy()))

    def linear_part(self):
        return self.c[..., _index(self.space.linear)]

    def poly_range(self, c=None):
        torch = _torch()
        sp = self.space
        c = self.c if c is None else c
        a, b = c * torch.as_tensor(sp.mono_lo), c * torch.as_tensor(sp.mono_hi)
        slack = sp._k_poly * c.abs().sum(-1)
        return torch.minimum(a, b).sum(-1) - slack, torch.maximum(a, b).sum(-1) + slack

    def range(self):
        """The model's range ``(lo, hi)`` (as :meth:`engine.arith.taylor.TM.range`; the remainder frozen)."""
        lo, hi = self.poly_range()
        rlo, rhi = self.rem()
        return lo + _t(rlo), hi + _t(rhi)

    def range_without(self, idx):
        torch = _torch()
        mask = np.ones(self.space.M)
        mask[list(idx)] = 0.0
        mask[0] = 0.0
        lo, hi = self.poly_range(self.c * torch.as_tensor(mask))
        rlo, rhi = self.rem()
        return lo + _t(rlo), hi + _t(rhi)

    # elementary functions are not re-evaluated (yet): a plant with them is not supported
    def _no(self, name):
        raise Unsupported(f"the torch flowpipe covers plants written with + - * only (this one calls {name})")

    def sin(self):
        self._no("sin")

    def cos(self):
        self._no("cos")

    def exp(self):
        self._no("exp")

    def tanh(self):
        self._no("tanh")

    def sqrt(self):
        self._no("sqrt")

    def sigmoid(self):
        self._no("sigmoid")

    def reciprocal(self):
        self._no("division")

    def __truediv__(self, other):
        if isinstance(other, DualTM):
            self._no("division")
        return self * (1.0 / other)

    def __pow__(self, k):
        out = None
        for _ in range(int(k)):
            out = self if out is None else out * self
        return out if out is not None else self * 0.0 + 1.0


class _DualOps(MethodOps):
    stack = staticmethod(DualTM.stack)


DUAL_OPS = _DualOps()


def _plain(v):
    """A torch number as numpy (for the numpy model beside)."""
    return v.detach().numpy() if hasattr(v, "detach") else v


def _t(a):
    torch = _torch()
    return torch.as_tensor(np.array(a, dtype=float), dtype=torch.float64)  # a copy: read-only arrays stay so


_CACHE: dict = {}


def _index(a):
    key = ("i", id(a))
    got = _CACHE.get(key)
    if got is None or got[0] is not a:
        got = _CACHE[key] = (a, _torch().as_tensor(np.asarray(a), dtype=_torch().long))
    return got[1]


def _matrix(sp, kind: str):
    """The linear map of :meth:`TM.integrate` on coefficient vectors (cached per space)."""
    key = (kind, id(sp))
    got = _CACHE.get(key)
    if got is None or got[0] is not sp:
        T = np.zeros((sp.M, sp.M))
        T[sp._int_src, sp._int_dst] = 1.0 / sp._int_div[sp._int_src]
        got = _CACHE[key] = (sp, _t(T))
    return got[1]


# ------------------------------------------------------------------------------ controllers in torch


def _torch_controller(template, theta):
    """``(kind, params)`` of the controller ``template.build(theta)`` with torch ``theta``."""
    if isinstance(template, AffineTemplate):
        K = theta[: template.m * template.n].reshape(template.m, template.n)
        torch = _torch()
        b = theta[template.m * template.n :] if template.bias else torch.zeros(template.m, dtype=torch.float64)
        return "affine", (K, b)
    if isinstance(template, MLPTemplate):
        layers, k = [], 0
        for (i, o), act in zip(zip(template.sizes[:-1], template.sizes[1:]), template.activations):
            W = theta[k : k + o * i].reshape(o, i)
            k += o * i
            b = None
            if template.bias:
                b = theta[k : k + o]
                k += o
            layers.append((W, b, act))
        return "mlp", layers
    raise Unsupported(f"autodiff gradients need an affine or network template, not {type(template).__name__}")


def _mlp_forward(layers, x):
    torch = _torch()
    acts = {"relu": torch.relu, "tanh": torch.tanh, "sigmoid": torch.sigmoid, "linear": lambda z: z}
    z = x
    for W, b, act in layers:
        z = z @ W.T + (b if b is not None else 0.0)
        z = acts[act](z)
    return z


# ------------------------------------------------------------------------------ 2-D polygons in torch


def _hull(pts):
    """Counter-clockwise hull vertices (a list of torch points) of torch points (N, 2), the hull found on their values."""
    from scipy.spatial import ConvexHull, QhullError

    P = pts.detach().numpy()
    try:
        idx = ConvexHull(P).vertices  # counter-clockwise in 2-D
    except (QhullError, ValueError):
        idx = np.unique(np.r_[np.argmin(P[:, 0]), np.argmax(P[:, 0]), np.argmin(P[:, 1]), np.argmax(P[:, 1])])
    return list(pts[_torch().as_tensor(idx, dtype=_torch().long)])


def _clip_halfplane(poly, a, b):
    """The part of the convex polygon ``poly`` (list of torch points) with ``a . x <= b`` (Sutherland-Hodgman)."""
    out = []
    n = len(poly)
    for i in range(n):
        P, Q = poly[i], poly[(i + 1) % n]
        dP, dQ = P @ a - b, Q @ a - b
        vP, vQ = float(dP.detach()), float(dQ.detach())
        if vP <= 0:
            out.append(P)
        if (vP < 0 < vQ) or (vQ < 0 < vP):
            out.append(P + (Q - P) * (dP / (dP - dQ)))
    return out


def _clip_box(poly, lo, hi):
    torch = _torch()
    e = torch.eye(2, dtype=torch.float64)
    pts = list(poly)
    for d in range(2):
        pts = _clip_halfplane(pts, e[d], hi[d])
        if not pts:
            return pts
        pts = _clip_halfplane(pts, -e[d], -lo[d])
        if not pts:
            return pts
    return pts


def _area(poly):
    torch = _torch()
    if len(poly) < 3:
        return torch.zeros((), dtype=torch.float64)
    P = torch.stack(list(poly))
    x, y = P[:, 0] - P[0, 0], P[:, 1] - P[0, 1]
    return 0.5 * torch.abs((x * torch.roll(y, -1)).sum() - (y * torch.roll(x, -1)).sum())


def _box_polygon(lo, hi):
    torch = _torch()
    return [torch.stack([lo[0], lo[1]]), torch.stack([hi[0], lo[1]]), torch.stack([hi[0], hi[1]]), torch.stack([lo[0], hi[1]])]


def _dist2(A, B):
    """Squared distance between two disjoint convex polygons (lists of torch points): the nearest
    vertex-edge pair, both ways."""
    torch = _torch()

    def one_way(V, W):
        V, W = torch.stack(list(V)), torch.stack(list(W))
        q0, q1 = W, torch.roll(W, -1, 0)
        d = q1 - q0  # (E, 2)
        den = (d * d).sum(-1).clamp_min(1e-300)
        rel = V[:, None, :] - q0[None]
        t = ((rel * d[None]).sum(-1) / den).clamp(0.0, 1.0)
        near = rel - t[..., None] * d[None]
        return (near * near).sum(-1).min()

    return torch.minimum(one_way(A, B), one_way(B, A))


def _union_area(polys):
    """Area of the union of convex polygons (lists of torch points): the union found by shapely on
    their values, as :mod:`engine.metrics` finds it, its vertices then written in torch, each an
    input vertex or the crossing of two input edges (the nearest ones), and its rings' areas
    summed (holes subtracted)."""
    import shapely

    torch = _torch()
    polys = [torch.stack(list(p)) for p in polys if len(p) >= 3]
    if not polys:
        return torch.zeros((), dtype=torch.float64)
    if len(polys) == 1:
        return _area(list(polys[0]))
    vals = [P.detach().numpy() for P in polys]
    union = shapely.union_all([shapely.Polygon(v) for v in vals])
    V = torch.cat(polys)
    Vn = V.detach().numpy()
    nxt = np.concatenate([np.r_[np.arange(1, len(v)), 0] + off for v, off in zip(vals, np.cumsum([0] + [len(v) for v in vals])[:-1])])
    A, B = Vn, Vn[nxt]
    D = B - A
    scale = 1.0 + float(np.abs(Vn).max())
    total = torch.zeros((), dtype=torch.float64)
    for geom in getattr(union, "geoms", [union]):
        if geom.is_empty or geom.geom_type != "Polygon":
            continue
        for ring, sign in [(geom.exterior, 1.0)] + [(r, -1.0) for r in geom.interiors]:
            pts = np.asarray(ring.coords)[:-1]
            if len(pts) < 3:
                continue
            ring_t = [_vertex_of(x, V, Vn, A, D, nxt, scale) for x in pts]
            total = total + sign * _area(ring_t)
    return total


def _vertex_of(x, V, Vn, A, D, nxt, scale):
    """Torch form of a union vertex ``x``: the input vertex at it, else the crossing of the two
    least parallel input edges through it, else (not found) the constant ``x``."""
    torch = _torch()
    dv = np.abs(Vn - x).max(axis=1)
    k = int(np.argmin(dv))
    if dv[k] <= 1e-9 * scale:
        return V[k]
    den = np.maximum((D * D).sum(axis=1), 1e-300)
    t = np.clip(((x - A) * D).sum(axis=1) / den, 0.0, 1.0)
    dist = np.abs(A + t[:, None] * D - x).max(axis=1)
    cand = np.flatnonzero(dist <= 1e-8 * scale)
    if cand.size >= 2:
        u = D[cand] / np.sqrt(den[cand])[:, None]
        cross = np.abs(u[:, None, 0] * u[None, :, 1] - u[:, None, 1] * u[None, :, 0])
        i, j = np.unravel_index(np.argmax(cross), cross.shape)
        if cross[i, j] > 1e-9:
            e, f = cand[i], cand[j]
            p, d = V[e], V[nxt[e]] - V[e]
            q, g = V[f], V[nxt[f]] - V[f]
            w = q - p
            tt = (w[0] * g[1] - w[1] * g[0]) / (d[0] * g[1] - d[1] * g[0])
            return p + tt * d
    return torch.as_tensor(x, dtype=torch.float64)


# ------------------------------------------------------------------------------ flowpipes in torch


@dataclass
class TorchFlowpipe:
    """The sets of a flowpipe as torch points (2-D, each set the hull of its (N, 2) tensor): per
    period the tube's set, per instant the point set."""

    tube: list
    points: list


def _affine_flowpipe(problem, kind_params, options, controller, tape: Tape) -> TorchFlowpipe:
    from dataclasses import replace

    from .reach.linear import reach_affine
    from .sets import support_points
    from .simulate import dense_flow

    torch = _torch()
    system = problem.system
    form = system.affine
    K, b = kind_params
    n, S = system.n, options.substeps
    opts = replace(options, counterexample=False)
    # frozen: the periods reached, the interpolation error E (H, n) and the rounding pads
    H, E = tape.take(lambda: _affine_frozen(reach_affine(problem, controller, opts)))
    B, c = _t(form.B), _t(form.c)
    Phi, Gam = (_t(a) for a in dense_flow(form, system.period, S))
    M = Phi + Gam @ (B @ K)  # (S+1, n, n)
    m = Gam @ (B @ b + c)  # (S+1, n)
    V0 = _t(support_points(problem.x0))
    P = [V0]
    for k in range(H):
        P.append(P[-1] @ M[-1].T + m[-1])
    corners = _t(cube_corners(n))
    Pk = torch.stack(P)  # (H+1, V, n)
    Q = torch.einsum("jab,kvb->kjva", M, Pk[:-1]) + m[None, :, None, :]  # (H, S+1, V, n)
    scale = 1.0 + Q.detach().reshape(H, -1).abs().max(dim=1).values if H else torch.zeros(0, dtype=torch.float64)
    r = _t(E) + options.rounding * scale[:, None]  # (H, n)
    tube = (Q.reshape(H, -1, 1, n) + corners[None, None] * r[:, None, None, :]).reshape(H, -1, n)
    rho = options.rounding * (1.0 + Pk.detach().reshape(H + 1, -1).abs().max(dim=1).values)
    rho[0] = 0.0
    points = (Pk[:, :, None, :] + corners[None, None] * rho[:, None, None, None]).reshape(H + 1, -1, n)
    return TorchFlowpipe(list(tube), list(points))


def _affine_frozen(res):
    return len(res.flowpipe.time_interval_sets), np.asarray(res.info["error_radius"], dtype=float)


def _enclosure(t: DualTM, with_time: bool):
    """:func:`engine.reach.enclosure.enclosure` (one cell, 2-D) on a torch model: the parallelotope
    of the linear part plus the box of the rest, its hull clipped by the range box."""
    torch = _torch()
    sp = t.space
    n = t.shape[0]
    lin_idx = list(sp.linear) + ([sp.index[tuple(np.eye(sp.n_vars, dtype=int)[-1])]] if with_time else [])
    G = t.c[:, _index(np.array(lin_idx))]
    rlo, rhi = t.range_without(lin_idx)
    centre = t.c[:, 0]
    signs = cube_corners(G.shape[1])
    if with_time:
        signs[:, -1] = np.where(signs[:, -1] > 0, sp.h, 0.0)
    up = _t(cube_corners(n) > 0)
    box_pts = up * rhi + (1 - up) * rlo
    pts = centre + _t(signs) @ G.T
    pts = (pts[:, None, :] + box_pts[None, :, :]).reshape(-1, n)
    lo, hi = t.range()
    clipped = _clip_box(_hull(pts), lo, hi)
    if float(_area(clipped).detach()) > 0:
        return torch.stack(clipped)
    return torch.stack(_box_polygon(lo, hi))


def _bernstein_control(ab, layers, controller, x: DualTM) -> DualTM:
    """:class:`engine.abstraction.BernsteinAbstraction` in torch: the polynomial of
    :func:`engine.bernstein.bernstein_approx` composed with the state's model; ``eps`` frozen."""
    from itertools import product as iproduct

    from .bernstein import _bernstein_to_centered

    torch = _torch()
    lo, hi = x.range()
    width = torch.clamp_min(hi - lo, 1e-12)
    hi = lo + width
    n = lo.shape[0]
    deg = (ab.degree,) * n if isinstance(ab.degree, int) else tuple(ab.degree)
    nodes = np.array(list(iproduct(*[range(d + 1) for d in deg])), dtype=float)
    pts = lo + _t(nodes / np.array(deg)) * width
    vals = _mlp_forward(layers, pts)  # (P, m)
    m_out = vals.shape[1]
    power = vals.T.reshape((m_out,) + tuple(d + 1 for d in deg))
    for i, d in enumerate(deg):
        power = torch.movedim(torch.tensordot(power, _t(_bernstein_to_centered(d)), dims=([i + 1], [0])), -1, i + 1)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    xt = DualTM(x.space, x.c, None, x.tape)  # the numpy side is the verifier's own abstraction below
    ys = [(xt[i] - mid[i]) * (1.0 / half[i]) for i in range(n)]
    powers = []
    for i in range(n):
        p = [None]
        for _ in range(deg[i]):
            p.append(ys[i] if p[-1] is None else p[-1] * ys[i])
        powers.append(p)
    outs = []
    for k in range(m_out):
        acc = torch.zeros(x.space.M, dtype=torch.float64)
        for j in iproduct(*[range(d + 1) for d in deg]):
            term = None
            for i in range(n):
                f = powers[i][j[i]]
                if f is not None:
                    term = f if term is None else term * f
            coef = power[(k,) + j]
            acc = acc + (coef * xt._const_vector(1.0) if term is None else term.c * coef)
        outs.append(acc)
    tm = ab.abstract(controller, x.tm) if x.tape.record else None
    return DualTM(x.space, torch.stack(outs), tm, x.tape)


def _control(kind, params, controller, x: DualTM, abstraction) -> DualTM:
    from .abstraction import BernsteinAbstraction
    from .reach.flow import control_model

    if kind == "affine":
        K, b = params
        rows = []
        xt = DualTM(x.space, x.c, None, x.tape)
        for i in range(K.shape[0]):
            acc = xt[0] * K[i, 0]
            for j in range(1, K.shape[1]):
                acc = acc + xt[j] * K[i, j]
            rows.append((acc + b[i]).c)
        tm = control_model(controller, x.tm, abstraction) if x.tape.record else None
        return DualTM(x.space, _torch().stack(rows), tm, x.tape)
    if isinstance(abstraction, BernsteinAbstraction):
        return _bernstein_control(abstraction, params, controller, x)
    raise Unsupported(
        f"autodiff gradients cover the global Bernstein abstraction and affine controllers, not {type(abstraction).__name__} "
        "(use --gradient fd or spsa)"
    )


def _taylor_flowpipe(problem, kind_params, options, controller, tape: Tape) -> TorchFlowpipe:
    from .reach.flow import Diverged, reframe, validate_remainder

    torch = _torch()
    kind, params = kind_params
    if options.uses_symbolic_flow:
        raise Unsupported("autodiff gradients do not cover the symbolic flow (the layer-wise abstraction's symbolic remainders)")
    if options.time_pieces != 1 or options.enclosure_cells != 1 or options.cutoff > 0:
        raise Unsupported("autodiff gradients cover time_pieces=1, enclosure_cells=1 and no cutoff")
    from .reach.taylor import flow_setup

    system = problem.system
    H, K = problem.horizon, options.order
    S, h, x0, sp, spt, xnp = flow_setup(problem, options)
    x = DualTM(sp, _t(xnp.c), xnp if tape.record else None, tape)

    def f_np(state, u):
        return system.rhs(state, u, TM_OPS)

    def f(state, u):
        return system.rhs(state, u, DUAL_OPS)

    tube = []
    points = [_t(x0.vertices())]
    # the periods the verifier's flowpipe reaches: recorded where the numpy side stops (as
    # reach_taylor does, on Diverged and the arithmetic errors), replayed from the tape
    reached = H if tape.record else tape.meta["reached"]
    k = 0
    while k < reached:
        try:
            u = _control(kind, params, controller.at(k) if controller is not None else None, x, options.abstraction)
            if tape.record:
                ur = u.tm.range()
                if not np.all(np.isfinite(ur.lo) & np.isfinite(ur.hi)):
                    raise Diverged("the control is not finite")
            pieces = []
            xs = x
            for _ in range(S):
                X0, U = xs.with_time(spt), u.with_time(spt)
                base, uu = X0.polynomial(), U.polynomial()
                q = base
                for _ in range(K + 1):
                    q = (base + f(q, uu).integrate()).polynomial()
                J = tape.take(lambda: validate_remainder(f_np, X0.tm, U.tm, q.tm, options.max_widen, options.refine, options.blowup))
                flow = DualTM(spt, q.c, TM(spt, q.tm.c, J) if tape.record else None, tape)
                pieces.append(_enclosure(flow, with_time=True))
                xs = flow.at_time(h).truncate_remainder_to(K).drop_time(sp)
            x_new = xs
            if options.reinit is not None:
                framed = tape.take(lambda: _reframe_frozen(reframe(xs.tm, options.reinit), xs.tm))
                if framed is not None:
                    x_new = _reframe_torch(xs, framed)
            if tape.record:
                r = x_new.tm.range()
                if not np.all(np.isfinite(r.lo) & np.isfinite(r.hi)) or np.any(r.width > options.blowup):
                    raise Diverged("the state set blows up")
        except (Diverged, ZeroDivisionError, FloatingPointError):
            if not tape.record:
                raise
            break
        x = x_new
        tube.append(pieces[0] if len(pieces) == 1 else torch.cat(pieces))
        points.append(_enclosure(x, with_time=False))
        k += 1
    if tape.record:
        tape.meta["reached"] = k
    return TorchFlowpipe(tube, points)


def _reframe_frozen(framed, x_np):
    """What :func:`engine.reach.flow.reframe` decided, frozen: None (not re-framed), or the new
    model's remainder with QR's column pivoting and Q (for the signs of torch's Q)."""
    if framed is None:
        return None
    import scipy.linalg

    new, _, _ = framed
    Q, _, piv = scipy.linalg.qr(x_np.linear_part(), pivoting=True)
    return new, piv, Q


def _reframe_torch(x: DualTM, framed) -> DualTM:
    """The re-framed model of :func:`engine.reach.flow.reframe` in torch (its remainder frozen)."""
    torch = _torch()
    new_np, piv, Qnp = framed
    sp = x.space
    G = x.linear_part()
    lo, hi = x.range_without(sp.linear)
    mid, rad = 0.5 * (lo + hi), 0.5 * (hi - lo)
    rad = rad + mid.abs() * 1e-15
    Q, _ = torch.linalg.qr(G[:, _index(piv)])
    sign = torch.sign(torch.as_tensor(np.sign(np.diag(Qnp.T @ Q.detach().numpy())) + 0.0))
    Q = Q * torch.where(sign == 0, torch.ones_like(sign), sign)
    M = Q.T
    nn = len(G)
    E = torch.eye(nn, dtype=torch.float64) - M @ Q
    e = E.abs().sum(1).max()
    delta = e / (1 - e) * M.abs().sum(1).max() * (G.abs().sum(1).max() + rad.max())
    eps = np.finfo(float).eps
    w = ((M @ G).abs().sum(1) + M.abs() @ rad + delta) * (1 + 8 * nn * eps) + 1e-300
    c_new = x.c[:, 0] + mid
    c = torch.zeros((nn, sp.M), dtype=torch.float64)
    c[:, 0] = c_new
    c[:, _index(sp.linear)] = Q * w[None, :]
    return DualTM(sp, c, new_np if x.tape.record else None, x.tape)


# ------------------------------------------------------------------------------ the geometric metric in torch


def _geometric(problem, fp: TorchFlowpipe, goal_measure: str):
    """``(d_u, d_g)`` of :func:`engine.metrics.geometric_distances` on torch polygons (2-D)."""
    from types import SimpleNamespace

    from .metrics import goal_instants

    torch = _torch()
    tube = fp.tube or fp.points[:1]
    unsafe = problem.unsafe
    d_u = torch.zeros((), dtype=torch.float64)
    if unsafe is not None:
        if isinstance(unsafe, HalfSpace):
            a, b = _t(unsafe.a), float(unsafe.b)
            na = float(np.linalg.norm(unsafe.a))
            depth = torch.cat(tube) @ a - b
            lows = [float(x.min()) for x in np.split(depth.detach().numpy(), np.cumsum([len(x) for x in tube])[:-1])]
            meets = [k for k, v in enumerate(lows) if v <= 0]
            if meets:
                d_u = -_union_area([_clip_halfplane(_hull(tube[k]), a, b) for k in meets])
            else:
                d_u = torch.clamp_min(depth.min() / na, 0.0) ** 2
        elif isinstance(unsafe, Box):
            ulo, uhi = _t(unsafe.lo), _t(unsafe.hi)
            polys = [_hull(x) for x in tube]
            meets = [s for s in polys if intersects(_np_polytope(s), unsafe)]
            if meets:
                d_u = -_union_area([_clip_box(s, ulo, uhi) for s in meets])
            else:
                box = _box_polygon(ulo, uhi)
                d_u = torch.stack([_dist2(s, box) for s in polys]).min()
        else:
            raise Unsupported(f"autodiff gradients cover an unsafe box or half-space, not {type(unsafe).__name__}")
    d_g = torch.zeros((), dtype=torch.float64)
    if problem.goal is not None:
        if not isinstance(problem.goal, Box):
            raise Unsupported("autodiff gradients cover a box-shaped goal")
        glo, ghi = _t(problem.goal.lo), _t(problem.goal.hi)
        terms = []
        for k in goal_instants(problem, SimpleNamespace(time_point_sets=fp.points)):
            s = _hull(fp.points[k])
            if intersects(_np_polytope(s), problem.goal):
                d = _area(_clip_box(list(s), glo, ghi))
                if goal_measure == "fraction":
                    d = d / torch.clamp_min(_area(s), np.finfo(float).tiny) if float(d.detach()) > 0 else d
                terms.append(d)
            else:
                terms.append(-_dist2(s, _box_polygon(glo, ghi)))
        d_g = torch.stack(terms).max()
    return d_u, d_g


def _np_polytope(poly):
    from .sets import Polytope

    return Polytope(np.array([p.detach().numpy() for p in poly]))


# ------------------------------------------------------------------------------ front door


def supports(problem, template, verify_options, metric) -> str | None:
    """Why autodiff gradients cannot be had for this learning problem (None: they can)."""
    from .abstraction import BernsteinAbstraction
    from .reach import AffineReachOptions, TaylorReachOptions

    if getattr(metric, "name", None) != "geometric":
        return "autodiff gradients cover the geometric metric (not the Wasserstein one)"
    if problem.system.n != 2:
        return f"autodiff gradients cover 2-D plants (the sets' polygons), this one has {problem.system.n} states"
    if any(part.safety and type(part).__name__ != "Avoid" for part in problem.parts):
        return "autodiff gradients cover the avoid and reach parts of a property"
    if not isinstance(template, (AffineTemplate, MLPTemplate)):
        return "autodiff gradients need an affine or network template"
    opts = verify_options if verify_options is not None else AffineReachOptions()
    if isinstance(opts, AffineReachOptions):
        if isinstance(template, AffineTemplate) and problem.system.affine is not None and _exact(problem):
            return None
        if isinstance(template, AffineTemplate):
            opts = TaylorReachOptions()
        else:
            return "autodiff gradients need Taylor-model options with the Bernstein abstraction for a network"
    if not isinstance(opts, TaylorReachOptions):
        return f"autodiff gradients do not cover {type(opts).__name__}"
    if opts.uses_symbolic_flow or (isinstance(template, MLPTemplate) and not isinstance(opts.abstraction, BernsteinAbstraction)):
        return "autodiff gradients cover the global Bernstein abstraction (not the layer-wise one)"
    if opts.time_pieces != 1 or opts.enclosure_cells != 1 or opts.cutoff > 0:
        return "autodiff gradients cover time_pieces=1, enclosure_cells=1 and no cutoff"
    if getattr(metric, "runs_beyond", 0):
        return "autodiff gradients do not cover runs_beyond"
    return None


def _exact(problem) -> bool:
    return problem.unsafe is not None and problem.goal_at == "any-step" and problem.classic


def score_function(problem, template, verify_options, goal_measure: str = "area"):
    """``scores(theta, tape) -> (s_u, s_g)`` as torch scalars: the geometric metric of the flowpipe
    of ``template.build(theta)`` (``theta`` a float64 tensor), its remainders and choices read
    from ``tape`` (recorded at the first call with a fresh :class:`Tape`)."""
    from .reach import AffineReachOptions, TaylorReachOptions

    opts = verify_options if verify_options is not None else AffineReachOptions()
    exact = isinstance(opts, AffineReachOptions) and isinstance(template, AffineTemplate) and problem.system.affine is not None and _exact(problem)
    if isinstance(opts, AffineReachOptions) and not exact:
        opts = TaylorReachOptions(counterexample=opts.counterexample)

    def scores(theta, tape: Tape):
        kp = _torch_controller(template, theta)
        ctrl = template.build(theta.detach().numpy()) if tape.record else None
        if exact:
            fp = _affine_flowpipe(problem, kp[1], opts, ctrl, tape)
        else:
            fp = _taylor_flowpipe(problem, kp, opts, ctrl, tape)
        return _geometric(problem, fp, goal_measure)

    return scores


def autodiff_scores(problem, template, verify_options, metric, theta) -> tuple[tuple[float, float], np.ndarray, np.ndarray]:
    """The scores ``(s_u, s_g)`` at ``theta`` and their gradients (reverse mode, remainders frozen)."""
    why = supports(problem, template, verify_options, metric)
    if why is not None:
        raise Unsupported(why)
    torch = _torch()
    fn = score_function(problem, template, verify_options, getattr(metric, "goal", "area"))
    th = torch.tensor(np.asarray(theta, dtype=float), dtype=torch.float64, requires_grad=True)
    grads = []
    with _one_thread():
        s_u, s_g = fn(th, Tape())
        for s in (s_u, s_g):
            if s.requires_grad:
                (g,) = torch.autograd.grad(s, th, retain_graph=True, allow_unused=True)
                grads.append(np.zeros(th.numel()) if g is None else g.detach().numpy().copy())
            else:
                grads.append(np.zeros(th.numel()))
    return (float(s_u.detach()), float(s_g.detach())), grads[0], grads[1]
