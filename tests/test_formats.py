"""Controller file formats: ONNX (read and write), .nnet (read), ``vitl convert``, bad files."""

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from onnx import TensorProto, helper, numpy_helper
from onnx.reference import ReferenceEvaluator

from engine.controllers import ControllerError, LinearController, MLPController, SwitchedController
from engine.formats import FORMATS, read_controller, write_controller
from vitl_viz.cli import main

ROOT = Path(__file__).resolve().parents[1]
ARCH = ROOT.parent / "shared" / "benchmarks" / "arch-comp-2025"
if not ARCH.is_dir():
    ARCH = Path("/work/shared/benchmarks/arch-comp-2025")


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def torch_net(sizes, acts, seed=0, bias=True):
    torch.manual_seed(seed)
    mods = []
    for (i, o), a in zip(zip(sizes[:-1], sizes[1:]), acts):
        mods.append(torch.nn.Linear(i, o, bias=bias))
        if a is not None:
            mods.append(a())
    return torch.nn.Sequential(*mods).double()


def torch_export(module, n, path):
    """The ONNX file torch itself writes (float64), an independent writer."""
    torch.onnx.export(module, (torch.zeros(1, n, dtype=torch.float64),), str(path), dynamo=False,
                      input_names=["x"], output_names=["u"], dynamic_axes={"x": {0: "N"}, "u": {0: "N"}})


def in_double(model):
    """``model`` with every float tensor (initializers, Constant nodes, the input and output) in float64."""
    m = onnx.ModelProto()
    m.CopyFrom(model)
    g = m.graph
    for t in list(g.initializer):
        if t.data_type in (TensorProto.FLOAT, TensorProto.FLOAT16):
            t.CopyFrom(numpy_helper.from_array(numpy_helper.to_array(t).astype(np.float64), t.name))
    for nd in g.node:
        for a in nd.attribute:
            if a.type == onnx.AttributeProto.TENSOR and a.t.data_type == TensorProto.FLOAT:
                a.t.CopyFrom(numpy_helper.from_array(numpy_helper.to_array(a.t).astype(np.float64)))
            elif nd.op_type == "Constant" and a.name in ("value_float", "value_floats"):
                value = np.asarray(helper.get_attribute_value(a), dtype=np.float64)
                a.CopyFrom(helper.make_attribute("value", numpy_helper.from_array(value)))
    for v in list(g.input) + list(g.output):
        if v.type.tensor_type.elem_type == TensorProto.FLOAT:
            v.type.tensor_type.elem_type = TensorProto.DOUBLE
    return m


def reference(model, X):
    """``model`` evaluated by onnx's own ReferenceEvaluator, one sample at a time, in float64."""
    m = in_double(model)
    inits = {t.name for t in m.graph.initializer}
    x = next(v for v in m.graph.input if v.name not in inits)
    dims = [d.dim_value if d.HasField("dim_value") else 1 for d in x.type.tensor_type.shape.dim]
    ev = ReferenceEvaluator(m)
    return np.array([np.asarray(ev.run(None, {x.name: row.reshape(dims)})[0]).reshape(-1) for row in X])


# ------------------------------------------------------------------ round trips


def test_torch_network_round_trips_through_json_and_onnx(tmp_path):
    net = torch_net((3, 8, 8, 2), (torch.nn.Tanh, torch.nn.ReLU, torch.nn.Sigmoid))
    ctrl = MLPController.from_torch(net)
    X = np.random.default_rng(1).uniform(-3, 3, (200, 3))
    with torch.no_grad():
        expect = net(torch.as_tensor(X)).numpy()
    write_controller(ctrl, tmp_path / "net.json")
    write_controller(ctrl, tmp_path / "net.onnx")
    torch_export(net, 3, tmp_path / "torch.onnx")
    for name in ("net.json", "net.onnx", "torch.onnx"):
        back = read_controller(tmp_path / name)
        assert isinstance(back, MLPController) and [a for _, _, a in back.layers] == ["tanh", "relu", "sigmoid"]
        np.testing.assert_allclose(back(X), expect, rtol=0, atol=1e-12)
        for (W, b, _), (W2, b2, _) in zip(ctrl.layers, back.layers):  # float64 in every file: the same numbers
            assert np.array_equal(W, W2) and np.array_equal(b, b2)
    # our ONNX file evaluated by onnx's reference evaluator, not by our reader
    np.testing.assert_allclose(reference(onnx.load(tmp_path / "net.onnx"), X), expect, rtol=0, atol=1e-12)


