"""ONNX controllers: feed-forward networks read into, and written from, :class:`MLPController`.

Reading walks the graph from its single input to its single output, nodes in
topological order.  Every tensor is either a *constant* (an initializer, a ``Constant``
node, or an operator applied to constants, folded with numpy) or the *signal*: the
network applied to the input so far, held as the layers finished so far plus a pending
affine map ``z = A h + c`` of ``h``, the output of the last activation (or the input).
Affine operators compose into the pending map (``k`` a constant broadcast to the
signal's shape, ``diag(k)`` the elementwise product):

* ``Gemm``: ``Y = alpha op(X) op(B) + beta C`` with the signal a row ``op(X)`` (``op`` the
  transpose when ``transA`` / ``transB`` says so): ``(A, c) <- (alpha M A, alpha M c + beta C)``
  with ``M = op(B)^T``; likewise ``alpha op(W) op(X) + beta C`` with the signal a column
  ``op(X)``, ``M = op(W)``;
* ``MatMul`` ``x W`` (the signal a row) or ``W x`` (a column): ``M = W^T`` or ``W``;
* ``Add`` / ``Sub`` of ``k``: ``c <- c + k`` / ``c - k``; ``k - z``: ``(A, c) <- (-A, k - c)``;
* ``Mul`` / ``Div`` by ``k``: ``(A, c) <- (diag(k) A, k c)`` / ``(diag(1/k) A, c / k)``;
* ``Conv`` whose kernel covers its whole input (one group, no padding, no dilation) is
  the dense layer ``W = kernel.reshape(out, -1)`` on the input flattened in C order
  (how MATLAB exports fully connected layers, e.g. TORA's and the Unicycle's networks);
  any other convolution is refused.

``Flatten`` / ``Reshape`` / ``Identity`` change the shape only.  The signal's shape is
the tensor's for one sample (a symbolic batch dimension is 1), its entries in C order.  An activation (``Relu``,
``Tanh``, ``Sigmoid``) closes the pending map into one layer ``(A, c, activation)``; at
the output a pending map that is not the identity becomes a last linear layer.  So input
normalisation, output scaling and consecutive affine maps become part of the adjacent
layer: the same real function (the folded products are float64 sums of products of the
file's weights: rounding of order 1e-16 relative, far below float32 precision).  Any
other operator, a branching graph or a convolution that is not dense is one
:class:`ControllerError` naming the operator and the node.

Reading needs only ONNX's protobuf classes (``onnx/onnx_ml_pb2.py``, loaded on its own) and
decodes tensors and attributes here (:func:`_to_array`, :func:`_attribute`, as ``onnx.numpy_helper``
and ``onnx.helper`` do for the numeric types a controller holds): importing the ``onnx`` package
itself takes a second or more of CPU (its ``ml_dtypes`` extension), which opening an ARCH-COMP
scene in the viewer paid.  A model whose tensors live in external data files is read by
``onnx.load``, which brings that data in.

Writing: one ``Gemm`` (``transB = 1``, ``W`` of shape (out, in)) per layer followed by
its activation node, weights stored as float64 so that reading gives back the same
numbers exactly; input ``x`` of shape (N, n), output ``u`` of shape (N, m).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..controllers import Controller, ControllerError, LinearController, MLPController
from . import ControllerFormat

_ACTIVATIONS = {"Relu": "relu", "Tanh": "tanh", "Sigmoid": "sigmoid"}
_ONNX_OF = {"relu": "Relu", "tanh": "Tanh", "sigmoid": "Sigmoid"}
_SHAPE_OPS = ("Identity", "Flatten", "Reshape")
_AFFINE_OPS = ("Gemm", "MatMul", "Add", "Sub", "Mul", "Div", "Conv")
WRITE_OPSET = 13

# TensorProto.DataType -> numpy type and the repeated field holding the values when there is no raw_data
_ELEMENTS = {1: (np.float32, "float_data"), 2: (np.uint8, "int32_data"), 3: (np.int8, "int32_data"),
             4: (np.uint16, "int32_data"), 5: (np.int16, "int32_data"), 6: (np.int32, "int32_data"),
             7: (np.int64, "int64_data"), 9: (np.bool_, "int32_data"), 10: (np.float16, "int32_data"),
             11: (np.float64, "double_data"), 12: (np.uint32, "uint64_data"), 13: (np.uint64, "uint64_data")}
_EXTERNAL = 1  # TensorProto.DataLocation.EXTERNAL


def _to_array(t) -> np.ndarray:
    """A ``TensorProto`` as a numpy array (``onnx.numpy_helper.to_array`` for the element types of
    :data:`_ELEMENTS`, data in the file: raw little-endian bytes or the typed repeated field)."""
    if t.data_type not in _ELEMENTS or t.HasField("segment") or t.data_location == _EXTERNAL:
        raise ControllerError(f"tensor {t.name!r}: element type {t.data_type} or its storage is not one a controller network "
                              "holds (numbers in the file)")
    kind, field = _ELEMENTS[t.data_type]
    dims = tuple(int(d) for d in t.dims)
    if t.raw_data:
        out = np.frombuffer(t.raw_data, dtype=np.dtype(kind).newbyteorder("<")).astype(kind)
    elif t.data_type == 10:  # float16: the bits in int32_data
        out = np.asarray(t.int32_data, dtype=np.uint16).view(np.float16)
    else:
        out = np.asarray(getattr(t, field), dtype=kind)
    return out.reshape(dims)


def _attribute(a):
    """An ``AttributeProto``'s value (``onnx.helper.get_attribute_value`` for the attribute types a
    controller network's nodes carry)."""
    kind = a.type
    if kind == 1:
        return a.f
    if kind == 2:
        return a.i
    if kind == 3:
        return a.s
    if kind == 4:
        return a.t
    if kind == 6:
        return list(a.floats)
    if kind == 7:
        return list(a.ints)
    if kind == 8:
        return list(a.strings)
    raise ControllerError(f"attribute {a.name!r} is of type {kind}, not one a controller network's operators take")


