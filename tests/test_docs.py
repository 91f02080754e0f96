"""Every file path and every `sitepose` command named in the README and docs/ exists."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
import typer

from sitepose.cli.main import app

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
# Development history may name files that have since moved: it is a record, not a guide.
USER_DOCS = [d for d in DOCS if "lab-notes" not in d.parts]

_TOP = ("src/", "tests/", "benchmarks/", "docs/", "examples/", ".ci/")
_PATH = re.compile(r"(?<![\w./-])((?:src|tests|benchmarks|docs|examples|\.ci)/[\w./*{},-]*[\w*}])")
_LINK = re.compile(r"\]\(([^)\s#]+)(?:#[^)]*)?\)")
_CODE = re.compile(r"`([^`\n]+)`|```[a-z]*\n(.*?)```", re.S)


def _paths(doc: Path) -> set[tuple[str, Path]]:
    """(as written, resolved) for repository paths and relative links in one document."""
    text = doc.read_text()
    out = {(m, ROOT / m) for m in _PATH.findall(text)}
    for target in _LINK.findall(text):
        if "://" in target or target.startswith("mailto:"):
            continue
        base = ROOT if target.startswith(_TOP) else doc.parent
        out.add((target, base / target))
    return {(w, p) for w, p in out if not any(c in w for c in "*<>{}")}


def _commands(doc: Path) -> list[list[str]]:
    """Every `sitepose ...` invocation in inline code or code blocks, as tokens."""
    found = []
    for inline, block in _CODE.findall(doc.read_text()):
        for line in (inline or block).splitlines():
            line = line.split(" #")[0].strip().lstrip("$ ")
            for part in re.split(r"&&|\|", line):
                part = part.strip()
                if part.startswith(("sitepose ", ".venv/bin/sitepose ")):
                    try:
                        found.append(shlex.split(part)[1:])
                    except ValueError:
                        continue
    return found


def _resolve(tokens: list[str]):
    """The command the tokens name (walking groups), and the tokens left after it."""
    cmd = typer.main.get_command(app)
    rest = list(tokens)
    while hasattr(cmd, "list_commands") and rest and not rest[0].startswith("-"):
        sub = cmd.get_command(None, rest[0])
        if sub is None:
            raise LookupError(f"no command {rest[0]!r} in {cmd.name!r}")
        cmd, rest = sub, rest[1:]
    return cmd, rest


def _options(cmd) -> set[str]:
    opts = {"--help"}
    for p in cmd.params:
        opts.update(o for o in (*p.opts, *p.secondary_opts) if o.startswith("--"))
    return opts


@pytest.mark.parametrize("doc", DOCS, ids=lambda d: str(d.relative_to(ROOT)))
def test_every_path_named_exists(doc):
    missing = sorted(w for w, p in _paths(doc) if not p.exists())
    assert not missing, f"{doc.relative_to(ROOT)} names paths that do not exist: {missing}"


@pytest.mark.parametrize("doc", USER_DOCS, ids=lambda d: str(d.relative_to(ROOT)))
def test_every_command_named_exists(doc):
    problems = []
    for tokens in _commands(doc):
        try:
            cmd, rest = _resolve(tokens)
        except LookupError as exc:
            problems.append(f"sitepose {' '.join(tokens)}: {exc}")
            continue
        opts = _options(cmd)
        unknown = [t.split("=")[0] for t in rest if t.startswith("--") and t.split("=")[0] not in opts]
        if unknown:
            problems.append(f"sitepose {' '.join(tokens)}: unknown options {unknown}")
    assert not problems, "\n".join(problems)


def test_readme_is_short_and_opens_with_the_two_commands():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 250, f"README.md has {len(lines)} lines"
    head = "\n".join(lines[:12])
    assert "make demo" in head and "make test" in head, head


def test_checker_finds_a_missing_path_and_an_unknown_command(tmp_path):
    doc = tmp_path / "x.md"
    doc.write_text("See `src/sitepose/no_such_module.py` and [it](missing.md).\n\n"
                   "```bash\nsitepose markers no-such-command --out x\n"
                   "sitepose markers track --no-such-option 1\n```\n")
    assert {w for w, p in _paths(doc) if not p.exists()} == {"src/sitepose/no_such_module.py", "missing.md"}
    cmds = _commands(doc)
    with pytest.raises(LookupError, match="no command 'no-such-command'"):
        _resolve(cmds[0])
    cmd, rest = _resolve(cmds[1])
    assert "--no-such-option" not in _options(cmd) and rest[0] == "--no-such-option"
