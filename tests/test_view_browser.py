"""The view in a real browser: Debian's headless Chromium driven by Playwright (its executable_path; the
browser is never downloaded). The page loads without a console error, shows a replayed stream's values (read
from the DOM and compared with the records), updates when a record is appended to a followed stream, and draws
a non-blank 3D panel (screenshot pixels)."""

import asyncio
import io
import json
import shutil
import threading
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed "
                                                         "(apt-get install -y chromium)")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]


def _records(tmp: Path):
    rng = np.random.default_rng(1)
    track = [{"frame": i, "t_s": round(i / 30, 4), "clock": "stream", "boom_abs_deg": round(20 + 0.7 * i, 3),
              "stick_abs_deg": round(-40 - 1.1 * i, 3), "bucket_abs_deg": round(-95 + 0.3 * i, 3),
              "quality": "good", "tip_height_m": round(1.5 - 0.01 * i, 4), "tip_depth_m": None} for i in range(12)]
    (tmp / "track.jsonl").write_text("".join(json.dumps(r) + "\n" for r in track))
    scan = {"update": 0, "t_s": 0.0, "t_start_s": 0.0, "t_end_s": 0.5, "clock": "stream", "reason": None,
            "excavators": [{"id": 0, "base_m": [0.0, 0.0, 0.0], "track_yaw_deg": 0.0, "swing_deg": 30.0,
                            "boom_abs_deg": 35.0, "stick_rel_deg": -90.0, "bucket_rel_deg": -40.0,
                            "tip_std_m": [0.12, 0.04, 0.3], "reason": None}],
            "targets": [{"id": 0, "centroid_m": [6.0, 3.0, 0.3], "size_m": [1.2, 0.6, 0.6], "yaw_deg": 20.0}],
            "distances": [{"excavator": 0, "target": 0, "d1_m": 1.234, "d2_m": 0.5, "d3_m": 2.75}]}
    (tmp / "scan.jsonl").write_text(json.dumps(scan) + "\n")
    worker = {"frame": 0, "t_s": 0.0, "clock": "stream", "person": 0, "status": "ok",
              "reba": {"score": 9, "action_level": 3, "risk": "high", "side": "left", "trunk": 4, "neck": 2,
                       "legs": 2, "upper_arm": 5, "lower_arm": 1, "wrist": 1},
              "rula": {"score": 6, "action_level": 3, "action": "investigate further and change soon",
                       "side": "left", "upper_arm": 4, "lower_arm": 2, "wrist": 2, "neck": 3, "trunk": 3, "legs": 1}}
    (tmp / "poses.jsonl").write_text(json.dumps(worker) + "\n")
    # a cloud: ground disc and a box of points, written as the scan stage's segmented PLY
    from sitepose.lidar.io import write_segmented_ply

    g = rng.uniform(-15, 15, size=(40000, 2))
    ground = np.column_stack([g, rng.normal(0, 0.02, len(g))])
    box = rng.uniform([5.4, 2.7, 0], [6.6, 3.3, 0.6], size=(3000, 3))
    (tmp / "ply").mkdir()
    write_segmented_ply(tmp / "ply" / "update_00000.ply", np.vstack([ground, box]),
                        np.r_[np.zeros(len(ground), int), np.full(len(box), 4)])
    return track, scan


class _Server:
    """A ViewRunner on its own event loop in a thread."""

    def __init__(self, runner):
        self.runner = runner
        self.loop = asyncio.new_event_loop()
        self.port = None
        self._ready = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        asyncio.set_event_loop(self.loop)
        self.port = self.loop.run_until_complete(self.runner.start())
        self._ready.set()
        self.loop.run_forever()

    def __enter__(self):
        self.thread.start()
        assert self._ready.wait(30)
        return self

    def __exit__(self, *exc):
        asyncio.run_coroutine_threadsafe(self.runner.stop(), self.loop).result(30)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(10)


