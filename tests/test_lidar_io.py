"""VLP-16 packet decoding against nebula's reference cloud; reading every input format; bad input."""

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from sitepose.errors import InputError
from sitepose.lidar.io import read_pcd, read_points, read_updates, write_segmented_ply
from sitepose.lidar.velodyne import decode_vlp16, read_pcap_packets, write_pcap

DATA = Path(__file__).parent / "data" / "lidar"
BAG = DATA / "vlp16_nebula" / "1673400471837873222"
REF = DATA / "vlp16_nebula" / "1673400472138016708.pcd"


def _bag_packets():
    from rosbags.rosbag2 import Reader

    from sitepose.lidar.io import velodyne_typestore

    ts = velodyne_typestore()
    pk, st = [], []
    with Reader(BAG) as r:
        for conn, _, raw in r.messages():
            m = ts.deserialize_cdr(raw, conn.msgtype)
            pk += [p.data for p in m.packets]
            st += [p.stamp.sec + p.stamp.nanosec * 1e-9 for p in m.packets]
    return np.stack(pk), np.array(st)


@pytest.fixture(scope="module")
def reference():
    ref = read_pcd(REF)
    return ref, np.stack([ref["x"], ref["y"], ref["z"]], 1).astype(float)


def test_decoded_bag_matches_nebula_reference(reference):
    _, xyz = reference
    ups = list(read_updates(BAG))
    assert len(ups) == 4 and all(u.error == "" for u in ups)
    cloud = np.concatenate([u.points_m[:, :3] for u in ups])
    d, _ = cKDTree(cloud).query(xyz)
    assert np.median(d) <= 0.01                                  # the bar, with the manual's offsets


def test_decoder_fields_equal_nebula_without_vertical_offsets(reference):
    ref, xyz = reference
    pk, st = _bag_packets()
    dec = decode_vlp16(pk, st, vertical_offsets=False)
    d, j = cKDTree(dec.xyz_m).query(xyz)
    assert np.median(d) < 1e-4 and np.mean(d < 1e-3) > 0.8       # 85 %: the rest differ in azimuth interpolation
    m = d < 1e-3
    np.testing.assert_allclose(dec.distance_m[j[m]], ref["distance"][m], atol=1e-5)
    assert np.mean(dec.channel[j[m]] == ref["channel"][m]) > 0.999
    assert np.mean(dec.return_type[j[m]] == ref["return_type"][m]) > 0.97      # dual return: 4, 5, 6, 9, 10
    assert set(np.unique(dec.return_type)) <= {4, 5, 6, 9, 10}


def test_pcap_round_trip(tmp_path):
    pk, st = _bag_packets()
    path = write_pcap(tmp_path / "vlp16.pcap", pk[:20], st[:20])
    pk2, st2 = read_pcap_packets(path)
    np.testing.assert_array_equal(pk2, pk[:20])
    np.testing.assert_allclose(st2, st[:20], atol=1e-6)
    u = next(read_updates(path))
    assert len(u.points_m) == len(decode_vlp16(pk[:20], st[:20]))
    with pytest.raises(InputError):
        decode_vlp16(np.zeros((2, 1206), np.uint8))              # no 0xFFEE flags


def test_formats_round_trip(tmp_path):
    import laspy
    import open3d as o3d

    p = np.random.default_rng(0).uniform(-5, 5, (100, 3))
    np.save(tmp_path / "a.npy", p)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    o3d.io.write_point_cloud(str(tmp_path / "b.ply"), pc)
    o3d.io.write_point_cloud(str(tmp_path / "c.pcd"), pc)
    las = laspy.create(point_format=0)
    las.header.scales = [0.001] * 3
    las.x, las.y, las.z = p.T
    las.write(tmp_path / "d.las")
    for name in ("a.npy", "b.ply", "c.pcd", "d.las"):
        np.testing.assert_allclose(read_points(tmp_path / name)[:, :3], p, atol=1e-3)
    assert [u.name for u in read_updates(tmp_path)] == ["a.npy", "b.ply", "c.pcd", "d.las"]
    write_segmented_ply(tmp_path / "seg.ply", p, np.arange(100) % 6)
    assert np.asarray(o3d.io.read_point_cloud(str(tmp_path / "seg.ply")).colors).shape == (100, 3)


def test_bad_inputs_give_clear_errors(tmp_path):
    (tmp_path / "x.txt").write_text("1 2 3")
    with pytest.raises(InputError, match="unknown point-cloud type"):
        read_points(tmp_path / "x.txt")
    with pytest.raises(InputError, match="no such file"):
        read_points(tmp_path / "missing.ply")
    np.save(tmp_path / "bad.npy", np.zeros(5))
    with pytest.raises(InputError, match="N x 3"):
        read_points(tmp_path / "bad.npy")
    (tmp_path / "broken.ply").write_bytes(b"not a ply")
    np.save(tmp_path / "good.npy", np.zeros((4, 3)))
    ups = list(read_updates(tmp_path))                           # a folder goes on past the bad files
    assert [bool(u.error) for u in ups] == [True, True, False]


def test_pointcloud2_bag(tmp_path):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    pc2, field = ts.types["sensor_msgs/msg/PointCloud2"], ts.types["sensor_msgs/msg/PointField"]
    header, stamp = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    p = np.random.default_rng(0).uniform(-5, 5, (100, 3)).astype(np.float32)
    rec = np.zeros(100, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4")])
    rec["x"], rec["y"], rec["z"] = p.T
    msg = pc2(header=header(stamp=stamp(sec=1, nanosec=0), frame_id="lidar"), height=1, width=100,
              fields=[field(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate(("x", "y", "z",
                                                                                            "intensity"))],
              is_bigendian=False, point_step=16, row_step=1600, data=np.frombuffer(rec.tobytes(), np.uint8),
              is_dense=True)
    with Writer(tmp_path / "bag", version=8) as w:
        c = w.add_connection("/points", pc2.__msgtype__, typestore=ts)
        for i in range(2):
            w.write(c, (1 + i) * 10**9, ts.serialize_cdr(msg, pc2.__msgtype__))
    ups = list(read_updates(tmp_path / "bag"))
    assert len(ups) == 2 and ups[1].t_s == 1.0 and ups[1].clock == "epoch"        # the header's stamp
    np.testing.assert_array_equal(ups[0].points_m[:, :3], p)
    with pytest.raises(InputError, match="no PointCloud2"):
        list(read_updates(tmp_path / "bag", topic="/other"))


def test_scan_process_assembles_a_sideways_sweep_from_packets(tmp_path):
    import json

    from typer.testing import CliRunner

    from sitepose.cli.main import app

    pk, st = _bag_packets()
    pcap = write_pcap(tmp_path / "vlp16.pcap", pk, st)
    span = st.max() - st.min()
    runner = CliRunner()
    for src in (pcap, BAG):
        out = tmp_path / f"{src.name}.json"
        res = runner.invoke(app, ["scan", "process", str(src), "--out", str(out), "--stepper-update-s",
                                  f"{span / 2.5:.6f}"])
        assert res.exit_code == 0, res.output
        ups = json.loads(out.read_text())["updates"]
        assert len(ups) == 3 and all(u["n_points"] > 1000 for u in ups)      # 2.5 updates of data: 3, one partial
    np.save(tmp_path / "c.npy", np.zeros((10, 3)))
    res = runner.invoke(app, ["scan", "process", str(tmp_path / "c.npy"), "--out", str(tmp_path / "x.json"),
                              "--stepper-update-s", "2.4"])
    assert res.exit_code == 2 and "raw VLP-16 packets" in res.output
