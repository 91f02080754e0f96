"""Training of the keypoint network and the machine detector: deterministic for a seed, checkpointed, resumable.

The keypoint loss is the study's L2 between predicted and Gaussian target heatmaps, summed over every stack
(intermediate supervision); keypoints outside the crop or unlabelled carry no weight. The detector (a one-stack
hourglass on the whole letterboxed image) learns a centre heatmap per machine and the log box size at the
centre (the CenterNet idea). Optimiser: Adam with cosine decay (the study used RMSprop at 2e-4; Adam at 1e-3
converges in far fewer CPU steps here).

References
----------
Newell A., Yang K., Deng J. (2016), Stacked Hourglass Networks for Human Pose Estimation, ECCV.
Zhou X., Wang D., Krähenbühl P. (2019), Objects as Points, arXiv:1904.07850 (centre heatmap and size).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from sitepose.errors import InputError
from sitepose.keypoints.dataset import CropSampler, DetectorSampler, ImageRecord
from sitepose.keypoints.hourglass import HourglassConfig, StackedHourglass, grow_outputs

__all__ = ["DETECTOR_CONFIG", "DETECTOR_CONFIGS", "TrainReport", "detector_loss", "keypoint_loss", "train_network"]

DETECTOR_CONFIGS = {
    "small": HourglassConfig("detector", n_stacks=1, channels=32, input_px=128, n_keypoints=3, depth=3,
                             sigma_px=1.5),
    "wide": HourglassConfig("detector-wide", n_stacks=2, channels=48, input_px=128, n_keypoints=3, depth=3,
                            sigma_px=1.5),
    # The wide detector plus each of the four keypoints' offset from the centre (3 + 2 x 4 outputs).
    "pose": HourglassConfig("detector-pose", n_stacks=2, channels=48, input_px=128, n_keypoints=11, depth=3,
                            sigma_px=1.5),
}
DETECTOR_CONFIG = DETECTOR_CONFIGS["pose"]


@dataclass(frozen=True)
class TrainReport:
    """Loss history (one value per logged step), steps done, wall time (s) and samples seen."""

    losses: list = field(default_factory=list)
    steps: int = 0
    seconds: float = 0.0
    samples: int = 0

    def to_dict(self) -> dict:
        return {"losses": self.losses, "steps": self.steps, "seconds": self.seconds, "samples": self.samples}


FOREGROUND_WEIGHT = 10.0


def keypoint_loss(pred: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """L2 against the targets over all stacks: pred (B, S, K, H, W), target (B, K, H, W), weight (B, K).

    Each pixel's squared error is weighted by ``1 + FOREGROUND_WEIGHT * target`` so that the few pixels near a
    keypoint are not drowned by the background (a network that outputs zeros is otherwise a strong local minimum
    for small Gaussians).
    """
    fg = 1.0 + FOREGROUND_WEIGHT * target[:, None]
    diff = (pred - target[:, None]) ** 2 * fg * weight[:, None, :, None, None]
    return diff.mean() * 100.0


def detector_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Centre-heatmap L2 plus L1 of the log box size where ``mask`` (B, H, W) is set, summed over every stack
    (intermediate supervision); pred (B, S, 3, H, W). With keypoint offsets (pred (B, S, 3 + 2 K, H, W), mask
    (B, 1 + K, H, W)), plus their L1 where each keypoint's mask is set."""
    heat = ((pred[:, :, 0] - target[:, None, 0]) ** 2).mean(dim=(0, 2, 3)).sum() * 100.0
    n_stacks = pred.shape[1]
    if mask.dim() == 3:
        mask = mask[:, None]
    m = mask[:, None, :1]
    size = (torch.abs(pred[:, :, 1:3] - target[:, None, 1:3]) * m).sum() / (2 * m.sum() * n_stacks).clamp(min=1.0)
    loss = heat + 2 * size * n_stacks
    if mask.shape[1] > 1:
        mk = mask[:, None, 1:].repeat_interleave(2, dim=2)
        off = (torch.abs(pred[:, :, 3:] - target[:, None, 3:]) * mk).sum() / (mk.sum() * n_stacks).clamp(min=1.0)
        loss = loss + 2 * off * n_stacks
    return loss


def _batches(n: int, batch: int, rng: np.random.Generator):
    order = rng.permutation(n)
    for i in range(0, n - batch + 1, batch):
        yield order[i:i + batch]


