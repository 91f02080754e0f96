"""A second, independent LiDAR scene builder: excavators of random size and layout as plain boxes, ray-cast
analytically (slab test), for testing the LiDAR pipeline on machines it was not tuned on.

Written apart from ``sitepose.synthetic.lidar_scene`` (Open3D meshes, the pipeline's own box model, a sideways
stepper VLP-16): here the machine is laid out from its own parameters (undercarriage, house, cab, boom, stick and a
bucket or two gripper fingers, each an oriented box), the sensor is an upright spinning scanner on a pole, and the
ground is the plane z = 0. Sizes span compact 1.5 t to 40 t excavators: boom 2-7 m, stick 1-3.5 m, any boom-foot
placement and house size.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class BoxMachine:
    mass_t: float
    base_xy: np.ndarray
    yaw_rad: float            # tracks' heading
    swing_rad: float          # house relative to the tracks
    boom_rad: float           # boom inclination above the horizontal
    stick_rel_rad: float
    tool_rel_rad: float
    tool: str                 # "bucket" or "gripper"
    opening_rad: float
    boom_m: float
    stick_m: float
    tool_m: float
    foot_x_m: float
    foot_z_m: float
    under: tuple              # undercarriage length, width, height
    house: tuple              # house length, width, height
    cab_h_m: float
    link_w_m: float

    def pins(self) -> np.ndarray:
        """Boom foot, boom-stick, stick-tool pins and the tool point (4, 3), world frame."""
        a1, a2 = self.boom_rad, self.boom_rad + self.stick_rel_rad
        a3 = a2 + self.tool_rel_rad
        r = np.array([self.foot_x_m, 0.0])
        pts = [r.copy()]
        for length, a in ((self.boom_m, a1), (self.stick_m, a2), (self.tool_m, a3)):
            r = r + length * np.array([np.cos(a), np.sin(a)])
            pts.append(r.copy())
        rz = np.array([[p[0], 0.0, p[1]] for p in pts])
        rz[0, 2] = self.foot_z_m
        rz[1:, 2] += self.foot_z_m
        if self.tool == "gripper":                         # the centre of the two finger tips
            rz[3] = rz[2] + np.cos(self.opening_rad / 2) * (rz[3] - rz[2])
        h = self.yaw_rad + self.swing_rad
        c, s = np.cos(h), np.sin(h)
        xy = rz[:, :2] @ np.array([[c, s], [-s, c]])
        return np.column_stack([xy + self.base_xy, rz[:, 2]])


def _yaw(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _link_box(p, q, width, depth, heading):
    """A box from pin p to pin q (world), ``width`` across the arm plane, ``depth`` within it."""
    u = (q - p) / np.linalg.norm(q - p)
    across = np.array([-np.sin(heading), np.cos(heading), 0.0])
    n = np.cross(u, across)
    return (p + q) / 2, np.column_stack([u, across, n]), np.array([np.linalg.norm(q - p) / 2, width / 2, depth / 2])


def machine_boxes(m: BoxMachine) -> list:
    """(centre, rotation with the box axes as columns, half sizes) of every box of the machine."""
    base = np.array([*m.base_xy, 0.0])
    ry = _yaw(m.yaw_rad)
    rh = _yaw(m.yaw_rad + m.swing_rad)
    ul, uw, uh = m.under
    hl, hw, hh = m.house
    boxes = [(base + [0, 0, uh / 2], ry, np.array([ul, uw, uh]) / 2)]
    house_c = base + rh @ np.array([-0.1 * hl, 0.0, uh + hh / 2])
    boxes.append((house_c, rh, np.array([hl, hw, hh]) / 2))
    cab = np.array([0.3 * hl, 0.3 * hw, 0.0])
    boxes.append((base + rh @ (cab + [0, 0, uh + hh + m.cab_h_m / 2]), rh,
                  np.array([0.35 * hl, 0.35 * hw, m.cab_h_m]) / 2))
    pins = m.pins()
    heading = m.yaw_rad + m.swing_rad
    boxes.append(_link_box(pins[0], pins[1], m.link_w_m, 1.2 * m.link_w_m, heading))
    boxes.append(_link_box(pins[1], pins[2], 0.9 * m.link_w_m, m.link_w_m, heading))
    if m.tool == "bucket":
        boxes.append(_link_box(pins[2], pins[3], 2.2 * m.link_w_m, 0.5 * m.tool_m, heading))
    else:
        a = m.boom_rad + m.stick_rel_rad + m.tool_rel_rad
        for sgn in (-1, 1):
            b = a + sgn * m.opening_rad / 2
            tip = pins[2].copy()
            d = np.array([np.cos(b) * np.cos(heading), np.cos(b) * np.sin(heading), np.sin(b)])
            tip = pins[2] + m.tool_m * d
            boxes.append(_link_box(pins[2], tip, 1.4 * m.link_w_m, 0.12, heading))
    return boxes


def random_machine(rng, base_xy, tool=None) -> BoxMachine:
    """A machine of random class (1.5-40 t) and layout, at a random pose within its joints' usual range."""
    mass = float(np.exp(rng.uniform(np.log(1.5), np.log(40.0))))
    scale = (mass / 20.0) ** (1 / 3)                       # 20 t: boom 5.6 m, undercarriage 4.5 m
    boom = float(np.clip(5.6 * scale * rng.uniform(0.9, 1.1), 2.0, 7.0))
    stick = float(np.clip(boom * rng.uniform(0.42, 0.55), 1.0, 3.5))
    tool = tool or ("bucket" if rng.random() < 0.5 else "gripper")
    under = (4.5 * scale * rng.uniform(0.9, 1.1), 3.0 * scale * rng.uniform(0.9, 1.1), 1.0 * scale)
    house = (3.2 * scale * rng.uniform(0.85, 1.15), 2.6 * scale * rng.uniform(0.85, 1.15),
             1.5 * scale * rng.uniform(0.85, 1.15))
    for _ in range(100):                                   # a pose with the whole arm above the ground
        m = BoxMachine(
            mass, np.asarray(base_xy, float), rng.uniform(-np.pi, np.pi), rng.uniform(-0.6, 0.6),
            np.radians(rng.uniform(5, 45)), np.radians(rng.uniform(-120, -50)), np.radians(rng.uniform(-110, -20)),
            tool, np.radians(rng.uniform(25, 70)) if tool == "gripper" else 0.0, boom, stick,
            float(boom * rng.uniform(0.16, 0.22)), float(rng.uniform(0.1, 0.45) * house[0]),
            float(under[2] + rng.uniform(0.3, 0.8) * house[2]), under, house, 1.1 * scale * rng.uniform(0.8, 1.2),
            0.5 * scale)
        if m.pins()[1:, 2].min() > 0.3 + 0.25 * m.tool_m:
            return m
    raise RuntimeError("no pose above the ground")


