"""The view's server: token, paths, socket messages, followers, messages from the stages' records."""

import asyncio
import base64
import json
from pathlib import Path

import numpy as np
import pytest
from aiohttp import WSMsgType
from aiohttp.test_utils import TestClient, TestServer

from sitepose.cli.safety import geometry_lookup
from sitepose.errors import InputError
from sitepose.safety.records import V1Warner
from sitepose.safety.site import SiteFile
from sitepose.view.app import ViewRunner, needs_token
from sitepose.view.follow import FolderFollower, JsonDocFollower, JsonlFollower
from sitepose.view.hub import Hub
from sitepose.view.messages import decimate, messages_for, points_message, worst_part
from sitepose.view.server import make_app
from sitepose.view.sources import Feed, SourceSpec, read_cloud

TOKEN = "t0ken-for-the-tests-1234"
GEOM = geometry_lookup("midsize-20t")
REAL_PLY = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "icp_pair" / "target.ply"


def run(coro):
    return asyncio.run(coro)


async def _client(token=TOKEN, feed=None, sources=None):
    hub = Hub()
    client = TestClient(TestServer(make_app(hub, feed, token, sources)))
    await client.start_server()
    return hub, client


def test_without_the_token_everything_is_401():
    async def go():
        _, c = await _client()
        try:
            for path in ("/", "/static/view.js", "/static/index.html", "/api/state", "/ws", "/frame/x",
                         "/?token=wrong-token-of-the-same-len"):
                r = await c.get(path)
                assert r.status == 401, path
                assert "token" in await r.text()
            r = await c.get("/?token=" + TOKEN)
            assert r.status == 200 and "sitepose view" in await r.text()
            # the page's cookie then carries the token for its own files and socket
            assert (await c.get("/static/view.js")).status == 200
            ws = await c.ws_connect("/ws")
            hello = json.loads((await ws.receive()).data)
            assert hello["type"] == "hello"
            await ws.close()
        finally:
            await c.close()
        _, c = await _client()
        try:
            r = await c.get("/api/state", headers={"Authorization": f"Bearer {TOKEN}"})
            assert r.status == 200
            r = await c.get("/static/view.js", headers={"Authorization": "Bearer nope"})
            assert r.status == 401
        finally:
            await c.close()

    run(go())


@pytest.mark.parametrize("path", ["/static/../../../etc/passwd", "/static/%2e%2e%2f%2e%2e%2fetc%2fpasswd",
                                  "/static/..%2fserver.py", "/static/server.py", "/static/%2fetc%2fpasswd",
                                  "/frame/..%2f..%2fetc%2fpasswd", "/frame/nosuch", "/etc/passwd",
                                  "/static/", "/../pyproject.toml"])
def test_nothing_outside_its_own_files(path):
    async def go():
        _, c = await _client(token=None, sources={"cam": SourceSpec("cam", None)})
        try:
            r = await c.get(path, params={"token": TOKEN})
            assert r.status == 404, (path, r.status)
            assert "root:" not in await r.text()
        finally:
            await c.close()

    run(go())


def test_malformed_socket_messages_get_an_error_and_the_socket_lives():
    async def go():
        hub, c = await _client(token=None)
        try:
            ws = await c.ws_connect("/ws")
            assert json.loads((await ws.receive()).data)["type"] == "hello"
            for bad in ("not json", json.dumps([1, 2]), json.dumps({"op": "rm -rf /"}), json.dumps({"x": 1})):
                await ws.send_str(bad)
                reply = json.loads((await ws.receive()).data)
                assert reply["type"] == "error" and "malformed" in reply["error"]
            await ws.send_bytes(b"\x00\x01")
            assert json.loads((await ws.receive()).data)["error"] == "expected a JSON text message"
            await ws.send_str(json.dumps({"op": "ping"}))
            assert json.loads((await ws.receive()).data) == {"type": "ack", "op": "ping"}
            hub.publish({"type": "arm", "source": "s", "machine": "0", "t_s": 1.0, "boom_abs_deg": 12.5})
            m = json.loads((await ws.receive()).data)
            assert m["type"] == "arm" and m["boom_abs_deg"] == 12.5
            hub.publish_points(*points_message("s", None, np.ones((10, 3)), 100))
            m = json.loads((await ws.receive()).data)
            b = await ws.receive()
            assert m["type"] == "points" and b.type == WSMsgType.BINARY and len(b.data) == m["bytes"] == 150
            await ws.send_str("x" * 10000)  # over the message size limit: the server closes this socket only
            msg = await ws.receive()
            assert msg.type in (WSMsgType.CLOSE, WSMsgType.CLOSED, WSMsgType.CLOSING)
            ws2 = await c.ws_connect("/ws")
            assert json.loads((await ws2.receive()).data)["type"] == "hello"
            await ws2.close()
        finally:
            await c.close()

    run(go())