def _protobuf_classes():
    """ONNX's generated protobuf module, loaded from the installed package without importing the package."""
    import importlib.util
    import sys

    name = "_vitl_onnx_ml_pb2"
    if name not in sys.modules:
        found = importlib.util.find_spec("onnx")
        if found is None or not found.submodule_search_locations:
            raise ControllerError("reading an ONNX file needs the onnx package (pip install onnx)")
        spec = importlib.util.spec_from_file_location(name, Path(found.submodule_search_locations[0]) / "onnx_ml_pb2.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        sys.modules[name] = module
    return sys.modules[name]


class _Signal:
    """The network applied to the input so far: finished ``layers``, a pending affine map ``(A, c)``, and its shape.

    ``shape`` is the tensor's shape for one sample (batch dimensions of size 1); its
    ``n`` entries, in C order, are the values the layers act on."""

    def __init__(self, shape: tuple[int, ...]):
        self.shape = shape
        self.layers: list = []
        self.A = np.eye(self.n)
        self.c = np.zeros(self.n)
        self.pending = False

    @property
    def n(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))

    def affine(self, M: np.ndarray, d: np.ndarray, shape: tuple[int, ...]) -> None:
        """``z <- M z + d``, the result of per-sample shape ``shape``."""
        self.A, self.c = M @ self.A, M @ self.c + d
        self.shape, self.pending = shape, True

    def scale(self, k: np.ndarray) -> None:
        """``z <- diag(k) z``."""
        self.A, self.c, self.pending = k[:, None] * self.A, k * self.c, True

    def divide(self, k: np.ndarray) -> None:
        """``z <- diag(1/k) z`` (divided, not multiplied by a rounded reciprocal)."""
        self.A, self.c, self.pending = self.A / k[:, None], self.c / k, True

    def shift(self, d: np.ndarray, sign: float = 1.0) -> None:
        """``z <- sign z + d``."""
        if sign < 0:
            self.A, self.c = -self.A, -self.c
        self.c, self.pending = self.c + d, True

    def activate(self, act: str) -> None:
        self.layers.append((self.A, self.c, act))
        self.A, self.c, self.pending = np.eye(self.n), np.zeros(self.n), False

    def controller(self) -> MLPController:
        if self.pending or not self.layers:
            self.activate("linear")
        return MLPController(self.layers)