def cast(origin: np.ndarray, dirs: np.ndarray, boxes: list, max_range_m: float = np.inf
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest hit of each ray (N, 3) from ``origin``: range (inf: none), the box index (-1: the ground or none) and
    the surface normal (N, 3) at the hit, by the slab test per box and the plane z = 0 (met within
    ``max_range_m``)."""
    n = len(dirs)
    t_best, idx, normal = np.full(n, np.inf), np.full(n, -1), np.zeros((n, 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        tg = -origin[2] / dirs[:, 2]
    ground = (tg > 0) & (tg < max_range_m)
    t_best[ground] = tg[ground]
    normal[ground] = (0.0, 0.0, 1.0)
    for k, (c, r, h) in enumerate(boxes):
        o, d = (origin - c) @ r, dirs @ r
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            t1, t2 = (-h - o) * inv, (h - o) * inv
        near = np.where(np.isnan(t1), -np.inf, np.minimum(t1, t2))
        lo = near.max(axis=1)
        hi = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (hi >= lo) & (lo > 0) & (lo < t_best)
        axis = near.argmax(axis=1)[hit]
        sign = -np.sign(d[hit, axis])
        t_best[hit], idx[hit] = lo[hit], k
        normal[hit] = r[:, axis].T * sign[:, None]
    return t_best, idx, normal


def ray_boxes(origin, dirs, boxes, max_range_m: float = 100.0) -> np.ndarray:
    """Range (N,) of each ray to the nearest box or the ground z = 0 (inf: no hit within ``max_range_m`` of the
    ground, none beyond the boxes)."""
    return cast(origin, dirs, boxes, max_range_m)[0]


def _draw_scene(rng, n_machines: int):
    """1-2 random machines and, by each, a target box on the ground just out of the tool's reach."""
    machines, targets = [], []
    for k in range(n_machines):
        ang = rng.uniform(-np.pi, np.pi) if k == 0 else machines[0][1] + rng.uniform(2.0, 4.3)
        dist = rng.uniform(10, 16)
        base = dist * np.array([np.cos(ang), np.sin(ang)])
        m = random_machine(rng, base)
        heading = m.yaw_rad + m.swing_rad
        tip = m.pins()[3]
        reach = np.hypot(*(tip[:2] - base)) + rng.uniform(0.8, 1.5)
        side = rng.uniform(-0.6, 0.6)
        tc_xy = base + reach * np.array([np.cos(heading + side), np.sin(heading + side)])
        size = rng.uniform([0.8, 0.8, 0.5], [1.6, 1.6, 1.2])
        machines.append((m, ang))
        targets.append((np.array([*tc_xy, size[2] / 2]), _yaw(rng.uniform(-np.pi, np.pi)), size / 2))
    return [m for m, _ in machines], targets


def _scan(machines, targets, rng, noise_m: float):
    boxes = [b for m in machines for b in machine_boxes(m)] + list(targets)
    origin = np.array([0.0, 0.0, 3.0])
    az = np.radians(np.arange(0, 360, 0.2))
    el = np.radians(np.arange(-35, 15, 0.25))
    a, e = np.meshgrid(az, el)
    dirs = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)
    t = ray_boxes(origin, dirs, boxes, 60.0)
    ok = np.isfinite(t)
    t = t[ok] + rng.normal(0, noise_m, ok.sum())
    pts = origin + dirs[ok] * t[:, None]
    truth = {"machines": [{"tip_m": m.pins()[3], "base_m": np.array([*m.base_xy, 0.0]), "tool": m.tool,
                           "mass_t": m.mass_t, "boom_m": m.boom_m, "stick_m": m.stick_m} for m in machines],
             "targets": [{"centroid_m": c, "n_points": int((np.abs((pts - c) @ r) <= h + 0.05).all(1).sum())}
                         for c, r, h in targets]}
    return pts, truth


