"""The TF.js graph runner and its ONNX export against a plain NumPy reference of TF's ops (SAME padding with the odd
pixel after, depthwise multipliers, keep-dims means, the legacy bilinear resize), on a small graph written here."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest

pytest.importorskip("torch")

from sitepose.ergonomics.backends.tfjs import TfjsGraph, export_onnx, read_weights
from sitepose.errors import ModelWeightsError


def _b64(s: str) -> str:
    return base64.b64encode(s.encode()).decode()


def _conv_attr(stride: int, padding: str = "SAME", fused=()) -> dict:
    a = {"data_format": {"s": _b64("NHWC")}, "padding": {"s": _b64(padding)},
         "strides": {"list": {"i": ["1", str(stride), str(stride), "1"]}},
         "dilations": {"list": {"i": ["1", "1", "1", "1"]}}}
    if fused:
        a["fused_ops"] = {"list": {"s": [_b64(f) for f in fused]}}
    return a


def _model(tmp_path, rng, op_extra=None):
    """A graph: fused conv (3x3, stride 2, SAME, bias, Relu6) -> depthwise (3x3, multiplier 2) -> x * mean(x)
    (a squeeze-excite shape) -> concat with a 1x1 conv -> legacy resize to double and to 7 x 5 -> max pool ->
    sigmoid."""
    w = {"c1_w": rng.normal(size=(3, 3, 3, 4)), "c1_b": rng.normal(size=4), "dw_w": rng.normal(size=(3, 3, 4, 2)),
         "pw_w": rng.normal(size=(1, 1, 8, 3)), "axes": np.array([1, 2]), "cat_axis": np.array(3),
         "size2": np.array([10, 8]), "size3": np.array([7, 5]), "half": np.array(0.5)}
    ints = {"axes", "cat_axis", "size2", "size3"}
    nodes = [{"name": k, "op": "Const"} for k in w]
    nodes += [
        {"name": "x", "op": "Placeholder"},
        {"name": "c1", "op": "_FusedConv2D", "input": ["x", "c1_w", "c1_b"],
         "attr": _conv_attr(2, fused=("BiasAdd", "Relu6"))},
        {"name": "dw", "op": "DepthwiseConv2dNative", "input": ["c1", "dw_w"], "attr": _conv_attr(1)},
        {"name": "m", "op": "Mean", "input": ["dw", "axes"], "attr": {"keep_dims": {"b": True}}},
        {"name": "se", "op": "Mul", "input": ["dw", "m"]},
        {"name": "pw", "op": "Conv2D", "input": ["se", "pw_w"], "attr": _conv_attr(1, "VALID")},
        {"name": "cat", "op": "ConcatV2", "input": ["se", "pw", "cat_axis"]},
        {"name": "up", "op": "ResizeBilinear", "input": ["cat", "size2"],
         "attr": {"align_corners": {"b": False}, "half_pixel_centers": {"b": False}}},
        {"name": "odd", "op": "ResizeBilinear", "input": ["up", "size3"],
         "attr": {"align_corners": {"b": False}, "half_pixel_centers": {"b": False}}},
        {"name": "pool", "op": "MaxPool", "input": ["odd"],
         "attr": {**_conv_attr(1), "ksize": {"list": {"i": ["1", "3", "3", "1"]}}}},
        {"name": "scaled", "op": "Mul", "input": ["half", "pool"]},
        {"name": "out", "op": "Sigmoid", "input": ["scaled"]},
    ]
    if op_extra:
        nodes.append(op_extra)
    manifest, blob = [], b""
    for k, v in w.items():
        if k in ints:
            arr = np.asarray(v, np.int32)
            manifest.append({"name": k, "shape": list(arr.shape), "dtype": "int32"})
        else:
            arr = np.asarray(v, np.float16)  # the float16 quantisation of TF.js
            manifest.append({"name": k, "shape": list(arr.shape), "dtype": "float32",
                             "quantization": {"dtype": "float16", "original_dtype": "float32"}})
        blob += arr.tobytes()
    (tmp_path / "w.bin").write_bytes(blob)
    path = tmp_path / "model.json"
    path.write_text(json.dumps({"format": "graph-model", "modelTopology": {"node": nodes},
                                "weightsManifest": [{"paths": ["w.bin"], "weights": manifest}]}))
    return path, {k: (np.asarray(v, np.float16).astype(np.float64) if k not in ints else v) for k, v in w.items()}


def _pad_same(x, k, s, value=0.0):
    h, w = x.shape[1:3]
    out = []
    for n, kk, ss in ((h, k[0], s), (w, k[1], s)):
        total = max((-(-n // ss) - 1) * ss + kk - n, 0)
        out.append((total // 2, total - total // 2))
    return np.pad(x, ((0, 0), out[0], out[1], (0, 0)), constant_values=value)


def _conv_ref(x, w, s, padding="SAME"):
    """Plain correlation, NHWC x HWIO."""
    kh, kw = w.shape[:2]
    if padding == "SAME":
        x = _pad_same(x, (kh, kw), s)
    ho, wo = (x.shape[1] - kh) // s + 1, (x.shape[2] - kw) // s + 1
    y = np.zeros((x.shape[0], ho, wo, w.shape[3]))
    for i in range(ho):
        for j in range(wo):
            y[:, i, j] = np.einsum("nhwc,hwco->no", x[:, i * s:i * s + kh, j * s:j * s + kw], w)
    return y


def _depthwise_ref(x, w):
    kh, kw, c, m = w.shape
    xp = _pad_same(x, (kh, kw), 1)
    y = np.zeros(x.shape[:3] + (c * m,))
    for i in range(x.shape[1]):
        for j in range(x.shape[2]):
            y[:, i, j] = np.einsum("nhwc,hwcm->ncm", xp[:, i:i + kh, j:j + kw], w).reshape(x.shape[0], -1)
    return y


def _resize_ref(x, size):
    """TF's legacy bilinear: source = destination * in / out, clamped at the last row."""
    for axis, n_out in ((1, size[0]), (2, size[1])):
        n_in = x.shape[axis]
        src = np.arange(n_out) * (n_in / n_out)
        lo = np.floor(src).astype(int)
        hi = np.minimum(lo + 1, n_in - 1)
        t = (src - lo).reshape([-1 if i == axis else 1 for i in range(4)])
        x = np.take(x, lo, axis) * (1 - t) + np.take(x, hi, axis) * t
    return x


