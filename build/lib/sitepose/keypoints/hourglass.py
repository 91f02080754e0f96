"""A stacked hourglass network in one short module, with a frozen config and intermediate supervision.

References
----------
Newell A., Yang K., Deng J. (2016), Stacked Hourglass Networks for Human Pose Estimation, ECCV.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from sitepose.errors import InputError

__all__ = ["CONFIGS", "Hourglass", "HourglassConfig", "StackedHourglass", "get_config"]


@dataclass(frozen=True)
class HourglassConfig:
    """Shape of one stacked-hourglass network.

    ``input_px`` is the side of the square input crop; heatmaps come out at ``input_px // 4``. ``depth`` is the
    number of down-sampling steps inside each hourglass. ``sigma_px`` is the standard deviation of the Gaussian
    targets in heatmap pixels.
    """

    name: str = "compact"
    n_stacks: int = 2
    channels: int = 32
    input_px: int = 128
    n_keypoints: int = 4
    depth: int = 3
    sigma_px: float = 1.5

    def __post_init__(self) -> None:
        for key in ("n_stacks", "channels", "input_px", "n_keypoints", "depth"):
            v = getattr(self, key)
            if not isinstance(v, int) or v < 1:
                raise InputError(f"{key}: must be a positive integer, got {v!r}")
        if self.input_px % (4 * 2**self.depth):
            raise InputError(f"input_px: must be a multiple of {4 * 2**self.depth} for depth {self.depth}, "
                             f"got {self.input_px}")
        if self.channels % 2:
            raise InputError(f"channels: must be even, got {self.channels}")

    @property
    def heatmap_px(self) -> int:
        return self.input_px // 4

    def to_dict(self) -> dict:
        return asdict(self)


CONFIGS = {
    "paper": HourglassConfig("paper", n_stacks=4, channels=256, input_px=256, depth=4, sigma_px=1.0),
    "compact": HourglassConfig("compact"),
    "wide": HourglassConfig("wide", n_stacks=2, channels=64, input_px=128, depth=3, sigma_px=1.5),
    "tiny": HourglassConfig("tiny", n_stacks=1, channels=16, input_px=64, depth=2, sigma_px=1.5),
}


def get_config(name: str) -> HourglassConfig:
    """One of the named configurations: ``paper`` (the study's 4 stacks), ``compact`` (2 x 32), ``wide`` (2 x 64,
    the same input and heatmaps as compact), ``tiny`` (tests)."""
    if name not in CONFIGS:
        raise InputError(f"config: must be one of {sorted(CONFIGS)}, got {name!r}")
    return CONFIGS[name]


class Residual(nn.Module):
    """Bottleneck residual module (BN-ReLU-conv pre-activation), ``c_in`` -> ``c_out`` channels."""

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        mid = c_out // 2
        self.body = nn.Sequential(
            nn.BatchNorm2d(c_in), nn.ReLU(inplace=True), nn.Conv2d(c_in, mid, 1),
            nn.BatchNorm2d(mid), nn.ReLU(inplace=True), nn.Conv2d(mid, mid, 3, padding=1),
            nn.BatchNorm2d(mid), nn.ReLU(inplace=True), nn.Conv2d(mid, c_out, 1),
        )
        self.skip = nn.Identity() if c_in == c_out else nn.Conv2d(c_in, c_out, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x) + self.skip(x)


class Hourglass(nn.Module):
    """One recursive hourglass of ``depth`` levels: pool, recurse, upsample, add the skip branch."""

    def __init__(self, depth: int, channels: int) -> None:
        super().__init__()
        self.up1 = Residual(channels, channels)
        self.low1 = Residual(channels, channels)
        self.low2 = Hourglass(depth - 1, channels) if depth > 1 else Residual(channels, channels)
        self.low3 = Residual(channels, channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        low = self.low3(self.low2(self.low1(nn.functional.max_pool2d(x, 2))))
        return self.up1(x) + nn.functional.interpolate(low, scale_factor=2, mode="nearest")


class StackedHourglass(nn.Module):
    """Stem (stride 4), ``n_stacks`` hourglasses each with a heatmap head, re-injected into the next stack.

    The stem pools before its residual modules (cheaper than the original's order).

    ``forward`` takes (B, 3, S, S) float images in [0, 1] and returns (B, n_stacks, K, S/4, S/4): every stack's
    heatmaps, for intermediate supervision; the last one is the prediction.
    """

    def __init__(self, config: HourglassConfig) -> None:
        super().__init__()
        self.config = config
        c, k = config.channels, config.n_keypoints
        self.stem = nn.Sequential(
            nn.Conv2d(3, c // 2, 7, stride=2, padding=3), nn.BatchNorm2d(c // 2), nn.ReLU(inplace=True),
            nn.MaxPool2d(2), Residual(c // 2, c), Residual(c, c),
        )
        self.hourglasses = nn.ModuleList(Hourglass(config.depth, c) for _ in range(config.n_stacks))
        self.features = nn.ModuleList(
            nn.Sequential(Residual(c, c), nn.Conv2d(c, c, 1), nn.BatchNorm2d(c), nn.ReLU(inplace=True))
            for _ in range(config.n_stacks))
        self.heads = nn.ModuleList(nn.Conv2d(c, k, 1) for _ in range(config.n_stacks))
        self.merge_features = nn.ModuleList(nn.Conv2d(c, c, 1) for _ in range(config.n_stacks - 1))
        self.merge_heatmaps = nn.ModuleList(nn.Conv2d(k, c, 1) for _ in range(config.n_stacks - 1))
        self.register_buffer("mean", torch.tensor([0.45, 0.45, 0.45]).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor([0.25, 0.25, 0.25]).view(1, 3, 1, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.stem((x - self.mean) / self.std)
        outputs = []
        for i in range(self.config.n_stacks):
            feat = self.features[i](self.hourglasses[i](x))
            heat = self.heads[i](feat)
            outputs.append(heat)
            if i < self.config.n_stacks - 1:
                x = x + self.merge_features[i](feat) + self.merge_heatmaps[i](heat)
        return torch.stack(outputs, dim=1)


def grow_outputs(source: StackedHourglass, target: StackedHourglass) -> StackedHourglass:
    """Copy ``source``'s weights into ``target``, a network of the same shape with as many or more outputs: the
    first outputs keep their weights, the new ones start at zero in the heads and in the re-injection into the
    next stack, so ``target`` first computes what ``source`` does on the shared outputs."""
    k = source.config.n_keypoints
    if target.config.n_keypoints < k:
        raise InputError(f"grow_outputs: {target.config.n_keypoints} outputs cannot hold {k}")
    state = target.state_dict()
    with torch.no_grad():
        for name, value in source.state_dict().items():
            if state[name].shape == value.shape:
                state[name].copy_(value)
            elif name.startswith("heads."):
                state[name].zero_()
                state[name][:k].copy_(value)
            else:  # merge_heatmaps.*.weight: (channels, outputs, 1, 1)
                state[name].zero_()
                state[name][:, :k].copy_(value)
    target.load_state_dict(state)
    return target
