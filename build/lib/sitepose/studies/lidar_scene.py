"""Simulated LiDAR workspace scans with exact truth: a sideways VLP-16 ray-cast against scene meshes.

Scene: ground (flat near the scanner, with a slope beyond ``slope_start_m``), debris, one or two excavators
(bucket or gripper, posed by the shared kinematics, moving during the sweep), target assets (propane tank,
plastic container, rubble) and the scanning robot. Ray casting uses Open3D's ``RaycastingScene``. Every point
carries a label (``LABELS``) and an instance id; truth holds joint angles, end effector, target poses and the
distances d1 (end effector to target), d2 (to ground) and d3 (to the machine body: house and cab) from the
exact meshes.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from sitepose.core.kinematics import MachineGeometry
from sitepose.errors import InputError
from sitepose.lidar.machine_model import SUPERSTRUCTURE, BoxSet, default_machine, end_effector_point, machine_boxes
from sitepose.lidar.scanner import MAX_RANGE_M, Vlp16Mount

__all__ = ["LABELS", "ExcavatorSpec", "LidarScene", "ScanUpdate", "TargetSpec", "random_scene", "scene_at",
           "simulate_update", "small_excavator", "study_scene"]

_CORNERS = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
LABELS = {"ground": 0, "scanner": 1, "excavator": 2, "target": 3, "debris": 4}
TARGET_SIZES_M = {"propane_tank": (1.3, 0.6, 0.6), "container": (1.2, 1.0, 0.9), "rubble": (1.4, 1.1, 0.5)}


def small_excavator() -> MachineGeometry:
    """The study-sized compact excavator shipped with the LiDAR stage."""
    return default_machine()


@dataclass(frozen=True)
class ExcavatorSpec:
    """One machine: where it stands, its joints at the update's middle and their rates, its tool."""

    base_xy_m: tuple
    track_yaw_rad: float
    q_rad: tuple                       # (swing, boom, stick, bucket) at t = update_s / 2
    tool: str = "bucket"
    opening_rad: float = 0.0
    q_rate_rad_s: tuple = (0.0, 0.0, 0.0, 0.0)
    geometry: MachineGeometry = field(default_factory=small_excavator)

    def q_at(self, dt_s: float) -> np.ndarray:
        return np.asarray(self.q_rad) + np.asarray(self.q_rate_rad_s) * dt_s


@dataclass(frozen=True)
class TargetSpec:
    kind: str                          # propane_tank, container, rubble
    center_xy_m: tuple
    yaw_rad: float


@dataclass(frozen=True)
class LidarScene:
    excavators: tuple
    targets: tuple = ()
    debris_xy_m: tuple = ()
    slope_deg: float = 0.0
    slope_start_m: float = 12.0
    slope_heading_rad: float = 0.0
    extent_m: float = 40.0
    robot: bool = True
    seed: int = 0

    def ground_z(self, xy) -> np.ndarray:
        """Ground height (m) at horizontal positions (..., 2): flat, then a ramp beyond ``slope_start_m``."""
        xy = np.asarray(xy, float)
        u = xy[..., 0] * np.cos(self.slope_heading_rad) + xy[..., 1] * np.sin(self.slope_heading_rad)
        return np.tan(np.radians(self.slope_deg)) * np.maximum(u - self.slope_start_m, 0.0)


@dataclass(frozen=True)
class ScanUpdate:
    """One simulated update: points (N, 3) in the scan frame, label and instance per point, firing time, truth."""

    points_m: np.ndarray
    labels: np.ndarray
    instance: np.ndarray
    t_s: np.ndarray
    truth: dict


def _o3d():
    import open3d as o3d

    return o3d


def _box_mesh(center, rot, half):
    o3d = _o3d()
    m = o3d.geometry.TriangleMesh.create_box(*(2 * np.asarray(half)))
    m.translate(-np.asarray(half))
    m.rotate(np.asarray(rot), center=(0, 0, 0))
    m.translate(np.asarray(center))
    return m


def _boxset_meshes(boxes: BoxSet):
    return [_box_mesh(c, r, h) for c, r, h in zip(boxes.centers_m, boxes.rotations, boxes.half_m)]


def _ground_mesh(scene: LidarScene, step_m: float = 1.0):
    o3d = _o3d()
    n = int(2 * scene.extent_m / step_m) + 1
    g = np.linspace(-scene.extent_m, scene.extent_m, n)
    xx, yy = np.meshgrid(g, g, indexing="ij")
    zz = scene.ground_z(np.stack([xx, yy], -1))
    verts = np.stack([xx.ravel(), yy.ravel(), zz.ravel()], -1)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    tri = np.concatenate([np.stack([a, a + n, a + 1], -1), np.stack([a + 1, a + n, a + n + 1], -1)])
    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(verts), o3d.utility.Vector3iVector(tri))


