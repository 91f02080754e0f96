"""2D-to-3D lifting network (Martinez-style) and the synthetic 2D-3D pairs it is trained on.

The input is the four keypoints in normalised camera coordinates (intrinsics removed), expressed relative to the
boom foot and divided by their spread, plus the boom foot's own coordinates, the log spread and the machine's
link-length ratios; the output is the camera-frame 3D of the four keypoints relative to the boom foot and the log
of (boom-foot depth x spread), both in boom lengths, so one network serves machines of any size.

References
----------
Martinez J., Hossain R., Romero J., Little J.J. (2017), A simple yet effective baseline for 3d human pose
estimation, ICCV.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from sitepose.core.camera import PinholeCamera
from sitepose.core.kinematics import MachineGeometry
from sitepose.errors import InputError, check_shape

__all__ = ["UNIT_CAMERA", "LiftingConfig", "LiftingNet", "NoiseModel", "PairSet", "lift", "lifting_features",
           "synthetic_pairs", "train_lifting"]

N_IN, N_OUT = 18, 10


@dataclass(frozen=True)
class LiftingConfig:
    """Width, number of residual blocks and dropout of the lifting network."""

    hidden: int = 512
    n_blocks: int = 2
    dropout: float = 0.5

    def to_dict(self) -> dict:
        return asdict(self)


class _Block(nn.Module):
    def __init__(self, width: int, dropout: float) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.Linear(width, width), nn.BatchNorm1d(width), nn.ReLU(inplace=True), nn.Dropout(dropout),
            nn.Linear(width, width), nn.BatchNorm1d(width), nn.ReLU(inplace=True), nn.Dropout(dropout))

    def forward(self, x):
        return x + self.body(x)


class LiftingNet(nn.Module):
    """Linear - (Linear, BN, ReLU, Dropout) x 2 with a residual link, repeated ``n_blocks`` times - Linear."""

    def __init__(self, config: LiftingConfig) -> None:
        super().__init__()
        self.config = config
        self.inp = nn.Linear(N_IN, config.hidden)
        self.blocks = nn.Sequential(*(_Block(config.hidden, config.dropout) for _ in range(config.n_blocks)))
        self.out = nn.Linear(config.hidden, N_OUT)

    def forward(self, x):
        return self.out(self.blocks(self.inp(x)))


@dataclass(frozen=True)
class NoiseModel:
    """2D keypoint errors like the detector's: per-keypoint standard deviation as a fraction of the box diagonal,
    plus a rate of gross outliers (a point displaced by 5 to 20 % of the diagonal)."""

    sigma_frac: tuple[float, float, float, float] = (0.006, 0.006, 0.006, 0.009)
    outlier_rate: float = 0.01

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_errors(cls, err_px: np.ndarray, extent_px: np.ndarray, labelled: np.ndarray,
                    outlier_frac: float = 0.05) -> NoiseModel:
        """Fit to measured errors: ``err_px`` (N, 4) Euclidean keypoint errors, ``extent_px`` (N,) the diagonal
        of the true keypoints' box, ``labelled`` (N, 4) which to use. Errors above ``outlier_frac`` of the extent
        are outliers; the rest give sigma per keypoint from their median (Rayleigh: median = 1.1774 sigma)."""
        err = check_shape("err_px", err_px, (-1, 4))
        r = err / np.maximum(np.asarray(extent_px, float), 1e-9)[:, None]
        lab = np.asarray(labelled, bool) & np.isfinite(r)
        if not lab.any():
            raise InputError("NoiseModel.from_errors: no labelled keypoint errors to fit")
        out = lab & (r > outlier_frac)
        inl = lab & ~out
        sig = [float(np.median(r[inl[:, k], k]) / np.sqrt(2 * np.log(2))) if inl[:, k].any() else outlier_frac / 3
               for k in range(4)]
        return cls(sigma_frac=tuple(round(s, 5) for s in sig), outlier_rate=round(float(out.sum() / lab.sum()), 4))

    def apply(self, points_px: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Noisy copy of points (N, 4, 2) px."""
        p = np.asarray(points_px, float)
        diag = np.linalg.norm(p.max(1) - p.min(1), axis=-1)[:, None, None]
        noisy = p + rng.standard_normal(p.shape) * np.asarray(self.sigma_frac)[None, :, None] * diag
        out = rng.random(p.shape[:2]) < self.outlier_rate
        jump = rng.uniform(0.05, 0.2, p.shape[:2])[..., None] * diag * _unit(rng, p.shape[:2])
        return np.where(out[..., None], noisy + jump, noisy)


