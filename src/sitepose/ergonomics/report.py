"""Reports a safety engineer can read: time series coloured by risk band, time in each band, left/right breakdown,
the worst frame, a CSV and one HTML page."""

from __future__ import annotations

import csv
import html
import io
from pathlib import Path

import numpy as np

from sitepose.ergonomics.reba import REBA_RISK
from sitepose.ergonomics.rula import RULA_ACTION
from sitepose.io.report import Section, render_report, save_figure, table_html, video_html
from sitepose.io.results import write_text_atomic

__all__ = ["REBA_COLORS", "RULA_COLORS", "band_times", "plot_sides", "plot_timeseries", "write_csv", "write_pdf",
           "write_report"]

REBA_COLORS = ("#2e7d32", "#9ccc65", "#ffb300", "#f4511e", "#b71c1c")  # action levels 0..4
RULA_COLORS = ("#2e7d32", "#ffb300", "#f4511e", "#b71c1c")              # action levels 1..4
PARTS = {"reba": ("upper_arm", "lower_arm", "wrist", "legs"), "rula": ("upper_arm", "lower_arm", "wrist")}


def band_times(records: list[dict], dt_s: float) -> list[dict]:
    """Time and share of the scored frames in each REBA risk band and RULA action level."""
    scored = [r for r in records if r.get("reba")]
    n = max(len(scored), 1)
    rows = []
    for lo, hi, level, name in REBA_RISK:
        k = sum(1 for r in scored if r["reba"]["action_level"] == level)
        rows.append({"method": "REBA", "band": f"{name} ({lo}-{hi})", "frames": k, "seconds": k * dt_s,
                     "share_pct": 100.0 * k / n})
    for lo, hi, level, name in RULA_ACTION:
        k = sum(1 for r in scored if r["rula"]["action_level"] == level)
        rows.append({"method": "RULA", "band": f"level {level}: {name} ({lo}-{hi})", "frames": k,
                     "seconds": k * dt_s, "share_pct": 100.0 * k / n})
    return rows


def plot_timeseries(records: list[dict], path: Path, title: str = "") -> Path:
    """REBA and RULA over time, each point coloured by its risk band; frames without a person left blank."""
    return save_figure(_timeseries_fig(records, title), path)


def _figure(**kw):
    """A matplotlib Figure outside pyplot: no global figure manager to close (and pyplot's import, 60-130 ms,
    not paid)."""
    from matplotlib.figure import Figure

    return Figure(**kw)