def test_onnx_flowpipe_equals_the_json_flowpipe(tmp_path):
    from engine.reach import verify
    from scenes import get_scene

    sc = get_scene("oscillator")
    net = torch_net((2, 2, 1), (torch.nn.ReLU, torch.nn.Tanh), seed=0, bias=False)
    ctrl = MLPController.from_torch(net)
    write_controller(ctrl, tmp_path / "c.json")
    write_controller(ctrl, tmp_path / "c.onnx")
    torch_export(net, 2, tmp_path / "t.onnx")
    results = [verify(sc.problem, read_controller(tmp_path / f), sc.verify_options) for f in ("c.json", "c.onnx", "t.onnx")]
    ref = results[0]
    assert ref.flowpipe.horizon > 0
    for res in results[1:]:
        assert res.verdict.kind == ref.verdict.kind and res.verdict.reason == ref.verdict.reason
        assert res.flowpipe.horizon == ref.flowpipe.horizon
        for P, Q in zip(res.flowpipe.time_point_sets + res.flowpipe.time_interval_sets,
                        ref.flowpipe.time_point_sets + ref.flowpipe.time_interval_sets):
            np.testing.assert_allclose(P.points, Q.points, rtol=0, atol=1e-12)
        np.testing.assert_allclose(res.flowpipe.controls, ref.flowpipe.controls, rtol=0, atol=1e-12)


def test_cli_verify_takes_an_onnx_controller(capsys, tmp_path):
    net = torch_net((2, 2, 1), (torch.nn.ReLU, torch.nn.Tanh), seed=3, bias=False)
    ctrl = MLPController.from_torch(net)
    write_controller(ctrl, tmp_path / "net.onnx")
    write_controller(ctrl, tmp_path / "net.json")
    code, out, err = run(capsys, "verify", "oscillator", "--controller", tmp_path / "net.onnx", "--json")
    code_j, out_j, _ = run(capsys, "verify", "oscillator", "--controller", tmp_path / "net.json", "--json")
    assert err == "" and code in (0, 1) and code == code_j
    obj, obj_j = json.loads(out), json.loads(out_j)
    assert obj["verdict"] == obj_j["verdict"] and len(obj["time_point_sets"]) == len(obj_j["time_point_sets"]) > 1
    np.testing.assert_allclose(np.asarray(obj["time_point_sets"][-1]), np.asarray(obj_j["time_point_sets"][-1]), atol=1e-12)


def test_linear_controller_written_as_onnx_and_switched_refused(tmp_path):
    lin = LinearController([[0.5, -2.0], [1.0, 0.25]], [0.1, -0.3])
    write_controller(lin, tmp_path / "lin.onnx")
    X = np.random.default_rng(0).normal(size=(50, 2))
    np.testing.assert_allclose(reference(onnx.load(tmp_path / "lin.onnx"), X), lin(X), atol=1e-14)
    back = read_controller(tmp_path / "lin.onnx")
    assert [a for _, _, a in back.layers] == ["linear"] and np.array_equal(back.layers[0][0], lin.K)
    sw = SwitchedController(lin, lin, 3)
    with pytest.raises(ControllerError, match="SwitchedController cannot be written"):
        write_controller(sw, tmp_path / "sw.onnx")


# ------------------------------------------------------------ ONNX operators


