"""The machine's body: one frozen, typed description from which every shape is derived.

The renderer's meshes (``synthetic``), the LiDAR fit's boxes (``lidar.machine_model``) and the safety capsules
(``safety.proximity``) all read these fields; the defaults live here and nowhere else.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np

from sitepose.errors import InputError

__all__ = ["MachineBody"]


@dataclass(frozen=True)
class MachineBody:
    """Dimensions (m) of the undercarriage (tracks), the house, the cab and the links' widths.

    The machine frame is that of :mod:`sitepose.core.kinematics`: origin on the swing axis at ground level, z up.
    The tracks stand on the ground centred on the swing axis; the house sits on the tracks, the cab on the house.
    """

    track_length_m: float = 4.4
    track_width_m: float = 2.8
    track_height_m: float = 0.9
    house_length_m: float = 3.0
    house_width_m: float = 2.6
    house_height_m: float = 1.1
    cab_height_m: float = 1.6
    link_width_m: float = 0.5
    bucket_width_m: float = 1.2

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            ok = np.isfinite(v) and (v >= 0 if f.name == "cab_height_m" else v > 0) and v < 100
            if not ok:
                rule = ">= 0" if f.name == "cab_height_m" else "> 0"
                raise InputError(f"body.{f.name}: must be finite, {rule} and < 100 m, got {v}")

    @property
    def top_m(self) -> float:
        """Height of the highest point of the body (the cab roof) above the ground."""
        return self.track_height_m + self.house_height_m + self.cab_height_m

    @property
    def superstructure_top_m(self) -> float:
        """Height of the house roof (tracks plus house) above the ground."""
        return self.track_height_m + self.house_height_m

    @property
    def footprint_radius_m(self) -> float:
        """Half the diagonal of the undercarriage footprint."""
        return 0.5 * float(np.hypot(self.track_length_m, self.track_width_m))

    def to_dict(self) -> dict:
        return asdict(self)