def test_socket_from_another_origin_is_refused():
    async def go():
        _, c = await _client(token=None)
        try:
            r = await c.get("/ws", headers={"Origin": "http://evil.example", "Connection": "Upgrade",
                                            "Upgrade": "websocket", "Sec-WebSocket-Version": "13",
                                            "Sec-WebSocket-Key": base64.b64encode(b"0123456789abcdef").decode()})
            assert r.status == 403
        finally:
            await c.close()

    run(go())


def test_token_rules():
    assert needs_token("127.0.0.1", None) is None
    assert needs_token("::1", None) is None
    tok = needs_token("0.0.0.0", None)
    assert tok and len(tok) >= 16 and needs_token("0.0.0.0", None) != tok
    assert needs_token("192.168.1.5", TOKEN) == TOKEN
    with pytest.raises(InputError, match="at least 16 characters"):
        needs_token("0.0.0.0", "short")


def test_non_loopback_bind_without_token_serves_only_401(tmp_path):
    async def go():
        tok = needs_token("0.0.0.0", None)
        r = ViewRunner([SourceSpec("a", str(tmp_path / "a.jsonl"))], SiteFile(), GEOM, host="0.0.0.0", port=0,
                       token=tok)
        port = await r.start()
        from aiohttp import ClientSession

        try:
            async with ClientSession() as s:
                for path in ("/", "/static/view.js", "/ws", "/api/state"):
                    async with s.get(f"http://127.0.0.1:{port}{path}") as resp:
                        assert resp.status == 401
                async with s.get(f"http://127.0.0.1:{port}/api/state?token={tok}") as resp:
                    assert resp.status == 200
        finally:
            await r.stop()

    run(go())


def test_jsonl_follower_waits_for_whole_lines_and_restarts_on_truncation(tmp_path):
    p = tmp_path / "s.jsonl"
    f = JsonlFollower(p)
    assert f.poll() == []
    p.write_text('{"a": 1}\n{"a": 2')
    assert f.poll() == [{"a": 1}]
    with open(p, "a") as fh:
        fh.write('}\nnot json\n{"a": 3}\n')
    assert f.poll() == [{"a": 2}, {"a": 3}]
    assert len(f.errors) == 1 and "line 3" in f.errors[0]
    p.write_text('{"a": 9}\n')  # rewritten shorter: start over
    assert f.poll() == [{"a": 9}]


def test_json_doc_follower_gives_only_new_updates(tmp_path):
    p = tmp_path / "scan.json"
    f = JsonDocFollower(p)
    p.write_text(json.dumps({"updates": [{"update": 0}]}))
    assert f.poll() == [{"update": 0}]
    assert f.poll() == []
    p.write_text(json.dumps({"updates": [{"update": 0}, {"update": 1}, {"update": 2}]}))
    assert f.poll() == [{"update": 1}, {"update": 2}]
    p.write_text("{torn")
    assert f.poll() == [] and f.errors


