"""Load benchmark of ``sitepose view``: a LiDAR stream at 2 updates/s (300,000 points each, segmented PLY plus a
JSONL record) and a markers stream at 30 Hz, followed by the server and pushed to 3 headless Chromium pages.

Measures, over a short run (default 20 s): the median and p95 record-to-page latency (the record's epoch ``t_s``,
stamped when it is written, to the page holding it in the DOM, and to the next painted frame), the same to a plain
Python WebSocket client (the baseline: the server's own share of the latency, no browser), the server's CPU share
(process CPU seconds / wall seconds, in % of one core), and the page's responsiveness with 300k-point updates
(3D draw time, cloud decode time, main-thread lag of a 50 ms timer). Writes benchmarks/results/view.json.

Run: OMP_NUM_THREADS=1 python benchmarks/view.py [--seconds 20]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

OUT = Path(__file__).parent / "results" / "view.json"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]
LAG_PROBE = """() => { window.__lag = []; let last = performance.now();
  setInterval(() => { const now = performance.now(); window.__lag.push(now - last - 50); last = now; }, 50); }"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cloud(rng, n=300_000):
    """A ground disc with two machine-sized blobs, segments for colour."""
    g = rng.uniform(-20, 20, size=(n - 20000, 2))
    ground = np.column_stack([g, rng.normal(0, 0.03, len(g))])
    m = rng.normal([4, 2, 1.5], [1.2, 1.0, 0.8], size=(20000, 3))
    return np.vstack([ground, m]), np.r_[np.zeros(len(ground), int), np.full(len(m), 3)]


def writers(tmp: Path, seconds: float, stop: threading.Event, counts: dict) -> list[threading.Thread]:
    from sitepose.lidar.io import write_segmented_ply

    rng = np.random.default_rng(0)
    pts, seg = cloud(rng)

    def markers():
        with open(tmp / "track.jsonl", "a") as fh:
            i, t0 = 0, time.time()
            while not stop.is_set():
                fh.write(json.dumps({"frame": i, "t_s": time.time(), "clock": "epoch",
                                     "boom_abs_deg": 30 + 10 * np.sin(i / 30), "stick_abs_deg": -60.0,
                                     "bucket_abs_deg": -100.0, "quality": "good"}) + "\n")
                fh.flush()
                i += 1
                counts["markers"] = i
                time.sleep(max(0.0, t0 + i / 30 - time.time()))

    def lidar():
        with open(tmp / "scan.jsonl", "a") as fh:
            i, t0 = 0, time.time()
            while not stop.is_set():
                jitter = rng.normal(0, 0.01, pts.shape)
                write_segmented_ply(tmp / "ply" / f"update_{i:05d}.ply", pts + jitter, seg)
                fh.write(json.dumps({"update": i, "t_s": time.time(), "t_start_s": time.time(), "clock": "epoch",
                                     "reason": None, "excavators": [{
                                         "id": 0, "base_m": [4, 2, 0], "track_yaw_deg": 0, "swing_deg": 10.0 * i,
                                         "boom_abs_deg": 30, "stick_rel_deg": -90, "bucket_rel_deg": -40,
                                         "reason": None}], "targets": [], "distances": []}) + "\n")
                fh.flush()
                i += 1
                counts["lidar"] = i
                time.sleep(max(0.0, t0 + i / 2 - time.time()))

    return [threading.Thread(target=markers, daemon=True), threading.Thread(target=lidar, daemon=True)]


async def ws_baseline(port: int, seconds: float, publish: list) -> list[float]:
    """Record-to-socket latencies (s) of arm messages at a plain Python client; ``publish`` receives the
    record-to-publish part (the server noticing the line and making the message)."""
    from aiohttp import ClientSession, WSMsgType

    lat = []
    async with ClientSession() as s, s.ws_connect(f"http://127.0.0.1:{port}/ws", max_msg_size=0) as ws:
        t_end = time.time() + seconds
        while time.time() < t_end:
            try:
                msg = await asyncio.wait_for(ws.receive(), 1.0)
            except TimeoutError:
                continue
            if msg.type != WSMsgType.TEXT:
                if msg.type in (WSMsgType.CLOSE, WSMsgType.CLOSED, WSMsgType.ERROR):
                    break
                continue
            data = json.loads(msg.data)
            for m in data if isinstance(data, list) else [data]:
                if m.get("type") == "arm" and m.get("clock") == "epoch":
                    lat.append(time.time() - m["t_s"])
                    publish.append(m["sent_wall_s"] - m["t_s"])
    return lat


