"""A TensorFlow.js graph model (``model.json`` + weights) run by torch on the CPU.

Written by hand: no maintained Python package runs a TF.js graph model without TensorFlow itself (its converters
need TensorFlow too). This runner covers the ops of the convolutional networks it is used for (an NHWC graph run as
NCHW inside, TF's SAME padding, the grappler-fused convolutions, TF's legacy bilinear resize) and refuses any other
op, or a constant that would broadcast over channels, by name.
"""

from __future__ import annotations

import base64
import json
import math
import warnings
from pathlib import Path

import numpy as np

from sitepose.errors import ModelWeightsError

_DTYPES = {"float32": np.float32, "int32": np.int32}
_NCHW_AXIS = {0: 0, 1: 2, 2: 3, 3: 1, -1: 1, -2: 3, -3: 2, -4: 0}  # an NHWC axis in the NCHW tensors run here


def _s(attr: dict, key: str, default: str = "") -> str:
    v = attr.get(key, {}).get("s")
    return base64.b64decode(v).decode() if v else default


def _ints(attr: dict, key: str) -> list[int]:
    return [int(i) for i in attr.get(key, {}).get("list", {}).get("i", [])]


def read_weights(manifest: list, folder: Path) -> dict[str, np.ndarray]:
    """The named arrays of a TF.js weights manifest (float16-quantised floats widened to float32)."""
    out: dict[str, np.ndarray] = {}
    for group in manifest:
        data = b"".join((folder / p).read_bytes() for p in group["paths"])
        pos = 0
        for w in group["weights"]:
            n = int(np.prod(w["shape"], dtype=np.int64))
            q = w.get("quantization", {}).get("dtype")
            dtype = np.dtype(np.float16 if q == "float16" else _DTYPES[w["dtype"]])
            if q not in (None, "float16"):
                raise ModelWeightsError(f"{folder}: weight {w['name']}: quantisation {q} is not supported")
            arr = np.frombuffer(data, dtype, n, pos).reshape(w["shape"])
            pos += n * dtype.itemsize
            out[w["name"]] = arr.astype(_DTYPES[w["dtype"]])
        if pos != len(data):
            raise ModelWeightsError(f"{folder}: weights hold {len(data)} bytes, the manifest names {pos}")
    return out


