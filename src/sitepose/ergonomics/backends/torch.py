"""PyTorch backend: a root-relative 3D pose network trained and evaluated on COCO-style 3D annotations.

The network lifts the 18 2D joints (pixels normalised by each image's intrinsics, made root-relative and scaled by
their spread) to 18 root-relative 3D joints in metres in the camera frame: a residual MLP after Martinez et al.
(2017), small enough to train on a CPU in seconds. Data: the CP3D / 3DMPPE annotation layout read by
:func:`sitepose.ergonomics.mocap.load_coco3d` (``keypoints_cam`` in mm, ``cam_param`` focal/princpt per image).

References
----------
Martinez J. et al. (2017), A simple yet effective baseline for 3D human pose estimation, ICCV.
Moon G. et al. (2019), Camera distance-aware top-down approach for 3D multi-person pose estimation (3DMPPE).
"""

from __future__ import annotations

import io
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from sitepose.core.skeleton import JOINTS
from sitepose.ergonomics.metrics import mpjpe_mm
from sitepose.ergonomics.mocap import Coco3D
from sitepose.errors import InputError, ModelWeightsError
from sitepose.io.results import write_bytes_atomic

__all__ = ["LifterConfig", "LifterEnsemble", "PoseLifter", "evaluate_lifter", "lift", "load_lifter", "normalise_2d",
           "save_lifter", "train_lifter"]

_ROOT = JOINTS.index("pelvis")
BUILTIN_LIFTER = Path(__file__).resolve().parents[1] / "models" / "lifter.pt"  # made by `ergo train-lifter --renders`
INPUTS = "joints18"  # what the network reads: the 18 joints' 2D, normalised by normalise_2d (stored in the file)


@dataclass(frozen=True)
class LifterConfig:
    """Width, residual blocks and dropout of the lifting network."""

    hidden: int = 256
    blocks: int = 2
    dropout: float = 0.1


class _Block(nn.Module):
    def __init__(self, width: int, dropout: float) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(width, width), nn.BatchNorm1d(width), nn.ReLU(), nn.Dropout(dropout),
                                 nn.Linear(width, width), nn.BatchNorm1d(width), nn.ReLU(), nn.Dropout(dropout))

    def forward(self, x):
        return x + self.net(x)


class PoseLifter(nn.Module):
    """18 x 2 normalised joints -> 18 x 3 root-relative joints (m)."""

    def __init__(self, config: LifterConfig = LifterConfig()) -> None:
        super().__init__()
        self.config = config
        self.inp = nn.Linear(36, config.hidden)
        self.blocks = nn.Sequential(*(_Block(config.hidden, config.dropout) for _ in range(config.blocks)))
        self.out = nn.Linear(config.hidden, 54)

    def forward(self, x):
        return self.out(self.blocks(torch.relu(self.inp(x.reshape(len(x), 36))))).reshape(-1, 18, 3)


class LifterEnsemble(nn.Module):
    """The mean of lifters of one configuration trained from different seeds (three: 4 mm less MPJPE than one on
    the held-out renders, ``benchmarks/results/ergonomics_lifter3d.json``)."""

    def __init__(self, members) -> None:
        super().__init__()
        self.members = nn.ModuleList(members)
        self.config = self.members[0].config

    def forward(self, x):
        return torch.stack([m(x) for m in self.members]).mean(0)


def normalise_2d(keypoints_px, K) -> np.ndarray:
    """(N, 18, 2) px and (N, 3, 3) intrinsics -> (N, 18, 2) root-relative normalised coordinates, unit spread."""
    kp = np.asarray(keypoints_px, float)
    k = np.asarray(K, float)
    n = np.stack([(kp[..., 0] - k[:, None, 0, 2]) / k[:, None, 0, 0],
                  (kp[..., 1] - k[:, None, 1, 2]) / k[:, None, 1, 1]], -1)
    n = n - n[:, _ROOT:_ROOT + 1]
    spread = np.sqrt((n ** 2).sum(-1).mean(-1))[:, None, None]
    return n / np.maximum(spread, 1e-9)


def _targets(data: Coco3D) -> np.ndarray:
    j = data.keypoints_cam_m
    return j - j[:, _ROOT:_ROOT + 1]