def test_folder_follower_newest_complete_file(tmp_path):
    f = FolderFollower(tmp_path, (".png",))
    assert f.poll() == []
    (tmp_path / "000001.png").write_bytes(b"1")
    (tmp_path / ".000002.png.tmp").write_bytes(b"partial")
    (tmp_path / "000000.png").write_bytes(b"0")
    assert [p.name for p in f.poll()] == ["000001.png"]
    assert f.poll() == []
    (tmp_path / "000002.png").write_bytes(b"2")
    assert [p.name for p in f.poll()] == ["000002.png"]


def test_v1_and_v2_lidar_records_give_the_same_arm():
    e = {"id": 0, "base_m": [1.0, 2.0, 0.0], "track_yaw_deg": 10.0, "swing_deg": 40.0, "reason": None}
    v1 = {"update": 0, "excavators": [{**e, "boom_deg": 30.0, "arm_deg": -80.0, "bucket_deg": -40.0,
                                       "end_effector_m": [0, 0, 0]}]}
    v2 = {"update": 0, "t_s": 5.0, "clock": "epoch",
          "excavators": [{**e, "boom_abs_deg": 30.0, "stick_rel_deg": -80.0, "bucket_rel_deg": -40.0}]}
    warnings = []
    w1 = V1Warner("scan.json", warnings)
    a1 = messages_for(v1, "scan", w1, GEOM)[0]
    a1b = messages_for(v1, "scan", w1, GEOM)[0]
    a2 = messages_for(v2, "scan", V1Warner("scan2.jsonl", warnings), GEOM)[0]
    assert len(warnings) == 4  # four v1 names, once per file however many records; none for v2
    for k in ("swing_deg", "boom_abs_deg", "stick_abs_deg", "bucket_abs_deg", "stick_rel_deg", "tip_m"):
        assert a1[k] == a2[k] == a1b[k]
    assert a2["stick_abs_deg"] == pytest.approx(-50.0) and a2["bucket_abs_deg"] == pytest.approx(-90.0)
    assert a2["swing_deg"] == pytest.approx(40.0)


def test_a_lidar_tips_std_reaches_the_arm_message():
    e = {"base_m": [1.0, 2.0, 0.0], "track_yaw_deg": 10.0, "swing_deg": 40.0, "boom_abs_deg": 30.0,
         "stick_rel_deg": -80.0, "bucket_rel_deg": -40.0, "reason": None}
    rec = {"update": 0, "t_s": 5.0, "clock": "epoch",
           "excavators": [{**e, "id": 7, "tip_std_m": [0.3, 0.4, 0.0]}, {**e, "base_m": [9.0, 2.0, 0.0]}]}
    arms = [m for m in messages_for(rec, "scan", V1Warner("scan.jsonl", []), GEOM) if m["type"] == "arm"]
    assert [a["machine"] for a in arms] == ["7", "1"]
    assert arms[0]["tip_std_m"] == pytest.approx(0.5) and "tip_std_m" not in arms[1]


def test_markers_record_v1_and_v2():
    warn = []
    v1 = {"frame": 3, "t_s": 0.1, "boom_deg": 20.0, "stick_deg": -40.0, "bucket_deg": -100.0, "quality": "good",
          "tip_height_m": 1.234, "tip_depth_m": -0.5}
    m = messages_for(v1, "arm", V1Warner("t.jsonl", warn), GEOM)[0]
    assert m["boom_abs_deg"] == 20.0 and m["stick_rel_deg"] == pytest.approx(-60.0)
    assert m["tip_height_m"] == 1.234 and m["tip_depth_m"] == -0.5 and len(warn) == 3
    bad = {"frame": 4, "t_s": 0.2, "boom_abs_deg": None, "stick_abs_deg": -40.0, "bucket_abs_deg": None}
    m = messages_for(bad, "arm", V1Warner("t.jsonl", warn), GEOM)[0]
    assert m["reason"] == "no angle for boom, bucket" and "boom_abs_deg" not in m


def test_worst_part_is_the_largest_share_of_its_maximum():
    reba = {"trunk": 4, "neck": 2, "legs": 2, "upper_arm": 3, "lower_arm": 1, "wrist": 3}
    from sitepose.view.messages import REBA_PARTS

    assert worst_part(reba, REBA_PARTS) == {"part": "wrist", "score": 3, "max": 3}
    assert worst_part({}, REBA_PARTS) is None


