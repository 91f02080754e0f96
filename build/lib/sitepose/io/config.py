"""Config files (YAML or JSON) read safely and validated by pydantic, with one-line errors naming file and key.

The YAML loader refuses what a small hostile file can do to a parser: alias expansion bombs ("billion laughs"),
nesting deeper than :data:`MAX_DEPTH`, more than :data:`MAX_NODES` nodes after alias expansion, and files over
:data:`MAX_CONFIG_BYTES`. Non-finite numbers (``.nan``, ``.inf``, JSON ``NaN``) are refused wherever they stand,
since every number in a sitepose config is a length, an angle, a size or a count. Errors read
``<file>: <key>: <what is wrong>``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from sitepose.errors import InputError

__all__ = ["MAX_ALIASES", "MAX_CONFIG_BYTES", "MAX_DEPTH", "MAX_NODES", "check_all_finite", "format_loc",
           "load_config", "load_json_file", "load_yaml_file", "parse_yaml_mapping", "safe_load_yaml",
           "validate_config", "validation_message"]

M = TypeVar("M", bound=BaseModel)

#: Deepest nesting of mappings and sequences a config may have.
MAX_DEPTH = 64
#: Most nodes a config may hold once every alias is expanded (a rig has a few hundred).
MAX_NODES = 200_000
#: Most alias references (``*name``) in one file.
MAX_ALIASES = 1_000
#: Largest config file read, bytes.
MAX_CONFIG_BYTES = 16 * 1024 * 1024


def format_loc(loc) -> str:
    """A pydantic or walker location ``('links', 0, 'id')`` as ``links[0].id`` (empty: ``(top level)``)."""
    out = ""
    for p in loc:
        if isinstance(p, int):
            out += f"[{p}]"
        else:
            out += ("." if out else "") + str(p)
    return out or "(top level)"


def validation_message(source: str, err: ValidationError) -> str:
    """``source: a.b: message (got value); N more problem(s)`` from pydantic's first error."""
    first = err.errors()[0]
    loc = format_loc(first["loc"])
    got = ""
    if first["type"] != "missing":
        r = repr(first.get("input"))
        got = f" (got {r if len(r) <= 60 else r[:57] + '...'})"
    more = f"; {err.error_count() - 1} more problem(s)" if err.error_count() > 1 else ""
    return f"{source}: {loc}: {first['msg']}{got}{more}"


def _yaml_line(exc: yaml.YAMLError) -> str:
    mark = getattr(exc, "problem_mark", None)
    return f" at line {mark.line + 1}" if mark is not None else ""


