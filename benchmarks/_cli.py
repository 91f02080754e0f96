"""The command line every benchmark shares: ``--help`` says what it measures, ``--out`` where its JSON goes.

A benchmark run without options writes its committed file under ``benchmarks/results/``; ``--out`` writes
elsewhere (a scratch run must not overwrite the committed figures), and ``--help`` runs nothing.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def bench_args(doc: str | None, out: Path | None, *positional: tuple, argv=None) -> argparse.Namespace:
    """Parse a benchmark's options: each positional is ``(name, type, default, help)`` (optional, default when
    left out; a ``nargs`` fifth item for a list); ``--out`` defaults to ``out`` (``None``: required)."""
    ap = argparse.ArgumentParser(description=(doc or "").strip().split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    for name, typ, default, text, *nargs in positional:
        ap.add_argument(name, type=typ, nargs=nargs[0] if nargs else "?", default=default, help=text)
    ap.add_argument("--out", type=Path, default=out, required=out is None,
                    help="the JSON written" + (f" (default {out})" if out is not None else ""))
    return ap.parse_args(argv)
