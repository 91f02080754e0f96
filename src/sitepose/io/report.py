"""A self-contained HTML report built from sections; figures are PNG files beside it."""

from __future__ import annotations

import html
from dataclasses import dataclass, field
from pathlib import Path

from sitepose.io.results import write_bytes_atomic, write_text_atomic

__all__ = ["Section", "render_report", "save_figure", "table_html"]


@dataclass(frozen=True)
class Section:
    """One part of a report: a title, HTML body (figures referenced by relative path) and headline metrics."""

    title: str
    body_html: str
    metrics: dict = field(default_factory=dict)
    ok: bool = True


def save_figure(fig, path: str | Path, dpi: int = 110) -> Path:
    """Save a matplotlib figure as PNG atomically and close it."""
    import io

    import matplotlib.pyplot as plt  # here, not at import: a bare install reads reports' other parts

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return write_bytes_atomic(path, buf.getvalue())


def table_html(rows: list[dict], floatfmt: str = "{:.3g}") -> str:
    """An HTML table from a list of dicts with the same keys."""
    if not rows:
        return "<p><em>no rows</em></p>"
    keys = list(rows[0])

    def fmt(v):
        if isinstance(v, float):
            return floatfmt.format(v)
        return "" if v is None else str(v)

    head = "".join(f"<th>{html.escape(str(k))}</th>" for k in keys)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(fmt(r.get(k)))}</td>" for k in keys) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


_CSS = """
body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}
h1{border-bottom:3px solid #f0a500}h2{margin-top:2em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}
th{background:#f4f4f4}img{max-width:100%;border:1px solid #ddd;margin:.5em 0}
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