def _non_background_share(png: bytes) -> tuple[float, int]:
    from PIL import Image

    a = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    bg = np.array([11, 13, 16])
    lit = np.abs(a - bg).sum(-1) > 30
    return float(lit.mean()), len(np.unique(a[lit].reshape(-1, 3) // 16, axis=0))


def test_page_in_headless_chromium(tmp_path):
    playwright = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install "
                                                                   "playwright; never `playwright install`)")
    from sitepose.cli.safety import geometry_lookup
    from sitepose.safety.site import SiteFile
    from sitepose.view.app import ViewRunner
    from sitepose.view.sources import SourceSpec

    track, _ = _records(tmp_path)
    live = tmp_path / "live.jsonl"
    live.write_text(json.dumps({**track[0], "frame": 100, "boom_abs_deg": 5.0}) + "\n")
    site = SiteFile.model_validate({"utilities": [{"name": "gas", "line_m": [[-10, -5, -1], [10, -5, -1]]}]})
    specs = [SourceSpec("replayed", str(tmp_path / "track.jsonl"), replay=True),
             SourceSpec("scan", str(tmp_path / "scan.jsonl"), points=str(tmp_path / "ply")),
             SourceSpec("ergo", str(tmp_path / "poses.jsonl")), SourceSpec("live", str(live))]
    # "replayed" is replayed at 20x real speed; the others are followed live, like outputs being written
    runner = ViewRunner(specs, site, geometry_lookup(), port=0, speed=20.0)
    errors, logs = [], []
    with _Server(runner) as srv, playwright.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            page = browser.new_page(viewport={"width": 1500, "height": 1000})
            page.on("console", lambda m: (errors if m.type == "error" else logs).append(m.text))
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(f"http://127.0.0.1:{srv.port}/")
            last = track[-1]
            row = 'tr[data-arm="replayed:machine"]'
            page.wait_for_function(f"""() => {{ const c = document.querySelector('{row} [data-k="boom_abs_deg"]');
                                       return c && c.textContent === "{last['boom_abs_deg']:.2f}"; }}""",
                                   timeout=20000)
            cells = {k: page.text_content(f'{row} [data-k="{k}"]') for k in
                     ("boom_abs_deg", "stick_abs_deg", "bucket_abs_deg", "stick_rel_deg", "bucket_rel_deg",
                      "tip_height_m", "t_s")}
            assert float(cells["boom_abs_deg"]) == pytest.approx(last["boom_abs_deg"], abs=0.005)
            assert float(cells["stick_abs_deg"]) == pytest.approx(last["stick_abs_deg"], abs=0.005)
            assert float(cells["bucket_abs_deg"]) == pytest.approx(last["bucket_abs_deg"], abs=0.005)
            assert float(cells["stick_rel_deg"]) == pytest.approx(last["stick_abs_deg"] - last["boom_abs_deg"],
                                                                  abs=0.005)
            assert float(cells["tip_height_m"]) == pytest.approx(last["tip_height_m"], abs=0.0005)
            assert float(cells["t_s"]) == pytest.approx(last["t_s"], abs=0.005)
            # the LiDAR machine, its d1/d2/d3, and the worker's band and worst part
            page.wait_for_function("() => window.__view.points >= 1", timeout=20000)
            page.wait_for_selector('tr[data-arm="scan:0"]', timeout=20000)
            assert page.text_content('tr[data-arm="scan:0"] [data-k="boom_abs_deg"]') == "35.00"
            assert page.text_content('tr[data-arm="scan:0"] [data-k="stick_abs_deg"]') == "-55.00"
            assert page.text_content('tr[data-arm="scan:0"] [data-k="tip_std_m"]') == "0.33"   # |(0.12, 0.04, 0.3)|
            assert page.text_content(f'{row} [data-k="tip_std_m"]') == "—"                   # markers give none
            assert "d1 1.23 m, d2 0.50 m, d3 2.75 m" in page.text_content("#dists")
            page.wait_for_selector('tr[data-worker="ergo:0"]', timeout=20000)
            assert page.text_content('tr[data-worker="ergo:0"] [data-k="reba"]') == "9"
            assert page.text_content('tr[data-worker="ergo:0"] [data-k="reba_worst"]') == "upper arm 5/6"
            assert page.text_content('tr[data-worker="ergo:0"] [data-k="rula_worst"]') == "upper arm 4/6"
            # a record appended to a followed output shows up
            page.wait_for_selector('tr[data-arm="live:machine"]', timeout=20000)
            assert page.text_content('tr[data-arm="live:machine"] [data-k="boom_abs_deg"]') == "5.00"
            with open(live, "a") as fh:
                fh.write(json.dumps({**track[1], "frame": 101, "boom_abs_deg": 47.25}) + "\n")
            page.wait_for_function("""() => document.querySelector(
                'tr[data-arm="live:machine"] [data-k="boom_abs_deg"]').textContent === "47.25" """, timeout=20000)
            # the health panel lists every source
            for name in ("replayed", "scan", "ergo", "live"):
                page.wait_for_selector(f'#health tr[data-source="{name}"]', timeout=20000)
            # a non-blank 3D panel: points, machine, target and grid drawn
            page.wait_for_timeout(300)
            share, colours = _non_background_share(page.locator("#scene").screenshot())
            assert share > 0.03 and colours >= 6, (share, colours)
            page.screenshot(path=str(tmp_path / "view.png"), full_page=True)
        finally:
            browser.close()
    assert errors == [], errors