def _same_pads(size: tuple, k: tuple, s: tuple, d: tuple) -> list[tuple[int, int]]:
    """TF's SAME padding (before, after) per spatial axis: the odd pixel goes after."""
    out = []
    for n, kk, ss, dd in zip(size, k, s, d, strict=True):
        total = max((math.ceil(n / ss) - 1) * ss + (kk - 1) * dd + 1 - n, 0)
        out.append((total // 2, total - total // 2))
    return out


class TfjsGraph:
    """Runs the nodes of a TF.js graph model that ``outputs`` need: NHWC arrays in and out."""

    def __init__(self, model_json: str | Path, outputs: list[str]) -> None:
        import torch

        path = Path(model_json)
        try:
            spec = json.loads(path.read_text())
            weights = read_weights(spec["weightsManifest"], path.parent)
            nodes = {n["name"]: n for n in spec["modelTopology"]["node"]}
        except (OSError, ValueError, KeyError) as exc:
            raise ModelWeightsError(f"{path}: not a TF.js graph model ({exc})") from None
        self.path, self.outputs = path, list(outputs)
        self.consts = {k: torch.from_numpy(v.copy()) for k, v in weights.items()}  # 0-d stays 0-d
        order: list[dict] = []
        seen: set[str] = set()
        stack = [(o, False) for o in reversed(outputs)]
        while stack:  # depth-first, inputs first (the file's node order is not topological)
            name, done = stack.pop()
            if done:
                order.append(nodes[name])
                continue
            if name in seen:
                continue
            seen.add(name)
            stack.append((name, True))
            stack += [(i.split(":")[0], False) for i in reversed(nodes[name].get("input", [])) if not i.startswith("^")]
        self.order = [n for n in order if n["op"] not in ("Const", "Placeholder")]
        self.inputs = [n["name"] for n in order if n["op"] == "Placeholder"]
        bad = sorted({n["op"] for n in self.order} - set(_OPS))
        if bad:
            raise ModelWeightsError(f"{path}: ops not supported: {', '.join(bad)}")
        for n in self.order:
            if n["op"] in _ELEMENTWISE and any(self.consts.get(i, torch.zeros(())).ndim > 0 for i in n["input"]):
                raise ModelWeightsError(f"{path}: {n['name']}: a constant broadcast over channels is not supported")
        self._w: dict[str, object] = {}
        for n in self.order:  # convolution weights in torch's layout, once
            if n["op"] in ("Conv2D", "_FusedConv2D"):
                self._w[n["name"]] = self.consts[n["input"][1]].permute(3, 2, 0, 1).contiguous()
            elif n["op"] in ("DepthwiseConv2dNative", "FusedDepthwiseConv2dNative"):
                kh, kw, cin, m = self.consts[n["input"][1]].shape  # (kh, kw, in, multiplier)
                self._w[n["name"]] = self.consts[n["input"][1]].reshape(kh, kw, cin * m, 1).permute(2, 3, 0, 1)

    def __call__(self, x: np.ndarray) -> dict[str, np.ndarray]:
        import torch

        vals: dict[str, object] = dict(self.consts)
        vals[self.inputs[0]] = torch.from_numpy(np.ascontiguousarray(x, np.float32)).permute(0, 3, 1, 2).contiguous()
        with torch.inference_mode():
            for n in self.order:
                vals[n["name"]] = _OPS[n["op"]](self, n, [vals[i] for i in n["input"] if not i.startswith("^")])
        return {o: vals[o].permute(0, 2, 3, 1).numpy() for o in self.outputs}  # type: ignore[attr-defined]


def _conv(g: TfjsGraph, n: dict, args: list, depthwise: bool):
    import torch.nn.functional as F

    a = n.get("attr", {})
    if _s(a, "data_format", "NHWC") != "NHWC":
        raise ModelWeightsError(f"{g.path}: {n['name']}: only NHWC is supported")
    w = g._w[n["name"]]
    s = tuple(_ints(a, "strides")[1:3]) or (1, 1)
    d = tuple(_ints(a, "dilations")[1:3]) or (1, 1)
    x, pad = args[0], _s(a, "padding")
    sym = (0, 0)
    if pad == "SAME":
        pads = _same_pads(tuple(x.shape[2:]), tuple(w.shape[2:]), s, d)
        if all(lo == hi for lo, hi in pads):
            sym = (pads[0][0], pads[1][0])
        else:
            x = F.pad(x, (*pads[1], *pads[0]))
    elif pad != "VALID":
        raise ModelWeightsError(f"{g.path}: {n['name']}: padding {pad} is not supported")
    fused = [base64.b64decode(f).decode() for f in a.get("fused_ops", {}).get("list", {}).get("s", [])]
    bias = args[2] if fused[:1] == ["BiasAdd"] else None
    y = F.conv2d(x, w, bias, s, sym, d, x.shape[1] if depthwise else 1)
    for op in fused[1:] if bias is not None else fused:
        if op == "Relu":
            y = y.clamp_min_(0)
        elif op == "Relu6":
            y = y.clamp_(0, 6)
        else:
            raise ModelWeightsError(f"{g.path}: {n['name']}: fused op {op} is not supported")
    return y


def _pool(g: TfjsGraph, n: dict, args: list):
    import torch.nn.functional as F

    a = n.get("attr", {})
    k, s, x = tuple(_ints(a, "ksize")[1:3]), tuple(_ints(a, "strides")[1:3]), args[0]
    if _s(a, "padding") == "SAME":
        pads = _same_pads(tuple(x.shape[2:]), k, s, (1, 1))
        x = F.pad(x, (*pads[1], *pads[0]), value=-math.inf)
    return F.max_pool2d(x, k, s)


def _resize(g: TfjsGraph, n: dict, args: list):
    import torch.nn.functional as F

    a = n.get("attr", {})
    align = bool(a.get("align_corners", {}).get("b", False))
    half = bool(a.get("half_pixel_centers", {}).get("b", False))
    size = [int(v) for v in args[1].tolist()]
    if align or half:
        return F.interpolate(args[0], size=size, mode="bilinear", align_corners=align)
    return _legacy_bilinear(args[0], size)


def _legacy_bilinear(x, size):
    """TF's legacy bilinear resize (source = destination * in / out, no half-pixel shift, the last row repeated):
    an exact doubling as the mean of neighbours, any other size by gathering."""
    import torch

    for axis, n_out in ((2, size[0]), (3, size[1])):
        n_in = int(x.shape[axis])
        if n_out == 2 * n_in:
            nxt = torch.cat([x.narrow(axis, 1, n_in - 1), x.narrow(axis, n_in - 1, 1)], dim=axis)
            x = torch.stack([x, (x + nxt) * 0.5], dim=axis + 1).flatten(axis, axis + 1)
            continue
        # indices and weights from NumPy: constants of the graph, also when it is traced for export
        src = np.arange(n_out) * (n_in / n_out)
        lo = np.minimum(np.floor(src).astype(np.int64), n_in - 1)
        hi = np.minimum(lo + 1, n_in - 1)
        t = torch.from_numpy((src - lo).astype(np.float32).reshape([-1 if i == axis else 1 for i in range(4)]))
        x = x.index_select(axis, torch.from_numpy(lo)) * (1 - t) + x.index_select(axis, torch.from_numpy(hi)) * t
    return x


def _mean(g: TfjsGraph, n: dict, args: list):
    keep = bool(n.get("attr", {}).get("keep_dims", {}).get("b", False))
    return args[0].mean(dim=[_NCHW_AXIS[int(v)] for v in args[1].reshape(-1).tolist()], keepdim=keep)


def _concat(g: TfjsGraph, n: dict, args: list):
    import torch

    return torch.cat(args[:-1], dim=_NCHW_AXIS[int(args[-1])])


_ELEMENTWISE = ("Add", "AddV2", "Sub", "Mul")
_OPS = {
    "Identity": lambda g, n, a: a[0],
    "Add": lambda g, n, a: a[0] + a[1],
    "AddV2": lambda g, n, a: a[0] + a[1],
    "Sub": lambda g, n, a: a[0] - a[1],
    "Mul": lambda g, n, a: a[0] * a[1],
    "Relu": lambda g, n, a: a[0].clamp_min(0),
    "Relu6": lambda g, n, a: a[0].clamp(0, 6),
    "Sigmoid": lambda g, n, a: a[0].sigmoid(),
    "Conv2D": lambda g, n, a: _conv(g, n, a, False),
    "_FusedConv2D": lambda g, n, a: _conv(g, n, a, False),
    "DepthwiseConv2dNative": lambda g, n, a: _conv(g, n, a, True),
    "FusedDepthwiseConv2dNative": lambda g, n, a: _conv(g, n, a, True),
    "MaxPool": _pool,
    "ResizeBilinear": _resize,
    "Mean": _mean,
    "ConcatV2": _concat,
}


def export_onnx(model_json: str | Path, outputs: list[str], out_path: str | Path, size_px: int) -> None:
    """The graph as an ONNX model (input ``images`` NCHW float (1, 3, ``size_px``, ``size_px``), the ``outputs`` NCHW),
    its float constants stored as float16 where that is exact (the TF.js weights' own precision) and widened by a
    Cast at load."""
    import onnx
    import torch

    g = TfjsGraph(model_json, outputs)

    class _Module(torch.nn.Module):
        def forward(self, x):
            vals: dict[str, object] = dict(g.consts)
            vals[g.inputs[0]] = x
            for n in g.order:
                vals[n["name"]] = _OPS[n["op"]](g, n, [vals[i] for i in n["input"] if not i.startswith("^")])
            return tuple(vals[o] for o in outputs)

    x = torch.zeros(1, 3, size_px, size_px)
    tmp = Path(out_path).with_suffix(".tmp.onnx")
    with warnings.catch_warnings():  # the tracer's notes on shapes read as Python numbers: the export is static
        warnings.simplefilter("ignore")
        torch.onnx.export(_Module(), (x,), str(tmp), input_names=["images"],
                          output_names=[o.replace("/", "_") for o in outputs], opset_version=17, dynamo=False)
    model = onnx.load(str(tmp))
    tmp.unlink()
    nodes = []
    for node in model.graph.node:  # the exporter keeps weights as Constant nodes
        arr = onnx.numpy_helper.to_array(node.attribute[0].t) if node.op_type == "Constant" else None
        exact = arr is not None and arr.dtype == np.float32 and arr.size > 1 and np.array_equal(
            arr.astype(np.float16).astype(np.float32), arr)  # the weights (float16 in TF.js), not the resize's
        if exact:
            half = node.output[0] + "_f16"
            nodes.append(onnx.helper.make_node("Constant", [], [half],
                                               value=onnx.numpy_helper.from_array(arr.astype(np.float16))))
            nodes.append(onnx.helper.make_node("Cast", [half], [node.output[0]], to=onnx.TensorProto.FLOAT))
        else:
            nodes.append(node)
    del model.graph.node[:]
    model.graph.node.extend(nodes)
    onnx.checker.check_model(model)
    onnx.save(model, str(out_path))


if __name__ == "__main__":  # python -m sitepose.ergonomics.backends.tfjs MODEL.json OUT.onnx SIZE OUTPUT [OUTPUT ...]
    import sys

    export_onnx(sys.argv[1], sys.argv[4:], sys.argv[2], int(sys.argv[3]))