def build_scene(seed: int, n_machines: int = 1, noise_m: float = 0.015):
    """Points (N, 3) of 1-2 random machines and a target box by each, seen from a pole-mounted spinning scanner,
    and their truth: per machine the tool point and base, per target its centre and its points (0: hidden)."""
    rng = np.random.default_rng(seed)
    machines, targets = _draw_scene(rng, n_machines)
    return _scan(machines, targets, rng, noise_m)


def build_stream(seed: int, n_machines: int = 1, updates: int = 6, noise_m: float = 0.015):
    """``updates`` consecutive scans of :func:`build_scene`'s machines at work: each update the swing and the boom,
    stick and tool joints move on at their own rates (up to 4, 6, 8 and 10 deg per update), turning back before
    the arm would reach into the ground. Yields (points, truth) per update."""
    rng = np.random.default_rng(seed)
    machines, targets = _draw_scene(rng, n_machines)
    step_rad = np.radians([4.0, 6.0, 8.0, 10.0])
    rates = [rng.uniform(-1, 1, 4) * step_rad for _ in machines]
    for u in range(updates):
        if u:
            for i, m in enumerate(machines):
                for _ in range(2):
                    d = rates[i]
                    moved = replace(m, swing_rad=m.swing_rad + d[0],
                                    boom_rad=float(np.clip(m.boom_rad + d[1], 0.05, 0.9)),
                                    stick_rel_rad=float(np.clip(m.stick_rel_rad + d[2], -2.2, -0.8)),
                                    tool_rel_rad=float(np.clip(m.tool_rel_rad + d[3], -2.0, -0.3)))
                    if moved.pins()[1:, 2].min() > 0.3 + 0.25 * m.tool_m:
                        machines[i] = moved
                        break
                    rates[i] = -rates[i]
        yield _scan(machines, targets, rng, noise_m)