def _unit(rng, shape):
    a = rng.uniform(0, 2 * np.pi, shape)
    return np.stack([np.cos(a), np.sin(a)], -1)


def _geom_features(geometry: MachineGeometry) -> np.ndarray:
    b = geometry.boom_m
    return np.array([geometry.stick_m / b, geometry.bucket_m / b, geometry.boom_foot_x_m / b,
                     geometry.boom_foot_z_m / b])


def lifting_features(points_px, camera: PinholeCamera, geometry: MachineGeometry, up_cam,
                     height_m) -> tuple[np.ndarray, np.ndarray]:
    """Network input (N, 18) and the spread (N,) from keypoints (N, 4, 2) px.

    ``up_cam`` (N, 3) or (3,) is the world's up direction in the camera frame and ``height_m`` (N,) or scalar the
    camera's height above the machine's ground: the same camera pose the kinematic fit is given.
    """
    p = np.asarray(points_px, float)
    n = np.stack([(p[..., 0] - camera.cx) / camera.fx, (p[..., 1] - camera.cy) / camera.fy], -1)
    rel = n[:, 1:] - n[:, :1]
    spread = np.sqrt(np.mean(np.sum(rel**2, -1), -1)) + 1e-9
    g = np.broadcast_to(_geom_features(geometry), (len(p), 4))
    up = np.broadcast_to(np.asarray(up_cam, float), (len(p), 3))
    h = np.broadcast_to(np.asarray(height_m, float), (len(p),)) / geometry.boom_m
    feats = np.concatenate([(rel / spread[:, None, None]).reshape(len(p), 6), n[:, 0], np.log(spread)[:, None], g,
                            up, h[:, None] / 5.0, np.log(_plane_depth(n[:, 0], up, h, g[:, 3]))[:, None]], 1)
    return feats.astype(np.float32), spread


def _plane_depth(n0, up, h_boom, foot_z_boom) -> np.ndarray:
    """Depth (in boom lengths) at which the boom-foot ray meets the horizontal plane at boom-foot height; the
    network's depth output is a correction of it. Rays that never meet it get 50 boom lengths."""
    ray = np.concatenate([n0, np.ones((len(n0), 1))], 1)
    along = np.einsum("nc,nc->n", ray, up)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (foot_z_boom - h_boom) / along
    return np.where((t > 0) & np.isfinite(t), np.clip(t, 0.05, 50.0), 50.0)


def _targets(points_cam_m, feats, boom_m):
    b = np.asarray(boom_m, float).reshape(-1, 1, 1)
    rel = (points_cam_m[:, 1:] - points_cam_m[:, :1]) / b
    return np.concatenate([rel.reshape(len(rel), 9),
                           (np.log(points_cam_m[:, 0, 2] / b[:, 0, 0]) - feats[:, 17])[:, None]], 1).astype(np.float32)


def _decode(out, points_px, camera, feats, geometry) -> np.ndarray:
    b = geometry.boom_m
    p = np.asarray(points_px, float)
    z0 = np.exp(out[:, 9] + feats[:, 17]) * b
    root = np.stack([(p[:, 0, 0] - camera.cx) / camera.fx * z0, (p[:, 0, 1] - camera.cy) / camera.fy * z0, z0], -1)
    rel = out[:, :9].reshape(-1, 3, 3) * b
    return np.concatenate([root[:, None], root[:, None] + rel], 1)