def _model(nodes, inits, n, m, in_dims=None, out_dims=None, opset=13):
    graph = helper.make_graph(
        nodes, "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, in_dims or ["N", n])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, out_dims or ["N", m])],
        initializer=[numpy_helper.from_array(v if v.dtype.kind in "iu" else v.astype(np.float32), k)
                     for k, v in ((k, np.asarray(v)) for k, v in inits.items())],
    )
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])


def _save(model, path):
    onnx.save(model, str(path))
    return path


def test_onnx_scaling_shapes_and_constants_fold_into_layers(tmp_path):
    """Input normalisation, MatMul + Add, Gemm with alpha/beta/transB = 0, shape ops, Constant nodes, output scaling."""
    rng = np.random.default_rng(4)
    f32 = lambda *s: rng.normal(size=s).astype(np.float32)  # noqa: E731
    inits = {"mean": f32(3), "std": np.abs(f32(1, 3)) + 0.5, "W1": f32(3, 5), "b1": f32(5),
             "W2": f32(5, 4), "b2": f32(4), "W3": f32(4, 2), "shift": f32(2), "shape": np.array([-1, 2], dtype=np.int64)}
    nodes = [
        helper.make_node("Sub", ["x", "mean"], ["xs"], name="center"),
        helper.make_node("Div", ["xs", "std"], ["xn"], name="normalise"),
        helper.make_node("MatMul", ["xn", "W1"], ["z1"], name="mm1"),
        helper.make_node("Add", ["z1", "b1"], ["z1b"], name="add1"),
        helper.make_node("Relu", ["z1b"], ["h1"], name="relu1"),
        helper.make_node("Identity", ["h1"], ["h1i"], name="id"),
        helper.make_node("Gemm", ["h1i", "W2", "b2"], ["z2"], name="gemm2", alpha=0.5, beta=2.0, transB=0),
        helper.make_node("Tanh", ["z2"], ["h2"], name="tanh2"),
        helper.make_node("Flatten", ["h2"], ["h2f"], name="flat"),
        helper.make_node("MatMul", ["h2f", "W3"], ["z3"], name="mm3"),
        helper.make_node("Constant", [], ["three"], name="c3", value=numpy_helper.from_array(np.array([3.0], dtype=np.float32))),
        helper.make_node("Constant", [], ["ten"], name="c10", value_float=10.0),
        helper.make_node("Mul", ["three", "z3"], ["z3s"], name="scale"),
        helper.make_node("Sub", ["ten", "z3s"], ["z3t"], name="flip"),
        helper.make_node("Add", ["z3t", "shift"], ["z3u"], name="shift_out"),
        helper.make_node("Reshape", ["z3u", "shape"], ["y"], name="reshape"),
    ]
    path = _save(_model(nodes, inits, 3, 2), tmp_path / "ops.onnx")
    model = onnx.load(path)
    ctrl = read_controller(path)
    assert [a for _, _, a in ctrl.layers] == ["relu", "tanh", "linear"]  # scaling folded into the adjacent layers
    assert ctrl.describe().startswith("3-5-4-2 network")
    X = rng.uniform(-2, 2, (100, 3))
    np.testing.assert_allclose(ctrl(X), reference(model, X), rtol=1e-12, atol=1e-12)


def test_onnx_operators_that_are_not_a_dense_chain_are_refused(tmp_path):
    W = np.ones((2, 2), dtype=np.float32)
    cases = {
        "softmax": ([helper.make_node("MatMul", ["x", "W"], ["z"], name="mm"),
                     helper.make_node("Softmax", ["z"], ["y"], name="probs")], "'Softmax'.*'probs'"),
        "branch": ([helper.make_node("Relu", ["x"], ["h"], name="r"),
                    helper.make_node("Add", ["x", "h"], ["y"], name="residual")], "Add node 'residual'.*branches"),
        "transA": ([helper.make_node("Gemm", ["x", "W"], ["y"], name="g", transA=1)], "Gemm node 'g' \\(transA=1.*not a dense"),
        "left": ([helper.make_node("MatMul", ["W", "x"], ["y"], name="wx")], "MatMul node 'wx'.*not a dense layer"),
        "const_div": ([helper.make_node("Div", ["W", "x"], ["y"], name="inv")], "Div node 'inv'.*not an affine"),
    }
    for key, (nodes, pattern) in cases.items():
        path = _save(_model(nodes, {"W": W}, 2, 2), tmp_path / f"{key}.onnx")
        with pytest.raises(ControllerError, match=pattern):
            read_controller(path)