def _prescan(text: str, source: str) -> None:
    """Refuse deep nesting and alias floods from the event stream (PyYAML's parser does not recurse)."""
    depth = aliases = 0
    for ev in yaml.parse(text, Loader=yaml.SafeLoader):
        if isinstance(ev, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
            depth += 1
            if depth > MAX_DEPTH:
                line = ev.start_mark.line + 1 if ev.start_mark else "?"
                raise InputError(f"{source}: (top level): nesting deeper than {MAX_DEPTH} levels at line {line}")
        elif isinstance(ev, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
            depth -= 1
        elif isinstance(ev, yaml.AliasEvent):
            aliases += 1
            if aliases > MAX_ALIASES:
                raise InputError(f"{source}: (top level): more than {MAX_ALIASES} YAML aliases")


def _expanded_size(node: yaml.Node, memo: dict[int, int], stack: set[int]) -> int:
    """Nodes under ``node`` with every alias expanded, memoised by identity (linear in the file, not the bomb)."""
    key = id(node)
    if key in memo:
        return memo[key]
    if key in stack:  # a recursive alias (&a [*a]) expands forever
        return MAX_NODES + 1
    stack.add(key)
    n = 1
    if isinstance(node, yaml.SequenceNode):
        for child in node.value:
            n += _expanded_size(child, memo, stack)
            if n > MAX_NODES:
                break
    elif isinstance(node, yaml.MappingNode):
        for k, v in node.value:
            n += _expanded_size(k, memo, stack) + _expanded_size(v, memo, stack)
            if n > MAX_NODES:
                break
    stack.discard(key)
    memo[key] = n
    return n


def safe_load_yaml(text: str, source: str) -> Any:
    """``yaml.safe_load`` that refuses bombs, deep nesting and non-finite numbers; InputError names the source."""
    if len(text) > MAX_CONFIG_BYTES:
        raise InputError(f"{source}: (top level): file larger than {MAX_CONFIG_BYTES // 2**20} MiB")
    try:
        _prescan(text, source)
        node = yaml.compose(text, Loader=yaml.SafeLoader)
        if node is None:
            return None
        if _expanded_size(node, {}, set()) > MAX_NODES:
            raise InputError(f"{source}: (top level): more than {MAX_NODES} values once YAML aliases are expanded "
                             "(an alias bomb?)")
        data = _construct(node)
    except yaml.YAMLError as exc:
        raise InputError(f"{source}: (top level): not valid YAML{_yaml_line(exc)}: "
                         f"{getattr(exc, 'problem', None) or exc}") from None
    except RecursionError:  # cannot happen below MAX_DEPTH; kept so no traceback can escape
        raise InputError(f"{source}: (top level): nesting too deep") from None
    check_all_finite(data, source)
    return data


def _construct(node: yaml.Node) -> Any:
    loader = yaml.SafeLoader("")
    try:
        return loader.construct_document(node)
    finally:
        loader.dispose()


def check_all_finite(data: Any, source: str, loc: tuple = ()) -> None:
    """Raise InputError at the first NaN or infinity anywhere in ``data`` (dicts, lists, floats)."""
    stack = [(data, loc)]
    seen: set[int] = set()
    while stack:
        obj, where = stack.pop()
        if isinstance(obj, float):
            if not math.isfinite(obj):
                raise InputError(f"{source}: {format_loc(where)}: must be a finite number, got {obj}")
        elif isinstance(obj, dict):
            if id(obj) in seen:
                continue
            seen.add(id(obj))
            stack.extend((v, (*where, str(k))) for k, v in reversed(list(obj.items())))
        elif isinstance(obj, (list, tuple)):
            if id(obj) in seen:
                continue
            seen.add(id(obj))
            stack.extend((v, (*where, i)) for i, v in reversed(list(enumerate(obj))))


def parse_yaml_mapping(text: str, source: str, what: str = "config") -> dict:
    """Parse YAML (JSON is valid YAML) that must hold a mapping; InputError names the source and the line."""
    data = safe_load_yaml(text, source)
    if not isinstance(data, dict):
        raise InputError(f"{source}: (top level): expected a mapping of {what} keys, got {type(data).__name__}")
    return data


def _read_text(path: Path, what: str) -> str:
    if not path.exists():
        raise InputError(f"{path}: no such {what} file")
    if path.is_dir():
        raise InputError(f"{path}: is a folder, expected a {what} file")
    try:
        size = path.stat().st_size
        if size > MAX_CONFIG_BYTES:
            raise InputError(f"{path}: (top level): file larger than {MAX_CONFIG_BYTES // 2**20} MiB")
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{path}: (top level): not a text file (not UTF-8)") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read {what} file: {exc.strerror or exc}") from None


def load_yaml_file(path: str | Path, what: str = "config") -> dict:
    """A YAML (or JSON) file holding a mapping, read with :func:`safe_load_yaml`."""
    path = Path(path)
    return parse_yaml_mapping(_read_text(path, what), str(path), what)


def _no_constant(name: str):
    raise ValueError(name)


def load_json_file(path: str | Path, what: str = "JSON") -> Any:
    """A JSON file; NaN/Infinity, nesting deeper than :data:`MAX_DEPTH` and bad syntax are one InputError."""
    path = Path(path)
    text = _read_text(path, what)
    try:
        data = json.loads(text, parse_constant=_no_constant)
    except ValueError as exc:
        if isinstance(exc, json.JSONDecodeError):
            raise InputError(f"{path}: (top level): not valid JSON at line {exc.lineno}: {exc.msg}") from None
        raise InputError(f"{path}: (top level): {exc} is not a finite number") from None
    except RecursionError:
        raise InputError(f"{path}: (top level): nesting too deep") from None
    _check_depth(data, str(path))
    check_all_finite(data, str(path))
    return data


def _check_depth(data: Any, source: str) -> None:
    stack = [(data, 0)]
    while stack:
        obj, d = stack.pop()
        if d > MAX_DEPTH:
            raise InputError(f"{source}: (top level): nesting deeper than {MAX_DEPTH} levels")
        if isinstance(obj, dict):
            stack.extend((v, d + 1) for v in obj.values())
        elif isinstance(obj, list):
            stack.extend((v, d + 1) for v in obj)


def validate_config(model: type[M], data: dict, source: str) -> M:
    """``model.model_validate(data)`` with the first problem as one InputError; non-finite numbers refused."""
    check_all_finite(data, source)
    try:
        out = model.model_validate(data)
    except ValidationError as exc:
        raise InputError(validation_message(source, exc)) from None
    except RecursionError:
        raise InputError(f"{source}: (top level): nesting too deep") from None
    # A string such as "nan" validates as a float: check what pydantic made of it too.
    check_all_finite(out.model_dump(), source)
    return out


def load_config(model: type[M], path: str | Path, what: str = "config") -> M:
    """Read a YAML/JSON file and validate it as ``model``; every problem is one ``<file>: <key>: <what>`` line."""
    path = Path(path)
    return validate_config(model, load_yaml_file(path, what), str(path))
