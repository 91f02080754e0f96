"""Real Velodyne packets: the sensor from its bytes, sensor-clock times, other decoders, revolutions, ROS 1, poses."""

import json
from pathlib import Path

import numpy as np
import pytest

from sitepose.errors import InputError
from sitepose.lidar.io import read_updates, sensor_pose_matrix, split_revolutions
from sitepose.lidar.sensors import decode_packets, identify_sensor, packet_times_s
from sitepose.lidar.velodyne import iter_pcap_packets, read_pcap_packets

DATA = Path(__file__).parent / "data" / "lidar"
BAG = DATA / "vlp16_nebula" / "1673400471837873222"
VLP16 = DATA / "pcap" / "vlp16_example.pcap"
HDL32 = DATA / "pcap" / "hdl32e_example.pcap"
WRONG = DATA / "pcap" / "vlp16_wrong_product_byte.pcap"
# HDL-32E elevations by ring (HDL-32E manual, appendix A): -30.67 to +10.67 deg in steps of 4/3 deg.
HDL32E_ELEVATION_DEG = -30.67 + np.arange(32) * 4.0 / 3.0


def _bag_messages():
    from rosbags.rosbag2 import Reader

    from sitepose.lidar.io import velodyne_typestore

    ts = velodyne_typestore()
    out = []
    with Reader(BAG) as r:
        for conn, t_ns, raw in r.messages():
            m = ts.deserialize_cdr(raw, conn.msgtype)
            out.append((t_ns, np.stack([p.data for p in m.packets]),
                        np.array([p.stamp.sec + p.stamp.nanosec * 1e-9 for p in m.packets])))
    return out


def _sensor_us(pk):
    return np.ascontiguousarray(pk[:, 1200:1204]).view("<u4").ravel().astype(np.int64)


def test_sensor_and_return_mode_from_the_bytes_checked_against_the_packet_rate():
    pk, _ = read_pcap_packets(VLP16)
    assert [(s.name, m) for s, m in [identify_sensor(pk)]] == [("VLP-16", "strongest")]
    bag = _bag_messages()
    assert identify_sensor(bag[0][1])[0].name == "VLP-16" and identify_sensor(bag[0][1])[1] == "dual"
    hk, _ = read_pcap_packets(HDL32)
    assert identify_sensor(hk)[0].name == "HDL-32E"
    wk, _ = read_pcap_packets(WRONG)
    with pytest.raises(InputError, match=r"product byte says HDL-32E .* 1327 us apart .* VLP-16 or Puck Hi-Res"):
        identify_sensor(wk, source="w.pcap")
    assert identify_sensor(wk, "vlp16")[0].name == "VLP-16"
    with pytest.raises(InputError, match="--sensor says VLP-16"):
        identify_sensor(hk, "VLP-16")                            # a 32-laser capture is never decoded as VLP-16
    bad = pk.copy()
    bad[:, 1205] = 0xA1
    with pytest.raises(InputError, match=r"0xa1 \(VLS-128\): unsupported sensor"):
        identify_sensor(bad)
    bad = pk.copy()
    bad[:, 1204] = 0
    with pytest.raises(InputError, match="return mode byte 0x00"):
        identify_sensor(bad)
    with pytest.raises(InputError, match="several sensors mixed"):
        identify_sensor(np.concatenate([pk[:5], hk[:5]]))
    with pytest.raises(InputError, match="not a supported sensor"):
        identify_sensor(pk, "HDL-64E")


def test_cli_refuses_a_contradicted_capture_in_one_line_and_decodes_it_when_told(tmp_path):
    from typer.testing import CliRunner

    from sitepose.cli.main import app

    runner = CliRunner()
    res = runner.invoke(app, ["scan", "process", str(WRONG), "--out", str(tmp_path / "w.jsonl")])
    assert res.exit_code == 2 and "Traceback" not in res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "product byte says HDL-32E" in lines[0]
    res = runner.invoke(app, ["scan", "process", str(WRONG), "--out", str(tmp_path / "w.jsonl"), "--sensor",
                              "VLP-16"])
    assert res.exit_code == 0, res.output


def test_vlp16_pcap_sensor_clock_where_the_host_stamps_go_backwards():
    pk, host = read_pcap_packets(VLP16)
    assert (np.diff(host) <= 0).sum() == 68                      # the capture host's stamps: useless for timing
    t, offset = packet_times_s(pk, host)
    np.testing.assert_allclose(np.diff(t), np.diff(_sensor_us(pk)) * 1e-6, atol=1e-6)   # float64 epoch: 0.24 us
    assert np.all(np.diff(t) > 0)
    assert offset == pytest.approx(1790.0, abs=1.0)              # this sensor's clock runs 30 min off the host's
    d, _, _ = decode_packets(pk, host)
    assert np.all(np.diff(d.t_s) >= 0)                           # firing order is time order