@dataclass(frozen=True)
class PairSet:
    """Synthetic 2D-3D pairs: one normalised camera (fx = fy = 1, centre 0) for all, since features drop the
    intrinsics; ``points_px`` are then normalised coordinates."""

    points_px: np.ndarray      # (N, 4, 2)
    points_cam_m: np.ndarray   # (N, 4, 3)
    up_cam: np.ndarray         # (N, 3)
    height_m: np.ndarray       # (N,)
    boom_m: np.ndarray         # (N,)
    lengths_m: np.ndarray      # (N, 3)
    q_rad: np.ndarray          # (N, 4)


UNIT_CAMERA = PinholeCamera(1.0, 1.0, 0.0, 0.0)


def synthetic_pairs(geometry: MachineGeometry, n: int, rng=None, *, distance_m=(4.0, 45.0),
                    noise: NoiseModel | None = None, length_jitter: float = 0.1) -> PairSet:
    """Random poses seen by random cameras, vectorised.

    Joint angles uniform within the limits, machine yaw uniform, camera 1 to 12 m high at a log-uniform
    horizontal distance, aimed near the arm, horizontal field of view 40 to 90 deg (points outside it are
    dropped); ``noise`` perturbs the 2D points, measured in px of a 1280-px-wide image. With ``length_jitter``
    each sample's link lengths are scaled by up to that fraction (one network for many sizes).
    """
    rng = np.random.default_rng(rng)
    m = int(n * 1.6) + 16
    scale = rng.uniform(1 - length_jitter, 1 + length_jitter, (m, 3))
    lengths = geometry.lengths_m * scale
    q = geometry.limits.sample(m, rng)
    incl = np.cumsum(q[:, 1:], 1)
    steps = lengths[..., None] * np.stack([np.cos(incl), np.sin(incl)], -1)
    planar = np.concatenate([np.zeros((m, 1, 2)), np.cumsum(steps, 1)], 1) + [geometry.boom_foot_x_m,
                                                                               geometry.boom_foot_z_m]
    yaw = rng.uniform(-np.pi, np.pi, m)
    world = np.stack([planar[..., 0] * np.cos(yaw)[:, None], planar[..., 0] * np.sin(yaw)[:, None],
                      planar[..., 1]], -1)
    d = np.exp(rng.uniform(*np.log(distance_m), m))
    az = rng.uniform(-np.pi, np.pi, m)
    eye = np.stack([d * np.cos(az), d * np.sin(az), rng.uniform(1.0, 12.0, m)], -1)
    target = world.mean(1) + rng.normal(0, 0.15, (m, 3)) * lengths[:, :1]
    zc = target - eye
    zc /= np.linalg.norm(zc, axis=1, keepdims=True)
    xc = np.cross(zc, [0.0, 0.0, 1.0])
    xc /= np.linalg.norm(xc, axis=1, keepdims=True)
    yc = np.cross(zc, xc)
    rot = np.stack([xc, yc, zc], -1)                                    # world_from_camera rotation
    pc = np.einsum("nji,nkj->nki", rot, world - eye[:, None])           # R^T (p - eye)
    hfov = np.radians(rng.uniform(40, 90, m))
    f = 1.0 / np.tan(hfov / 2)                                          # normalised half-width = 1
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = pc[..., :2] / pc[..., 2:3]
    ok = (pc[..., 2] > 0.5).all(1) & (np.abs(uv[..., 0]) * f[:, None] < 1).all(1) & \
        (np.abs(uv[..., 1]) * f[:, None] < 0.75).all(1)
    idx = np.flatnonzero(ok)[:n]
    if len(idx) < n:
        extra = synthetic_pairs(geometry, n - len(idx), rng, distance_m=distance_m, noise=None,
                                length_jitter=length_jitter)
    uv = uv[idx]
    if noise is not None:
        px = uv * (640 * f[idx])[:, None, None]
        uv = noise.apply(px, rng) / (640 * f[idx])[:, None, None]
    up = rot[idx, 2, :]                                                 # world z in camera coordinates
    out = PairSet(uv, pc[idx], up, eye[idx, 2], lengths[idx, 0], lengths[idx], q[idx])
    if len(idx) < n:
        out = PairSet(*(np.concatenate([getattr(out, k), getattr(extra, k)]) for k in PairSet.__dataclass_fields__))
    return out