def train_lifter(data: Coco3D, config: LifterConfig = LifterConfig(), steps: int = 300, batch: int = 64,
                 lr: float = 2e-3, rng=None) -> tuple[PoseLifter, list[float]]:
    """Train on annotations; returns the model (eval mode) and the loss (mean joint error, m) of every step."""
    if len(data.keypoints_cam_m) < 2:
        raise InputError("train_lifter: needs at least 2 annotations")
    gen = np.random.default_rng(rng)
    torch.manual_seed(int(gen.integers(2**31)))
    x = torch.as_tensor(normalise_2d(data.keypoints_img_px, data.K), dtype=torch.float32)
    y = torch.as_tensor(_targets(data), dtype=torch.float32)
    model = PoseLifter(config)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    history = []
    model.train()
    for _ in range(steps):
        idx = torch.as_tensor(gen.integers(0, len(x), min(batch, len(x))))
        loss = (model(x[idx]) - y[idx]).norm(dim=-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        history.append(float(loss.detach()))
    model.eval()
    return model, history


@torch.no_grad()
def lift(model: PoseLifter | LifterEnsemble, keypoints_px, K) -> np.ndarray:
    """Root-relative camera-frame joints (N, 18, 3) m from 2D joints (N, 18, 2) px and intrinsics (N, 3, 3)."""
    model.eval()
    x = torch.as_tensor(normalise_2d(keypoints_px, K), dtype=torch.float32)
    return model(x).numpy().astype(float)


def evaluate_lifter(model: PoseLifter | LifterEnsemble, data: Coco3D) -> dict:
    """MPJPE and, for scale, the MPJPE of the training-free baseline that predicts the mean pose."""
    pred = lift(model, data.keypoints_img_px, data.K)
    gt = _targets(data)
    return {"mpjpe_mm": float(mpjpe_mm(pred, gt).mean()),
            "mean_pose_mpjpe_mm": float(mpjpe_mm(np.broadcast_to(gt.mean(0), gt.shape), gt).mean())}


def save_lifter(model: PoseLifter | LifterEnsemble | list[PoseLifter], path: str | Path,
                info: dict | None = None) -> Path:
    """Write a lifter, or several of one configuration as an ensemble, with ``info`` (how it was trained), through
    a temporary file (atomic)."""
    members = list(model.members) if isinstance(model, LifterEnsemble) else (
        list(model) if isinstance(model, list) else [model])
    if len({tuple(sorted(asdict(m.config).items())) for m in members}) != 1:
        raise InputError("save_lifter: the ensemble's lifters differ in configuration")
    doc: dict = {"kind": "sitepose-lifter", "inputs": INPUTS, "config": asdict(members[0].config),
                 "info": dict(info or {})}
    if len(members) == 1:
        doc["state"] = members[0].state_dict()
    else:
        doc["members"] = [m.state_dict() for m in members]
    buf = io.BytesIO()
    torch.save(doc, buf)
    return write_bytes_atomic(path, buf.getvalue())


def load_lifter(path: str | Path) -> PoseLifter | LifterEnsemble:
    """Load a lifter (or an ensemble) saved by :func:`save_lifter`; ModelWeightsError for a missing, corrupt or
    foreign file, or one whose network reads other inputs than :data:`INPUTS` (files without the entry are the
    first format: the same)."""
    path = Path(path)
    if not path.is_file():
        raise ModelWeightsError(f"{path}: no such model file")
    try:
        d = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a bad file
        raise ModelWeightsError(f"{path}: not a sitepose lifter model ({' '.join(str(exc).split())[:160]})") from None
    inputs = d.get("inputs", INPUTS) if isinstance(d, dict) else INPUTS
    if inputs != INPUTS:
        raise ModelWeightsError(f"{path}: a lifter reading {inputs!r}; this sitepose's lifter reads {INPUTS!r} "
                                "(retrain it with `sitepose ergo train-lifter`)")
    try:
        states = d["members"] if "members" in d else [d["state"]]
        lifters = []
        for state in states:
            m = PoseLifter(LifterConfig(**d["config"]))
            m.load_state_dict(state)
            lifters.append(m)
        model: PoseLifter | LifterEnsemble = lifters[0] if len(lifters) == 1 else LifterEnsemble(lifters)
    except Exception as exc:  # torch raises many types for a bad file
        raise ModelWeightsError(f"{path}: not a sitepose lifter model ({' '.join(str(exc).split())[:160]})") from None
    model.eval()
    return model
