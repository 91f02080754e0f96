"""Point-cloud input: PLY, PCD, LAS/LAZ, NPY, a folder of them, ROS 1 and ROS 2 bags (PointCloud2, VelodyneScan), pcap.

``read_updates(path)`` yields one :class:`CloudUpdate` per update; an update that cannot be read carries an
``error`` instead of points, so a stream goes on past it. ``read_points(path)`` reads one file or raises
InputError naming the file. Output of a segmented cloud: ``write_segmented_ply``.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sitepose.errors import InputError
from sitepose.lidar.sensors import decode_packets
from sitepose.lidar.velodyne import DecodedPoints, iter_pcap_packets

__all__ = ["CLOUD_SUFFIXES", "CloudUpdate", "assemble_sideways", "read_pcd", "read_points", "read_updates",
           "sensor_pose_matrix", "split_revolutions", "velodyne_typestore", "write_segmented_ply"]

CLOUD_SUFFIXES = (".ply", ".pcd", ".las", ".laz", ".npy")
_PCD_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8",
              ("I", 1): "i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8"}


@dataclass(frozen=True)
class CloudUpdate:
    """One update from a source: its index, a name, the time (s), points (N, 3) or None with ``error``.

    ``t_start_s``/``t_end_s``: the first and last return's time (NaN: the source has none but ``t_s``); ``clock``
    "epoch" (the sensor's clock, or a bag's stamps: seconds since 1970) or "stream" (an index from the source's
    start: a folder of files).
    """

    index: int
    name: str
    t_s: float
    points_m: np.ndarray | None
    error: str = ""
    t_start_s: float = float("nan")
    t_end_s: float = float("nan")
    clock: str = "stream"

    def times(self) -> dict:
        """``t_s``, ``t_start_s``, ``t_end_s`` and ``clock`` as the output contract names them."""
        t0 = self.t_s if np.isnan(self.t_start_s) else self.t_start_s
        t1 = t0 if np.isnan(self.t_end_s) else self.t_end_s
        return {"t_s": t0, "t_start_s": t0, "t_end_s": t1, "clock": self.clock}


def sensor_pose_matrix(pose) -> np.ndarray:
    """4x4 sensor-to-site transform of ``(x, y, z, roll, pitch, yaw)`` (m, deg; R = Rz(yaw) Ry(pitch) Rx(roll)),
    or of the text "x,y,z,roll,pitch,yaw"."""
    if isinstance(pose, str):
        try:
            pose = [float(v) for v in pose.split(",")]
        except ValueError:
            raise InputError(f"--sensor-pose: {pose!r}: expected six numbers x,y,z,roll,pitch,yaw") from None
    v = np.asarray(pose, float).ravel()
    if v.shape != (6,) or not np.all(np.isfinite(v)):
        raise InputError(f"--sensor-pose: expected six finite numbers x,y,z,roll,pitch,yaw, got {list(v)}")
    from scipy.spatial.transform import Rotation

    t = np.eye(4)
    t[:3, :3] = Rotation.from_euler("ZYX", v[[5, 4, 3]], degrees=True).as_matrix()
    t[:3, 3] = v[:3]
    return t


def _posed(points, transform):
    if transform is None or points is None:
        return points
    p = np.array(points, float)
    p[:, :3] = p[:, :3] @ transform[:3, :3].T + transform[:3, 3]
    return p


def read_pcd(path) -> dict:
    """A PCD file (ascii or binary; binary_compressed via Open3D) as a dict of field arrays."""
    path = Path(path)
    raw = path.read_bytes()
    header, pos = {}, 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise InputError(f"{path}: PCD header has no DATA line")
        line = raw[pos:end].decode("ascii", "replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key.upper()] = vals
        if key.upper() == "DATA":
            break
    try:
        names, sizes, types = header["FIELDS"], list(map(int, header["SIZE"])), header["TYPE"]
        counts = list(map(int, header.get("COUNT", ["1"] * len(names))))
        npts = int(header["POINTS"][0])
        dtype = np.dtype([(n, _PCD_TYPES[(t, s)], (c,) if c > 1 else ())
                          for n, s, t, c in zip(names, sizes, types, counts)])
    except (KeyError, ValueError) as exc:
        raise InputError(f"{path}: bad PCD header ({exc})") from None
    kind = header["DATA"][0].lower()
    if kind == "binary":
        arr = np.frombuffer(raw, dtype, count=npts, offset=pos)
    elif kind == "ascii":
        table = np.loadtxt(raw[pos:].decode().splitlines(), ndmin=2)
        arr = np.zeros(len(table), dtype)
        col = 0
        for n, c in zip(names, counts):
            arr[n] = table[:, col] if c == 1 else table[:, col:col + c]
            col += c
    else:
        import open3d as o3d

        pc = o3d.t.io.read_point_cloud(str(path))
        return {"x": pc.point.positions.numpy()[:, 0], "y": pc.point.positions.numpy()[:, 1],
                "z": pc.point.positions.numpy()[:, 2]}
    return {n: np.asarray(arr[n]) for n in names}


def _xyz(fields: dict, path) -> np.ndarray:
    if not all(k in fields for k in "xyz"):
        raise InputError(f"{path}: no x, y, z fields (got {sorted(fields)})")
    cols = [fields["x"], fields["y"], fields["z"]]
    for k in ("intensity", "reflectivity"):
        if k in fields:
            cols.append(fields[k])
            break
    return np.stack([np.asarray(c, float) for c in cols], 1)


def read_points(path) -> np.ndarray:
    """Points (N, 3) or (N, 4 with intensity) from one .ply/.pcd/.las/.laz/.npy file."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    suffix = path.suffix.lower()
    try:
        if suffix == ".npy":
            p = np.load(path, allow_pickle=False)
            if p.ndim != 2 or p.shape[1] not in (3, 4):
                raise InputError(f"{path}: expected an N x 3 or N x 4 array, got shape {p.shape}")
            return p.astype(float)
        if suffix == ".pcd":
            return _xyz(read_pcd(path), path)
        if suffix == ".ply":
            import open3d as o3d

            pc = o3d.t.io.read_point_cloud(str(path))
            if "positions" not in pc.point:
                raise InputError(f"{path}: no vertices")
            xyz = pc.point.positions.numpy().astype(float)
            if "intensity" in pc.point:
                xyz = np.concatenate([xyz, pc.point.intensity.numpy().reshape(-1, 1).astype(float)], 1)
            return xyz
        if suffix in (".las", ".laz"):
            import laspy

            las = laspy.read(path)
            return np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z),
                             np.asarray(las.intensity, float)], 1)
    except InputError:
        raise
    except Exception as exc:  # a library's parse error becomes one line naming the file
        raise InputError(f"{path}: cannot read as {suffix} ({type(exc).__name__}: {exc})") from None
    raise InputError(f"{path}: unknown point-cloud type {suffix!r}; use one of {', '.join(CLOUD_SUFFIXES)}, "
                     "a folder, a ROS 2 bag or a .pcap")


