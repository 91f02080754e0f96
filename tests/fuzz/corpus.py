"""The fuzz corpus: bad inputs made here, on demand (no checked-in binaries), each tagged with the roles it fits.

``build(root)`` writes every entry under ``root`` and returns ``{name: Entry}``. Roles name what a command's
parameter expects (``rig``, ``yaml``, ``poses``, ``coco``, ``coco_dir``, ``frames``, ``cloud``, ``model``,
``csv``, ``ground``); ``any`` entries (missing, empty, random bytes, a folder) fit every file parameter.
The generator is deterministic (seeded), so a failing case is reproduced by its name alone.
"""

from __future__ import annotations

import json
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sitepose.core.skeleton import JOINTS

ROLES = ("rig", "yaml", "poses", "coco", "coco_dir", "frames", "cloud", "model", "csv", "ground", "stream", "workers")


@dataclass(frozen=True)
class Entry:
    """One corpus entry: its path, the roles it is a bad value for, and whether it may crash a C library."""

    name: str
    path: Path
    roles: tuple[str, ...]
    crashy: bool = False  # images and videos: run in a subprocess
    damaged_stream: bool = False  # a stream with damage in the middle: exit 0 must say what was lost
    tags: tuple[str, ...] = field(default=())


VALID_RIG = {"family": "tag36h11", "tag_size_m": 0.15,
             "links": {"boom": {"tags": [0, 1]}, "stick": {"tags": [2, 3]}}, "machine": "midsize-20t"}
JOINTS_18 = list(JOINTS)


