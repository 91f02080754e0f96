"""Run the whole fuzz sweep once and count what breaks, per command group.

``python -m tests.fuzz.sweep [--heavy] [--json PATH]`` (from the repository root, ``src`` on the path). Prints one
line per failing case and a table per group; ``--json`` writes every result (the lead hands remaining failures to
the stage owners from it).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

from . import cases as C
from . import corpus


def sweep(root: Path, heavy: bool = False, core: bool = False, log: Path | None = None,
          only: str = "") -> tuple[list, dict]:
    entries = corpus.build(root / "corpus")
    valid = corpus.valid_inputs(root / "valid")
    (root / "out").mkdir(parents=True, exist_ok=True)
    (root / "out" / "a_file").write_text("a file where a folder is needed\n")
    all_cases = C.build_cases(entries, valid, root / "out", heavy=heavy)
    if core:
        from .test_fuzz_cli import CORE

        all_cases = [c for c in all_cases if c.entry in CORE]
    if only:
        all_cases = [c for c in all_cases if c.command.startswith(tuple(only.split(",")))]
    # The slowest commands last, so a partial sweep has the most commands.
    all_cases.sort(key=lambda c: (c.command == "keypoints predict", c.command in C.SUBPROCESS))
    results: dict[str, dict] = {}
    by_cmd = defaultdict(list)
    for c in all_cases:
        by_cmd[c.command].append(c)
    for command, cs in by_cmd.items():
        t0 = time.perf_counter()
        if command in C.SUBPROCESS:
            results.update(C.run_batch(cs, root / "runner"))
        else:
            for c in cs:
                results[c.id] = C.run_inprocess(c)
        print(f"# {command}: {len(cs)} cases, {time.perf_counter() - t0:.1f} s", flush=True)
        if log is not None:
            with open(log, "a") as fh:
                for c in cs:
                    r = results[c.id]
                    fh.write(json.dumps({"id": c.id, "command": c.command, "rc": r["rc"],
                                         "problems": C.problems(c, r), "out": r["out"][-600:]}) + "\n")
    return all_cases, results


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--heavy", action="store_true")
    ap.add_argument("--core", action="store_true", help="the default run's subset of the corpus")
    ap.add_argument("--only", default="", help="comma list of command prefixes")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--log", type=Path, help="append each command's results as JSON lines as they finish")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="sitepose-fuzz-") as tmp:
        cases, results = sweep(Path(tmp), a.heavy, a.core, a.log, a.only)
    rows = []
    per = defaultdict(Counter)
    for c in cases:
        r = results[c.id]
        bad = C.problems(c, r)
        group = c.command.split()[0]
        per[group]["cases"] += 1
        per[group]["failing"] += bool(bad)
        for b in bad:
            kind = b.split(":")[0].split(" (")[0]
            kind = "crash" if "(crash)" in b else "timeout" if "timed out" in b else kind
            per[group][kind] += 1
        if bad:
            print(f"FAIL {c.id} rc={r['rc']}: {'; '.join(bad)[:300]}")
        rows.append({"id": c.id, "command": c.command, "rc": r["rc"], "problems": bad, "out": r["out"][-600:]})
    print("\ngroup        cases failing  details")
    for g, cnt in sorted(per.items()):
        details = ", ".join(f"{k} {v}" for k, v in cnt.items() if k not in ("cases", "failing"))
        print(f"{g:12s} {cnt['cases']:5d} {cnt['failing']:7d}  {details}")
    total = sum(c["cases"] for c in per.values())
    failing = sum(c["failing"] for c in per.values())
    print(f"{'all':12s} {total:5d} {failing:7d}")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
