"""Velodyne decoders on real packets: this project's VLP-16 decoder beside the maintained ``velodyne-decoder``.

On the shared real VLP-16 bag (tier4/nebula's test bag, dual return, 603 packets) and a public VLP-16 pcap
(strongest return, 84 packets): each decoder's distance to nebula's reference cloud (the bag's last scan), the two
decoders' agreement point by point (positions and sensor-clock times), and their time per packet on one core
(best of 5). Writes benchmarks/results/lidar_decoders.json. ``python benchmarks/lidar_decoders.py``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

from _cli import bench_args  # noqa: E402
from sitepose.lidar.io import read_pcd, velodyne_typestore  # noqa: E402
from sitepose.lidar.sensors import decode_packets  # noqa: E402
from sitepose.lidar.velodyne import read_pcap_packets  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "lidar"
OUT = Path(__file__).parent / "results" / "lidar_decoders.json"


def bag_packets(bag):
    from rosbags.rosbag2 import Reader

    ts = velodyne_typestore()
    msgs = []
    with Reader(bag) as r:
        for conn, _, raw in r.messages():
            m = ts.deserialize_cdr(raw, conn.msgtype)
            msgs.append((np.stack([p.data for p in m.packets]),
                         np.array([p.stamp.sec + p.stamp.nanosec * 1e-9 for p in m.packets])))
    return msgs


def vd_decode(pk, host):
    import velodyne_decoder as vd

    pv = vd.PacketVector([vd.VelodynePacket(float(s), p.tobytes()) for s, p in zip(host, pk)])
    stamp, pts = vd.ScanDecoder(vd.Config(model=vd.Model.VLP16)).decode(pv)
    pts = np.asarray(pts, float)
    return pts[:, :3], stamp.device + pts[:, 4], pts[:, 6]


def best_of(fn, n=5):
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts)


def compare(pk, host, ref_xyz=None) -> dict:
    ours = decode_packets(pk, host)[0]
    v_xyz, v_t, v_ring = vd_decode(pk, host)
    a = np.lexsort((ours.distance_m, ours.channel, np.round(ours.t_s * 1e7)))
    b = np.lexsort((np.linalg.norm(v_xyz, axis=1), v_ring, np.round(v_t * 1e7)))
    out = {"packets": len(pk), "points": {"sitepose": len(ours), "velodyne_decoder": len(v_xyz)}}
    if len(ours) == len(v_xyz):
        dp = np.linalg.norm(ours.xyz_m[a] - v_xyz[b], axis=1)
        dt = np.abs(ours.t_s[a] - v_t[b])
        out["agreement"] = {"point_m_median": float(np.median(dp)), "point_m_max": float(dp.max()),
                            "time_s_max": float(dt.max())}
    out["ms_per_packet"] = {
        "sitepose": 1e3 * best_of(lambda: decode_packets(pk, host)) / len(pk),
        "velodyne_decoder": 1e3 * best_of(lambda: vd_decode(pk, host)) / len(pk)}
    if ref_xyz is not None:
        for name, cloud in (("sitepose", ours.xyz_m), ("velodyne_decoder", v_xyz)):
            d, _ = cKDTree(cloud).query(ref_xyz)
            out.setdefault("to_nebula_reference", {})[name] = {
                "median_m": float(np.median(d)), "p95_m": float(np.percentile(d, 95)),
                "within_1cm": float(np.mean(d < 0.01))}
    return out


def main() -> dict:
    ref = read_pcd(DATA / "vlp16_nebula" / "1673400472138016708.pcd")
    ref_xyz = np.stack([ref["x"], ref["y"], ref["z"]], 1).astype(float)
    msgs = bag_packets(DATA / "vlp16_nebula" / "1673400471837873222")
    pk = np.concatenate([m[0] for m in msgs])
    host = np.concatenate([m[1] for m in msgs])
    res = {"note": "nebula's reference leaves out the VLP-16's per-laser vertical offsets (its default "
                   "calibration), both decoders apply them: the 5 mm median is that offset, not an error",
           "bag_vlp16_dual": compare(pk, host, ref_xyz),
           "pcap_vlp16_strongest": compare(*read_pcap_packets(DATA / "pcap" / "vlp16_example.pcap"))}
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(res, indent=1) + "\n")
    return res


if __name__ == "__main__":
    OUT = bench_args(__doc__, OUT).out
    print(json.dumps(main(), indent=1))