def q(v, p):
    return round(float(np.percentile(v, p)) * 1000, 1) if len(v) else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.strip().split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--clients", type=int, default=3)
    ap.add_argument("--warmup-s", type=float, default=3.0,
                    help="Records of the first seconds are left out of the steady-state figures.")
    ap.add_argument("--max-points", type=int, default=30000)
    ap.add_argument("--nice", type=int, default=None,
                    help="Run the server, the browser and the writers at this nice level (e.g. -10 as root), "
                         "to stand for a machine that runs only the view.")
    ap.add_argument("--out", type=Path, default=OUT, help="the JSON written (default %(default)s); a run is added "
                                                          "to its runs")
    a = ap.parse_args()
    out = a.out
    import psutil
    from playwright.sync_api import sync_playwright

    chromium = shutil.which("chromium") or "/usr/bin/chromium"
    load0 = os.getloadavg()[0]
    tmp = Path(tempfile.mkdtemp(prefix="sitepose-view-bench-"))
    (tmp / "ply").mkdir()
    for f in ("track.jsonl", "scan.jsonl"):
        (tmp / f).write_text("")
    port = free_port()
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cli = [sys.executable, "-c", "from sitepose.cli.main import main; main()"]
    server = subprocess.Popen([*cli, "view", f"arm={tmp / 'track.jsonl'}",
                               f"scan={tmp / 'scan.jsonl'}", "--points", f"scan={tmp / 'ply'}", "--port", str(port),
                               "--max-points", str(a.max_points), "--no-safety"],
                              env=env, stderr=subprocess.PIPE, text=True)
    try:
        line = server.stderr.readline()  # "sitepose view: N source(s) at URL"
        assert "sitepose view" in line, line
        proc = psutil.Process(server.pid)
        stop, counts = threading.Event(), {}
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium, args=ARGS)
            pages, errors = [], []
            for _ in range(a.clients):
                page = browser.new_context(viewport={"width": 1400, "height": 950}).new_page()
                page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
                page.on("pageerror", lambda e: errors.append(str(e)))
                page.goto(f"http://127.0.0.1:{port}/")
                page.evaluate(LAG_PROBE)
                pages.append(page)
            if a.nice is not None:
                for pr in [psutil.Process(), *psutil.Process().children(recursive=True)]:
                    try:
                        pr.nice(a.nice)
                    except psutil.Error:
                        pass
            base_lat: list[float] = []
            publish: list[float] = []
            bt = threading.Thread(
                target=lambda: base_lat.extend(asyncio.run(ws_baseline(port, a.seconds, publish))), daemon=True)
            cpu0, wall0 = proc.cpu_times(), time.time()
            t_steady = wall0 + a.warmup_s
            for c in proc.children(recursive=True):
                c.cpu_percent()
            ths = writers(tmp, a.seconds, stop, counts)
            for t in (*ths, bt):
                t.start()
            # keep every page's event loop turning (Playwright's sync API runs the browser's events here)
            t_end = time.time() + a.seconds
            while time.time() < t_end:
                for p in pages:
                    p.wait_for_timeout(100)
            stop.set()
            cpu1, wall1 = proc.cpu_times(), time.time()
            for t in (*ths, bt):
                t.join(5)
            stats = [p.evaluate("() => ({lat: window.__view.latencies, draw: window.__view.draw_ms, "
                                "decode: window.__view.decode_ms, points: window.__view.points, "
                                "lag: window.__lag, arm: window.__view.arm})") for p in pages]
            pages[0].screenshot(path=str(tmp / "bench.png"))
            browser.close()
    finally:
        server.terminate()
        server.wait(10)
    cpu_s = (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)
    wall = wall1 - wall0
    dom = {"arm": [], "scan": []}
    paint = {"arm": [], "scan": []}
    for s in stats:
        for src, d, pt, _t in s["lat"]:
            if d is None:
                continue
            dom.setdefault(src, []).append(d)
            if pt is not None:
                paint.setdefault(src, []).append(pt)
    thirds = []  # is the latency steady (a fixed cost) or growing (a backlog)?
    for s in stats:
        d = [x[1] for x in s["lat"] if x[1] is not None]
        k = len(d) // 3
        if k:
            thirds.append([q(d[:k], 50), q(d[k:2 * k], 50), q(d[2 * k:], 50)])
    steady = [x[1] for s in stats for x in s["lat"] if x[1] is not None and x[3] >= t_steady]
    steady_paint = [x[2] for s in stats for x in s["lat"] if x[2] is not None and x[3] >= t_steady]
    all_dom = dom["arm"] + dom["scan"]
    all_paint = paint["arm"] + paint["scan"]
    draw = [x for s in stats for x in s["draw"]]
    decode = [x for s in stats for x in s["decode"]]
    lag = [x for s in stats for x in s["lag"]]
    result = {
        "seconds": round(wall, 1), "clients": a.clients, "cpu_cores": os.cpu_count(), "nice": a.nice,
        "load_average_1min_before_after": [round(load0, 1), round(os.getloadavg()[0], 1)],
        "written": counts, "points_per_update": 300_000, "points_sent_per_update": a.max_points,
        "record_to_page_ms": {"median": q(all_dom, 50), "p95": q(all_dom, 95), "n": len(all_dom),
                              "markers_median": q(dom["arm"], 50), "lidar_median": q(dom["scan"], 50)},
        "record_to_page_median_ms_by_third_per_client": thirds,
        "steady_state_after_s": a.warmup_s,
        "steady_record_to_page_ms": {"median": q(steady, 50), "p95": q(steady, 95), "n": len(steady)},
        "steady_record_to_paint_ms": {"median": q(steady_paint, 50), "p95": q(steady_paint, 95)},
        "record_to_paint_ms": {"median": q(all_paint, 50), "p95": q(all_paint, 95), "n": len(all_paint)},
        "baseline_record_to_python_socket_ms": {"median": q(base_lat, 50), "p95": q(base_lat, 95),
                                                "n": len(base_lat)},
        "record_to_server_publish_ms": {"median": q(publish, 50), "p95": q(publish, 95)},
        "browser_over_baseline_median": (round(float(np.median(all_dom)) / float(np.median(base_lat)), 2)
                                         if all_dom and base_lat else None),
        "server_cpu_percent_of_one_core": round(100 * cpu_s / wall, 1),
        "page": {"draw_3d_ms_median": q(np.array(draw) / 1000, 50), "draw_3d_ms_p95": q(np.array(draw) / 1000, 95),
                 "cloud_decode_ms_median": q(np.array(decode) / 1000, 50),
                 "clouds_shown_per_client": [s["points"] for s in stats],
                 "arm_records_per_client": [s["arm"] for s in stats],
                 "timer_lag_ms_p95": q(np.array(lag) / 1000, 95), "timer_lag_ms_max": q(np.array(lag) / 1000, 100)},
        "console_errors": errors[:5], "bar_record_to_page_median_ms": 200,
        "note": "one machine with 2 cores shared with other jobs; the server, 3 Chromium pages and the writers "
                "all run on it",
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    runs = {}
    if out.exists():
        try:
            runs = json.loads(out.read_text()).get("runs", {})
        except (json.JSONDecodeError, AttributeError):
            runs = {}
    runs[f"clients_{a.clients}" + ("" if a.nice is None else f"_nice_{a.nice}")] = result
    out.write_text(json.dumps({"runs": runs}, indent=1) + "\n")
    print(json.dumps(result, indent=1))
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