def _target_mesh(scene: LidarScene, t: TargetSpec, rng):
    """Mesh of one target resting on the ground, and its truth box (centre, yaw, size)."""
    o3d = _o3d()
    cx, cy = t.center_xy_m
    z0 = float(scene.ground_z(np.array([cx, cy])))
    c, s = np.cos(t.yaw_rad), np.sin(t.yaw_rad)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    size = np.array(TARGET_SIZES_M.get(t.kind, (0, 0, 0)), float)
    if t.kind == "propane_tank":      # a horizontal cylinder along the target's x axis
        m = o3d.geometry.TriangleMesh.create_cylinder(radius=size[1] / 2, height=size[0], resolution=24)
        m.rotate(rz @ np.array([[0, 0, 1.0], [0, 1, 0], [-1, 0, 0]]), center=(0, 0, 0))
    elif t.kind == "container":
        m = o3d.geometry.TriangleMesh.create_box(*size)
        m.translate(-size / 2)
        m.rotate(rz, center=(0, 0, 0))
    elif t.kind == "rubble":          # a flattened, roughened ellipsoid
        m = o3d.geometry.TriangleMesh.create_sphere(radius=0.5, resolution=8)
        v = np.asarray(m.vertices) * (size / 1.0)
        v *= 1.0 + 0.08 * np.asarray(rng.uniform(-1, 1, (len(v), 1)))
        m.vertices = o3d.utility.Vector3dVector(v @ rz.T)
    else:
        raise InputError(f"target kind: must be one of {sorted(TARGET_SIZES_M)}, got {t.kind!r}")
    v = np.asarray(m.vertices)
    m.translate(np.array([cx, cy, z0 - v[:, 2].min()]))
    v = np.asarray(m.vertices)
    center = np.array([cx, cy, (v[:, 2].min() + v[:, 2].max()) / 2])
    size_true = np.array([*size[:2], v[:, 2].max() - v[:, 2].min()])
    return m, {"kind": t.kind, "centroid_m": center, "yaw_rad": float(t.yaw_rad), "size_m": size_true}


def _distance(meshes, point) -> float:
    o3d = _o3d()
    sc = o3d.t.geometry.RaycastingScene()
    for m in meshes:
        sc.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
    return float(sc.compute_distance(o3d.core.Tensor(np.asarray(point, np.float32)[None])).numpy()[0])


def _excavator_at(scene: LidarScene, e: ExcavatorSpec, dt_s: float) -> BoxSet:
    base = np.array([*e.base_xy_m, float(scene.ground_z(np.array(e.base_xy_m)))])
    return machine_boxes(e.geometry, base, e.track_yaw_rad, e.q_at(dt_s), e.tool, e.opening_rad)


def scene_at(scene: LidarScene, dt_s: float) -> LidarScene:
    """The scene ``dt_s`` later: each machine's joints moved on at their rates (consecutive updates of a stream)."""
    return replace(scene, excavators=tuple(replace(e, q_rad=tuple(e.q_at(dt_s))) for e in scene.excavators))