def test_gemm_and_matmul_on_a_column_and_transposed(tmp_path):
    """transA / transB: the network's values as a column (3, 1) on either side of Gemm and MatMul."""
    rng = np.random.default_rng(8)
    W1, b1 = rng.normal(size=(4, 3)), rng.normal(size=(4, 1))
    W2, W3, b3 = rng.normal(size=(4, 5)), rng.normal(size=(2, 5)), rng.normal(size=(1, 2))
    nodes = [
        helper.make_node("Gemm", ["W1", "x", "b1"], ["z1"], name="col", alpha=2.0),       # (4,3)(3,1) + (4,1)
        helper.make_node("Tanh", ["z1"], ["h1"], name="t1"),
        helper.make_node("Gemm", ["h1", "W2"], ["z2"], name="rowT", transA=1),            # (1,4)(4,5)
        helper.make_node("Relu", ["z2"], ["h2"], name="r2"),
        helper.make_node("Gemm", ["h2", "W3", "b3"], ["z3"], name="rowTB", transB=1, beta=-1.0),  # (1,5)(5,2)
        helper.make_node("Transpose", ["z3"], ["y"], name="tr"),
    ]
    model = _model(nodes[:-1], {"W1": W1, "b1": b1, "W2": W2, "W3": W3, "b3": b3}, 3, 2, in_dims=[3, 1], out_dims=[1, 2])
    model.graph.output[0].name = "z3"
    ctrl = read_controller(_save(model, tmp_path / "col.onnx"))
    assert ctrl.describe().startswith("3-4-5-2 network (tanh, relu, linear)")
    X = rng.uniform(-2, 2, (50, 3))
    np.testing.assert_allclose(ctrl(X), reference(model, X), rtol=1e-12, atol=1e-12)
    # W x with the values a column
    model = _model([helper.make_node("MatMul", ["W1", "x"], ["y"], name="wx")], {"W1": W1}, 3, 4, in_dims=[3, 1], out_dims=[4, 1])
    ctrl = read_controller(_save(model, tmp_path / "wx.onnx"))
    np.testing.assert_allclose(ctrl(X), reference(model, X), rtol=1e-12, atol=1e-12)
    with pytest.raises(ControllerError, match="'Transpose' \\(Transpose node 'tr'\\)"):
        bad = _model(nodes, {"W1": W1, "b1": b1, "W2": W2, "W3": W3, "b3": b3}, 3, 2, in_dims=[3, 1], out_dims=[2, 1])
        read_controller(_save(bad, tmp_path / "tr.onnx"))


def conv_model():
    """A real 2-D convolution (3x3 kernel over a 5x5 image): no dense layer."""
    K = np.ones((1, 1, 3, 3), dtype=np.float32)
    nodes = [helper.make_node("Conv", ["x", "K"], ["c"], name="conv1", kernel_shape=[3, 3]),
             helper.make_node("Flatten", ["c"], ["y"], name="flat")]
    return _model(nodes, {"K": K}, 25, 9, in_dims=[1, 1, 5, 5], out_dims=[1, 9])