def test_decimation_and_points_message_roundtrip():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(300_000, 3)).astype(np.float32)
    p[5] = np.nan
    d, _ = decimate(p, 20000)
    assert len(d) == 20000 and np.isfinite(d).all()
    assert np.array_equal(d, decimate(p, 20000)[0])
    m, payload = points_message("s", 1.0, p, 20000)
    xyz = np.frombuffer(payload[:12 * 20000], "<f4").reshape(-1, 3)
    rgb = np.frombuffer(payload[12 * 20000:], np.uint8).reshape(-1, 3)
    assert m["n_total"] == 300_000 and m["n"] == 20000 and m["bytes"] == len(payload) == 15 * 20000
    assert np.array_equal(xyz, d) and len(rgb) == 20000


@pytest.mark.skipif(not REAL_PLY.exists(), reason="the shared real 32-beam scan is not on this machine")
def test_real_scan_cloud_through_the_view():
    # a real outdoor 32-beam scan (small_gicp's test data) read by the view's cloud path and decimated
    p, c = read_cloud(REAL_PLY)
    assert p.shape[1] == 3 and len(p) > 60000 and c is None
    m, payload = points_message("lidar", None, p, 10000)
    xyz = np.frombuffer(payload[:12 * m["n"]], "<f4").reshape(-1, 3)
    fin = p[np.isfinite(p).all(1)]
    # an even stride keeps the cloud's extent (within 2 % of its size) and median
    span = fin.max(0) - fin.min(0)
    assert np.all(np.abs(xyz.min(0) - fin.min(0)) < 0.02 * span + 0.5)
    assert np.all(np.abs(np.median(xyz, 0) - np.median(fin, 0)) < 0.02 * span)


def test_segmented_ply_read_with_its_colours(tmp_path):
    from sitepose.lidar.io import SEGMENT_COLOURS, write_segmented_ply

    pts = np.arange(30, dtype=float).reshape(10, 3)
    seg = np.arange(10) % 5
    write_segmented_ply(tmp_path / "u.ply", pts, seg)
    p, c = read_cloud(tmp_path / "u.ply")
    assert np.allclose(p, pts) and np.array_equal(c, SEGMENT_COLOURS[seg])


def test_live_follow_pushes_an_appended_record(tmp_path):
    out = tmp_path / "track.jsonl"
    out.write_text(json.dumps({"frame": 0, "t_s": 0.0, "boom_abs_deg": 10.0, "stick_abs_deg": -30.0,
                               "bucket_abs_deg": -90.0}) + "\n")

    async def go():
        r = ViewRunner([SourceSpec("arm", str(out))], SiteFile(), GEOM, port=0)
        port = await r.start()
        from aiohttp import ClientSession

        try:
            async with ClientSession() as s, s.ws_connect(f"http://127.0.0.1:{port}/ws") as ws:
                seen = []
                with open(out, "a") as fh:
                    fh.write(json.dumps({"frame": 1, "t_s": 0.1, "boom_abs_deg": 11.5, "stick_abs_deg": -31.0,
                                         "bucket_abs_deg": -91.0}) + "\n")
                while not any(m.get("type") == "arm" and m.get("boom_abs_deg") == 11.5 for m in seen):
                    msg = await asyncio.wait_for(ws.receive(), 10)
                    if msg.type != WSMsgType.TEXT:
                        continue
                    d = json.loads(msg.data)  # one message, or a batch of those queued meanwhile
                    seen.extend(d if isinstance(d, list) else [d])
                arm = next(m for m in seen if m.get("boom_abs_deg") == 11.5)
                assert arm["stick_rel_deg"] == pytest.approx(-42.5) and arm["source"] == "arm"
                hello = next(m for m in seen if m["type"] == "hello")
                assert hello["sources"][0]["name"] == "arm"
        finally:
            await r.stop()

    run(go())