def _attrs(node) -> dict:
    return {a.name: _attribute(a) for a in node.attribute}


def _node_name(node) -> str:
    return f"{node.op_type} node {node.name or '(unnamed)'!r}"


def _constant_of(node) -> np.ndarray:
    a = _attrs(node)
    if "value" in a:
        return _to_array(a["value"])
    for key in ("value_float", "value_floats", "value_int", "value_ints"):
        if key in a:
            return np.asarray(a[key])
    raise ControllerError(f"{_node_name(node)} holds no numeric value (attributes: {', '.join(a) or 'none'})")


def _fold(node, args: list, attrs: dict) -> np.ndarray:
    """``node`` applied to constants ``args`` (numpy)."""
    op = node.op_type
    if op == "Identity":
        return args[0]
    if op in ("Add", "Sub", "Mul", "Div", "MatMul"):
        a, b = (np.asarray(x, dtype=float) for x in args)
        return {"Add": np.add, "Sub": np.subtract, "Mul": np.multiply, "Div": np.divide, "MatMul": np.matmul}[op](a, b)
    if op == "Reshape":
        return np.reshape(args[0], _resolve_reshape(np.shape(args[0]), args[1], attrs, node))
    if op == "Flatten":
        x = np.asarray(args[0])
        axis = attrs.get("axis", 1) % max(x.ndim, 1)
        return x.reshape(int(np.prod(x.shape[:axis], dtype=np.int64)), -1)
    if op in _ACTIVATIONS:
        from ..controllers import ACTIVATIONS

        return ACTIVATIONS[_ACTIVATIONS[op]][0](np.asarray(args[0], dtype=float))
    raise ControllerError(f"unsupported operator {op!r} ({_node_name(node)}) in a controller network")


def _resolve_reshape(shape: tuple, target, attrs: dict, node) -> tuple[int, ...]:
    """The shape ``Reshape`` makes of ``shape``: 0 copies a dimension (unless ``allowzero``), -1 is inferred."""
    t = [int(v) for v in np.asarray(target).reshape(-1)]
    out = [shape[i] if v == 0 and not attrs.get("allowzero", 0) and i < len(shape) else v for i, v in enumerate(t)]
    total = int(np.prod(shape, dtype=np.int64))
    if out.count(-1) > 1 or any(v < -1 for v in out):
        raise ControllerError(f"{_node_name(node)}: bad target shape {t}")
    if -1 in out:
        rest = int(np.prod([v for v in out if v != -1], dtype=np.int64))
        if rest == 0 or total % rest:
            raise ControllerError(f"{_node_name(node)} cannot reshape {list(shape)} to {t}")
        out[out.index(-1)] = total // rest
    if int(np.prod(out, dtype=np.int64)) != total:
        raise ControllerError(f"{_node_name(node)} cannot reshape {list(shape)} to {t}")
    return tuple(out)


def _broadcast(k: np.ndarray, sig: _Signal, node, attrs: dict) -> np.ndarray:
    """Constant ``k`` broadcast to the signal's shape, flattened (an error if it would change the signal's shape)."""
    k = np.asarray(k, dtype=float)
    full = sig.shape
    if attrs.get("broadcast") and "axis" in attrs and k.ndim and full:  # opset < 7: align k at ``axis``
        k = k.reshape(k.shape + (1,) * (len(full) - int(attrs["axis"]) % len(full) - k.ndim))
    try:
        ok = np.broadcast_shapes(full, k.shape) == full
    except ValueError:
        ok = False
    if not ok:
        raise ControllerError(f"{_node_name(node)}: a constant of shape {list(k.shape)} does not fit the values of shape {list(full)}")
    return np.broadcast_to(k, full).reshape(-1).copy()


def _row(shape: tuple[int, ...]) -> bool:
    """Whether a tensor of this shape is one row of values (every dimension but the last is 1)."""
    return len(shape) >= 1 and all(d == 1 for d in shape[:-1])


def _column(shape: tuple[int, ...]) -> bool:
    """Whether a tensor of this shape is one column of values (a vector, or (n, 1))."""
    return len(shape) == 1 or (len(shape) == 2 and shape[1] == 1)