def _timeseries_fig(records: list[dict], title: str = ""):
    fig = _figure(figsize=(9, 4.6), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    t = np.array([r.get("t_s", r.get("frame", i)) for i, r in enumerate(records)], float)
    for ax, method, colors, top, first in ((axes[0], "reba", REBA_COLORS, 15, 0), (axes[1], "rula", RULA_COLORS, 7, 1)):
        ok = np.array([bool(r.get(method)) for r in records])
        if ok.any():
            s = np.array([r[method]["score"] if r.get(method) else np.nan for r in records], float)
            lv = np.array([r[method]["action_level"] - first if r.get(method) else 0 for r in records], int)
            person = np.array([r.get("person", 0) if r.get(method) else -1 for r in records])
            for pid in np.unique(person[ok]):   # one line per person: points of different people are not joined
                sel = ok & (person == pid)
                ax.plot(t[sel], s[sel], color="#888", lw=0.8, zorder=1)
            ax.scatter(t[ok], s[ok], c=[colors[v] for v in lv[ok]], s=12, zorder=2)
        bands = REBA_RISK if method == "reba" else RULA_ACTION
        for (lo, hi, _lvl, _), c in zip(bands, colors, strict=True):
            ax.axhspan(lo - 0.5, hi + 0.5, color=c, alpha=0.10, lw=0)
        ax.set_ylim(0.5, top + 0.5)
        ax.set_ylabel(f"{method.upper()} score")
        ax.grid(alpha=0.3)
    axes[1].set_xlabel("time (s)")
    if title:
        axes[0].set_title(title)
    return fig


def plot_sides(records: list[dict], path: Path) -> Path:
    """Mean part score, left against right, per body part (both methods)."""
    return save_figure(_sides_fig(records), path)


def _sides_fig(records: list[dict]):
    scored = [r for r in records if r.get("reba")]
    fig = _figure(figsize=(7, 3.2), layout="constrained")
    ax = fig.subplots()
    labels, left, right = [], [], []
    for method, parts in PARTS.items():
        for p in parts:
            labels.append(f"{method.upper()} {p.replace('_', ' ')}")
            left.append(np.mean([r[method]["left"][p] for r in scored]) if scored else 0)
            right.append(np.mean([r[method]["right"][p] for r in scored]) if scored else 0)
    x = np.arange(len(labels))
    ax.bar(x - 0.2, left, 0.4, label="left", color="#1e88e5")
    ax.bar(x + 0.2, right, 0.4, label="right", color="#e53935")
    ax.set_xticks(x, labels, rotation=30, ha="right")
    ax.set_ylabel("mean part score")
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=2, fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    return fig


def _pool(records: list[dict]) -> tuple[list[dict], str]:
    """The poses the summary figures speak of: the trusted ones where there are any, else every scored one."""
    scored = [r for r in records if r.get("reba")]
    trusted = [r for r in scored if (r.get("quality") or {}).get("ok", True)]
    return (trusted, "trusted poses") if trusted else (scored, "all poses")


def write_pdf(records: list[dict], dt_s: float, path: Path, title: str = "Worker ergonomics",
              figures=None) -> Path:
    """A printable PDF: summary and time in each band, the time series, the left/right breakdown.

    ``figures``: the time-series and sides figures already drawn for the HTML report (reused, not rebuilt)."""
    from matplotlib.backends.backend_pdf import PdfPages

    from sitepose.io.results import write_bytes_atomic

    scored = [r for r in records if r.get("reba")]
    pool, which = _pool(records)
    buf = io.BytesIO()
    with PdfPages(buf) as pdf:
        fig = _figure(figsize=(8.27, 11.69))
        lines = [title, "", f"frames: {len({r.get('frame') for r in records})}, scored poses: {len(scored)} "
                 f"({len(pool)} {which}), frames with no person: "
                 f"{sum(1 for r in records if r.get('status') == 'no person')}", ""]
        if pool:
            worst = max(pool, key=lambda r: (r["reba"]["score"], r["rula"]["score"]))
            lines.append(f"worst posture ({which}): frame {worst.get('frame')}, REBA {worst['reba']['score']} "
                         f"({worst['reba']['risk']}), RULA {worst['rula']['score']}")
            lines.append("")
        lines.append(f"time in each band ({which}, person-seconds):")
        lines += [f"  {r['method']} {r['band']}: {r['seconds']:.1f} s ({r['share_pct']:.0f} %)"
                  for r in band_times(pool, dt_s)]
        fig.text(0.08, 0.95, "\n".join(lines), va="top", family="monospace", fontsize=9)
        pdf.savefig(fig)
        for f in (figures or (_timeseries_fig(records, ""), _sides_fig(pool))):
            pdf.savefig(f)
    return write_bytes_atomic(path, buf.getvalue())


def write_csv(records: list[dict], path: Path) -> Path:
    """One row per frame and person: scores (worst and best case over unseen inputs), sides, part scores, the
    inputs assumed and the measured angles (empty where not seen)."""
    keys = ["frame", "t_s", "clock", "person", "status", "reason", "reba", "reba_best", "reba_risk", "reba_side",
            "rula", "rula_best", "rula_action_level", "rula_side", "quality_ok", "assumed"]
    parts = [f"reba_{p}" for p in ("trunk", "neck", "legs", "upper_arm", "lower_arm", "wrist")]
    angle_keys = sorted({k for r in records if r.get("angles") for k in r["angles"]["measured"]})
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(keys + parts + angle_keys)
    for r in records:
        rb, ru = r.get("reba") or {}, r.get("rula") or {}
        assumed = sorted(set(rb.get("assumed") or []) | set(ru.get("assumed") or []))
        row = [r.get("frame"), r.get("t_s"), r.get("clock"), r.get("person"), r.get("status", "ok"), r.get("reason"),
               rb.get("score"), rb.get("score_best"), rb.get("risk"), rb.get("side"), ru.get("score"),
               ru.get("score_best"), ru.get("action_level"), ru.get("side"), (r.get("quality") or {}).get("ok"),
               " ".join(assumed) if rb else None]
        row += [rb.get(p[5:]) for p in parts]
        meas = (r.get("angles") or {}).get("measured", {})
        row += [meas.get(k) for k in angle_keys]
        w.writerow(["" if v is None else v for v in row])
    return write_text_atomic(path, buf.getvalue())


_COUPLING = ("good", "fair", "poor", "unacceptable")
_FLAGS = (("shock_or_rapid_force", "shock or rapid force"), ("static_over_1min", "a part held static over 1 min"),
          ("repeated_small_range", "small-range actions repeated over 4 times a minute"),
          ("rapid_large_change", "rapid large changes of posture"), ("sitting", "sitting"),
          ("arm_supported_or_leaning", "arm supported or leaning"), ("neck_twisted", "neck twisted"),
          ("wrist_deviated", "wrist deviated"))


def describe_context(ctx) -> str:
    """The task context (an :class:`~sitepose.ergonomics.joint_angles.ErgoContext`) as a sentence for a report."""
    flags = [text for key, text in _FLAGS if getattr(ctx, key)]
    twist = {1: "in mid-range", 2: "near the end of its range"}.get(ctx.wrist_twist, str(ctx.wrist_twist))
    return (f"load {ctx.load_kg:g} kg, coupling {_COUPLING[ctx.coupling]} ({ctx.coupling}), wrist twist {twist}; "
            + (", ".join(flags) if flags else "no static, repeated or rapid action, not sitting"))


def write_report(out_dir: Path, records: list[dict], dt_s: float, title: str = "Worker ergonomics",
                 worst_image: Path | None = None, intro: str = "", csv_name: str = "scores.csv",
                 video_name: str | None = None) -> Path:
    """Write ``ergo_timeseries.png``, ``ergo_sides.png``, the CSV (``csv_name``), ``report.pdf`` and
    ``report.html`` (embedding the overlay video ``video_name`` beside it, where there is one)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    scored = [r for r in records if r.get("reba")]
    pool, which = _pool(records)   # the poses the summary, the bands, the sides and the worst posture speak of
    trusted = pool if which == "trusted poses" else []
    # Each figure is built once and drawn into the PNG and the PDF (constrained layout: no cropping pass).
    figs = (_timeseries_fig(records, ""), _sides_fig(pool))
    for fig, name in zip(figs, ("ergo_timeseries.png", "ergo_sides.png"), strict=True):
        save_figure(fig, out_dir / name, close=False, tight=False)
        fig.set_layout_engine("none")   # the layout the PNG drew is kept: the PDF's draw needs no second solve
    write_csv(records, out_dir / csv_name)
    write_pdf(records, dt_s, out_dir / "report.pdf", title, figures=figs)
    sections = []
    summary = [{"frames": len({r.get("frame") for r in records}), "scored poses": len(scored),
                "trusted poses": len(trusted), "frames with no person": sum(1 for r in records
                                                                            if r.get("status") == "no person"),
                f"REBA max ({which})": max((r["reba"]["score"] for r in pool), default=None),
                f"REBA mean ({which})": (f"{np.mean([r['reba']['score'] for r in pool]):.1f}" if pool else None),
                f"RULA max ({which})": max((r["rula"]["score"] for r in pool), default=None)}]
    video = (video_html(video_name, "Overlay: the skeleton of each person, coloured by REBA risk band")
             if video_name and (out_dir / video_name).exists() else "")
    sections.append(Section("Summary", intro + table_html(summary) + video
                            + f'<p>Exports: <a href="{csv_name}">{csv_name}</a>, <a href="report.pdf">report.pdf</a>, '
                            '<a href="poses.jsonl">poses.jsonl</a>.</p>'))
    sections.append(Section("Scores over time",
                            "<p>Each point is one person in one frame, coloured by its REBA risk band / RULA action "
                            "level; a line joins the frames of one person.</p>"
                            '<img src="ergo_timeseries.png">'))
    bands = [{"method": b["method"], "band": b["band"], "poses": b["frames"], "person-seconds (s)": b["seconds"],
              "share (%)": b["share_pct"]} for b in band_times(pool, dt_s)]
    sections.append(Section("Time in each risk band", f"<p>Over the {which}, one pose a person and frame.</p>"
                            + table_html(bands, {"person-seconds (s)": "{:.1f}", "share (%)": "{:.0f}"})))
    sections.append(Section("Left and right", f"<p>Mean part scores of the left and right side over the {which}."
                            '</p><img src="ergo_sides.png">'))
    if scored:
        worst = max(pool, key=lambda r: (r["reba"]["score"], r["rula"]["score"]))
        rows = [{"REBA part score": p.replace("_", " "), "left": worst["reba"]["left"][p],
                 "right": worst["reba"]["right"][p]}
                for p in ("trunk", "neck", "legs", "upper_arm", "lower_arm", "wrist")]
        img = f'<img src="{html.escape(worst_image.name)}">' if worst_image else ""
        sections.append(Section(
            "Worst posture",
            f"<p>Frame {worst.get('frame')} (person {worst.get('person', 0)}): REBA {worst['reba']['score']} "
            f"({worst['reba']['risk']}, {worst['reba']['side']} side), RULA {worst['rula']['score']} (action level "
            f"{worst['rula']['action_level']}).</p>{img}" + table_html(rows)))
        nobs = worst["angles"]["not_observed"]
        assumed = sorted(set(worst["reba"].get("assumed") or []) | set(worst["rula"].get("assumed") or []))
        unseen = ("<p>Joints not seen in this frame (below the visibility threshold or outside the image): the "
                  "inputs " + html.escape(", ".join(assumed)) + " were not measured; the scores are the worst case "
                  f"over them (REBA {worst['reba'].get('score_best', worst['reba']['score'])}.."
                  f"{worst['reba']['score']}, RULA {worst['rula'].get('score_best', worst['rula']['score'])}.."
                  f"{worst['rula']['score']}).</p>") if assumed else ""
        sections.append(Section("Not observed", unseen + "<p>Inputs no skeleton shows come from the task context "
                                "you gave (or the defaults): " + html.escape(", ".join(nobs)) + "</p>"))
    return render_report(out_dir / "report.html", title, sections)