def test_vlp16_pcap_equals_velodyne_decoder_in_points_and_times():
    vd = pytest.importorskip("velodyne_decoder")
    pk, host = read_pcap_packets(VLP16)
    d, _, _ = decode_packets(pk, host)
    stamp, pts = vd.ScanDecoder(vd.Config(model=vd.Model.VLP16)).decode(
        vd.PacketVector([vd.VelodynePacket(float(s), p.tobytes()) for s, p in zip(host, pk)]))
    pts = np.asarray(pts, float)
    tv = stamp.device + pts[:, 4]
    assert len(pts) == len(d)
    a = np.lexsort((d.channel, np.round(d.t_s * 1e7)))
    b = np.lexsort((pts[:, 6], np.round(tv * 1e7)))
    assert np.abs(d.t_s[a] - tv[b]).max() < 1e-4                 # the bar: 0.1 ms (measured 0.24 us)
    dist = np.linalg.norm(d.xyz_m[a] - pts[b, :3], axis=1)
    assert dist.max() < 0.01                                     # 1 cm (measured 3.5 mm: azimuth rounding)


def test_bag_dual_return_times_equal_velodyne_decoder_and_the_sensor_clock():
    vd = pytest.importorskip("velodyne_decoder")
    _, pk, host = _bag_messages()[-1]
    t_pk, offset = packet_times_s(pk, host)
    assert offset == pytest.approx(-1531.18, abs=0.05)           # sensor clock about 25.5 min behind the host
    np.testing.assert_allclose(np.diff(t_pk), np.diff(_sensor_us(pk)) * 1e-6, atol=1e-6)
    d, _, _ = decode_packets(pk, host)
    stamp, pts = vd.ScanDecoder(vd.Config(model=vd.Model.VLP16)).decode(
        vd.PacketVector([vd.VelodynePacket(float(s), p.tobytes()) for s, p in zip(host, pk)]))
    pts = np.asarray(pts, float)
    assert stamp.device - stamp.host == pytest.approx(offset, abs=1e-3)      # the same hour, the same clock
    tv = stamp.device + pts[:, 4]
    assert len(pts) == len(d)
    a = np.lexsort((d.distance_m, d.channel, np.round(d.t_s * 1e7)))
    b = np.lexsort((np.linalg.norm(pts[:, :3], axis=1), pts[:, 6], np.round(tv * 1e7)))
    # Dual return: both blocks of a pair fired at once (the Velodyne ROS driver's timing table). nebula's reference
    # time_stamp counts the blocks as in single-return mode, up to 0.66 ms later; it is not compared here.
    assert np.abs(d.t_s[a] - tv[b]).max() < 1e-4
    assert np.linalg.norm(d.xyz_m[a] - pts[b, :3], axis=1).max() < 0.01


def test_hour_resolution_is_continuous_across_the_sensors_hour():
    _, pk, host = _bag_messages()[0]
    pk = pk.copy()
    us = (3_599_900_000 + np.arange(len(pk)) * 664) % 3_600_000_000   # the sensor's hour wraps mid-stream
    pk[:, 1200:1204] = us.astype("<u4").view(np.uint8).reshape(-1, 4)
    h0 = 1_700_000_000.0 // 3600 * 3600
    jitter = np.random.default_rng(0).uniform(-0.02, 0.02, len(pk))
    host = h0 + 3599.9 - 600.0 + np.arange(len(pk)) * 664e-6 + jitter     # host 10 min behind, jittered
    t, offset = packet_times_s(pk, host)
    np.testing.assert_allclose(np.diff(t), 664e-6, atol=1e-6)
    assert t[0] == pytest.approx(h0 + 3599.9, abs=1e-6) and offset == pytest.approx(600.0, abs=0.05)


def test_hdl32e_capture_decoded_with_its_own_geometry():
    pytest.importorskip("velodyne_decoder")
    ups = list(read_updates(HDL32))
    assert len(ups) == 2 and all(u.clock == "epoch" and u.t_end_s > u.t_start_s for u in ups)
    assert sum(len(u.points_m) for u in ups) == 30596
    pk, host = read_pcap_packets(HDL32)
    d, spec, _ = decode_packets(pk, host)
    assert spec.name == "HDL-32E" and set(np.unique(d.laser)) == set(range(32))
    # Each ring's elevation, measured from its points, is the manual's (a VLP-16 decode would put 32 lasers on 16).
    elev = np.degrees(np.arcsin(d.xyz_m[:, 2] / d.distance_m))
    med = np.array([np.median(elev[d.laser == k]) for k in range(32)])
    np.testing.assert_allclose(med, HDL32E_ELEVATION_DEG, atol=0.25)          # measured: within 0.19 deg
    np.testing.assert_allclose(np.diff(med), 4.0 / 3.0, atol=0.05)             # a VLP-16 decode: 2 deg