def simulate_update(scene: LidarScene, mount: Vlp16Mount | None = None, rng=None, *, t0_s: float = 0.0,
                    n_slices: int = 6, noise_m: float = 0.015, dropout: float = 0.01) -> ScanUpdate:
    """Ray-cast one update of the sideways VLP-16 through the scene.

    Motion during the sweep: the update is cut into ``n_slices`` time slices and each slice's rays see the
    machines posed at that slice's time. Range noise is Gaussian with ``noise_m`` std (the VLP-16's +-3 cm is
    about 2 sigma), ranges are quantised to 2 mm, ``dropout`` of the returns are lost at random, and nothing
    beyond 100 m returns.
    """
    o3d = _o3d()
    rng = np.random.default_rng(rng)
    mount = mount or Vlp16Mount()
    rays = mount.rays(t0_s=t0_s)
    t_mid = mount.update_s / 2
    # Static geometry and its labels.
    static, static_lab = [_ground_mesh(scene)], [(LABELS["ground"], 0)]
    target_truth = []
    for k, t in enumerate(scene.targets):
        m, truth = _target_mesh(scene, t, np.random.default_rng(scene.seed + 1000 + k))
        static.append(m)
        static_lab.append((LABELS["target"], k))
        target_truth.append(truth)
    for k, (x, y) in enumerate(scene.debris_xy_m):
        half = rng.uniform(0.05, 0.15, 3)
        c = np.array([x, y, float(scene.ground_z(np.array([x, y]))) + half[2]])
        yaw = rng.uniform(0, np.pi)
        static.append(_box_mesh(c, np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0],
                                             [0, 0, 1]]), half))
        static_lab.append((LABELS["debris"], k))
    if scene.robot:
        static.append(_box_mesh([-0.1, 0, 0.2], np.eye(3), [0.35, 0.25, 0.2]))
        static.append(_box_mesh([0, 0, 0.65], np.eye(3), [0.05, 0.05, 0.25]))
        static_lab += [(LABELS["scanner"], 0)] * 2
    n = len(rays)
    hit_t = np.full(n, np.inf, np.float32)
    label = np.full(n, -1, np.int16)
    inst = np.full(n, -1, np.int16)
    edges = np.linspace(0, mount.update_s, n_slices + 1)
    for i in range(n_slices):
        sel = np.flatnonzero((rays.t_s >= edges[i]) & (rays.t_s < edges[i + 1]))
        meshes, labs = list(static), list(static_lab)
        t_slice = (edges[i] + edges[i + 1]) / 2
        for k, e in enumerate(scene.excavators):
            ms = _boxset_meshes(_excavator_at(scene, e, t_slice - t_mid))
            meshes += ms
            labs += [(LABELS["excavator"], k)] * len(ms)
        sc = o3d.t.geometry.RaycastingScene()
        for m in meshes:
            sc.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
        r = np.concatenate([rays.origins_m[sel], rays.directions[sel]], 1).astype(np.float32)
        ans = sc.cast_rays(o3d.core.Tensor(r))
        gid = ans["geometry_ids"].numpy().astype(np.int64)
        th = ans["t_hit"].numpy()
        ok = np.isfinite(th)
        lab_arr = np.array(labs, np.int16)
        hit_t[sel[ok]] = th[ok]
        label[sel[ok]] = lab_arr[gid[ok], 0]
        inst[sel[ok]] = lab_arr[gid[ok], 1]
    rng_m = hit_t.astype(float) + rng.normal(0, noise_m, n)
    rng_m = np.round(rng_m / 0.002) * 0.002
    keep = np.isfinite(rng_m) & (rng_m < MAX_RANGE_M) & (rng_m > 0.3) & (rng.random(n) >= dropout)
    pts = rays.origins_m[keep] + rays.directions[keep] * rng_m[keep, None]
    lab, ins, tt = label[keep], inst[keep], rays.t_s[keep]
    truth = _truth(scene, target_truth, lab, ins, tt, t_mid)
    truth["t0_s"] = t0_s
    return ScanUpdate(pts, lab.astype(np.int64), ins.astype(np.int64), tt, truth)


def _truth(scene, target_truth, lab, ins, tt, t_mid) -> dict:
    o3d = _o3d()
    ground = _ground_mesh(scene)
    target_meshes = [_target_mesh(scene, t, np.random.default_rng(scene.seed + 1000 + k))[0]
                     for k, t in enumerate(scene.targets)]
    del o3d
    machines, distances = [], []
    for k, e in enumerate(scene.excavators):
        seen = (lab == LABELS["excavator"]) & (ins == k)
        # The machine's truth at the mean time its points were fired (the sweep sees it then).
        t_seen = float(tt[seen].mean()) if seen.any() else t_mid
        dt = t_seen - t_mid
        q = e.q_at(dt)
        base = np.array([*e.base_xy_m, float(scene.ground_z(np.array(e.base_xy_m)))])
        ee = end_effector_point(e.geometry, base, e.track_yaw_rad, q, e.tool, e.opening_rad)
        boxes = machine_boxes(e.geometry, base, e.track_yaw_rad, q, e.tool, e.opening_rad)
        body = _boxset_meshes(boxes.subset(SUPERSTRUCTURE))
        heading = e.track_yaw_rad + q[0]
        machines.append({"id": k, "tool": e.tool, "base_m": base, "track_yaw_deg": np.degrees(e.track_yaw_rad),
                         "swing_deg": np.degrees(np.arctan2(np.sin(heading), np.cos(heading))),
                         "q_deg": np.degrees(q), "boom_deg": np.degrees(q[1]), "arm_deg": np.degrees(q[2]),
                         "end_effector_m": ee, "gripper_opening_deg": np.degrees(e.opening_rad)
                         if e.tool == "gripper" else None, "t_seen_s": t_seen, "n_points": int(seen.sum())})
        d2 = _distance([ground], ee)
        d3 = _distance(body, ee)
        for j, tm in enumerate(target_meshes):
            distances.append({"excavator": k, "target": j, "d1_m": _distance([tm], ee), "d2_m": d2, "d3_m": d3})
        if not target_meshes:
            distances.append({"excavator": k, "target": None, "d1_m": None, "d2_m": d2, "d3_m": d3})
    return {"excavators": machines, "targets": target_truth, "distances": distances,
            "slope_deg": scene.slope_deg, "n_points": len(lab)}


