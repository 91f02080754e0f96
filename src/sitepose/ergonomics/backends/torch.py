"""PyTorch backend: a root-relative 3D pose network trained and evaluated on COCO-style 3D annotations.

The network lifts the 18 2D joints (pixels normalised by each image's intrinsics, made root-relative and scaled by
their spread), and in a lifter reading :data:`INPUTS_LANDMARKS` also BlazePose's 33 landmarks normalised the same
way (the face, hands and feet say which way a person faces), to 18 root-relative 3D joints in metres in the camera
frame: a residual MLP after Martinez et al. (2017), small enough to train on a CPU in minutes. Data: the CP3D /
3DMPPE annotation layout read by :func:`sitepose.ergonomics.mocap.load_coco3d` (``keypoints_cam`` in mm,
``cam_param`` focal/princpt per image).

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

__all__ = ["INPUTS_JOINTS", "INPUTS_LANDMARKS", "LifterConfig", "LifterEnsemble", "PoseLifter", "evaluate_lifter",
           "lift", "load_lifter", "normalise_2d", "save_lifter", "train_lifter"]

_ROOT = JOINTS.index("pelvis")
BUILTIN_LIFTER = Path(__file__).resolve().parents[1] / "models" / "lifter.pt"  # made by `ergo train-lifter --renders`
# What a network reads (stored in its file): the 18 joints' 2D, or those and BlazePose's 33 landmarks' 2D, each
# normalised by normalise_2d.
INPUTS_JOINTS = "joints18"
INPUTS_LANDMARKS = "joints18+landmarks33"
INPUTS = INPUTS_JOINTS       # a file without the entry (the first format) reads the 18 joints
_WIDTH = {INPUTS_JOINTS: 18, INPUTS_LANDMARKS: 18 + 33}   # 2D points a network reads


@dataclass(frozen=True)
class LifterConfig:
    """Width, residual blocks and dropout of the lifting network, and what it reads (:data:`INPUTS_JOINTS` or
    :data:`INPUTS_LANDMARKS`)."""

    hidden: int = 256
    blocks: int = 2
    dropout: float = 0.1
    inputs: str = INPUTS_JOINTS


class _Block(nn.Module):
    def __init__(self, width: int, dropout: float) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(width, width), nn.BatchNorm1d(width), nn.ReLU(), nn.Dropout(dropout),
                                 nn.Linear(width, width), nn.BatchNorm1d(width), nn.ReLU(), nn.Dropout(dropout))

    def forward(self, x):
        return x + self.net(x)


class PoseLifter(nn.Module):
    """18 x 2 normalised joints (and 33 x 2 landmarks) -> 18 x 3 root-relative joints (m)."""

    def __init__(self, config: LifterConfig = LifterConfig()) -> None:
        super().__init__()
        if config.inputs not in _WIDTH:
            raise InputError(f"lifter inputs {config.inputs!r}: expected {INPUTS_JOINTS!r} or {INPUTS_LANDMARKS!r}")
        self.config = config
        self.n_in = 2 * _WIDTH[config.inputs]
        self.inp = nn.Linear(self.n_in, config.hidden)
        self.blocks = nn.Sequential(*(_Block(config.hidden, config.dropout) for _ in range(config.blocks)))
        self.out = nn.Linear(config.hidden, 54)

    def forward(self, x):
        return self.out(self.blocks(torch.relu(self.inp(x.reshape(len(x), self.n_in))))).reshape(-1, 18, 3)


class LifterEnsemble(nn.Module):
    """The mean of lifters of one configuration trained from different seeds (three: 4 mm less MPJPE than one on
    the held-out renders, ``benchmarks/results/ergonomics_lifter3d.json``)."""

    def __init__(self, members) -> None:
        super().__init__()
        self.members = nn.ModuleList(members)
        self.config = self.members[0].config

    def forward(self, x):
        return torch.stack([m(x) for m in self.members]).mean(0)


def normalise_2d(keypoints_px, K, landmarks_px=None) -> np.ndarray:
    """(N, 18, 2) px and (N, 3, 3) intrinsics -> (N, 18, 2) root-relative normalised coordinates, unit spread of
    the 18; with ``landmarks_px`` (N, 33, 2) -> (N, 51, 2), the landmarks after the joints on the same scale."""
    kp = np.asarray(keypoints_px, float)
    if landmarks_px is not None:
        kp = np.concatenate([kp, np.asarray(landmarks_px, float)], axis=1)
    k = np.asarray(K, float)
    n = np.stack([(kp[..., 0] - k[:, None, 0, 2]) / k[:, None, 0, 0],
                  (kp[..., 1] - k[:, None, 1, 2]) / k[:, None, 1, 1]], -1)
    n = n - n[:, _ROOT:_ROOT + 1]
    spread = np.sqrt((n[:, :18] ** 2).sum(-1).mean(-1))[:, None, None]
    return n / np.maximum(spread, 1e-9)


def _inputs(config: LifterConfig, keypoints_px, K, landmarks_px) -> np.ndarray:
    """The network's input for its ``config.inputs``; InputError when the landmarks it reads are missing."""
    if config.inputs == INPUTS_LANDMARKS:
        if landmarks_px is None:
            raise InputError(f"this lifter reads {INPUTS_LANDMARKS!r}: BlazePose's 33 landmarks are needed beside "
                             "the 18 joints")
        return normalise_2d(keypoints_px, K, landmarks_px)
    return normalise_2d(keypoints_px, K)