def _reference(x, w):
    c1 = np.clip(_conv_ref(x, w["c1_w"], 2) + w["c1_b"], 0, 6)
    dw = _depthwise_ref(c1, w["dw_w"])
    se = dw * dw.mean(axis=(1, 2), keepdims=True)
    cat = np.concatenate([se, _conv_ref(se, w["pw_w"], 1, "VALID")], axis=3)
    odd = _resize_ref(_resize_ref(cat, (10, 8)), (7, 5))
    pool = np.zeros_like(odd)
    padded = _pad_same(odd, (3, 3), 1, -np.inf)
    for i in range(odd.shape[1]):
        for j in range(odd.shape[2]):
            pool[:, i, j] = padded[:, i:i + 3, j:j + 3].max(axis=(1, 2))
    return 1 / (1 + np.exp(-0.5 * pool))


def test_the_runner_matches_numpy_on_every_op(tmp_path):
    rng = np.random.default_rng(3)
    path, w = _model(tmp_path, rng)
    x = rng.normal(size=(1, 9, 7, 3))  # odd sizes: SAME padding puts the odd pixel after
    out = TfjsGraph(path, ["out"])(x.astype(np.float32))["out"]
    assert out.shape == (1, 7, 5, 11)
    np.testing.assert_allclose(out, _reference(x, w), atol=2e-5)


def test_the_onnx_export_gives_the_runners_numbers(tmp_path):
    ort = pytest.importorskip("onnxruntime")
    rng = np.random.default_rng(4)
    path, w = _model(tmp_path, rng)
    # the export is traced at a square input; the runner is checked on the same
    x = rng.normal(size=(1, 9, 9, 3)).astype(np.float32)
    export_onnx(path, ["out"], tmp_path / "m.onnx", 9)
    sess = ort.InferenceSession(str(tmp_path / "m.onnx"), providers=["CPUExecutionProvider"])
    (got,) = sess.run(None, {"images": np.ascontiguousarray(x.transpose(0, 3, 1, 2))})
    np.testing.assert_allclose(got.transpose(0, 2, 3, 1), _reference(x.astype(np.float64), w), atol=1e-4)


def test_an_op_it_does_not_run_is_named(tmp_path):
    rng = np.random.default_rng(5)
    path, _ = _model(tmp_path, rng, {"name": "bad", "op": "Erf", "input": ["out"]})
    with pytest.raises(ModelWeightsError, match=r"model\.json: ops not supported: Erf$"):
        TfjsGraph(path, ["bad"])


def test_weights_that_do_not_fill_the_manifest_are_refused(tmp_path):
    rng = np.random.default_rng(6)
    path, _ = _model(tmp_path, rng)
    spec = json.loads(path.read_text())
    (tmp_path / "w.bin").write_bytes((tmp_path / "w.bin").read_bytes() + b"\0\0")
    with pytest.raises(ModelWeightsError, match=r"weights hold \d+ bytes, the manifest names \d+$"):
        read_weights(spec["weightsManifest"], tmp_path)


def test_a_file_that_is_not_a_model_is_one_line(tmp_path):
    bad = tmp_path / "model.json"
    bad.write_text("{not json")
    with pytest.raises(ModelWeightsError, match=r"model\.json: not a TF\.js graph model"):
        TfjsGraph(bad, ["out"])