def _png(w: int, h: int, value: int = 128) -> bytes:
    """A valid PNG written by hand (zlib + struct), independent of OpenCV's encoder."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    raw = b"".join(b"\x00" + bytes([value]) * (3 * w) for _ in range(h))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


def _png_header_lie(w: int, h: int) -> bytes:
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"\x00" * 64)) + chunk(b"IEND", b""))


def _pcd(points: np.ndarray, declared: int | None = None, truncate: bool = False) -> bytes:
    n = len(points) if declared is None else declared
    head = ("# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
            f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA ascii\n")
    body = "".join(f"{x} {y} {z}\n" for x, y, z in points)
    if truncate:
        body = body[: len(body) // 2]
    return (head + body).encode()


def _ply_binary(points: np.ndarray, truncate: bool = False) -> bytes:
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(points)}\n"
            "property float x\nproperty float y\nproperty float z\nend_header\n").encode()
    body = points.astype("<f4").tobytes()
    return head + (body[: len(body) // 3] if truncate else body)


def _pcap_short_udp() -> bytes:
    glob = struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 1)
    # Ethernet + IPv4 header, then a UDP header cut to 3 bytes.
    eth = b"\xff" * 12 + b"\x08\x00"
    ip = bytes([0x45, 0, 0, 23, 0, 0, 0, 0, 64, 17, 0, 0, 192, 168, 1, 201, 255, 255, 255, 255])
    pkt = eth + ip + b"\x09\x40\x09"
    rec = struct.pack("<IIII", 1_700_000_000, 0, len(pkt), len(pkt)) + pkt
    return glob + rec


def _video(path: Path, n: int = 60, corrupt: str = "") -> None:
    import av

    c = av.open(str(path), "w")
    st = c.add_stream("libx264", rate=30)
    st.width, st.height, st.pix_fmt = 128, 96, "yuv420p"
    st.options = {"g": "15"}
    tex = np.random.default_rng(3).integers(0, 255, (96, 128, 3), dtype=np.uint8)
    for i in range(n):
        img = np.roll(tex, i * 3, axis=1)
        for pk in st.encode(av.VideoFrame.from_ndarray(img, format="bgr24")):
            c.mux(pk)
    for pk in st.encode():
        c.mux(pk)
    c.close()
    data = bytearray(path.read_bytes())
    if corrupt == "middle":
        rng = np.random.default_rng(5)
        a = len(data) // 2
        data[a:a + 6000] = rng.integers(0, 256, 6000, dtype=np.uint8).tobytes()
    elif corrupt == "truncated":
        data = data[: len(data) // 2]
    path.write_bytes(bytes(data))


def _coco(n_kp: int = 4, keypoints=None, bbox=None, images=True) -> dict:
    kp = keypoints if keypoints is not None else [10.0, 10.0, 2] * n_kp
    return {"images": [{"id": 1, "file_name": "images/000001.png", "width": 64, "height": 64}] if images else [],
            "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "keypoints": kp, "num_keypoints": n_kp,
                             "bbox": bbox if bbox is not None else [0, 0, 32, 32]}],
            "categories": [{"id": 1, "name": "excavator",
                            "keypoints": ["boom_foot", "boom_stick", "stick_bucket", "bucket_tip"]}]}


def build(root: Path) -> dict[str, Entry]:
    """Write the corpus under ``root``; returns the entries by name."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    out: dict[str, Entry] = {}

    def add(name: str, data: bytes | str | None, roles, **kw) -> Path:
        p = root / name
        if data is not None:
            p.write_bytes(data.encode() if isinstance(data, str) else data)
        out[name] = Entry(name, p, tuple(roles), **kw)
        return p

    every = ("any",)
    # Generic damage: every file parameter.
    add("missing.yaml", None, every)
    add("empty.json", b"", every)
    add("random.bin", rng.integers(0, 256, 4096, dtype=np.uint8).tobytes(), every)
    (root / "a_folder").mkdir(exist_ok=True)
    out["a_folder"] = Entry("a_folder", root / "a_folder", every)
    add("latin1.yaml", "name: caf\xe9\n".encode("latin-1"), every)

    # YAML configs (rig, machine, context, camera).
    yaml_roles = ("rig", "yaml")
    add("list.yaml", "- 1\n- 2\n", yaml_roles)
    add("syntax.yaml", "links: {boom: [\n  tags: ]]\n", yaml_roles)
    add("rig_wrong_types.yaml", "family: 7\ntag_size_m: big\nlinks: {boom: {tags: [a, b]}}\n", yaml_roles)
    add("rig_nan.yaml", "tag_size_m: .nan\nlinks: {boom: {tags: [0, 1]}}\n", yaml_roles)
    add("rig_inf_camera.yaml", "tag_size_m: 0.15\ncamera: {fx: .inf, fy: 1, cx: 0, cy: 0}\n"
        "links: {boom: {tags: [0, 1]}}\n", yaml_roles)
    add("rig_huge.yaml", "tag_size_m: 1e308\nlinks: {boom: {tags: [0, 1000000000000000000000]}}\n", yaml_roles)
    add("rig_decimate.yaml", "tag_size_m: 0.15\nlinks: {boom: {tags: [0, 1]}}\n"
        "detector: {quad_decimate: 1e9, nthreads: 1000000000}\n", yaml_roles)
    add("deep.yaml", "links: " + "[" * 10_000 + "]" * 10_000 + "\n", yaml_roles)
    bomb = 'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n'
    for i in range(8):
        bomb += f"{chr(98 + i)}: &{chr(98 + i)} [" + ",".join([f"*{chr(97 + i)}"] * 9) + "]\n"
    add("bomb.yaml", bomb, yaml_roles)
    rig_text = json.dumps(VALID_RIG)
    add("rig_truncated.yaml", rig_text[: len(rig_text) // 2], yaml_roles)
    add("machine_huge_links.yaml", "name: big\nboom_m: 1e300\nstick_m: 1e300\nbucket_m: 1\n", ("yaml",))

    # JSON documents: pose files, COCO files, ground calibrations.
    json_roles = ("poses", "coco", "ground", "stream", "workers")
    poses = {"joints": JOINTS_18, "poses": [{"frame": 0, "person": 0, "xyz_m": [[0.0, 0.0, 1.0]] * 18}]}
    text = json.dumps(poses)
    add("json_truncated.json", text[: len(text) // 2], json_roles)
    add("json_nan.json", text.replace("1.0", "NaN", 1), json_roles)
    add("json_deep.json", '{"poses": ' + "[" * 5000 + "]" * 5000 + "}", json_roles)
    add("json_list.json", "[1, 2, 3]", json_roles)
    add("json_wrong_types.json", json.dumps({"joints": 5, "poses": "x", "images": 3, "annotations": {}}),
        json_roles)
    add("poses_string_frame.json", json.dumps({**poses, "poses": [{**poses["poses"][0], "frame": "zero"}]}),
        ("poses",))
    add("poses_null_frame.json", json.dumps({**poses, "poses": [{**poses["poses"][0], "frame": None}]}),
        ("poses",))
    add("poses_list_person.json", json.dumps({**poses, "poses": [{**poses["poses"][0], "person": [1]}]}),
        ("poses",))
    add("poses_unhashable_joints.json", json.dumps({**poses, "joints": [[1]] * 18}), ("poses",))
    add("poses_huge.json", text.replace("1.0", "1e308"), ("poses",))
    add("poses_collapsed.json", json.dumps({**poses, "poses": [{"frame": 0, "person": 0,
                                                                "xyz_m": [[0.0, 0.0, 0.0]] * 18}]}), ("poses",))
    add("coco_no_keypoints.json", json.dumps(_coco(keypoints=[])), ("coco",))
    add("coco_short_keypoints.json", json.dumps(_coco(keypoints=[1.0, 2.0])), ("coco",))
    add("coco_string_bbox.json", json.dumps(_coco(bbox="wide")), ("coco",))

    # COCO folders (annotations.json + images/).
    for name, doc in (("coco_dir_short", _coco(keypoints=[1.0, 2.0])), ("coco_dir_bbox", _coco(bbox="x")),
                      ("coco_dir_missing_image", _coco())):
        d = root / name
        (d / "images").mkdir(parents=True, exist_ok=True)
        (d / "annotations.json").write_text(json.dumps(doc))
        if name != "coco_dir_missing_image":
            (d / "images" / "000001.png").write_bytes(_png(64, 64))
        out[name] = Entry(name, d, ("coco_dir",))
    (root / "coco_dir_empty").mkdir(exist_ok=True)
    out["coco_dir_empty"] = Entry("coco_dir_empty", root / "coco_dir_empty", ("coco_dir",))

    # Images and image folders (frame sources): tiny and extreme sizes, damaged files.
    frames = ("frames",)
    add("img_1x1.png", _png(1, 1), frames, crashy=True)
    add("img_1x8000.png", _png(8000, 1), frames, crashy=True)
    add("img_8000x1.png", _png(1, 8000), frames, crashy=True)
    add("img_header_lie.png", _png_header_lie(100_000, 100_000), frames, crashy=True)
    good = _png(64, 48)
    add("img_truncated.png", good[: len(good) // 2], frames, crashy=True)
    add("img_random.png", rng.integers(0, 256, 2048, dtype=np.uint8).tobytes(), frames, crashy=True)
    for name, data in (("dir_1x1", _png(1, 1)), ("dir_1x8000", _png(8000, 1))):
        d = root / name
        d.mkdir(exist_ok=True)
        for k in range(2):
            (d / f"f{k}.png").write_bytes(data)
        out[name] = Entry(name, d, frames, crashy=True)
    try:
        _video(root / "video_corrupt_middle.mp4", corrupt="middle")
        out["video_corrupt_middle.mp4"] = Entry("video_corrupt_middle.mp4", root / "video_corrupt_middle.mp4",
                                                frames, crashy=True, damaged_stream=True)
        _video(root / "video_truncated.mp4", corrupt="truncated")
        out["video_truncated.mp4"] = Entry("video_truncated.mp4", root / "video_truncated.mp4", frames, crashy=True)
    except ImportError:  # PyAV absent: the video entries are skipped
        pass
    add("video_random.mp4", rng.integers(0, 256, 8192, dtype=np.uint8).tobytes(), frames, crashy=True)

    # Point clouds and packet captures.
    cloud = ("cloud",)
    pts = rng.normal(size=(50, 3)).round(4)
    nan_pts = pts.copy()
    nan_pts[::3] = np.nan
    add("cloud_nan.pcd", _pcd(nan_pts), cloud)
    add("cloud_all_nan.pcd", _pcd(np.full((10, 3), np.nan)), cloud)
    add("cloud_zero.pcd", _pcd(np.zeros((0, 3))), cloud)
    add("cloud_one.pcd", _pcd(pts[:1]), cloud)
    add("cloud_header_lie.pcd", _pcd(pts[:3], declared=10_000_000), cloud)
    add("cloud_truncated.pcd", _pcd(pts, truncate=True), cloud)
    add("cloud_truncated.ply", _ply_binary(pts, truncate=True), cloud)
    add("cloud_zero.ply", _ply_binary(np.zeros((0, 3))), cloud)
    add("short_udp.pcap", _pcap_short_udp(), cloud)
    add("random.pcd", b"# .PCD\n" + rng.integers(0, 256, 2048, dtype=np.uint8).tobytes(), cloud)

    # Model files.
    model = ("model",)
    add("model_random.onnx", rng.integers(0, 256, 4096, dtype=np.uint8).tobytes(), model)
    add("model_text.pt", "not a checkpoint\n", model)
    add("model_zip_list.pt", _zip_with("metadata.json", "[1, 2, 3]"), model)

    # Mocap CSV.
    add("mocap_header_only.csv", "frame,HEAD_x,HEAD_y\n", ("csv",))
    add("mocap_text_values.csv", "frame,HEAD_x,HEAD_y,HEAD_z\n0,a,b,c\n", ("csv",))
    return out


def _zip_with(name: str, text: str) -> bytes:
    import io
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr(zipfile.ZipInfo(name, date_time=(2020, 1, 1, 0, 0, 0)), text)  # fixed time: deterministic
    return buf.getvalue()


def valid_inputs(root: Path) -> dict[str, Path]:
    """Valid stand-ins for the parameters a case does not fuzz (so the error is the fuzzed file's)."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    rig = root / "valid_rig.yaml"
    rig.write_text(json.dumps(VALID_RIG))
    img = root / "valid_frames"
    img.mkdir(exist_ok=True)
    for k in range(2):
        (img / f"f{k}.png").write_bytes(_png(96, 64, 100 + k))
    poses = root / "valid_poses.json"
    poses.write_text(json.dumps({"joints": JOINTS_18, "poses": [
        {"frame": 0, "person": 0, "xyz_m": (np.random.default_rng(1).normal(size=(18, 3)) * 0.3
                                            + [0, 0, 1]).round(4).tolist()}]}))
    stream = root / "valid_stream.jsonl"  # one markers track record (contract v2): a machine stream
    stream.write_text(json.dumps({"frame": 0, "t_s": 0.0, "clock": "stream", "boom_abs_deg": 30.0,
                                  "stick_abs_deg": -40.0, "bucket_abs_deg": -90.0, "stick_rel_deg": -70.0,
                                  "bucket_rel_deg": -50.0, "links": {}, "reason": None}) + "\n")
    workers = root / "valid_workers.jsonl"  # one ergo video record: a worker stream
    workers.write_text(json.dumps({"frame": 0, "t_s": 0.0, "clock": "stream", "person": 0, "joints": JOINTS_18,
                                   "xyz_m": (np.random.default_rng(2).normal(size=(18, 3)) * 0.3
                                             + [5, 0, 1]).round(4).tolist()}) + "\n")
    return {"rig": rig, "frames": img, "poses": poses, "stream": stream, "workers": workers}