def test_convolution_refused_dense_conv_read(tmp_path):
    with pytest.raises(ControllerError, match="unsupported operator 'Conv' \\(Conv node 'conv1'\\)"):
        read_controller(_save(conv_model(), tmp_path / "conv.onnx"))
    # a kernel covering its whole input (MATLAB's fully connected export) is a dense layer
    K = np.random.default_rng(0).normal(size=(4, 1, 1, 3)).astype(np.float32)
    nodes = [helper.make_node("Conv", ["x", "K", "b"], ["c"], name="fc", kernel_shape=[1, 3]),
             helper.make_node("Relu", ["c"], ["r"], name="relu"),
             helper.make_node("Flatten", ["r"], ["y"], name="flat")]
    model = _model(nodes, {"K": K, "b": np.arange(4, dtype=np.float32)}, 3, 4, in_dims=[1, 1, 1, 3], out_dims=[1, 4])
    ctrl = read_controller(_save(model, tmp_path / "fc.onnx"))
    X = np.random.default_rng(1).normal(size=(30, 3))
    np.testing.assert_allclose(ctrl(X), reference(model, X), rtol=1e-12, atol=1e-12)


# ------------------------------------------------------- the ARCH-COMP networks

ARCH_ONNX = {
    "ACC/controller_5_20.onnx": "5-20-20-20-20-20-1 network (relu, relu, relu, relu, relu, linear)",
    "Airplane/controller_airplane.onnx": "12-100-100-20-6 network (relu, relu, relu, linear)",
    "Attitude-Control/attitude_control_3_64_torch.onnx": "6-64-64-64-3 network (sigmoid, sigmoid, sigmoid, linear)",
    "Attitude-Control/model.onnx": "6-64-64-64-3 network (sigmoid, sigmoid, sigmoid, linear)",
    "Benchmark10-Unicycle/controllerB.onnx": "4-500-2 network (relu, relu)",
    "Benchmark9-Tora/controllerTora.onnx": "4-100-100-100-1 network (relu, relu, relu, relu)",
    "CartPole/model.onnx": "4-64-64-1 network (tanh, tanh, tanh)",
    "Docking/model.onnx": "4-256-256-2 network (tanh, tanh, tanh)",
    "Double_Pendulum/controller_double_pendulum_less_robust.onnx": "4-25-25-2 network (relu, relu, linear)",
    "Double_Pendulum/controller_double_pendulum_more_robust.onnx": "4-25-25-2 network (relu, relu, linear)",
    "NAV/networks/nn-nav-point.onnx": "4-64-32-2 network (relu, relu, tanh)",
    "NAV/networks/nn-nav-set.onnx": "4-64-32-2 network (relu, relu, tanh)",
    "QUAD/model.onnx": "12-64-64-64-3 network (sigmoid, sigmoid, sigmoid, linear)",
    "QUAD/quad_controller_3_64_torch.onnx": "12-64-64-64-3 network (sigmoid, sigmoid, sigmoid, linear)",
    "Single_Pendulum/controller_single_pendulum.onnx": "2-25-25-1 network (relu, relu, linear)",
    # VCAS: nine advisory networks, one for each previous advisory
    **{f"VCAS/onnx_networks/VertCAS_noResp_pra0{i}_v9_20HU_200.onnx":
       "3-20-20-20-20-20-9 network (relu, relu, relu, relu, relu, linear)" for i in range(1, 10)},
}

needs_arch = pytest.mark.skipif(not ARCH.is_dir(), reason="the shared ARCH-COMP benchmarks are not here")


@needs_arch
def test_every_arch_onnx_network_is_listed():
    assert sorted(str(p.relative_to(ARCH)) for p in ARCH.rglob("*.onnx")) == sorted(ARCH_ONNX)


@needs_arch
@pytest.mark.parametrize("name", sorted(ARCH_ONNX))
def test_arch_onnx_network_matches_the_reference_evaluator(name):
    ctrl = read_controller(ARCH / name)
    assert ctrl.describe().startswith(ARCH_ONNX[name])
    X = np.random.default_rng(7).uniform(-2, 2, (40, ctrl.n))
    ref = reference(onnx.load(ARCH / name), X)
    np.testing.assert_allclose(ctrl(X), ref, rtol=1e-6, atol=1e-9 * np.abs(ref).max())