def study_scene(rng=None, n_excavators: int = 1, moving: bool = True) -> LidarScene:
    """The study's set-up: a compact excavator (and a second with a gripper) working near target assets."""
    return random_scene(rng, n_excavators=n_excavators, moving=moving)


def random_scene(rng=None, n_excavators: int = 1, moving: bool = True, slope_deg: float | None = None) -> LidarScene:
    """A random workspace: machines 6 to 11 m from the scanner, targets within their reach, debris, a slope."""
    rng = np.random.default_rng(rng)
    g = small_excavator()
    exc, targets = [], []
    kinds = ["propane_tank", "container", "rubble"]
    sector0 = rng.uniform(-np.pi, np.pi)
    for k in range(n_excavators):
        az = sector0 + k * rng.uniform(0.6 * np.pi, 1.4 * np.pi)
        dist = rng.uniform(6.5, 11.0)
        base = np.array([np.cos(az), np.sin(az)]) * dist
        # The arm points sideways or away, so the scanner sees both the arm and the target.
        heading = az + rng.choice([-1, 1]) * rng.uniform(np.radians(50), np.radians(110))
        yaw = rng.uniform(-np.pi, np.pi)
        tool = "bucket" if k % 2 == 0 else "gripper"
        opening = rng.uniform(np.radians(20), np.radians(70)) if tool == "gripper" else 0.0
        for _ in range(100):   # a pose whose tool stays at least 0.3 m above the ground
            q = np.array([heading - yaw, rng.uniform(np.radians(5), np.radians(40)),
                          rng.uniform(np.radians(-120), np.radians(-60)), rng.uniform(np.radians(-90), 0.0)])
            q[0] = np.arctan2(np.sin(q[0]), np.cos(q[0]))
            boxes = machine_boxes(g, np.array([*base, 0.0]), yaw, q, tool, opening)
            corners = boxes.centers_m[3:, None, :] + np.einsum(
                "bij,kj->bki", boxes.rotations[3:] * boxes.half_m[3:, None, :], _CORNERS)
            if corners[..., 2].min() > 0.3:
                break
        rate = (rng.uniform(-1, 1, 4) * np.radians([3.0, 2.0, 3.0, 4.0])) if moving else np.zeros(4)
        spec = ExcavatorSpec(tuple(base), float(yaw), tuple(q), tool, float(opening), tuple(rate), g)
        exc.append(spec)
        # Target near the reach, on the ground, a margin beyond the tool.
        ee = end_effector_point(g, np.array([*base, 0.0]), yaw, q, tool, opening)
        reach = np.hypot(*(ee[:2] - base))
        r = reach + rng.uniform(1.4, 2.4)
        side = heading + rng.uniform(-0.25, 0.25)
        targets.append(TargetSpec(kinds[(k + int(rng.integers(3))) % 3],
                                  tuple(base + r * np.array([np.cos(side), np.sin(side)])),
                                  float(rng.uniform(-np.pi / 2, np.pi / 2))))
    # Debris kept clear of machines and targets so that each object is its own cluster.
    occupied = [np.array(e.base_xy_m) for e in exc] + [np.array(t.center_xy_m) for t in targets]
    debris = []
    while len(debris) < 12:
        p = rng.uniform(-20, 20, 2)
        if np.hypot(*p) > 3 and all(np.hypot(*(p - o)) > 5.5 for o in occupied):
            debris.append(tuple(p))
    slope = float(rng.uniform(4, 12)) if slope_deg is None else slope_deg
    far = sector0 + np.pi / 2 + rng.uniform(-0.3, 0.3)
    return LidarScene(tuple(exc), tuple(targets), tuple(debris), slope, 16.0, float(far), 60.0, True,
                      int(rng.integers(1 << 30)))

