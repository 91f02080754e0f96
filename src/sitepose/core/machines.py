"""Moved to :mod:`sitepose.io.machines` (file loading lives in ``io``); kept so old imports still work.

The presets themselves stay in ``sitepose/core/machines/*.yaml``. Names resolve lazily, so importing this
module pulls in neither YAML nor pydantic.
"""

from __future__ import annotations

_MOVED = ("MachineSpec", "load_machine", "machine_from_spec", "preset_names")


def __getattr__(name: str):
    if name in _MOVED:
        from sitepose.io import machines

        return getattr(machines, name)
    raise AttributeError(f"module 'sitepose.core.machines' has no attribute {name!r}")