def _targets(data: Coco3D) -> np.ndarray:
    j = data.keypoints_cam_m
    return j - j[:, _ROOT:_ROOT + 1]


def train_lifter(data: Coco3D, config: LifterConfig = LifterConfig(), steps: int = 300, batch: int = 64,
                 lr: float = 2e-3, rng=None, landmarks_px=None) -> tuple[PoseLifter, list[float]]:
    """Train on annotations (with ``landmarks_px`` (N, 33, 2) of each for a lifter reading them); returns the model
    (eval mode) and the loss (mean joint error, m) of every step."""
    if len(data.keypoints_cam_m) < 2:
        raise InputError("train_lifter: needs at least 2 annotations")
    gen = np.random.default_rng(rng)
    torch.manual_seed(int(gen.integers(2**31)))
    x = torch.as_tensor(_inputs(config, data.keypoints_img_px, data.K, landmarks_px), dtype=torch.float32)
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
def lift(model: PoseLifter | LifterEnsemble, keypoints_px, K, landmarks_px=None) -> np.ndarray:
    """Root-relative camera-frame joints (N, 18, 3) m from 2D joints (N, 18, 2) px and intrinsics (N, 3, 3), and
    BlazePose's 33 landmarks (N, 33, 2) px for a lifter reading them (:data:`INPUTS_LANDMARKS`)."""
    model.eval()
    x = torch.as_tensor(_inputs(model.config, keypoints_px, K, landmarks_px), dtype=torch.float32)
    return model(x).numpy().astype(float)


def evaluate_lifter(model: PoseLifter | LifterEnsemble, data: Coco3D) -> dict:
    """MPJPE and, for scale, the MPJPE of the training-free baseline that predicts the mean pose (a lifter of the
    18 joints: annotations have no landmarks)."""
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
    doc: dict = {"kind": "sitepose-lifter", "inputs": members[0].config.inputs, "config": asdict(members[0].config),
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
    foreign file, or one whose network reads other inputs than :data:`INPUTS_JOINTS` or :data:`INPUTS_LANDMARKS`
    (files without the entry are the first format: the 18 joints)."""
    path = Path(path)
    if not path.is_file():
        raise ModelWeightsError(f"{path}: no such model file")
    try:
        d = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a bad file
        raise ModelWeightsError(f"{path}: not a sitepose lifter model ({' '.join(str(exc).split())[:160]})") from None
    inputs = d.get("inputs", INPUTS) if isinstance(d, dict) else INPUTS
    if inputs not in _WIDTH:
        raise ModelWeightsError(f"{path}: a lifter reading {inputs!r}; this sitepose's lifters read "
                                f"{INPUTS_JOINTS!r} or {INPUTS_LANDMARKS!r} (retrain it with `sitepose ergo "
                                "train-lifter`)")
    try:
        states = d["members"] if "members" in d else [d["state"]]
        lifters = []
        for state in states:
            m = PoseLifter(LifterConfig(**{**d["config"], "inputs": inputs}))
            m.load_state_dict(state)
            lifters.append(m)
        model: PoseLifter | LifterEnsemble = lifters[0] if len(lifters) == 1 else LifterEnsemble(lifters)
    except Exception as exc:  # torch raises many types for a bad file
        raise ModelWeightsError(f"{path}: not a sitepose lifter model ({' '.join(str(exc).split())[:160]})") from None
    model.eval()
    return model
