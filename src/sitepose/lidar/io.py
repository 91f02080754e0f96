"""Point-cloud input: PLY, PCD, LAS/LAZ, NPY, a folder of them, ROS 2 bags (PointCloud2, VelodyneScan), pcap.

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
from sitepose.lidar.velodyne import decode_vlp16, read_pcap_packets

__all__ = ["CLOUD_SUFFIXES", "CloudUpdate", "assemble_sideways", "read_pcd", "read_points", "read_updates",
           "velodyne_typestore", "write_segmented_ply"]

CLOUD_SUFFIXES = (".ply", ".pcd", ".las", ".laz", ".npy")
_PCD_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8",
              ("I", 1): "i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8"}


@dataclass(frozen=True)
class CloudUpdate:
    """One update from a source: its index, a name, the time (s), points (N, 3) or None with ``error``."""

    index: int
    name: str
    t_s: float
    points_m: np.ndarray | None
    error: str = ""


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


def _bag_messages(path: Path, topic: str | None, types: tuple) -> Iterator[tuple]:
    """(connection, time ns, deserialised message or None, error) for every message of the wanted types."""
    from rosbags.rosbag2 import Reader

    ts = velodyne_typestore()
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:
        raise InputError(f"{path}: cannot open as a ROS 2 bag ({type(exc).__name__}: {exc})") from None
    try:
        wanted = [c for c in reader.connections if c.msgtype in types and (topic is None or c.topic == topic)]
        if not wanted:
            names = " or ".join(t.split("/")[-1] for t in types)
            raise InputError(f"{path}: no {names} topic{' named ' + topic if topic else ''}")
        for conn, t_ns, raw in reader.messages(connections=wanted):
            try:
                yield conn, t_ns, ts.deserialize_cdr(raw, conn.msgtype), ""
            except Exception as exc:  # one bad message must not end the stream
                yield conn, t_ns, None, f"{conn.topic}@{t_ns}: {type(exc).__name__}: {exc}"
    finally:
        reader.close()


def _decode_scan(msg):
    pk = np.stack([np.asarray(p.data, np.uint8) for p in msg.packets])
    st = np.array([p.stamp.sec + p.stamp.nanosec * 1e-9 for p in msg.packets])
    return decode_vlp16(pk, st)


def _read_bag(path: Path, topic: str | None) -> Iterator[CloudUpdate]:
    types = ("sensor_msgs/msg/PointCloud2", "velodyne_msgs/msg/VelodyneScan")
    for i, (conn, t_ns, msg, err) in enumerate(_bag_messages(path, topic, types)):
        name = f"{conn.topic}@{t_ns}"
        if err:
            yield CloudUpdate(i, name, t_ns * 1e-9, None, err)
            continue
        try:
            if conn.msgtype.endswith("PointCloud2"):
                pts = pointcloud2_to_points(msg)
            else:
                d = _decode_scan(msg)
                pts = np.concatenate([d.xyz_m, d.intensity[:, None].astype(float)], 1)
            yield CloudUpdate(i, name, t_ns * 1e-9, pts)
        except Exception as exc:  # one bad message must not end the stream
            yield CloudUpdate(i, name, t_ns * 1e-9, None, f"{name}: {type(exc).__name__}: {exc}")


def _packet_chunks(path: Path, topic: str | None) -> Iterator[tuple]:
    """(name, decoded returns or None, error) per VelodyneScan message of a bag, or once for a whole pcap."""
    if path.is_dir():
        for conn, t_ns, msg, err in _bag_messages(path, topic, ("velodyne_msgs/msg/VelodyneScan",)):
            name = f"{conn.topic}@{t_ns}"
            if err:
                yield name, None, err
                continue
            try:
                yield name, _decode_scan(msg), ""
            except Exception as exc:  # one bad message must not end the stream
                yield name, None, f"{name}: {type(exc).__name__}: {exc}"
        return
    pk, st = read_pcap_packets(path)
    yield path.name, decode_vlp16(pk, st), ""


def assemble_sideways(chunks, mount, t0_s: float | None = None) -> Iterator[CloudUpdate]:
    """Updates of a sideways VLP-16 turned by a stepper at a constant rate, from its raw returns.

    ``chunks`` yields ``(name, DecodedPoints or None, error)`` in time order (sensor frame, per-return times).
    Every return is turned into the scan frame by the stepper angle at its firing time (``mount.sensor_to_scan``;
    the stepper at ``mount.stepper_start_rad`` at ``t0_s``, default the first return's time) and the returns are
    cut into updates of half a stepper revolution (``mount.update_s``), as points (N, 4) with intensity. A bad
    chunk is passed on as an update with its error and the stream goes on; the last update, cut short by the end
    of the data, is named partial.
    """
    t_first, current, parts, index = t0_s, 0, [], 0

    def flush(name):
        return CloudUpdate(index, name, t_first + current * mount.update_s, np.concatenate(parts))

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
                current, parts = int(kk), []
            parts.append(pts[k == kk])
    if parts:
        yield flush(f"update {current} (partial)")


def read_updates(path, topic: str | None = None, sideways=None) -> Iterator[CloudUpdate]:
    """Every update in ``path``: a cloud file, a folder of cloud files (sorted by name), a bag, or a pcap.

    ``sideways`` (a :class:`sitepose.lidar.scanner.Vlp16Mount`) assembles the raw returns of a VelodyneScan bag or a
    pcap from a sideways, stepper-turned VLP-16 into scan-frame updates (:func:`assemble_sideways`).
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    if sideways is not None:
        is_bag = path.is_dir() and ((path / "metadata.yaml").exists() or any(path.glob("*.db3"))
                                    or any(path.glob("*.mcap")))
        if not (is_bag or path.suffix.lower() == ".pcap"):
            raise InputError(f"{path}: assembling a sideways sweep needs raw VLP-16 packets (a VelodyneScan bag "
                             "or a .pcap)")
        yield from assemble_sideways(_packet_chunks(path, topic), sideways)
        return
    if path.is_dir() and ((path / "metadata.yaml").exists() or any(path.glob("*.db3")) or any(path.glob("*.mcap"))):
        yield from _read_bag(path, topic)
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
        pk, st = read_pcap_packets(path)
        d = decode_vlp16(pk, st)
        yield CloudUpdate(0, path.name, float(st[0]), np.concatenate([d.xyz_m, d.intensity[:, None]], 1))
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
