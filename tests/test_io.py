import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from sitepose.core.poses import jsonable
from sitepose.errors import InputError
from sitepose.io.results import JsonlWriter, RewriteThrottle, companion_path, read_jsonl, write_json_atomic
from sitepose.io.video import ImageFolderSource, ListSource, open_source, read_image


def test_jsonable_replaces_nan():
    assert jsonable({"a": np.float64(np.nan), "b": np.arange(2), "c": (np.inf, 1.5)}) == {
        "a": None, "b": [0, 1], "c": [None, 1.5]}


def test_atomic_json_and_jsonl(tmp_path):
    p = write_json_atomic(tmp_path / "sub" / "r.json", {"x": np.nan})
    assert json.loads(p.read_text()) == {"x": None}
    assert [f.name for f in p.parent.iterdir()] == ["r.json"]  # no temporary left behind
    with JsonlWriter(tmp_path / "r.jsonl") as w:
        w.write({"frame": 0})
        w.write({"frame": 1, "v": np.nan})
        # Every record is on disk before the writer is closed (a crash keeps it).
        assert read_jsonl(tmp_path / "r.jsonl") == [{"frame": 0}, {"frame": 1, "v": None}]


def test_rewrite_throttle_spends_at_most_its_share_on_rewrites():
    th = RewriteThrottle(share=0.2)
    assert th.due(0.0)
    th.wrote(0.0, 0.001)                       # a cheap rewrite: due again 4 ms later
    assert not th.due(0.004) and th.due(0.005)
    th.wrote(10.0, 11.0)                       # a 1 s rewrite: the next after 4 s, so rewriting is 1 s in 5
    assert not th.due(14.999) and th.due(15.0)


def test_read_jsonl_skips_torn_line(tmp_path):
    p = tmp_path / "t.jsonl"
    p.write_text('{"a": 1}\n{"a": 2}\n{"a": ')
    assert read_jsonl(p) == [{"a": 1}, {"a": 2}]


def test_image_folder_goes_on_past_bad_frame(tmp_path):
    img = np.full((8, 8, 3), 100, np.uint8)
    cv2.imwrite(str(tmp_path / "a.png"), img)
    (tmp_path / "b.png").write_bytes(b"not an image")
    cv2.imwrite(str(tmp_path / "c.png"), img)
    frames = list(ImageFolderSource(tmp_path))
    assert [f.image is None for f in frames] == [False, True, False]
    assert "b.png" in frames[1].error and "cannot decode" in frames[1].error


def test_sources_errors(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        open_source(tmp_path / "missing.mp4")
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00" * 100)
    with pytest.raises(InputError, match="bad.mp4"):
        open_source(bad)
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="holds no images"):
        open_source(tmp_path / "empty")
    with pytest.raises(InputError, match="no such image"):
        read_image(tmp_path / "x.png")


def test_video_roundtrip(tmp_path):
    path = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (32, 24))
    for i in range(5):
        w.write(np.full((24, 32, 3), i * 40, np.uint8))
    w.release()
    frames = list(open_source(path))
    assert len(frames) == 5 and frames[2].t_s == pytest.approx(0.2)
    assert len(list(ListSource([np.zeros((2, 2, 3), np.uint8)] * 3))) == 3


# --- config loading (sitepose.io.config) ------------------------------------------------------------------------

from sitepose.errors import OutputError  # noqa: E402
from sitepose.io.config import MAX_DEPTH, load_json_file, load_yaml_file, safe_load_yaml  # noqa: E402
from sitepose.io.limits import check_cloud_size, image_size_problem  # noqa: E402
from sitepose.io.machines import load_machine  # noqa: E402
from sitepose.io.results import check_output_dir, check_output_path  # noqa: E402
from sitepose.io.video import LossTally, VideoSource, gap_record  # noqa: E402


