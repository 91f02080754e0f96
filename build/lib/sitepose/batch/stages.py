"""The stages a batch can run: which ``sitepose`` command, what it takes as input and what it writes."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["STAGES", "Stage", "click_command", "get_stage", "register_commands"]

VIDEO_EXT = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm")
CLOUD_EXT = (".ply", ".pcd", ".las", ".laz", ".npy", ".pcap", ".mcap", ".db3")


@dataclass(frozen=True)
class Stage:
    """One batchable command.

    ``command``: the words after ``sitepose``; ``inputs``: the names of its positional inputs (one task takes one
    of each); ``suffix``: appended to the first input's stem to name the output (``""``: the output is a folder);
    ``extensions``: the files a folder listed in a job's inputs expands to; ``source_folder``: a folder without
    such files is itself one input (an image folder, a folder of clouds); ``extra_outputs``: options that write
    more outputs, which a batch does not manage and so refuses.
    """

    name: str
    command: tuple[str, ...]
    inputs: tuple[str, ...]
    suffix: str
    extensions: tuple[str, ...]
    source_folder: bool = True
    extra_outputs: tuple[str, ...] = ()

    def output_name(self, stem: str) -> str:
        return stem + self.suffix


STAGES: dict[str, Stage] = {s.name: s for s in (
    Stage("markers track", ("markers", "track"), ("source",), ".jsonl", VIDEO_EXT, extra_outputs=("overlay",)),
    Stage("keypoints predict", ("keypoints", "predict"), ("images",), ".jsonl", VIDEO_EXT,
          extra_outputs=("overlay",)),
    Stage("scan process", ("scan", "process"), ("input",), ".json", CLOUD_EXT,
          extra_outputs=("ply_dir", "snapshot", "record")),
    Stage("ergo video", ("ergo", "video"), ("source",), "", VIDEO_EXT),
    Stage("ergo score", ("ergo", "score"), ("poses",), ".jsonl", (".json",), source_folder=False),
    Stage("safety", ("safety",), ("machines", "workers"), ".alerts.jsonl", (".jsonl", ".json"),
          source_folder=False),
)}


def get_stage(name: str) -> Stage:
    from sitepose.errors import InputError

    key = " ".join(name.replace("-", " ").split())
    if key not in STAGES:
        raise InputError(f"unknown stage {name!r}; choose from {', '.join(STAGES)}")
    return STAGES[key]


_LOOKUP: list = []


def register_commands(lookup) -> None:
    """Tell the batch how to find a stage's click command: ``lookup(words) -> command or None``.

    The CLI layer (``sitepose.cli.batch``) registers the ``sitepose`` command tree when it is imported; the batch
    package itself imports no CLI (it sits below it).
    """
    _LOOKUP[:] = [lookup]


def click_command(stage: Stage):
    """The click command behind ``stage``, or None when this sitepose lacks it (e.g. ``safety`` not installed)."""
    from sitepose.errors import InputError

    if not _LOOKUP:
        raise InputError("the sitepose commands are not registered with the batch; import sitepose.cli.batch first")
    return _LOOKUP[0](stage.command)