@needs_arch
@pytest.mark.parametrize("stem", ["Airplane/controller_airplane", "Double_Pendulum/controller_double_pendulum_less_robust",
                                  "Double_Pendulum/controller_double_pendulum_more_robust",
                                  "Single_Pendulum/controller_single_pendulum"])
def test_nnet_is_its_onnx_twin_rounded_to_five_decimals(stem):
    """The shipped .nnet files hold the ONNX networks' weights rounded to 5 decimals (and placeholder normalisation)."""
    a, b = read_controller(ARCH / f"{stem}.nnet"), read_controller(ARCH / f"{stem}.onnx")
    assert a.describe() == b.describe()
    for (W, c, act), (W2, c2, act2) in zip(a.layers, b.layers):
        assert act == act2
        np.testing.assert_allclose(W, np.round(W2, 5), rtol=0, atol=1e-12)
        np.testing.assert_allclose(c, np.round(c2, 5), rtol=0, atol=1e-12)
    X = np.random.default_rng(0).uniform(-1, 1, (200, a.n))
    scale = np.abs(b(X)).max()
    assert np.abs(a(X) - b(X)).max() <= 1e-3 * scale  # the rounding's effect on the outputs


# ------------------------------------------------------------------- .nnet


def write_nnet(path, layers, lo, hi, mu, r, sizes_line=None):
    sizes = [layers[0][0].shape[1]] + [W.shape[0] for W, _ in layers]
    lines = ["// a test network", "// second comment", f"{len(layers)},{sizes[0]},{sizes[-1]},{max(sizes)},",
             sizes_line or ",".join(map(str, sizes)) + ",", "0"]
    lines += [",".join(repr(float(v)) for v in vec) + "," for vec in (lo, hi, mu, r)]
    for W, b in layers:
        lines += [", ".join(repr(float(v)) for v in row) for row in W] + [repr(float(v)) for v in b]
    Path(path).write_text("\n".join(lines) + "\n")
    return path


def nnet_reference(X, layers, lo, hi, mu, r):
    """The NNet definition: clip to [lo, hi], normalise, ReLU hidden layers, linear output, scale back."""
    n = len(lo)
    z = (np.clip(X, lo, hi) - mu[:n]) / r[:n]
    for k, (W, b) in enumerate(layers):
        z = z @ W.T + b
        if k < len(layers) - 1:
            z = np.maximum(z, 0)
    return z * r[n] + mu[n]


def test_nnet_normalisation_and_clip_are_folded_exactly(tmp_path):
    rng = np.random.default_rng(5)
    layers = [(rng.normal(size=(6, 3)), rng.normal(size=6)), (rng.normal(size=(5, 6)), rng.normal(size=5)),
              (rng.normal(size=(2, 5)), rng.normal(size=2))]
    lo, hi = np.array([-1.0, 0.0, -2.0]), np.array([1.0, 3.0, 0.5])
    mu, r = np.array([0.1, 1.5, -0.7, 0.3]), np.array([2.0, 3.0, 2.5, 4.0])
    ctrl = read_controller(write_nnet(tmp_path / "n.nnet", layers, lo, hi, mu, r))
    assert [a for _, _, a in ctrl.layers] == ["relu", "relu", "relu", "linear"]  # the clip is the first ReLU layer
    X = rng.uniform(-4, 4, (500, 3))  # many outside [lo, hi]: the clip matters
    np.testing.assert_allclose(ctrl(X), nnet_reference(X, layers, lo, hi, mu, r), rtol=1e-12, atol=1e-12)