def _bomb(levels: int = 9) -> str:
    text = 'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n'
    for i in range(levels - 1):
        prev, cur = chr(97 + i), chr(98 + i)
        text += f"{cur}: &{cur} [" + ",".join([f"*{prev}"] * 9) + "]\n"
    return text


def test_yaml_refuses_alias_bomb_deep_nesting_and_non_finite():
    with pytest.raises(InputError, match=r"f.yaml: \(top level\): more than .* aliases are expanded"):
        safe_load_yaml(_bomb(), "f.yaml")
    with pytest.raises(InputError, match=r"recursive|aliases are expanded"):
        safe_load_yaml("a: &x [*x]", "f.yaml")
    depth = MAX_DEPTH + 1
    with pytest.raises(InputError, match=f"nesting deeper than {MAX_DEPTH}"):
        safe_load_yaml("x: " + "[" * depth + "]" * depth, "f.yaml")
    with pytest.raises(InputError, match=f"nesting deeper than {MAX_DEPTH}"):
        safe_load_yaml("x: " + "[" * 10_000 + "]" * 10_000, "f.yaml")
    with pytest.raises(InputError, match=r"f.yaml: a.b\[1\].c: must be a finite number, got nan"):
        safe_load_yaml("a: {b: [1, {c: .nan}]}", "f.yaml")
    with pytest.raises(InputError, match=r"f.yaml: \(top level\): not valid YAML at line 2"):
        safe_load_yaml("a: 1\n b: [\n", "f.yaml")
    # A small, legitimate use of anchors still loads.
    assert safe_load_yaml("base: &b {x_m: 1}\nother: *b\n", "f.yaml") == {"base": {"x_m": 1}, "other": {"x_m": 1}}
    deep = safe_load_yaml("x: " + "[" * (MAX_DEPTH - 1) + "]" * (MAX_DEPTH - 1), "f.yaml")["x"]
    for _ in range(MAX_DEPTH - 2):
        (deep,) = deep
    assert deep == []


def test_json_refuses_nan_and_deep_nesting(tmp_path):
    p = tmp_path / "c.json"
    p.write_text('{"a": [1, NaN]}')
    with pytest.raises(InputError, match=r"c.json: \(top level\): NaN is not a finite number"):
        load_json_file(p)
    p.write_text('{"a": ' + "[" * 100 + "]" * 100 + "}")
    with pytest.raises(InputError, match="nesting deeper"):
        load_json_file(p)
    p.write_text('{"a": ')
    with pytest.raises(InputError, match=r"c.json: \(top level\): not valid JSON at line 1"):
        load_json_file(p)
    p.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(InputError, match="not a text file"):
        load_yaml_file(p)
    with pytest.raises(InputError, match="no such"):
        load_yaml_file(tmp_path / "missing.yaml")


@pytest.mark.parametrize(("text", "match"), [
    ("name: a\nboom_m: .inf\nstick_m: 1\nbucket_m: 1\n", r"m.yaml: boom_m: must be a finite number, got inf"),
    ("name: a\nboom_m: 'nan'\nstick_m: 1\nbucket_m: 1\n", r"m.yaml: boom_m: Input should be a finite number"),
    ("name: a\nboom_m: 1e300\nstick_m: 1\nbucket_m: 1\n", r"m.yaml: boom_m: Input should be less than 100"),
    ("name: a\nboom_m: [1]\nstick_m: 1\nbucket_m: 1\n", r"m.yaml: boom_m: Input should be a valid number"),
    ("name: a\nboom_m: 2\nstick_m: 1\nbucket_m: 1\nlimits_deg: {boom: [0, 1e9]}\n", r"m.yaml: limits_deg.boom:"),
    ("- 1\n- 2\n", r"m.yaml: \(top level\): expected a mapping of machine keys, got list"),
])
def test_machine_file_errors_name_file_and_key(tmp_path, text, match):
    p = tmp_path / "m.yaml"
    p.write_text(text)
    with pytest.raises(InputError, match=match):
        load_machine(p)