def _apply(node, sig: _Signal, args: list, where: int, attrs: dict) -> None:
    """Apply ``node`` to the signal (its input number ``where``); ``args`` holds the constant inputs (``None`` at ``where``)."""
    op = node.op_type
    name = _node_name(node)
    if (op in _ACTIVATIONS or op in _SHAPE_OPS) and where != 0:
        raise ControllerError(f"{name} takes the network's values as its input {where}, not its data")
    if op in _ACTIVATIONS:
        sig.activate(_ACTIVATIONS[op])
    elif op == "Identity":
        pass
    elif op == "Flatten":
        axis = int(attrs.get("axis", 1))
        axis = axis + len(sig.shape) if axis < 0 else axis
        sig.shape = (int(np.prod(sig.shape[:axis], dtype=np.int64)), int(np.prod(sig.shape[axis:], dtype=np.int64)))
    elif op == "Reshape":
        sig.shape = _resolve_reshape(sig.shape, args[1], attrs, node)
    elif op in ("Add", "Sub") and where in (0, 1):
        k = _broadcast(args[1 - where], sig, node, attrs)
        if op == "Add":
            sig.shift(k)
        elif where == 0:
            sig.shift(-k)
        else:
            sig.shift(k, sign=-1.0)
    elif op == "Mul":
        sig.scale(_broadcast(args[1 - where], sig, node, attrs))
    elif op == "Div" and where == 0:
        k = _broadcast(args[1], sig, node, attrs)
        if np.any(k == 0):
            raise ControllerError(f"{name} divides by zero")
        sig.divide(k)
    elif op == "Div":
        raise ControllerError(f"{name} divides a constant by the network's values: not an affine map")
    elif op == "MatMul":
        W = np.asarray(args[1 - where], dtype=float)
        if where == 0 and W.ndim == 2 and W.shape[0] == sig.shape[-1] and _row(sig.shape):  # x W
            sig.affine(W.T, np.zeros(W.shape[1]), sig.shape[:-1] + (W.shape[1],))
        elif where == 1 and W.ndim == 2 and W.shape[1] == sig.shape[0] and _column(sig.shape):  # W x
            sig.affine(W, np.zeros(W.shape[0]), (W.shape[0],) + sig.shape[1:])
        else:
            raise ControllerError(f"{name}: a {list(W.shape)} matrix times values of shape {list(sig.shape)} is not a dense layer")
    elif op == "Gemm":
        _gemm(node, sig, args, where, attrs)
    elif op == "Conv" and where == 0:
        _dense_conv(node, sig, args, attrs)
    else:
        raise ControllerError(f"{name} applies its operator to the network's values in a way that is not read")


def _gemm(node, sig: _Signal, args: list, where: int, attrs: dict) -> None:
    """``Y = alpha op(A) op(B) + beta C`` with the signal a row (as ``A``) or a column (as ``B``)."""
    name = _node_name(node)
    alpha, beta = float(attrs.get("alpha", 1.0)), float(attrs.get("beta", 1.0))
    tA, tB = bool(attrs.get("transA", 0)), bool(attrs.get("transB", 0))
    shape = sig.shape
    if where == 0:  # op(A) must be a row (1, n); MATLAB's exports hand Gemm a (1, 1, 1, n) tensor: also a row
        row = (shape[::-1] if tA else shape) if len(shape) == 2 else (shape if not tA else ())
        B = np.asarray(args[1], dtype=float)
        M = (B.T if tB else B).T  # (k, n)
        out = (1, M.shape[0]) if M.ndim == 2 else None
    elif where == 1:  # op(B) must be a column (n, 1)
        col = (shape[::-1] if tB else shape) if len(shape) == 2 else ()
        A = np.asarray(args[0], dtype=float)
        M = A.T if tA else A  # (k, n)
        out = (M.shape[0], 1) if M.ndim == 2 else None
    else:
        raise ControllerError(f"{name} takes the network's values as its bias C: not a dense layer")
    fits = out is not None and M.shape[1] == sig.n and (_row(row) if where == 0 else len(col) == 2 and col[1] == 1)
    if not fits:
        raise ControllerError(
            f"{name} (transA={int(tA)}, transB={int(tB)}) with values of shape {list(shape)} as its "
            f"{'first' if where == 0 else 'second'} operand and a {list(M.shape)} constant is not a dense layer"
        )
    k = M.shape[0]
    C = np.zeros(out) if len(args) < 3 or args[2] is None else np.asarray(args[2], dtype=float)
    try:
        C = np.broadcast_to(C, out).reshape(-1)
    except ValueError:
        raise ControllerError(f"{name}: a bias of shape {list(C.shape)} does not fit the {k} outputs") from None
    sig.affine(alpha * M, beta * C, out)


