"""The POLAR / ReachNN text network format: the 24 shipped networks, round trips, bad files."""

from pathlib import Path

import numpy as np
import pytest

from engine.controllers import ControllerError, MLPController
from engine.formats import ControllerFormat
from engine.formats.polar import FORMAT, format_polar, parse_polar, read_polar, sniff_polar, write_polar

DATA = Path(__file__).resolve().parent.parent / "scenes" / "data" / "reachnn"
FILES = sorted(DATA.glob("benchmark*/nn_*"))


def _reference(path: Path, x: np.ndarray) -> np.ndarray:
    """An independent reading of the format: u = scale * (net(x) - offset)."""
    tok = [ln.strip() for ln in path.read_text().splitlines() if ln.strip()]
    n_in, n_out, L = int(tok[0]), int(tok[1]), int(tok[2])
    sizes = [n_in] + [int(t) for t in tok[3 : 3 + L]] + [n_out]
    acts = tok[3 + L : 4 + 2 * L]
    vals = [float(t) for t in tok[4 + 2 * L :]]
    f = {"ReLU": lambda z: np.maximum(z, 0), "tanh": np.tanh, "sigmoid": lambda z: 1 / (1 + np.exp(-z)), "Affine": lambda z: z}
    z, k = x, 0
    for i, o, a in zip(sizes[:-1], sizes[1:], acts):
        blk = np.array(vals[k : k + o * (i + 1)]).reshape(o, i + 1)
        k += o * (i + 1)
        z = f[a](z @ blk[:, :i].T + blk[:, i])
    offset, scale = vals[k], vals[k + 1]
    assert k + 2 == len(vals)
    return scale * (z - offset)


def test_all_24_networks_are_shipped_and_read():
    assert len(FILES) == 24
    sizes = {}
    for f in FILES:
        ctrl = read_polar(f)
        assert isinstance(ctrl, MLPController) and ctrl.m == 1
        sizes[f.name] = (ctrl.n, [W.shape[0] for W, _, _ in ctrl.layers])
        rng = np.random.default_rng(0)
        x = rng.uniform(-1, 1, (200, ctrl.n))
        assert np.allclose(ctrl(x), _reference(f, x), rtol=1e-13, atol=1e-13), f.name
    assert sizes["nn_5_tanh"][1][:3] == [100, 100, 100] and sizes["nn_6_relu"][0] == 4
    assert sizes["nn_1_relu"][1][:2] == [20, 20]


def test_offset_and_scale_fold_in_exactly(tmp_path):
    """u = scale * (net(x) - offset), bit for bit: trailing layers z - offset and scale * z."""
    text = "2\n1\n1\n2\ntanh\nsigmoid\n1.5\n-2\n0.25\n0.5\n0.75\n-1\n3\n-4\n0.5\n0.3\n10\n"
    ctrl = parse_polar(text)
    x = np.random.default_rng(1).normal(size=(300, 2))
    h = np.tanh(x @ np.array([[1.5, -2.0], [0.5, 0.75]]).T + np.array([0.25, -1.0]))
    net = 1.0 / (1.0 + np.exp(-(h @ np.array([[3.0, -4.0]]).T + 0.5)))
    assert np.allclose(ctrl(x), 10.0 * (net - 0.3), rtol=1e-14)
    assert [a for _, _, a in ctrl.layers] == ["tanh", "sigmoid", "linear", "linear"]
    assert np.array_equal(ctrl.layers[2][1], [-0.3]) and np.array_equal(ctrl.layers[3][0], [[10.0]])
    # no extra layers when offset 0 and scale 1
    plain = parse_polar(text.replace("0.3\n10\n", "0\n1\n"))
    assert len(plain.layers) == 2


@pytest.mark.parametrize("name", ["nn_1_relu", "nn_3_relu_sigmoid", "nn_5_sigmoid", "nn_6_relu_tanh"])
def test_file_round_trip(tmp_path, name):
    src = next(f for f in FILES if f.name == name)
    ctrl = read_polar(src)
    out = tmp_path / "net"
    write_polar(ctrl, out)
    back = read_polar(out)
    assert len(back.layers) == len(ctrl.layers)
    for (W1, b1, a1), (W2, b2, a2) in zip(ctrl.layers, back.layers):
        assert a1 == a2 and np.array_equal(W1, W2) and np.array_equal(b1, b2)
    # the numbers of the file, in order, are those written back (offset and scale recovered)
    orig = [float(t) for t in src.read_text().split()[3:] if _is_number(t)]
    again = [float(t) for t in out.read_text().split()[3:] if _is_number(t)]
    assert orig == again


def _is_number(t):
    try:
        float(t)
        return True
    except ValueError:
        return False


def test_controller_round_trip_any_network(tmp_path):
    rng = np.random.default_rng(3)
    ctrl = MLPController([(rng.normal(size=(5, 3)), rng.normal(size=5), "relu"), (rng.normal(size=(2, 5)), rng.normal(size=2), "linear")])
    back = parse_polar(format_polar(ctrl))
    x = rng.normal(size=(50, 3))
    assert np.array_equal(back(x), ctrl(x))
    assert format_polar(back) == format_polar(ctrl)


def test_format_entry_and_sniff(tmp_path):
    assert isinstance(FORMAT, ControllerFormat)
    assert FORMAT.name == "polar" and FORMAT.read is read_polar and FORMAT.write is write_polar
    for f in FILES:
        assert FORMAT.sniff(f.read_bytes()[:256]), f.name
    assert not sniff_polar(b'{"type": "linear", "K": [[1, 2]]}')
    assert not sniff_polar(bytes(range(256)))
    assert not sniff_polar(b"2\n1\n2\n20\n20\nReLU\nsoftmax\nReLU\n")
    assert not sniff_polar(b"")


BAD = {
    "empty": ("", "ends early, expected the number of inputs"),
    "letters": ("two\n1\n0\nAffine\n", "line 1: expected the number of inputs (an integer), got 'two'"),
    "zero inputs": ("0\n1\n0\nAffine\n", "line 1: the number of inputs must be >= 1, got 0"),
    "activation": ("1\n1\n0\nsoftplus\n1\n0\n0\n1\n", "line 4: unknown activation 'softplus'"),
    "truncated": ("1\n1\n1\n2\nReLU\nAffine\n1\n0\n", "ends early, expected the weights and biases of hidden layer 1 (4 numbers)"),
    "nan": ("1\n1\n0\nAffine\nnan\n0\n0\n1\n", "line 5: the weights and biases of the output layer must be finite"),
    "word weight": ("1\n1\n0\nAffine\n1\nabc\n0\n1\n", "line 6: expected the weights and biases of the output layer (a number), got 'abc'"),
    "no scale": ("1\n1\n0\nAffine\n1\n0\n0\n", "ends early, expected the output scale"),
    "trailing": ("1\n1\n0\nAffine\n1\n0\n0\n1\n7\n", "line 9: unexpected data after the scale: '7'"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_malformed_files_give_one_line_errors(tmp_path, case):
    text, msg = BAD[case]
    f = tmp_path / "bad"
    f.write_text(text)
    with pytest.raises(ControllerError) as err:
        read_polar(f)
    s = str(err.value)
    assert "\n" not in s and msg in s and str(f) in s, s


def test_unreadable_files(tmp_path):
    with pytest.raises(ControllerError, match="cannot read network file"):
        read_polar(tmp_path / "missing")
    f = tmp_path / "bin"
    f.write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(ControllerError, match="is not text"):
        read_polar(f)
    with pytest.raises(ControllerError, match="feed-forward"):
        format_polar(object())