def test_core_reexports_still_import():
    from sitepose.io.config import parse_yaml_mapping
    from sitepose.io.machines import load_machine as old_load

    assert old_load("midsize-20t").boom_m == 5.6
    with pytest.raises(InputError, match="aliases"):
        parse_yaml_mapping(_bomb(), "r.yaml")


# --- output side (sitepose.io.results) --------------------------------------------------------------------------

def test_companion_path_replaces_only_the_own_extension():
    assert companion_path("d/a.jsonl", ".csv") == Path("d/a.csv")
    assert companion_path("d/a.JSONL", ".summary.json") == Path("d/a.summary.json")
    assert companion_path("run.2026", ".csv") == Path("run.2026.csv")
    assert companion_path("run", ".csv") == Path("run.csv")
    assert companion_path("m.pt", ".keypoints.ckpt", (".pt",)) == Path("m.keypoints.ckpt")
    assert companion_path("m.jsonl", ".keypoints.ckpt", (".pt",)) == Path("m.jsonl.keypoints.ckpt")


def test_output_checks(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError, match=r"file/sub/a.jsonl: cannot write: .*file is a file, not a folder"):
        check_output_path(tmp_path / "file" / "sub" / "a.jsonl")
    with pytest.raises(OutputError, match="is a folder, expected a file name"):
        check_output_path(tmp_path)
    with pytest.raises(OutputError, match="is a file, expected a folder"):
        check_output_dir(tmp_path / "file")
    # /proc is read-only for new files even as root: the stand-in for a read-only mount.
    with pytest.raises(OutputError, match="/proc"):
        check_output_path("/proc/sitepose-test/out.jsonl")
    assert check_output_path(tmp_path / "new" / "deeper" / "a.jsonl") == tmp_path / "new" / "deeper" / "a.jsonl"
    assert str(check_output_path("-")) == "-"


def test_atomic_write_mode_honours_umask(tmp_path):
    old = os.umask(0o022)
    try:
        p = write_json_atomic(tmp_path / "a.json", {"a": 1})
        assert stat.S_IMODE(p.stat().st_mode) == 0o644
        os.umask(0o027)
        p = write_json_atomic(tmp_path / "b.json", {"a": 1})
        assert stat.S_IMODE(p.stat().st_mode) == 0o640
        with JsonlWriter(tmp_path / "c.jsonl") as w:
            w.write({"a": 1})
        assert stat.S_IMODE((tmp_path / "c.jsonl").stat().st_mode) == 0o640
    finally:
        os.umask(old)


def test_atomic_write_failure_leaves_no_temporary(tmp_path):
    class Boom:
        pass

    with pytest.raises(TypeError, match="not JSON serializable"):
        write_json_atomic(tmp_path / "x.json", {"a": Boom()})
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(OutputError, match="x.json: cannot"):
        write_json_atomic("/proc/x.json", {"a": 1})


def test_jsonl_lock_refuses_second_writer_and_keeps_its_records(tmp_path):
    p = tmp_path / "r.jsonl"
    with JsonlWriter(p) as w:
        w.write({"frame": 0})
        w.write({"frame": 1})
        with pytest.raises(OutputError, match="r.jsonl: is being written by another run"):
            JsonlWriter(p)
        w.write({"frame": 2})
    assert [r["frame"] for r in read_jsonl(p)] == [0, 1, 2]
    # The lock is held across processes too (flock), and released on close.
    code = ("import sys; from sitepose.io.results import JsonlWriter\n"
            "try:\n JsonlWriter(sys.argv[1])\nexcept Exception as e:\n print(type(e).__name__, e); sys.exit(1)")
    with JsonlWriter(p, append=True) as w:
        w.write({"frame": 3})
        r = subprocess.run([sys.executable, "-c", code, str(p)], capture_output=True, text=True, timeout=60)
        assert r.returncode == 1 and "OutputError" in r.stdout
    assert [r["frame"] for r in read_jsonl(p)] == [0, 1, 2, 3]
    with JsonlWriter(p) as w:  # a new run truncates once it holds the lock
        w.write({"frame": 9})
    assert read_jsonl(p) == [{"frame": 9}]