def _dense_conv(node, sig: _Signal, args: list, attrs: dict) -> None:
    """A convolution whose kernel covers the whole input: the dense layer of the flattened kernel."""
    name = _node_name(node)
    K = np.asarray(args[1], dtype=float)
    spatial = sig.shape[2:]
    dense = (
        len(sig.shape) >= 3
        and sig.shape[0] == 1
        and K.ndim == len(sig.shape)
        and K.shape[1] == sig.shape[1]
        and tuple(K.shape[2:]) == tuple(spatial)
        and int(attrs.get("group", 1)) == 1
        and not any(attrs.get("pads", ()))
        and all(d == 1 for d in attrs.get("dilations", ()))
        and attrs.get("auto_pad", b"NOTSET") in (b"NOTSET", b"VALID", "NOTSET", "VALID")
    )
    if not dense:
        raise ControllerError(
            f"unsupported operator 'Conv' ({name}): a kernel of shape {list(K.shape)} over values of shape "
            f"{list(sig.shape)} is a convolution, not a dense layer"
        )
    out = K.shape[0]
    b = np.zeros(out) if len(args) < 3 or args[2] is None else np.asarray(args[2], dtype=float).reshape(-1)
    sig.affine(K.reshape(out, -1), b, (1, out) + (1,) * len(spatial))


def _input_shape(value_info) -> tuple[int, ...]:
    """The input's shape for one sample: a symbolic first (batch) dimension is 1; every other size must be known."""
    t = value_info.type.tensor_type
    dims = [d.dim_value if d.HasField("dim_value") else None for d in t.shape.dim]
    if not dims:
        raise ControllerError(f"the input {value_info.name!r} has no shape")
    if dims[0] is None and len(dims) > 1:
        dims[0] = 1
    if any(d is None or d < 1 for d in dims):
        raise ControllerError(f"the input {value_info.name!r} has an unknown size ({dims})")
    return tuple(dims)


def _topological(nodes, available: set[str]) -> list:
    """``nodes`` ordered so that each comes after the producers of its inputs."""
    done = set(available)
    order, rest = [], list(nodes)
    while rest:
        ready = [nd for nd in rest if all(i == "" or i in done for i in nd.input)]
        if not ready:
            nd = rest[0]
            missing = next(i for i in nd.input if i and i not in done)
            raise ControllerError(f"{_node_name(nd)} reads tensor {missing!r}, which nothing before it produces")
        for nd in ready:
            done.update(nd.output)
        order += ready
        rest = [nd for nd in rest if all(nd is not r for r in ready)]
    return order