def test_stepped_replay_emits_one_record_per_step(tmp_path):
    out = tmp_path / "track.jsonl"
    out.write_text("".join(json.dumps({"frame": i, "t_s": i / 30, "boom_abs_deg": float(i), "stick_abs_deg": -30.0,
                                       "bucket_abs_deg": -90.0}) + "\n" for i in range(3)))

    async def go():
        hub = Hub()
        feed = Feed(hub, SiteFile(), GEOM)
        task = asyncio.create_task(feed.replay(SourceSpec("arm", str(out)), 1.0, stepped=True))
        await asyncio.sleep(0.05)
        assert hub.published == 0
        for i in range(3):
            feed.step_event.set()
            await asyncio.sleep(0.05)
            assert json.loads(hub.latest[("arm", "arm", "machine", None)])["boom_abs_deg"] == i
        await asyncio.wait_for(task, 5)

    run(go())


def test_site_command_failure_is_the_sources_health(tmp_path):
    async def go():
        hub = Hub()
        feed = Feed(hub, SiteFile(), GEOM)
        spec = SourceSpec("bad", str(tmp_path / "x.jsonl"),
                          command=["python3", "-c", "import sys; print('boom: no camera'); sys.exit(3)"])
        await asyncio.wait_for(feed.run_command(spec, tmp_path / "logs"), 20)
        h = hub.health["bad"].to_dict()
        assert h["process"] == "exited 3" and h["last_reason"] == "command exited with 3: boom: no camera"
        spec = SourceSpec("missing", None, command=["/nonexistent/sitepose-stage"])
        await feed.run_command(spec, tmp_path / "logs")
        assert hub.health["missing"].process == "failed to start"

    run(go())


@pytest.mark.parametrize("args, match", [
    (["nosuch.jsonl", "--replay"], "nosuch.jsonl: no such file"),
    (["a.jsonl", "--points", "other=ply"], "--points: 'other=ply': expected NAME=FOLDER"),
    (["a.jsonl", "--speed", "0"], "--speed: must be > 0"),
    (["a.jsonl", "--host", "0.0.0.0", "--token", "short"], "--token: must be at least 16 characters"),
    ([], "give at least one output"),
])
def test_view_cli_bad_input_is_one_line_and_exit_2(tmp_path, monkeypatch, args, match):
    from typer.testing import CliRunner

    from sitepose.cli.main import app

    monkeypatch.chdir(tmp_path)
    (tmp_path / "a.jsonl").write_text("")
    r = CliRunner().invoke(app, ["view", *args])
    assert r.exit_code == 2 and r.output.startswith("error: ") and match in r.output, r.output
    assert "Traceback" not in r.output


def test_live_safety_join_in_the_view():
    async def go():
        hub = Hub()
        site = SiteFile.model_validate({"thresholds": {"clearance_m": 2.0, "danger_m": 0.5}})
        feed = Feed(hub, site, GEOM)
        feed.warnings = []
        workers, scan = SourceSpec("ergo", None), SourceSpec("scan", None)
        pole = [[6.0, 0.3, z] for z in np.linspace(0.1, 1.7, 18)]  # under the straight arm along +x
        feed.record(workers, {"frame": 0, "t_s": 1.0, "clock": "stream", "person": 0, "status": "ok", "xyz_m": pole})
        feed.record(scan, {"update": 0, "t_s": 1.1, "clock": "stream", "excavators": [
            {"id": 0, "base_m": [0, 0, 0], "track_yaw_deg": 0, "swing_deg": 0, "boom_abs_deg": 0,
             "stick_rel_deg": 0, "bucket_rel_deg": 0, "reason": None}]})
        alerts = [json.loads(t) for t in hub.alerts]
        kinds = {(a["alert"], a["event"], a["source"]) for a in alerts}
        assert ("swing_radius", "start", "scan (live)") in kinds and ("clearance", "start", "scan (live)") in kinds
        assert next(a for a in alerts if a["alert"] == "clearance")["severity"] == "danger"

    run(go())