def test_jsonl_to_stdout(capsys):
    with JsonlWriter("-") as w:
        w.write({"a": 1, "b": np.nan})
        w.write({"a": 2})
    assert capsys.readouterr().out == '{"a": 1, "b": null}\n{"a": 2}\n'


def test_jsonl_write_error_is_output_error(tmp_path):
    w = JsonlWriter(tmp_path / "r.jsonl")
    w.write({"a": 1})
    w._fh.close()
    w._fh = open("/dev/full", "w")  # every write fails with ENOSPC
    with pytest.raises(OutputError, match=r"r.jsonl: cannot write record 2: No space left .*1 records written"):
        w.write({"a": 2})
    w.close()
    assert read_jsonl(tmp_path / "r.jsonl") == [{"a": 1}]


def test_kill_9_mid_stream_keeps_every_record_valid(tmp_path):
    p = tmp_path / "k.jsonl"
    code = ("import sys, itertools; from sitepose.io.results import JsonlWriter\n"
            "w = JsonlWriter(sys.argv[1], fsync=False)\n"
            "for i in itertools.count(): w.write({'frame': i, 'payload': 'x' * (i % 5000)})\n")
    proc = subprocess.Popen([sys.executable, "-c", code, str(p)])
    deadline = time.monotonic() + 60
    while (not p.exists() or p.stat().st_size < 2_000_000) and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    lines = p.read_bytes().split(b"\n")
    complete = [json.loads(line) for line in lines[:-1]]
    assert len(complete) > 10 and [r["frame"] for r in complete] == list(range(len(complete)))
    assert read_jsonl(p) == complete  # a torn last line, if any, is skipped


# --- limits ------------------------------------------------------------------------------------------------------

def test_limits():
    assert image_size_problem(np.zeros((1, 1, 3), np.uint8)).startswith("image of 1 x 1 px is smaller")
    assert "smaller" in image_size_problem(np.zeros((1, 8000, 3), np.uint8), 32, "AprilTag")
    assert image_size_problem(np.zeros((64, 64, 3), np.uint8)) is None
    assert image_size_problem(None) == "no image"
    with pytest.raises(InputError, match=r"c.pcd: 10000000000 points is over the limit"):
        check_cloud_size(10**10, "c.pcd")
    from sitepose.io.limits import check_int_range, short_read_reason

    assert short_read_reason("c.pcd", 100, 100) is None
    want = "c.pcd: truncated: header declares 100 points, file holds 40 (60 lost)"
    assert short_read_reason("c.pcd", 100, 40) == want
    with pytest.raises(InputError, match="nthreads: must be between 1 and 64, got 1000000000"):
        check_int_range("nthreads", 1e9, 1, 64)
    with pytest.raises(InputError, match="must be an integer"):
        check_int_range("n", float("nan"))


def test_read_image_refuses_header_lie(tmp_path):
    import struct
    import zlib

    # A PNG whose header claims 100000 x 100000 px (a few hundred bytes on disk).
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 100_000, 100_000, 8, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(b"\x00" * 100)) + chunk(b"IEND", b"")
    (tmp_path / "lie.png").write_bytes(png)
    with pytest.raises(InputError, match=r"lie.png: image of 100000 x 100000 px is over the limit"):
        read_image(tmp_path / "lie.png")


# --- video: past damage, presentation times, H.264 out ------------------------------------------------------------

av = pytest.importorskip("av")


_TEXTURE = np.random.default_rng(7).integers(-30, 31, (48, 64, 3))


def _level(i: int) -> int:
    return 40 + (i * 5) % 170


def _mark(i: int, h: int = 48, w: int = 64) -> np.ndarray:
    """Frame ``i``: a fixed texture (so frames are large, as real ones) around a level that encodes ``i``."""
    tex = np.resize(_TEXTURE, (h, w, 3)) if (h, w) != (48, 64) else _TEXTURE
    return (tex + _level(i)).astype(np.uint8)


