"""A self-contained HTML report built from sections; figures are PNG files beside it."""

from __future__ import annotations

import html
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sitepose.io.results import write_bytes_atomic, write_text_atomic

__all__ = ["Section", "format_number", "label_for", "metrics_table", "render_report", "save_figure", "table_html",
           "video_html"]


@dataclass(frozen=True)
class Section:
    """One part of a report: a title, HTML body (figures referenced by relative path) and headline metrics."""

    title: str
    body_html: str
    metrics: dict = field(default_factory=dict)
    ok: bool = True


def save_figure(fig, path: str | Path, dpi: int = 110, *, close: bool = True, tight: bool = True) -> Path:
    """Save a matplotlib figure as PNG atomically (and close it, unless ``close`` is False).

    ``tight``: crop to the drawn content (``bbox_inches="tight"``, an extra drawing pass); a figure laid out by
    its own layout engine (``layout="constrained"``) needs none.
    """
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight" if tight else None)
    if close and getattr(fig.canvas, "manager", None) is not None:   # a pyplot figure: pyplot holds it
        import matplotlib.pyplot as plt  # here, not at import: a bare install reads reports' other parts

        plt.close(fig)
    return write_bytes_atomic(path, buf.getvalue())


def format_number(v: float) -> str:
    """A number as a person reads it: no exponent, precision by size (12,345 / 123 / 12.3 / 1.23 / 0.0123)."""
    if v != v:  # NaN
        return "n/a"
    a = abs(v)
    if a >= 1000:
        return f"{v:,.0f}"
    if a >= 100:
        return f"{v:.0f}"
    if a >= 10:
        return f"{v:.1f}"
    if a >= 1 or a == 0:
        return f"{v:.2f}"
    return f"{v:.2g}" if a >= 1e-4 else f"{v:.1e}"


_UNITS = (("_pct", "%"), ("_mm", "mm"), ("_m", "m"), ("_deg", "deg"), ("_rad", "rad"), ("_px", "px"),
          ("_ms", "ms"), ("_s", "s"), ("_hz", "Hz"), ("_fps", "frames/s"), ("_kg", "kg"))


def label_for(key: str) -> str:
    """A metric's name as a label: ``lab10_3d_median_mm`` -> ``lab10 3d median (mm)``."""
    for suffix, unit in _UNITS:
        if key.endswith(suffix):
            return f"{key[: -len(suffix)].replace('_', ' ')} ({unit})"
    return key.replace("_", " ")


def metrics_table(metrics: dict, labels: dict | None = None) -> str:
    """A two-column table (quantity, value) of named figures, units from the names' suffixes."""
    labels = labels or {}
    rows = [{"quantity": labels.get(k, label_for(k)), "value": v} for k, v in metrics.items()]
    return table_html(rows)


def table_html(rows: list[dict], formats: dict | None = None) -> str:
    """An HTML table from a list of dicts with the same keys; ``formats``: a format string per column."""
    if not rows:
        return "<p><em>no rows</em></p>"
    keys = list(rows[0])
    formats = formats or {}

    def fmt(v, key):
        if isinstance(v, bool) or v is None:
            return "" if v is None else ("yes" if v else "no")
        if isinstance(v, float | np.floating):
            return formats[key].format(v) if key in formats and v == v else format_number(float(v))
        if isinstance(v, dict | list | tuple):
            return ", ".join(f"{k}: {fmt(x, key)}" for k, x in v.items()) if isinstance(v, dict) else \
                ", ".join(fmt(x, key) for x in v)
        return str(v)

    head = "".join(f"<th>{html.escape(str(k))}</th>" for k in keys)
    def cell(v, key) -> str:   # text left, numbers right
        numeric = isinstance(v, int | float | np.number) and not isinstance(v, bool)
        return f"<td>{html.escape(fmt(v, key))}</td>" if numeric else f'<td class="t">{html.escape(fmt(v, key))}</td>'

    body = "".join("<tr>" + "".join(cell(r.get(k), k) for k in keys) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def video_html(name: str, caption: str = "", poster: str = "") -> str:
    """An embedded H.264 video (a file beside the report, by relative name) with a link to it for download."""
    src = html.escape(name, quote=True)
    cap = f"<figcaption>{html.escape(caption)}</figcaption>" if caption else ""
    post = f' poster="{html.escape(poster, quote=True)}"' if poster else ""
    return (f'<figure><video controls muted loop playsinline preload="metadata"{post} src="{src}"></video>{cap}'
            f'<p><a href="{src}">{src}</a> (H.264 MP4)</p></figure>')


_CSS = """
body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}
h1{border-bottom:3px solid #f0a500}h2{margin-top:2em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}
th{background:#f4f4f4}td.t,th:first-child{text-align:left}
img,video{max-width:100%;border:1px solid #ddd;margin:.5em 0}figure{margin:0}figcaption{color:#555;font-size:90%}
.fail{background:#fee;border:1px solid #c00;padding:.5em}nav a{margin-right:1em}
"""


def render_report(path: str | Path, title: str, sections: list[Section], intro_html: str = "") -> Path:
    """Write the report's ``index.html`` atomically."""
    nav = "".join(f'<a href="#s{i}">{html.escape(s.title)}</a>' for i, s in enumerate(sections))
    parts = []
    for i, s in enumerate(sections):
        cls = "" if s.ok else ' class="fail"'
        parts.append(f'<section id="s{i}"{cls}><h2>{html.escape(s.title)}</h2>{s.body_html}</section>')
    doc = (f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
           f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1><nav>{nav}</nav>{intro_html}"
           + "".join(parts) + "</body></html>")
    return write_text_atomic(path, doc)