def test_mcap_replay_reads_foxglove_clouds_and_scene(tmp_path):
    # an MCAP written with the mcap library in Foxglove's JSON schemas (PointCloud, SceneUpdate), as Foxglove
    # Studio reads them: the view's reader must give the same points, machine polyline and target box back
    from mcap.writer import Writer

    pts = np.array([[1, 2, 3, 0], [4, 5, 6, 3]], "<f4")
    links = [[0, 0, 1], [2, 0, 3], [4, 0, 2], [4.5, 0, 0.5]]
    path = tmp_path / "rec.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="test")
        obj = json.dumps({"type": "object"}).encode()
        ch = {}
        for topic, schema in (("/lidar/points", "foxglove.PointCloud"), ("/lidar/scene", "foxglove.SceneUpdate")):
            sid = w.register_schema(name=schema, encoding="jsonschema", data=obj)
            ch[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        w.add_message(ch["/lidar/points"], log_time=2_000_000_000, publish_time=2_000_000_000, data=json.dumps(
            {"point_stride": 16, "data": base64.b64encode(pts.tobytes()).decode()}).encode())
        yaw = np.radians(30) / 2
        scene = {"entities": [
            {"id": "excavator_0", "lines": [{"points": [dict(zip("xyz", p)) for p in links]}]},
            {"id": "target_1", "cubes": [{"pose": {"position": {"x": 7, "y": 1, "z": 0.3},
                                                   "orientation": {"x": 0, "y": 0, "z": np.sin(yaw), "w": np.cos(yaw)}},
                                          "size": {"x": 1.2, "y": 0.6, "z": 0.6}}]}]}
        w.add_message(ch["/lidar/scene"], log_time=2_000_000_000, publish_time=2_000_000_000,
                      data=json.dumps(scene).encode())
        w.finish()
    from sitepose.view.sources import read_mcap

    items = read_mcap(path, "rec", 100)
    (meta, payload), sc = items
    assert meta["n"] == 2 and meta["t_s"] == 2.0
    assert np.array_equal(np.frombuffer(payload[:24], "<f4").reshape(2, 3), pts[:, :3])
    assert sc["machines"] == [{"id": "rec:0", "links_m": links}]
    assert sc["targets"][0]["yaw_deg"] == pytest.approx(30.0) and sc["targets"][0]["size_m"] == [1.2, 0.6, 0.6]
    (tmp_path / "bad.mcap").write_bytes(b"not an mcap")
    with pytest.raises(InputError, match="cannot read as MCAP"):
        read_mcap(tmp_path / "bad.mcap", "x", 100)


def test_keypoints_record_with_its_kinematic_fit():
    # keypoints predict --camera: the fit's world keypoints must equal the ones the view rebuilds from its angles
    from sitepose.core.kinematics import forward_kinematics

    geom = GEOM(None, "keypoints")
    q = np.radians([25.0, 35.0, -80.0, -50.0])
    pos = np.array([3.0, -2.0, 0.0])
    kw = forward_kinematics(geom, q) + pos
    rec = {"frame": 7, "t_s": 0.7, "name": "f7.png", "machines": [
        {"bbox_px": [0, 0, 10, 10], "score": 0.9, "keypoints_px": {},
         "fit": {"swing_deg": 25.0, "boom_deg": 35.0, "stick_deg": -80.0, "bucket_deg": -50.0, "heading_deg": 25.0,
                 "position_m": pos.tolist(), "joints_world_m": kw.tolist(), "success": True, "reason": None}},
        {"bbox_px": [0, 0, 10, 10], "score": 0.5, "keypoints_px": {}}]}
    warn = []
    msgs = messages_for(rec, "kp", V1Warner("kp.jsonl", warn), GEOM)
    arms = [m for m in msgs if m["type"] == "arm"]
    assert arms[0]["stick_abs_deg"] == pytest.approx(-45.0) and arms[0]["swing_deg"] == pytest.approx(25.0)
    assert arms[1]["reason"].startswith("no 3D fit")
    scene = next(m for m in msgs if m["type"] == "scene")
    assert np.allclose(scene["machines"][0]["links_m"], kw, atol=1e-3)
    assert len(warn) == 3