def _write_av(path, n, pts_s=None, codec="libx264", gop=10):
    c = av.open(str(path), "w")
    st = c.add_stream(codec, rate=30)
    st.width, st.height, st.pix_fmt = 64, 48, "yuv420p"
    st.options = {"g": str(gop)}
    if pts_s is not None:
        st.codec_context.time_base = __import__("fractions").Fraction(1, 1000)
    for i in range(n):
        f = av.VideoFrame.from_ndarray(_mark(i), format="bgr24")
        if pts_s is not None:
            f.pts = round(pts_s[i] * 1000)
            f.time_base = __import__("fractions").Fraction(1, 1000)
        for pk in st.encode(f):
            c.mux(pk)
    for pk in st.encode():
        c.mux(pk)
    c.close()


def _frames_in_order(src):
    seen, tally = [], LossTally()
    for f in src:
        if tally.add(f):
            seen.extend(("gap", k) for k in range(f.gap[0], f.gap[1] + 1))
        else:
            seen.append(("ok", f.index, float(f.image.mean()), f.t_s))
    return seen, tally


def test_video_reads_past_corrupt_middle_and_counts_the_loss(tmp_path):
    path = tmp_path / "v.mp4"
    _write_av(path, 90)
    data = bytearray(path.read_bytes())
    rng = np.random.default_rng(0)
    mid = len(data) // 3
    data[mid:mid + 4000] = rng.integers(0, 256, 4000, dtype=np.uint8).tobytes()
    (tmp_path / "c.mp4").write_bytes(bytes(data))
    src = VideoSource(str(tmp_path / "c.mp4"))
    seen, tally = _frames_in_order(src)
    assert len(seen) == 90  # every frame is accounted for: decoded or in a gap
    ok = [s for s in seen if s[0] == "ok"]
    assert 0 < tally.frames_lost == src.lost == 90 - len(ok) and len(ok) > 45  # OpenCV stops at the damage
    # A decoded frame carries its own index: the content written for that index (damage may blur, not shift).
    # Every decoded frame is the one written for its index: frames built on lost data (until the next key
    # frame) are counted lost, not passed on with wrong content.
    assert all(abs(s[2] - _level(s[1])) < 4 for s in ok), [(s[1], s[2] - _level(s[1])) for s in ok]
    assert all(abs(s[3] - s[1] / 30) < 1e-6 for s in ok)
    assert "lost" in tally.summary() and str(tally.frames_lost) in tally.summary()