def train_network(records: list[ImageRecord], config: HourglassConfig, *, kind: str = "keypoints",
                  steps: int = 1000, batch: int = 16, lr: float = 1e-3, seed: int = 0,
                  checkpoint: str | Path | None = None, resume: bool = False, checkpoint_every: int = 200,
                  time_budget_s: float | None = None, augment: bool = True,
                  init: StackedHourglass | None = None, noise_prob: float = 0.0,
                  on_step: Callable[[int, float], None] | None = None,
                  device: str = "cpu") -> tuple[StackedHourglass, TrainReport]:
    """Train a keypoint network (``kind="keypoints"``) or the detector (``kind="detector"``).

    The same seed and data give the same weights (single-threaded data, seeded torch). With ``resume`` and an
    existing ``checkpoint`` training continues from its step; a checkpoint is written every
    ``checkpoint_every`` steps and at the end. ``time_budget_s`` stops early (a checkpoint is written).
    ``init`` (a network of the same config) fine-tunes from its weights instead of a fresh start.
    ``noise_prob``: the detector's share of random-noise negatives (:class:`DetectorSampler`).
    ``device``: a torch device ("cpu", "cuda"); the data are made on the CPU either way, the returned network
    and the checkpoints are on the CPU.
    """
    if kind not in ("keypoints", "detector"):
        raise InputError(f"kind: must be 'keypoints' or 'detector', got {kind!r}")
    if steps < 1 or batch < 1:
        raise InputError(f"steps and batch: must be >= 1, got {steps} and {batch}")
    torch.manual_seed(seed)
    sampler = (CropSampler(records, config.input_px, config.sigma_px, augment=augment, seed=seed)
               if kind == "keypoints" else
               DetectorSampler(records, config.input_px, config.sigma_px, augment=augment, seed=seed,
                               pose=config.n_keypoints > 3, noise_prob=noise_prob))
    batch = min(batch, len(sampler))
    net = StackedHourglass(config)
    if init is not None:
        if replace(init.config, name=config.name, n_keypoints=config.n_keypoints) != config:
            raise InputError(f"init: its config {init.config.name!r} differs from the one trained, {config.name!r}")
        grow_outputs(init, net)
    net.to(device)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: float(0.5 * (1 + np.cos(np.pi * min(s, steps) / steps))))
    step, losses = 0, []
    ckpt = Path(checkpoint) if checkpoint else None
    if resume and ckpt is not None and ckpt.is_file():
        state = torch.load(ckpt, map_location="cpu", weights_only=True)
        net.load_state_dict(state["net"])
        opt.load_state_dict(state["opt"])                        # Adam's state follows its parameters' device
        sched.load_state_dict(state["sched"])
        step, losses = int(state["step"]), list(state["losses"])
    loss_fn = keypoint_loss if kind == "keypoints" else detector_loss
    t0 = time.perf_counter()
    epoch = step * batch // len(sampler)

    def save() -> None:
        if ckpt is not None:
            import io

            from sitepose.io.results import write_bytes_atomic

            buf = io.BytesIO()
            torch.save({"net": {k: v.cpu() for k, v in net.state_dict().items()}, "opt": opt.state_dict(),
                        "sched": sched.state_dict(),
                        "step": int(step), "losses": [float(v) for v in losses], "config": config.to_dict(),
                        "kind": kind}, buf)
            write_bytes_atomic(ckpt, buf.getvalue())

    net.train()
    done = False
    while not done:
        sampler.epoch = epoch
        rng = np.random.default_rng([seed, epoch])
        batches = list(_batches(len(sampler), batch, rng))
        skip = step - epoch * len(batches)  # resuming inside an epoch
        for b in batches[max(skip, 0):]:
            items = [sampler[int(i)] for i in b]
            x = torch.from_numpy(np.stack([it[0] for it in items])).to(device)
            y = torch.from_numpy(np.stack([it[1] for it in items])).to(device)
            w = torch.from_numpy(np.stack([it[2] for it in items])).to(device)
            loss = loss_fn(net(x), y, w)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            step += 1
            losses.append(float(loss.detach()))
            if on_step is not None:
                on_step(step, losses[-1])
            if step % checkpoint_every == 0:
                save()
            over = time_budget_s is not None and time.perf_counter() - t0 > time_budget_s
            if step >= steps or over:
                done = True
                break
        epoch += 1
    save()
    net.cpu().eval()
    return net, TrainReport(losses, step, round(time.perf_counter() - t0, 1), step * batch)
