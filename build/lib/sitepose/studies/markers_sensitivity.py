"""The marker study's sensitivity tables re-created on synthetic marker scenes, for both angle methods.

Table 1: detection range by resolution and tag size; Table 3: off-normal camera angle; Table 4: distance;
Table 5: tag spacing; Table 6: angular speed with motion blur (raw per-frame and Kalman-tracked error).
Each cell renders ``frames`` frames of the arm at poses drawn around a working pose (boom 30 deg, stick -60 deg),
with sensor noise, slight defocus and random lighting, detects the tags with the default detector settings and
compares both methods' link angles with the exact ones. Published figures are those quoted in issue 3.
"""

from __future__ import annotations

import csv
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from sitepose.io.results import write_json_atomic, write_text_atomic
from sitepose.markers.angles import measure_links
from sitepose.markers.detect import TagDetector
from sitepose.markers.filter import AngleFilter
from sitepose.markers.rig import rig_from_dict
from sitepose.synthetic.marker_scene import MarkerLayout, make_marker_scene, render_marker_frame, scene_rig_dict

__all__ = ["StudyTable", "evaluate_cell", "full_grid", "quick_grid", "run_study"]

INCH_M = 0.0254
BASE = {"width_px": 1280, "height_px": 720, "tag_in": 6.0, "distance_m": 6.0, "off_normal_deg": 0.0,
        "spacing_m": 1.0, "rate_rad_s": 0.0}
_OFF_NORMAL_PUBLISHED = {0: 0.39, 5: 0.53, 10: 0.94, 15: 1.16, 20: 1.61, 25: 2.52, 30: 3.24}


@dataclass(frozen=True)
class StudyTable:
    """One table: its key and title, the varied parameter(s), the cells (parameter dicts) and published notes."""

    key: str
    title: str
    x: str
    cells: list = field(default_factory=list)
    published: dict = field(default_factory=dict)
    published_note: str = ""


def _cells(**vary) -> list[dict]:
    (name, values), *rest = vary.items()
    out = [{**BASE, name: v} for v in values]
    for rname, rvalues in rest:
        out = [{**c, rname: v} for c in out for v in rvalues]
    return out


def full_grid() -> list[StudyTable]:
    """The full grid of the study's Tables 1 and 3-6."""
    t1 = []
    for w, h in ((640, 480), (1280, 720)):
        for tag_in in (6.0, 8.0):
            t1 += [{**BASE, "width_px": w, "height_px": h, "tag_in": tag_in, "distance_m": float(d)}
                   for d in np.arange(3.0, 12.01, 1.0)]
    return [
        StudyTable("table1", "Detection range by resolution and tag size", "distance_m", t1, {},
                   "study: reliable detection (> 98 % of frames) to 5.5 m with 6 in tags at 640x480, "
                   "7.3 to 9.5 m at 1280x720"),
        StudyTable("table3", "Error against the camera's off-normal angle (6 m)", "off_normal_deg",
                   _cells(off_normal_deg=[0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0]), _OFF_NORMAL_PUBLISHED,
                   "study: mean error (deg), planar method"),
        StudyTable("table4", "Error against distance (normal view)", "distance_m",
                   _cells(distance_m=[3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]), {6.0: "0.161 to 0.742"},
                   "study: static error 0.161 to 0.742 deg at 6 m (std about 0.15 deg)"),
        StudyTable("table5", "Error against tag spacing (6 m)", "spacing_m",
                   _cells(spacing_m=[0.25, 0.5, 0.75, 1.0, 1.25]), {0.75: "best", 1.0: "best"},
                   "study: best spacing 75 to 100 cm"),
        StudyTable("table6", "Angular speed with motion blur (6 m, 8 ms exposure)", "rate_rad_s",
                   _cells(rate_rad_s=[0.134, 0.268, 0.402, 0.535]), {0.134: "about 0.9", 0.535: "about 0.9"},
                   "study: 98.9 to 100 % detection, about 0.9 deg error at 0.134 to 0.535 rad/s"),
    ]


def quick_grid() -> list[StudyTable]:
    """A reduced grid with the same tables (two cells each), for tests and a first look."""
    out = []
    for t in full_grid():
        out.append(StudyTable(t.key, t.title, t.x, [t.cells[0], t.cells[-1]], t.published, t.published_note))
    return out


def _triangle(t_s: np.ndarray, rate: float, amplitude: float) -> tuple[np.ndarray, np.ndarray]:
    """Angle offsets and rates of a triangle wave of slope +-rate (rad/s) and half-amplitude ``amplitude``."""
    if rate <= 0:
        return np.zeros_like(t_s), np.zeros_like(t_s)
    period = 4 * amplitude / rate
    phase = (t_s / period) % 1.0
    off = np.where(phase < 0.5, -amplitude + 4 * amplitude * phase, 3 * amplitude - 4 * amplitude * phase)
    return off, np.where(phase < 0.5, rate, -rate)


