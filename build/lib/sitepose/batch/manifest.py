"""The batch manifest (YAML): an output root, defaults, and jobs of one stage, inputs and options each."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, field_validator

from sitepose.errors import InputError

__all__ = ["Job", "Manifest", "load_manifest"]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Job(_Strict):
    """One stage over many inputs. ``inputs``: files, folders, globs (relative to the manifest); for a stage of
    several inputs (safety), mappings of input name to path."""

    stage: str
    inputs: list[str | dict[str, str]] = Field(min_length=1)
    options: dict[str, Any] = Field(default_factory=dict)
    name: str | None = None
    retries: int | None = Field(None, ge=0)
    timeout_s: float | None = Field(None, gt=0)

    @field_validator("name")
    @classmethod
    def _plain_name(cls, v):
        if v is not None and (not v or "/" in v or v.startswith(".")):
            raise ValueError("must be a plain folder name (no '/', not starting with '.')")
        return v


class Manifest(_Strict):
    """The whole manifest; ``out`` is the output root, relative to the manifest's folder."""

    out: str
    retries: int = Field(1, ge=0)
    timeout_s: float | None = Field(None, gt=0)
    jobs: list[Job] = Field(min_length=1)
    _path: Path | None = PrivateAttr(None)

    @property
    def path(self) -> Path | None:
        """The manifest file (None for a manifest made from a dict without one)."""
        return self._path

    @property
    def base(self) -> Path:
        return self.path.parent if self.path is not None else Path.cwd()

    @property
    def root(self) -> Path:
        return (self.base / self.out).resolve()


def _where(loc) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def manifest_from_dict(data, source: str = "manifest", path: Path | None = None) -> Manifest:
    """Validate a manifest dict; a problem is one InputError line ``<source>: <key>: <what is wrong>``."""
    if not isinstance(data, dict):
        raise InputError(f"{source}: expected a mapping with 'out' and 'jobs', got {type(data).__name__}")
    try:
        m = Manifest.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        raise InputError(f"{source}: {_where(err['loc']) or 'manifest'}: {err['msg']}") from None
    m._path = path
    return m


def load_manifest(path: str | Path) -> Manifest:
    """Read and validate a manifest YAML (or JSON) file (the safe loader: no alias bombs, bounded nesting)."""
    from sitepose.io.config import load_yaml_file

    path = Path(path)
    data = load_yaml_file(path, "manifest")
    return manifest_from_dict(data, str(path), path.resolve())
