"""ONNX export of the keypoint network, the detector and the lifting network, checked against PyTorch."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from sitepose.errors import ModelWeightsError
from sitepose.keypoints.modelfile import KeypointModel

__all__ = ["export_onnx", "onnx_parity", "onnx_session"]


def _example(net) -> torch.Tensor:
    from sitepose.keypoints.lifting import N_IN, LiftingNet

    if isinstance(net, LiftingNet):
        return torch.randn(2, N_IN, generator=torch.Generator().manual_seed(0))
    s = net.config.input_px
    return torch.rand(2, 3, s, s, generator=torch.Generator().manual_seed(0))


def export_onnx(model: KeypointModel, out_dir: str | Path, opset: int = 17) -> dict[str, Path]:
    """Write ``keypoints.onnx`` (and ``detector.onnx``, ``lifting.onnx`` when present) with a dynamic batch axis."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = {}
    for name, net in (("keypoints", model.keypoints), ("detector", model.detector), ("lifting", model.lifting)):
        if net is None:
            continue
        path = out_dir / f"{name}.onnx"
        tmp = path.with_suffix(".onnx.tmp")
        _export(net, str(tmp), opset)
        tmp.replace(path)
        written[name] = path
    return written


def onnx_session(net, threads: int | None = None, opset: int = 17):
    """An onnxruntime CPU session of ``net``, exported in memory (about 0.5 s), on ``threads`` (torch's count)."""
    import io

    import onnxruntime as ort

    buf = io.BytesIO()
    _export(net, buf, opset)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads or torch.get_num_threads()
    return ort.InferenceSession(buf.getvalue(), opts, providers=["CPUExecutionProvider"])


def _export(net, f, opset: int) -> None:
    net.eval()
    torch.onnx.export(net, (_example(net),), f, input_names=["input"], output_names=["output"],
                      dynamic_axes={"input": {0: "batch"}, "output": {0: "batch"}}, opset_version=opset,
                      dynamo=False)


def onnx_parity(model: KeypointModel, paths: dict[str, Path]) -> dict[str, float]:
    """Largest absolute difference between onnxruntime and PyTorch outputs on a fixed random batch, per network."""
    import onnxruntime as ort

    nets = {"keypoints": model.keypoints, "detector": model.detector, "lifting": model.lifting}
    out = {}
    for name, path in paths.items():
        net = nets[name]
        x = _example(net)
        with torch.no_grad():
            ref = net(x).numpy()
        try:
            sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        except Exception as exc:
            raise ModelWeightsError(f"{path}: onnxruntime cannot load it ({type(exc).__name__})") from None
        got = sess.run(None, {"input": x.numpy()})[0]
        out[name] = float(np.max(np.abs(got - ref)))
    return out