def test_revolutions_do_not_depend_on_how_the_packets_were_chunked():
    from sitepose.lidar.io import _pcap_chunks

    whole = list(split_revolutions(_pcap_chunks(VLP16, None, packets_per_chunk=1000)))
    bits = list(split_revolutions(_pcap_chunks(VLP16, None, packets_per_chunk=7)))
    assert len(whole) == len(bits) == 2
    for a, b in zip(whole, bits):
        np.testing.assert_array_equal(a.points_m, b.points_m)
        assert a.t_start_s == b.t_start_s and a.t_end_s == b.t_end_s
    az = [np.degrees(np.arctan2(-u.points_m[:, 1], u.points_m[:, 0])) % 360 for u in whole]
    assert az[0].min() > 200 and az[1].min() < 1 and "partial" in whole[0].name   # cut at azimuth 0
    assert whole[0].t_end_s < whole[1].t_start_s
    assert sum(len(c[0]) for c in iter_pcap_packets(VLP16, chunk=10)) == 84


def test_ros1_bag_reads_as_the_ros2_bag(tmp_path):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    ts.register({**get_types_from_msg("time stamp\nuint8[1206] data", "velodyne_msgs/msg/VelodynePacket"),
                 **get_types_from_msg("std_msgs/Header header\nvelodyne_msgs/VelodynePacket[] packets",
                                      "velodyne_msgs/msg/VelodyneScan")})
    scan, packet = ts.types["velodyne_msgs/msg/VelodyneScan"], ts.types["velodyne_msgs/msg/VelodynePacket"]
    header, time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    path = tmp_path / "vlp16.bag"
    with Writer(path) as w:
        c = w.add_connection("/velodyne_packets", scan.__msgtype__, typestore=ts)
        for i, (t_ns, pk, host) in enumerate(_bag_messages()):
            pkts = [packet(stamp=time(sec=int(h), nanosec=round((h - int(h)) * 1e9)), data=p)
                    for h, p in zip(host, pk)]
            msg = scan(header=header(seq=i, stamp=time(sec=int(host[-1]), nanosec=0), frame_id="velodyne"),
                       packets=pkts)
            w.write(c, t_ns, ts.serialize_ros1(msg, scan.__msgtype__))
    ros1, ros2 = list(read_updates(path)), list(read_updates(BAG))
    assert len(ros1) == len(ros2) == 4
    for a, b in zip(ros1, ros2):
        np.testing.assert_allclose(a.points_m, b.points_m, atol=1e-9)
        assert a.t_start_s == pytest.approx(b.t_start_s, abs=1e-6)


def test_sensor_pose_moves_points_into_the_site_frame():
    t = sensor_pose_matrix("1,2,3,0,0,90")
    np.testing.assert_allclose(t[:3, :3] @ [1, 0, 0] + t[:3, 3], [1, 3, 3], atol=1e-12)
    t = sensor_pose_matrix([0, 0, 0, 90, 0, 0])                  # roll: y -> z
    np.testing.assert_allclose(t[:3, :3] @ [0, 1, 0], [0, 0, 1], atol=1e-12)
    with pytest.raises(InputError, match="--sensor-pose: .*six"):
        sensor_pose_matrix("1,2,3")
    with pytest.raises(InputError, match="--sensor-pose"):
        sensor_pose_matrix("a,b,c,d,e,f")
    plain = next(read_updates(VLP16))
    posed = next(read_updates(VLP16, sensor_pose="10,0,2,0,0,180"))
    np.testing.assert_allclose(posed.points_m[:, :3], plain.points_m[:, :3] * [-1, -1, 1] + [10, 0, 2], atol=1e-9)


def test_scan_process_jsonl_one_update_a_line_with_times(tmp_path):
    from typer.testing import CliRunner

    from sitepose.cli.main import app

    out = tmp_path / "ws.jsonl"
    res = CliRunner().invoke(app, ["scan", "process", str(VLP16), "--out", str(out), "--sensor-pose",
                                   "0,0,1.5,0,0,0"])
    assert res.exit_code == 0, res.output
    recs = [json.loads(ln) for ln in out.read_text().splitlines()]
    assert len(recs) == 2
    for r in recs:
        assert r["clock"] == "epoch" and r["t_s"] == r["t_start_s"] < r["t_end_s"] < r["t_start_s"] + 0.11
        assert r["t_start_s"] == pytest.approx(1525349396.38, abs=0.2) and r["excavators"] == []
    assert recs[0]["t_end_s"] < recs[1]["t_start_s"]
    doc = tmp_path / "ws.json"
    res = CliRunner().invoke(app, ["scan", "process", str(VLP16), "--out", str(doc)])
    assert res.exit_code == 0 and [u["t_start_s"] for u in json.loads(doc.read_text())["updates"]] == \
        [r["t_start_s"] for r in recs]