def evaluate_cell(params: dict, frames: int = 40, rng=None, fps: float = 30.0, exposure_s: float = 0.008) -> dict:
    """Render ``frames`` frames for one cell and score both methods; returns a flat dict of metrics.

    Metrics: ``detection_rate`` (fraction of link-frames with both tags decoded, over links whose tags are in the
    image), ``<method>_mean_deg``/``_std_deg``/``_max_deg`` over links, ``<method>_<link>_mean_deg``, and for moving
    cells ``<method>_tracked_mean_deg`` (Kalman-filtered).
    """
    rng = np.random.default_rng(rng)
    size_m = params["tag_in"] * INCH_M
    layout = MarkerLayout(tag_size_m=size_m, spacing_m=params["spacing_m"])
    scene = make_marker_scene(width_px=int(params["width_px"]), height_px=int(params["height_px"]),
                              distance_m=params["distance_m"], off_normal_deg=params["off_normal_deg"],
                              layout=layout, noise_sigma=3.0, blur_sigma_px=0.6, rng=rng)
    rig = rig_from_dict(scene_rig_dict(scene, machine=None))
    det = TagDetector(rig.detector)
    rate = float(params["rate_rad_s"])
    t_s = np.arange(frames) / fps
    moving = rate > 0
    errs = {m: {"boom": [], "stick": []} for m in ("planar", "pnp")}
    tracked = {m: {"boom": [], "stick": []} for m in ("planar", "pnp")}
    filters = {(m, k): AngleFilter() for m in errs for k in ("boom", "stick")}
    hits = total = 0
    base = np.array([30.0, -60.0, -90.0])
    if moving:
        off, sign = _triangle(t_s, rate, np.radians(8.0))
        jitter = np.zeros((frames, 3))
    else:
        jitter = rng.uniform(-8, 8, (frames, 3))
    for i in range(frames):
        if moving:
            truth = base + np.degrees([off[i], -0.6 * off[i], 0.0])
            rates = np.degrees([sign[i], -0.6 * sign[i], 0.0])
        else:
            truth, rates = base + jitter[i], np.zeros(3)
        lit = replace(scene, light_gain=float(rng.uniform(0.8, 1.15)))
        fr = render_marker_frame(lit, truth, rates_deg_s=rates, exposure_s=exposure_s if moving else 0.0, rng=rng)
        dets = det.detect(fr.image)
        res = {m: measure_links(dets, rig, m) for m in errs}
        for k, name in enumerate(("boom", "stick")):
            ids = rig.links[name]
            in_view = all(t in fr.visible for t in ids)
            total += in_view
            pair = res["planar"].links[name].quality == "pair"
            hits += in_view and pair
            for m in errs:
                la = res[m].links[name]
                z = la.angle_rad if la.quality == "pair" else None
                if z is not None:
                    errs[m][name].append(abs(np.degrees(z) - truth[k]))
                step = filters[(m, name)].step(t_s[i], z, np.radians(0.15))
                if step.angle_rad is not None and i >= 3:
                    tracked[m][name].append(abs(np.degrees(step.angle_rad) - truth[k]))
    out = {**params, "frames": frames, "detection_rate": hits / total if total else 0.0}
    for m in errs:
        allv = np.concatenate([errs[m]["boom"], errs[m]["stick"]])
        out[f"{m}_mean_deg"] = float(allv.mean()) if allv.size else None
        out[f"{m}_std_deg"] = float(allv.std()) if allv.size else None
        out[f"{m}_max_deg"] = float(allv.max()) if allv.size else None
        for name in ("boom", "stick"):
            v = errs[m][name]
            out[f"{m}_{name}_mean_deg"] = float(np.mean(v)) if v else None
        if moving:
            tv = np.concatenate([tracked[m]["boom"], tracked[m]["stick"]])
            out[f"{m}_tracked_mean_deg"] = float(tv.mean()) if tv.size else None
    return out


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def _plot(table: StudyTable, rows: list[dict], path: Path) -> None:
    import matplotlib.pyplot as plt

    from sitepose.io.report import save_figure

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    if table.key == "table1":
        groups = {}
        for r in rows:
            groups.setdefault((r["width_px"], r["height_px"], r["tag_in"]), []).append(r)
        for (w, h, tag_in), rs in groups.items():
            ax.plot([r["distance_m"] for r in rs], [100 * r["detection_rate"] for r in rs], "o-",
                    label=f"{w}x{h}, {tag_in:g} in")
        ax.axhline(98, color="grey", ls=":", lw=1)
        ax.set_ylabel("link pairs detected (%)")
    else:
        xs = [r[table.x] for r in rows]
        for m, style in (("planar", "o-"), ("pnp", "s-")):
            ax.plot(xs, [r[f"{m}_mean_deg"] if r[f"{m}_mean_deg"] is not None else np.nan for r in rows], style,
                    label=f"{m} (ours)")
        if table.key == "table6":
            for m, style in (("planar", "o--"), ("pnp", "s--")):
                ax.plot(xs, [r.get(f"{m}_tracked_mean_deg") or np.nan for r in rows], style,
                        label=f"{m} tracked (ours)")
        pub = [(x, v) for x, v in table.published.items() if isinstance(v, float)]
        if pub:
            ax.plot(*zip(*pub, strict=True), "k^:", label="study (planar)")
        ax.set_ylabel("mean link-angle error (deg)")
        ax.set_yscale("log")
    ax.set_xlabel(table.x)
    ax.set_title(table.title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, path)


