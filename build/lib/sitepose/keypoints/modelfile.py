"""The model file: keypoint network, machine detector and lifting network in one torch checkpoint.

Loading uses ``torch.load(weights_only=True)`` (no code runs from the file) and turns every failure into a
:class:`ModelWeightsError` that names the file.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path

import torch

from sitepose.errors import ModelWeightsError
from sitepose.keypoints.hourglass import HourglassConfig, StackedHourglass

__all__ = ["DEFAULT_MODEL", "FORMAT", "KeypointModel", "load_model", "save_model", "shipped_models"]

FORMAT = "sitepose-keypoints-v1"
WEIGHTS_DIR = Path(__file__).parent / "weights"
DEFAULT_MODEL = WEIGHTS_DIR / "wide.pt"


def shipped_models() -> list[str]:
    """Names of the model files shipped in the package (``load_model(name)`` loads one)."""
    return sorted(p.stem for p in WEIGHTS_DIR.glob("*.pt"))


@dataclass
class KeypointModel:
    """Networks in eval mode and what is known of their training (``meta``)."""

    keypoints: StackedHourglass
    detector: StackedHourglass | None = None
    lifting: torch.nn.Module | None = None
    meta: dict = field(default_factory=dict)
    path: str = ""


def _state(net) -> dict | None:
    return None if net is None else {k: v.detach().cpu() for k, v in net.state_dict().items()}


def save_model(path: str | Path, model: KeypointModel) -> Path:
    """Write the model file atomically."""
    from sitepose.io.results import write_bytes_atomic

    lifting_cfg = None if model.lifting is None else model.lifting.config.to_dict()
    blob = {
        "format": FORMAT,
        "keypoints_config": model.keypoints.config.to_dict(),
        "keypoints_state": _state(model.keypoints),
        "detector_config": None if model.detector is None else model.detector.config.to_dict(),
        "detector_state": _state(model.detector),
        "lifting_config": lifting_cfg,
        "lifting_state": _state(model.lifting),
        "meta": model.meta,
    }
    buf = io.BytesIO()
    torch.save(blob, buf)
    return write_bytes_atomic(path, buf.getvalue())


def _build(cls, cfg_cls, cfg: dict | None, state: dict | None, what: str, path: Path):
    if cfg is None or state is None:
        return None
    try:
        net = cls(cfg_cls(**cfg))
        net.load_state_dict(state)
    except (TypeError, RuntimeError, KeyError, ValueError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ModelWeightsError(f"{path}: {what} weights do not fit their config ({first})") from None
    return net.eval()


def load_model(path: str | Path | None = None) -> KeypointModel:
    """Load a model file (None: the shipped default; a shipped model's name, e.g. ``"compact"``, loads that one),
    raising ModelWeightsError on a missing or wrong file."""
    from sitepose.keypoints.lifting import LiftingConfig, LiftingNet

    path = Path(path) if path is not None else DEFAULT_MODEL
    if not path.is_file() and path.parent == Path(".") and path.suffix == "" and str(path) in shipped_models():
        path = WEIGHTS_DIR / f"{path}.pt"
    if not path.is_file():
        raise ModelWeightsError(f"{path}: no such model file")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ModelWeightsError(f"{path}: not a sitepose keypoints model file ({type(exc).__name__})") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise ModelWeightsError(f"{path}: not a sitepose keypoints model file (format "
                                f"{blob.get('format') if isinstance(blob, dict) else type(blob).__name__!r})")
    kp = _build(StackedHourglass, HourglassConfig, blob.get("keypoints_config"), blob.get("keypoints_state"),
                "keypoint", path)
    if kp is None:
        raise ModelWeightsError(f"{path}: model file holds no keypoint network")
    det = _build(StackedHourglass, HourglassConfig, blob.get("detector_config"), blob.get("detector_state"),
                 "detector", path)
    lift = _build(LiftingNet, LiftingConfig, blob.get("lifting_config"), blob.get("lifting_state"), "lifting", path)
    return KeypointModel(kp, det, lift, dict(blob.get("meta") or {}), str(path))
