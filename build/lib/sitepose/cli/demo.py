"""``sitepose demo``: every stage on built-in synthetic scenes, one HTML report."""

from __future__ import annotations

import time
import traceback
from pathlib import Path

import numpy as np
import typer

from sitepose.cli._common import err_console, progress
from sitepose.io.report import Section, render_report
from sitepose.io.results import write_json_atomic


def run_demo(out: Path, seed: int = 0, stages=None) -> tuple[Path, list[Section]]:
    """Run the stages, write ``out/index.html`` and ``out/summary.json``; a failed stage is shown, not hidden.

    ``stages``: (title, function) pairs, each function ``(out_dir: Path, rng: np.random.Generator) -> Section``;
    by default :data:`sitepose.demo.STAGES` (imported here, so ``sitepose --help`` stays light).
    """
    if stages is None:
        from sitepose.demo import STAGES as stages
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        from sitepose.errors import OutputError

        raise OutputError(f"{out}: cannot create the report folder: {exc.strerror or exc}") from None
    sections, summary = [], {}
    with progress() as bar:
        task = bar.add_task("demo", total=len(stages))
        for title, section_fn in stages:
            bar.update(task, description=title)
            t0 = time.perf_counter()
            try:
                section = section_fn(out, np.random.default_rng(seed))
            except Exception as exc:  # a stage's failure goes into the report and the exit code
                section = Section(title, f"<pre>{traceback.format_exc()[-3000:]}</pre>", ok=False)
                err_console.print(f"[red]stage {title!r} failed: {exc}")
            summary[title] = {"ok": section.ok, "seconds": round(time.perf_counter() - t0, 2), **section.metrics}
            sections.append(section)
            bar.advance(task)
    intro = ("<p>Every stage of sitepose run on built-in synthetic scenes with exact truth. "
             "Figures and tables are computed now, by this run.</p>")
    index = render_report(out / "index.html", "sitepose demo", sections, intro)
    write_json_atomic(out / "summary.json", summary)
    return index, sections


def demo(out: Path = typer.Option(Path("out/demo"), "--out", help="Folder for index.html and figures."),
         seed: int = typer.Option(0, help="Seed of every synthetic scene.")) -> None:
    """Run every stage on built-in synthetic data and write OUT/index.html."""
    from sitepose.cli._common import check_range
    from sitepose.io.results import check_output_dir

    check_range("--seed", seed, 0, 2**63 - 1)
    check_output_dir(out, "report folder")
    index, sections = run_demo(out, seed)
    typer.echo(f"report: {index}")
    if not all(s.ok for s in sections):
        raise typer.Exit(1)