def controller_from_model(model) -> MLPController:
    """The :class:`MLPController` an ONNX ``ModelProto`` computes (see the module docstring)."""
    g = model.graph
    consts: dict[str, np.ndarray] = {t.name: _to_array(t) for t in g.initializer}
    inputs = [v for v in g.input if v.name not in consts]
    if len(inputs) != 1 or len(g.output) != 1:
        raise ControllerError(
            f"a controller network has one input and one output; this graph has {len(inputs)} and {len(g.output)}"
        )
    x = inputs[0]
    sig = _Signal(_input_shape(x))
    live = x.name  # the tensor that holds the signal
    for node in _topological(g.node, set(consts) | {x.name}):
        if node.domain not in ("", "ai.onnx"):
            raise ControllerError(f"unsupported operator {node.op_type!r} of domain {node.domain!r} ({_node_name(node)})")
        attrs = _attrs(node)
        if node.op_type == "Constant":
            consts[node.output[0]] = _constant_of(node)
            continue
        ins = list(node.input)
        where = [i for i, name in enumerate(ins) if name and name not in consts]
        if not where:
            consts[node.output[0]] = _fold(node, [consts.get(n) for n in ins], attrs)
            continue
        for i in where:
            if ins[i] != live:
                raise ControllerError(
                    f"{_node_name(node)} reads {ins[i]!r}, an earlier value of the network: the graph branches (only chains of layers are read)"
                )
        if len(where) > 1:
            raise ControllerError(f"{_node_name(node)} combines the network's values with themselves: not a chain of layers")
        if node.op_type not in _ACTIVATIONS and node.op_type not in _SHAPE_OPS and node.op_type not in _AFFINE_OPS:
            raise ControllerError(f"unsupported operator {node.op_type!r} ({_node_name(node)}) in a controller network")
        _apply(node, sig, [None if i == where[0] else consts.get(n) for i, n in enumerate(ins)], where[0], attrs)
        live = node.output[0]
    if g.output[0].name != live:
        raise ControllerError(f"the graph's output {g.output[0].name!r} is not the end of the chain from its input")
    return sig.controller()


def read(path: Path) -> MLPController:
    pb = _protobuf_classes()
    try:
        model = pb.ModelProto()
        model.ParseFromString(Path(path).read_bytes())
        tensors = list(model.graph.initializer) + [a.t for n in model.graph.node for a in n.attribute if a.type == 4]
        if any(t.data_location == _EXTERNAL for t in tensors):
            import onnx  # its loader brings the external data in

            model = onnx.load(str(path))
    except Exception as exc:  # protobuf's DecodeError, external-data errors, ...
        raise ControllerError(f"not a readable ONNX model ({type(exc).__name__}: {exc})".replace("\n", " ")) from exc
    if not model.graph.node and not model.graph.input:
        raise ControllerError("not an ONNX model with a graph (no nodes, no inputs)")
    return controller_from_model(model)


def _layers_of(controller: Controller) -> list:
    if isinstance(controller, LinearController):
        return [(controller.K, controller.b, "linear")]
    if isinstance(controller, MLPController):
        return list(controller.layers)
    raise ControllerError(
        f"the onnx format holds one network; a {type(controller).__name__} cannot be written (write it as JSON)"
    )


def model_of(controller: Controller):
    """The ONNX ``ModelProto`` of a network (or affine) controller: Gemm + activation nodes, float64 weights."""
    from onnx import TensorProto, checker, helper, numpy_helper

    layers = _layers_of(controller)
    nodes, inits = [], []
    h = "x"
    for k, (W, b, act) in enumerate(layers):
        inits += [numpy_helper.from_array(np.asarray(W, dtype=np.float64), f"W{k}"),
                  numpy_helper.from_array(np.asarray(b, dtype=np.float64), f"b{k}")]
        last = k == len(layers) - 1
        z = "u" if last and act == "linear" else f"z{k}"
        nodes.append(helper.make_node("Gemm", [h, f"W{k}", f"b{k}"], [z], name=f"layer{k}", transB=1))
        h = z
        if act != "linear":
            h = "u" if last else f"h{k}"
            nodes.append(helper.make_node(_ONNX_OF[act], [z], [h], name=f"{act}{k}"))
    graph = helper.make_graph(
        nodes, "vitl_controller",
        [helper.make_tensor_value_info("x", TensorProto.DOUBLE, ["N", controller.n])],
        [helper.make_tensor_value_info("u", TensorProto.DOUBLE, ["N", controller.m])],
        initializer=inits,
    )
    model = helper.make_model(graph, producer_name="vitl", opset_imports=[helper.make_opsetid("", WRITE_OPSET)])
    model.ir_version = 7  # readable by runtimes a few years old
    model.doc_string = controller.describe()
    checker.check_model(model)
    return model


def write(controller: Controller, path: Path) -> None:
    import onnx

    onnx.save(model_of(controller), str(path))


FORMAT = ControllerFormat("onnx", (".onnx",), read, write, sniff=None)