def _range_rows(rows: list[dict]) -> list[dict]:
    groups = {}
    for r in rows:
        groups.setdefault((r["width_px"], r["height_px"], r["tag_in"]), []).append(r)
    out = []
    for (w, h, tag_in), rs in groups.items():
        rs = sorted(rs, key=lambda r: r["distance_m"])
        reach = None
        for r in rs:
            if r["detection_rate"] >= 0.98:
                reach = r["distance_m"]
            else:
                break
        out.append({"resolution": f"{w}x{h}", "tag_in": tag_in, "reliable_to_m": reach})
    return out


def run_study(out_dir: str | Path, grid: list[StudyTable] | None = None, frames: int = 40, rng=None,
              on_cell: Callable[[], None] | None = None) -> Path:
    """Evaluate every cell, write ``<table>.csv``, ``<table>.png``, ``sensitivity.json`` and ``sensitivity.md``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    gen = np.random.default_rng(rng)
    grid = grid if grid is not None else full_grid()
    md = ["# Marker sensitivity study (synthetic scenes)", "",
          "Ours: synthetic 1280x720 scenes unless stated, hfov 60 deg, sensor noise 3 grey levels, 0.6 px defocus, "
          f"{frames} frames a cell, default detector (automatic quad_decimate: 1 at 640x480, 2 at 1280x720). "
          "Errors are mean absolute link-angle errors over boom and stick (deg). Study: the figures quoted in "
          "issue 3.", ""]
    results = {}
    for table in grid:
        rows = []
        for cell in table.cells:
            rows.append(evaluate_cell(cell, frames, gen))
            if on_cell is not None:
                on_cell()
        results[table.key] = rows
        keys = list(rows[0])
        with open(out / f"{table.key}.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=keys)
            w.writeheader()
            w.writerows(rows)
        _plot(table, rows, out / f"{table.key}.png")
        md += [f"## {table.key}: {table.title}", "", table.published_note, ""]
        if table.key == "table1":
            md += ["| resolution | tag (in) | reliable (>= 98 %) to (m), ours |", "| --- | --- | --- |"]
            md += [f"| {r['resolution']} | {r['tag_in']:g} | {_fmt(r['reliable_to_m'])} |" for r in _range_rows(rows)]
            md.append("")
            md += ["| resolution | tag (in) | distance (m) | detected (%) | planar (deg) | pnp (deg) |",
                   "| --- | --- | --- | --- | --- | --- |"]
            md += [f"| {r['width_px']}x{r['height_px']} | {r['tag_in']:g} | {r['distance_m']:g} | "
                   f"{100 * r['detection_rate']:.1f} | {_fmt(r['planar_mean_deg'])} | {_fmt(r['pnp_mean_deg'])} |"
                   for r in rows]
        else:
            extra = table.key == "table6"
            head = f"| {table.x} | study | detected (%) | planar (deg) | pnp (deg) |"
            sep = "| --- | --- | --- | --- | --- |"
            if extra:
                head += " planar tracked (deg) | pnp tracked (deg) |"
                sep += " --- | --- |"
            md += [head, sep]
            for r in rows:
                x = r[table.x]
                line = (f"| {x:g} | {_fmt(table.published.get(x))} | {100 * r['detection_rate']:.1f} | "
                        f"{_fmt(r['planar_mean_deg'])} | {_fmt(r['pnp_mean_deg'])} |")
                if extra:
                    line += f" {_fmt(r.get('planar_tracked_mean_deg'))} | {_fmt(r.get('pnp_tracked_mean_deg'))} |"
                md.append(line)
        md += ["", f"![{table.key}]({table.key}.png)", ""]
    write_json_atomic(out / "sensitivity.json", results)
    return write_text_atomic(out / "sensitivity.md", "\n".join(md) + "\n")
