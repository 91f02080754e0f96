"""``sitepose batch report``: the headline figures of every output of a batch, per stage and input (HTML + CSV)."""

from __future__ import annotations

import csv
import html
import io
import json
from collections import Counter
from pathlib import Path

from sitepose.io.results import companion_path, read_jsonl, write_text_atomic

__all__ = ["headline", "label", "write_report"]

REBA_RISKS = ("negligible", "low", "medium", "high", "very high")


def _mean(values) -> float | None:
    vals = [float(v) for v in values if v is not None]
    return round(sum(vals) / len(vals), 3) if vals else None


def _markers(out: Path) -> dict:
    s = json.loads(companion_path(out, ".summary.json").read_text(encoding="utf-8"))
    fig = {"frames": s["frames"], "frames_with_image": s.get("frames_with_image")}
    for link, rate in s.get("detection_rate", {}).items():
        fig[f"detection_rate_{link}"] = rate
    fig["bad_frames"] = len(s.get("bad_frames", []))
    return fig


def _keypoints(out: Path) -> dict:
    recs = read_jsonl(out)
    n_m = [len(r.get("machines", [])) for r in recs]
    return {"frames": len(recs), "unreadable_frames": sum(1 for r in recs if r.get("error")),
            "frames_with_machine": sum(1 for n in n_m if n), "machines_per_frame": _mean(n_m)}


def _scan(out: Path) -> dict:
    ups = json.loads(out.read_text(encoding="utf-8"))["updates"]
    n_m = [len(u.get("excavators", [])) for u in ups if not u.get("reason")]
    return {"updates": len(ups), "updates_with_reason": sum(1 for u in ups if u.get("reason")),
            "machines_per_update": _mean(n_m)}


def _reba_dist(risks, scores) -> dict:
    c = Counter(r for r in risks if r)
    fig = {f"reba_{r.replace(' ', '_')}": c.get(r, 0) for r in REBA_RISKS}
    fig.update(reba_mean=_mean(scores), reba_max=max((s for s in scores if s is not None), default=None))
    return fig


def _ergo_video(out: Path) -> dict:
    with open(out / "poses.csv", encoding="utf-8", newline="") as fh:
        rows = list(csv.DictReader(fh))
    scored = [r for r in rows if r.get("reba")]
    return {"frames": len({r["frame"] for r in rows}), "scored_poses": len(scored),
            "trusted_poses": sum(1 for r in scored if r.get("quality_ok") in ("True", "true", "1")),
            **_reba_dist([r["reba_risk"] for r in scored], [int(r["reba"]) for r in scored])}


def _ergo_score(out: Path) -> dict:
    recs = read_jsonl(out)
    reba = [r.get("reba") or {} for r in recs]
    return {"poses": len(recs), **_reba_dist([r.get("risk") for r in reba], [r.get("score") for r in reba]),
            "rula_mean": _mean((r.get("rula") or {}).get("score") for r in recs)}


def _safety(out: Path) -> dict:
    recs = read_jsonl(out)
    fig = {"alerts": len(recs)}
    for level, n in sorted(Counter(str(r.get("level")) for r in recs if "level" in r).items()):
        fig[f"alerts_{level}"] = n
    return fig


_HEADLINES = {"markers track": _markers, "keypoints predict": _keypoints, "scan process": _scan,
              "ergo video": _ergo_video, "ergo score": _ergo_score, "safety": _safety}


def headline(stage: str, output: Path) -> dict:
    """The headline figures of one output of ``stage`` (a dict of name -> number), or {'error': why}."""
    try:
        return _HEADLINES[stage](Path(output))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return {"error": f"cannot read {output}: {type(exc).__name__}: {exc}"}


_LABELS = {"frames": "frames", "frames_with_image": "frames with an image", "bad_frames": "bad frames",
           "unreadable_frames": "unreadable frames", "frames_with_machine": "frames with a machine",
           "machines_per_frame": "machines per frame (mean)", "updates": "updates",
           "updates_with_reason": "updates without a result", "machines_per_update": "machines per update (mean)",
           "poses": "poses", "scored_poses": "scored poses", "trusted_poses": "trusted poses",
           "reba_mean": "REBA mean", "reba_max": "REBA max", "rula_mean": "RULA mean", "alerts": "alerts"}


def label(key: str) -> str:
    """A headline figure's name as a column heading (rates are shown in per cent)."""
    if key in _LABELS:
        return _LABELS[key]
    if key.startswith("detection_rate_"):
        return f"{key[len('detection_rate_'):]} measured (%)"
    if key.startswith("reba_"):
        return f"REBA {key[5:].replace('_', ' ')} (poses)"
    if key.startswith("alerts_"):
        return f"alerts: {key[7:]}"
    return key.replace("_", " ")


def _shown(key: str, value):
    if value is None:
        return "n/a"
    if key.startswith("detection_rate_"):
        return round(100.0 * value, 1)
    return value


def write_report(root: Path, out: Path | None = None) -> tuple[Path, Path]:
    """Write ``report.html`` and ``report.csv`` (long form: job, stage, input, output, state, figure, value)."""
    from sitepose.batch.status import summarise
    from sitepose.io.report import Section, render_report, table_html

    root = Path(root)
    rows, counts = summarise(root)
    out = Path(out) if out is not None else root / "report.html"
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["job", "stage", "input", "output", "state", "figure", "value"])
    sections = []
    for job in counts:
        jrows = [r for r in rows if r["job"] == job]
        figs = []
        for r in jrows:
            f = headline(r["stage"], Path(r["output"])) if r["state"] in ("done", "skipped") else {}
            figs.append(f)
            inp = r["input"] if isinstance(r["input"], str) else " ".join(r["input"])
            for k, v in f.items():
                w.writerow([job, r["stage"], inp, r["output"], r["state"], k, "" if v is None else v])
            if not f:
                w.writerow([job, r["stage"], inp, r["output"], r["state"], "error", r.get("error") or ""])
        names = list(dict.fromkeys(k for f in figs for k in f if k != "error"))
        table = []
        for r, f in zip(jrows, figs, strict=True):
            inp = Path(r["input"] if isinstance(r["input"], str) else r["input"][0]).name
            table.append({"input": inp, "state": r["state"], **{label(n): _shown(n, f.get(n)) for n in names},
                          "error": f.get("error") or r.get("error") or ""})
        c = counts[job]
        summary = ", ".join(f"{v} {k}" for k, v in c.items())
        pct = {k: "{:.1f}" for k in (table[0] if table else {}) if k.endswith("(%)")}
        sections.append(Section(f"{job} ({jrows[0]['stage']})",
                                f"<p>{html.escape(summary)}</p>" + table_html(table, pct), ok=not c.get("failed")))
    csv_path = companion_path(out, ".csv", (".html",))
    csv_name = html.escape(csv_path.name)
    render_report(out, f"sitepose batch {root}", sections,
                  "<p>Headline figures of every output of the batch, read from the outputs themselves; the long "
                  f'form of every figure is <a href="{csv_name}">{csv_name}</a>.</p>')
    return out, write_text_atomic(csv_path, buf.getvalue())