def _pair_features(pairs: PairSet, geometry: MachineGeometry):
    feats, spread = lifting_features(pairs.points_px, UNIT_CAMERA, geometry, pairs.up_cam, pairs.height_m)
    b = pairs.boom_m
    feats[:, 9] = pairs.lengths_m[:, 1] / b
    feats[:, 10] = pairs.lengths_m[:, 2] / b
    feats[:, 11] = geometry.boom_foot_x_m / b
    feats[:, 12] = geometry.boom_foot_z_m / b
    feats[:, 16] = pairs.height_m / b / 5.0
    feats[:, 17] = np.log(_plane_depth(pairs.points_px[:, 0], pairs.up_cam, pairs.height_m / b,
                                       geometry.boom_foot_z_m / b))
    return feats, spread


def train_lifting(geometries: list[MachineGeometry], *, n_train: int = 120000, epochs: int = 8,
                  config: LiftingConfig | None = None, noise: NoiseModel | None = None, lr: float = 2e-3,
                  batch: int = 256, seed: int = 0, progress=None) -> tuple[LiftingNet, dict]:
    """Train on synthetic pairs (Adam at ``lr`` with exponential decay, as in the study); returns (net, report)."""
    noise = noise or NoiseModel()
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    per = n_train // len(geometries)
    xs, ys = [], []
    for g in geometries:
        pairs = synthetic_pairs(g, per, rng, noise=noise)
        f, _ = _pair_features(pairs, g)
        xs.append(f)
        ys.append(_targets(pairs.points_cam_m, f, pairs.boom_m))
    x = torch.from_numpy(np.concatenate(xs))
    y = torch.from_numpy(np.concatenate(ys))
    net = LiftingNet(config or LiftingConfig())
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=0.8)
    gen = torch.Generator().manual_seed(seed)
    losses = []
    for _ in range(epochs):
        net.train()
        perm = torch.randperm(len(x), generator=gen)
        total = 0.0
        for i in range(0, len(x) - batch + 1, batch):
            idx = perm[i:i + batch]
            loss = nn.functional.mse_loss(net(x[idx]), y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        sched.step()
        losses.append(total / len(x))
        if progress is not None:
            progress()
    net.eval()
    return net, {"loss_per_epoch": losses, "n_train": len(x), "noise": noise.to_dict()}


def lift(net: LiftingNet, points_px, camera: PinholeCamera, geometry: MachineGeometry, world_from_camera,
         ground_z_m: float = 0.0) -> np.ndarray:
    """Camera-frame 3D keypoints (N, 4, 3) m from 2D keypoints (N, 4, 2) or (4, 2) px.

    ``world_from_camera`` (a RigidTransform) supplies the camera's up direction and height above the ground.
    """
    p = np.asarray(points_px, float)
    single = p.ndim == 2
    p = p[None] if single else p
    check_shape("points_px", p, (-1, 4, 2))
    if not np.isfinite(p).all():
        raise InputError("points_px: lifting needs all four keypoints finite")
    up = world_from_camera.rotation[2, :]
    height = world_from_camera.translation_m[2] - ground_z_m
    feats, _ = lifting_features(p, camera, geometry, up, height)
    net.eval()
    with torch.no_grad():
        out = net(torch.from_numpy(feats)).numpy().astype(float)
    res = _decode(out, p, camera, feats, geometry)
    return res[0] if single else res