def test_nnet_malformed_files_are_one_clear_error(tmp_path):
    rng = np.random.default_rng(0)
    layers = [(rng.normal(size=(4, 2)), rng.normal(size=4)), (rng.normal(size=(1, 4)), rng.normal(size=1))]
    norm = (np.zeros(2), np.ones(2), np.zeros(3), np.ones(3))
    with pytest.raises(ControllerError, match="line 4 .*layer sizes.*disagree with the 2 inputs"):
        read_controller(write_nnet(tmp_path / "a.nnet", layers, *norm, sizes_line="3,4,1"))
    good = write_nnet(tmp_path / "c.nnet", layers, *norm).read_text().splitlines()
    assert good[9].count(",") == 1  # the first weight row (2 inputs)
    (tmp_path / "b.nnet").write_text("\n".join(good[:9] + [good[9] + ", 1.0"] + good[10:]) + "\n")
    with pytest.raises(ControllerError, match="line 10 .*has 3 weights; the layer sizes say 2"):
        read_controller(tmp_path / "b.nnet")
    (tmp_path / "d.nnet").write_text("\n".join(good[:-1]) + "\n")
    with pytest.raises(ControllerError, match="ends before layer 2 bias"):
        read_controller(tmp_path / "d.nnet")
    (tmp_path / "e.nnet").write_text("\n".join(good + ["1.0"]) + "\n")
    with pytest.raises(ControllerError, match="more numbers after the last layer"):
        read_controller(tmp_path / "e.nnet")
    with pytest.raises(ControllerError, match="ranges must not be 0"):
        read_controller(write_nnet(tmp_path / "f.nnet", layers, norm[0], norm[1], norm[2], np.array([1.0, 0.0, 1.0])))


# -------------------------------------------------------------- vitl convert


def test_convert_between_formats(capsys, tmp_path):
    rng = np.random.default_rng(2)
    layers = [(rng.normal(size=(4, 2)), rng.normal(size=4)), (rng.normal(size=(1, 4)), rng.normal(size=1))]
    src = write_nnet(tmp_path / "n.nnet", layers, -np.ones(2), np.ones(2), np.zeros(3), np.ones(3))
    code, out, err = run(capsys, "convert", src, tmp_path / "n.onnx")
    assert code == 0 and err == "" and out.startswith(f"wrote {tmp_path / 'n.onnx'} (onnx): 2-4-4-1 network (relu, relu, linear)")
    code, out, _ = run(capsys, "convert", tmp_path / "n.onnx", tmp_path / "n.json")
    assert code == 0 and "(json)" in out
    code, out, _ = run(capsys, "convert", tmp_path / "n.json", tmp_path / "plain", "--to", "onnx")
    assert code == 0 and "(onnx)" in out
    code, out, _ = run(capsys, "convert", tmp_path / "plain", tmp_path / "again.json", "--from", "onnx")
    assert code == 0
    X = rng.uniform(-3, 3, (100, 2))
    expect = nnet_reference(X, layers, -np.ones(2), np.ones(2), np.zeros(3), np.ones(3))
    for f in ("n.onnx", "n.json", "again.json"):
        np.testing.assert_allclose(read_controller(tmp_path / f)(X), expect, rtol=1e-12, atol=1e-12)
    assert {"json", "onnx", "nnet"} <= set(FORMATS)