def test_video_gap_record_follows_contract(tmp_path):
    path = tmp_path / "v.mp4"
    _write_av(path, 40, gop=5)
    data = bytearray(path.read_bytes())
    data[len(data) // 2:len(data) // 2 + 1500] = b"\x00" * 1500
    (tmp_path / "c.mp4").write_bytes(bytes(data))
    gaps = [f for f in VideoSource(str(tmp_path / "c.mp4")) if f.gap is not None]
    assert gaps
    rec = gap_record(gaps[0])
    assert set(rec) == {"gap", "t_s", "clock"} and rec["clock"] == "stream"
    assert rec["gap"]["first_frame"] <= rec["gap"]["last_frame"] and "lost" in rec["gap"]["reason"]
    json.dumps(rec, allow_nan=False)


def test_video_times_are_presentation_timestamps(tmp_path):
    # Variable frame rate (a phone): gaps of 33, 50 and 20 ms. index / fps would be wrong.
    pts = np.cumsum([0.0] + [0.033, 0.050, 0.020] * 10)[:30]
    path = tmp_path / "vfr.mp4"
    _write_av(path, 30, pts_s=pts)
    frames = [f for f in VideoSource(str(path)) if f.image is not None]
    assert len(frames) == 30
    np.testing.assert_allclose([f.t_s for f in frames], pts - pts[0], atol=1.5e-3)
    assert {f.clock for f in frames} == {"stream"}


def test_mjpg_avi_from_opencv_with_damaged_frames(tmp_path):
    # An independent writer (OpenCV, MJPG in AVI): every frame a key frame; damage two frames' JPEG data.
    path = tmp_path / "m.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for i in range(30):
        w.write(_mark(i))
    w.release()
    data = bytearray(path.read_bytes())
    starts = [k for k in range(len(data) - 1) if data[k] == 0xFF and data[k + 1] == 0xD8]
    assert len(starts) >= 30
    for j in (10, 11):
        a, b = starts[j], starts[j + 1] - 16
        data[a:b] = b"\x11" * (b - a)  # the whole JPEG gone (the AVI chunk headers kept): undecodable
    (tmp_path / "d.avi").write_bytes(bytes(data))
    seen, tally = _frames_in_order(VideoSource(str(tmp_path / "d.avi")))
    assert len(seen) == 30 and tally.frames_lost == 2 and [s[1] for s in seen if s[0] == "gap"] == [10, 11]
    assert all(abs(s[2] - _level(s[1])) < 4 for s in seen if s[0] == "ok")


def test_h264_writer_temp_name_rename_and_mode(tmp_path):
    from sitepose.io.video_writer import VideoWriter

    out = tmp_path / "o" / "overlay.mp4"
    w = VideoWriter(out, cv2.VideoWriter_fourcc(*"mp4v"), 25, (65, 47))
    for i in range(12):
        w.write(_mark(i, 47, 65))
    assert not out.exists() and (out.parent / ".overlay.partial.mp4").exists()
    w.release()
    assert sorted(p.name for p in out.parent.iterdir()) == ["overlay.mp4"]
    c = av.open(str(out))
    st = c.streams.video[0]
    assert st.codec_context.name == "h264" and st.pix_fmt == "yuv420p" and st.frames == 12
    c.close()
    frames = [f for f in VideoSource(str(out)) if f.image is not None]
    assert len(frames) == 12 and frames[5].t_s == pytest.approx(5 / 25)
    with VideoWriter(tmp_path / "x.mp4", 10.0):  # OverlayWriter(path, fps) style; no frame, no file
        pass
    assert not (tmp_path / "x.mp4").exists()


def test_h264_writer_killed_leaves_nothing_under_final_name(tmp_path):
    out = tmp_path / "k.mp4"
    code = ("import sys, numpy as np; from sitepose.io.video_writer import VideoWriter\n"
            "w = VideoWriter(sys.argv[1], 30)\n"
            "for i in range(100000): w.write(np.full((48, 64, 3), i % 250, np.uint8))\n")
    proc = subprocess.Popen([sys.executable, "-c", code, str(out)])
    partial = tmp_path / ".k.partial.mp4"
    deadline = time.monotonic() + 60
    while (not partial.exists() or partial.stat().st_size < 20_000) and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert partial.exists() and not out.exists()


def test_frame_total_for_progress_bars(tmp_path):
    import cv2
    import numpy as np

    from sitepose.io.video import ImageFolderSource, ListSource, frame_total, open_source
    from sitepose.io.video_writer import VideoWriter

    for i in range(3):
        cv2.imwrite(str(tmp_path / f"{i}.png"), np.zeros((20, 20, 3), np.uint8))
    assert frame_total(ImageFolderSource(tmp_path)) == 3 and frame_total(ImageFolderSource(tmp_path), 2) == 2
    assert frame_total(ListSource([np.zeros((4, 4, 3))] * 5)) == 5
    v = VideoWriter(tmp_path / "v.mp4", fps=10.0, frame_size=(64, 48))
    for _ in range(12):
        v.write(np.zeros((48, 64, 3), np.uint8))
    v.release()
    assert frame_total(open_source(str(tmp_path / "v.mp4"))) == 12
    assert frame_total(open_source(str(tmp_path / "v.mp4")), 5) == 5