def velodyne_typestore():
    """A rosbags typestore (ROS 2 Humble) with ``velodyne_msgs`` registered from the message definitions."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    types.update(get_types_from_msg("builtin_interfaces/Time stamp\nuint8[1206] data",
                                    "velodyne_msgs/msg/VelodynePacket"))
    types.update(get_types_from_msg("std_msgs/Header header\nvelodyne_msgs/VelodynePacket[] packets",
                                    "velodyne_msgs/msg/VelodyneScan"))
    ts.register(types)
    return ts


_PC2_TYPES = {1: "i1", 2: "u1", 3: "<i2", 4: "<u2", 5: "<i4", 6: "<u4", 7: "<f4", 8: "<f8"}


def pointcloud2_to_points(msg) -> np.ndarray:
    """x, y, z (and intensity) (N, 3|4) from a sensor_msgs/PointCloud2 message; NaN rows kept (dropped later)."""
    fields = {f.name: f for f in msg.fields}
    if not all(k in fields for k in "xyz"):
        raise InputError(f"PointCloud2: no x, y, z fields (got {sorted(fields)})")
    endian = ">" if msg.is_bigendian else "<"
    names = [k for k in ("x", "y", "z", "intensity") if k in fields]
    dtype = np.dtype({"names": names, "formats": [_PC2_TYPES[fields[k].datatype].replace("<", endian)
                                                  for k in names],
                      "offsets": [fields[k].offset for k in names], "itemsize": msg.point_step})
    data = np.frombuffer(np.asarray(msg.data, np.uint8).tobytes(), dtype, count=msg.width * msg.height)
    return np.stack([data[k].astype(float) for k in names], 1)


def _is_bag(path: Path) -> bool:
    return (path.is_dir() and ((path / "metadata.yaml").exists() or any(path.glob("*.db3"))
                               or any(path.glob("*.mcap")))) or (path.is_file() and path.suffix.lower() == ".bag")


def _bag_messages(path: Path, topic: str | None, types: tuple) -> Iterator[tuple]:
    """(connection, time ns, deserialised message or None, error) for every message of the wanted types, from a ROS 2
    bag folder or a ROS 1 ``.bag`` file (rosbags' AnyReader: ROS 1 bags bring their own message definitions)."""
    from rosbags.highlevel import AnyReader

    ts = velodyne_typestore()
    try:
        reader = AnyReader([path], default_typestore=ts)
        reader.open()
    except Exception as exc:
        kind = "ROS 1" if path.is_file() else "ROS 2"
        raise InputError(f"{path}: cannot open as a {kind} bag ({type(exc).__name__}: {exc})") from None
    try:
        short = {t.split("/")[-1] for t in types}
        wanted = [c for c in reader.connections if c.msgtype.split("/")[-1] in short
                  and (topic is None or c.topic == topic)]
        if not wanted:
            names = " or ".join(sorted(short))
            raise InputError(f"{path}: no {names} topic{' named ' + topic if topic else ''}")
        for conn, t_ns, raw in reader.messages(connections=wanted):
            try:
                yield conn, t_ns, reader.deserialize(raw, conn.msgtype), ""
            except Exception as exc:  # one bad message must not end the stream
                yield conn, t_ns, None, f"{conn.topic}@{t_ns}: {type(exc).__name__}: {exc}"
    finally:
        reader.close()


def _scan_packets(msg) -> tuple[np.ndarray, np.ndarray]:
    pk = np.stack([np.asarray(p.data, np.uint8) for p in msg.packets])
    st = np.array([p.stamp.sec + p.stamp.nanosec * 1e-9 if hasattr(p.stamp, "sec") else
                   p.stamp.to_sec() for p in msg.packets])
    return pk, st


def _read_bag(path: Path, topic: str | None, sensor: str | None = None) -> Iterator[CloudUpdate]:
    """PointCloud2 messages one update each (stamped by the bag); VelodyneScan messages one update per
    revolution (:func:`split_revolutions`)."""
    types = ("sensor_msgs/msg/PointCloud2", "velodyne_msgs/msg/VelodyneScan")
    msgs = _bag_messages(path, topic, types)
    first = next(msgs, None)
    if first is None:
        return
    if first[0].msgtype.endswith("VelodyneScan"):
        def again():
            yield first
            yield from msgs
        yield from split_revolutions(_scan_chunks(again(), sensor))
        return
    i = 0
    for conn, t_ns, msg, err in (first, *msgs):
        name = f"{conn.topic}@{t_ns}"
        t = t_ns * 1e-9
        if err:
            yield CloudUpdate(i, name, t, None, err, t, t, "epoch")
        else:
            try:
                stamp = msg.header.stamp
                t = stamp.sec + stamp.nanosec * 1e-9 if hasattr(stamp, "sec") else t
                yield CloudUpdate(i, name, t, pointcloud2_to_points(msg), "", t, t, "epoch")
            except Exception as exc:  # one bad message must not end the stream
                yield CloudUpdate(i, name, t, None, f"{name}: {type(exc).__name__}: {exc}", t, t, "epoch")
        i += 1


def _scan_chunks(msgs, sensor):
    """(name, decoded returns or None, error) per VelodyneScan message, times on the sensor clock."""
    offset = None
    for conn, t_ns, msg, err in msgs:
        name = f"{conn.topic}@{t_ns}"
        if err:
            yield name, None, err
            continue
        try:
            pk, st = _scan_packets(msg)
            dec, _, offset = decode_packets(pk, st, sensor=sensor, offset_s=offset, source=name)
            yield name, dec, ""
        except InputError as exc:
            if offset is None:
                raise                      # the first message: a sensor we cannot decode, said once
            yield name, None, str(exc)
        except Exception as exc:  # one bad message must not end the stream
            yield name, None, f"{name}: {type(exc).__name__}: {exc}"


def _pcap_chunks(path: Path, sensor, packets_per_chunk: int = 128):
    """(name, decoded returns, "") per run of packets of a pcap, times on the sensor clock."""
    offset = None
    for k, (pk, st) in enumerate(iter_pcap_packets(path, chunk=packets_per_chunk)):
        dec, _, offset = decode_packets(pk, st, sensor=sensor, offset_s=offset, source=str(path))
        yield f"{path.name}#{k}", dec, ""


def _packet_chunks(path: Path, topic: str | None, sensor: str | None = None) -> Iterator[tuple]:
    """(name, decoded returns or None, error) per VelodyneScan message of a bag, or per run of pcap packets."""
    if _is_bag(path):
        yield from _scan_chunks(_bag_messages(path, topic, ("velodyne_msgs/msg/VelodyneScan",)), sensor)
        return
    yield from _pcap_chunks(path, sensor)


def _take(dec: DecodedPoints, sel) -> DecodedPoints:
    return DecodedPoints(*(getattr(dec, f)[sel] for f in DecodedPoints.__dataclass_fields__))


def split_revolutions(chunks, min_points: int = 100) -> Iterator[CloudUpdate]:
    """One update per revolution of a spinning sensor, cut where the azimuth passes 0 (the sensor's x axis), from
    ``chunks`` of decoded returns in time order (``(name, DecodedPoints or None, error)``), however the source
    packed them (pcap runs of packets, bag messages). The first and last revolutions, cut short by the data's ends,
    are named partial (they span less than 350 deg). A bad chunk is passed on as an update with its error and the
    stream goes on.
    """
    parts, index, names = [], 0, []

    def flush():
        d = DecodedPoints(*(np.concatenate([getattr(q, f) for q in parts])
                            for f in DecodedPoints.__dataclass_fields__))
        span = float(np.degrees(np.ptp(np.unwrap(d.azimuth_rad)))) if len(d) else 0.0
        tag = " (partial)" if span < 350 else ""
        t0, t1 = float(d.t_s.min()), float(d.t_s.max())
        return CloudUpdate(index, f"rev {index}: {names[0]}..{names[-1]}{tag}", t0,
                           np.concatenate([d.xyz_m, d.intensity[:, None].astype(float)], 1), "", t0, t1, "epoch")

    last_az = None
    for name, dec, err in chunks:
        if err or dec is None:
            yield CloudUpdate(index, name, float("nan"), None, err or "no returns")
            index += 1
            continue
        if not len(dec):
            continue
        order = np.argsort(dec.t_s, kind="stable")
        dec = _take(dec, order)
        az = np.asarray(dec.azimuth_rad, float)
        prev = np.r_[az[0] if last_az is None else last_az, az[:-1]]
        cuts = np.flatnonzero(az - prev < -np.pi)               # the azimuth wrapped from ~2 pi to ~0
        last_az = float(az[-1])
        lo = 0
        for c in cuts:
            if c > lo:
                parts.append(_take(dec, slice(lo, c)))
                names.append(name)
            if parts and sum(len(q) for q in parts) >= min_points:
                yield flush()
                index += 1
            parts, names, lo = [], [], c
        if lo < len(az):
            parts.append(_take(dec, slice(lo, None)))
            names.append(name)
    if parts and sum(len(q) for q in parts) >= min_points:
        yield flush()


def assemble_sideways(chunks, mount, t0_s: float | None = None) -> Iterator[CloudUpdate]:
    """Updates of a sideways VLP-16 turned by a stepper at a constant rate, from its raw returns.

    ``chunks`` yields ``(name, DecodedPoints or None, error)`` in time order (sensor frame, per-return times).
    Every return is turned into the scan frame by the stepper angle at its firing time (``mount.sensor_to_scan``;
    the stepper at ``mount.stepper_start_rad`` at ``t0_s``, default the first return's time) and the returns are
    cut into updates of half a stepper revolution (``mount.update_s``), as points (N, 4) with intensity. A bad
    chunk is passed on as an update with its error and the stream goes on; the last update, cut short by the end
    of the data, is named partial.
    """
    t_first, current, parts, times, index = t0_s, 0, [], [], 0

    def flush(name):
        pts = np.concatenate(parts)
        t = np.concatenate(times)
        return CloudUpdate(index, name, float(t.min()), pts, "", float(t.min()), float(t.max()), "epoch")

    for name, dec, err in chunks:
        if err or dec is None:
            yield CloudUpdate(index, name, float("nan") if t_first is None else t_first, None, err or "no returns")
            index += 1
            continue
        if not len(dec):
            continue
        if t_first is None:
            t_first = float(dec.t_s.min())
        rel = dec.t_s - t_first
        k = np.floor(rel / mount.update_s).astype(np.int64)
        pts = np.concatenate([mount.sensor_to_scan(dec.xyz_m, rel), dec.intensity[:, None].astype(float)], 1)
        for kk in np.unique(k):
            if kk > current:
                if parts:
                    yield flush(f"update {current} (to {name})")
                    index += 1
                current, parts, times = int(kk), [], []
            parts.append(pts[k == kk])
            times.append(dec.t_s[k == kk])
    if parts:
        yield flush(f"update {current} (partial)")


def read_updates(path, topic: str | None = None, sideways=None, *, sensor: str | None = None,
                 sensor_pose=None) -> Iterator[CloudUpdate]:
    """Every update in ``path``: a cloud file, a folder of cloud files (sorted by name), a ROS 1/2 bag, or a pcap.

    Raw packets (a VelodyneScan bag, a pcap) give one update per revolution (:func:`split_revolutions`), with
    sensor-clock times (:mod:`sitepose.lidar.sensors`; ``sensor`` overrides the packets' product byte).
    ``sideways`` (a :class:`sitepose.lidar.scanner.Vlp16Mount`) instead assembles them from a sideways,
    stepper-turned VLP-16 into one update per half stepper turn (:func:`assemble_sideways`). ``sensor_pose``
    (:func:`sensor_pose_matrix`'s 4x4, or its six numbers) moves every update's points into the site frame.
    """
    path = Path(path)
    pose = None if sensor_pose is None else (np.asarray(sensor_pose, float) if np.shape(sensor_pose) == (4, 4)
                                             else sensor_pose_matrix(sensor_pose))
    for u in _updates(path, topic, sideways, sensor):
        yield u if pose is None or u.points_m is None else CloudUpdate(
            u.index, u.name, u.t_s, _posed(u.points_m, pose), u.error, u.t_start_s, u.t_end_s, u.clock)


def _updates(path: Path, topic, sideways, sensor) -> Iterator[CloudUpdate]:
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    if sideways is not None:
        if not (_is_bag(path) or path.suffix.lower() == ".pcap"):
            raise InputError(f"{path}: assembling a sideways sweep needs raw VLP-16 packets (a VelodyneScan bag "
                             "or a .pcap)")
        yield from assemble_sideways(_packet_chunks(path, topic, sensor), sideways)
        return
    if _is_bag(path):
        yield from _read_bag(path, topic, sensor)
        return
    if path.is_dir():
        files = sorted(f for f in path.iterdir() if f.suffix.lower() in CLOUD_SUFFIXES)
        if not files:
            raise InputError(f"{path}: folder holds no {', '.join(CLOUD_SUFFIXES)} files")
        for i, f in enumerate(files):
            try:
                yield CloudUpdate(i, f.name, float(i), read_points(f))
            except InputError as exc:
                yield CloudUpdate(i, f.name, float(i), None, str(exc))
        return
    if path.suffix.lower() == ".pcap":
        yield from split_revolutions(_pcap_chunks(path, sensor))
        return
    yield CloudUpdate(0, path.name, 0.0, read_points(path))


SEGMENT_COLOURS = np.array([[140, 110, 80], [160, 160, 160], [60, 60, 220], [240, 160, 0], [220, 40, 40],
                            [200, 200, 200]], np.uint8)


def write_segmented_ply(path, points_m, segments) -> Path:
    """Binary PLY of the points coloured by segment class (ground, other, scanner, excavator, target, none)."""
    from sitepose.io.results import write_bytes_atomic

    p = np.asarray(points_m, np.float32)[:, :3]
    seg = np.asarray(segments, int)
    keep = np.isfinite(p).all(1)
    p, seg = p[keep], seg[keep]
    rgb = SEGMENT_COLOURS[np.clip(seg, 0, len(SEGMENT_COLOURS) - 1)]
    rec = np.zeros(len(p), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"),
                                  ("blue", "u1"), ("segment", "u1")])
    rec["x"], rec["y"], rec["z"] = p.T
    rec["red"], rec["green"], rec["blue"] = rgb.T
    rec["segment"] = seg
    header = ("ply\nformat binary_little_endian 1.0\ncomment sitepose segmented cloud: segment 0 ground, 1 other, "
              "2 scanner, 3 excavator, 4 target, 5 unclustered\n"
              f"element vertex {len(p)}\nproperty float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar segment\nend_header\n")
    return write_bytes_atomic(path, header.encode() + rec.tobytes())