def test_bad_controller_files_give_one_line_and_exit_2(capsys, tmp_path):
    net = MLPController.from_torch(torch_net((2, 2, 1), (torch.nn.ReLU, torch.nn.Tanh), bias=False))
    write_controller(net, tmp_path / "good.onnx")
    data = (tmp_path / "good.onnx").read_bytes()
    (tmp_path / "trunc.onnx").write_bytes(data[: len(data) // 2])
    _save(conv_model(), tmp_path / "conv.onnx")
    (tmp_path / "sizes.nnet").write_text("// x\n2,2,1,4\n2,4\n0\n0\n0\n0\n0\n" + "1,1\n" * 4 + "0\n" * 4 + "1,1,1,1\n0\n")
    (tmp_path / "bin.nnet").write_bytes(b"\xff\xfe\x00garbage")
    cases = [
        (("verify", "oscillator", "--controller", tmp_path / "trunc.onnx"), "not a readable ONNX model"),
        (("verify", "oscillator", "--controller", tmp_path / "conv.onnx"), "unsupported operator 'Conv'"),
        (("simulate", "oscillator", "--controller", tmp_path / "sizes.nnet"), "layer sizes"),
        (("verify", "oscillator", "--controller", tmp_path / "bin.nnet"), "not a text file"),
        (("convert", tmp_path / "conv.onnx", tmp_path / "c.json"), "unsupported operator 'Conv'"),
        (("convert", tmp_path / "trunc.onnx", tmp_path / "c.json"), "not a readable ONNX model"),
        (("convert", tmp_path / "sizes.nnet", tmp_path / "c.json"), "layer sizes"),
        (("convert", tmp_path / "good.onnx", tmp_path / "c.nnet"), "the nnet format can be read, not written"),
        (("convert", tmp_path / "good.onnx", tmp_path / "c.txt"), "cannot tell the format"),
        (("convert", tmp_path / "missing.onnx", tmp_path / "c.json"), "cannot read controller file"),
        (("convert", tmp_path / "good.onnx", tmp_path / "c.json", "--from", "yaml"), "invalid choice"),
        (("convert", tmp_path / "good.onnx", tmp_path / "nodir" / "c.json"), "does not exist"),
    ]
    for argv, message in cases:
        code, out, err = run(capsys, *argv)
        assert code == 2 and out == "", (argv, code, out, err)
        assert err.count("\n") == 1 and err.startswith("vitl: error: ") and message in err, (argv, err)
    assert not (tmp_path / "c.json").exists()


def test_onnx_reading_decodes_as_onnx_does_without_importing_it(tmp_path):
    """The reader decodes tensors and attributes itself (the onnx package's import costs a second of
    CPU): byte for byte what onnx's helpers give on every shipped network, the same controller from
    float16/float32/float64 tensors in raw bytes or in typed fields, and from external data (read by
    onnx.load); a process that reads a shipped network never imports onnx."""
    import subprocess
    import sys

    from engine.formats.onnx import _attribute, _to_array

    for f in sorted((ROOT / "scenes" / "data").rglob("*.onnx")):
        m = onnx.load(f)
        for t in m.graph.initializer:
            a, b = _to_array(t), numpy_helper.to_array(t)
            assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), (f, t.name)
        for node in m.graph.node:
            for at in node.attribute:
                x, y = _attribute(at), helper.get_attribute_value(at)
                assert (_to_array(x).tobytes() == numpy_helper.to_array(y).tobytes()) if at.type == 4 else x == y, (f, at.name)
    rng = np.random.default_rng(9)
    for dtype in (np.float16, np.float32, np.float64):
        W = rng.normal(size=(3, 2)).astype(dtype)
        for raw in (True, False):
            t = numpy_helper.from_array(W, "W") if raw else helper.make_tensor("W", helper.np_dtype_to_tensor_dtype(np.dtype(dtype)), W.shape, W.ravel().tolist())
            assert bool(t.raw_data) == raw
            assert _to_array(t).tobytes() == numpy_helper.to_array(t).tobytes() == W.tobytes()
    ctrl = MLPController([(rng.normal(size=(4, 2)), rng.normal(size=4), "tanh"), (rng.normal(size=(1, 4)), rng.normal(size=1), "linear")])
    write_controller(ctrl, tmp_path / "c.onnx")
    model = onnx.load(tmp_path / "c.onnx")
    onnx.save(model, str(tmp_path / "ext.onnx"), save_as_external_data=True, all_tensors_to_one_file=True,
              location="ext.data", size_threshold=0)
    assert (tmp_path / "ext.data").is_file()
    for name in ("c.onnx", "ext.onnx"):
        assert read_controller(tmp_path / name).to_json() == ctrl.to_json(), name
    probe = ("import sys; from scenes import get_scene; get_scene('arch-quad'); "
             "print('onnx' in sys.modules, any(k.startswith('ml_dtypes') for k in sys.modules))")
    p = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and p.stdout.split() == ["False", "False"], (p.stdout, p.stderr[-2000:])
