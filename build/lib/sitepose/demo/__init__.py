"""The sections of ``sitepose demo``: one per stage, each a function ``(out_dir: Path, rng) -> Section``.

``STAGES`` lists them in report order as (title, function) pairs; ``sitepose.cli.demo`` runs them.
"""

from __future__ import annotations

from sitepose.demo import ergonomics, keypoints, kinematics, lidar, markers, safety, synthetic

__all__ = ["STAGES"]

STAGES = (
    ("Excavator model", kinematics.demo_section),
    ("Marker arm monitoring", markers.demo_section),
    ("Synthetic excavator imagery", synthetic.demo_section),
    ("Marker-less keypoints", keypoints.demo_section),
    ("LiDAR workspace", lidar.demo_section),
    ("Worker ergonomics", ergonomics.demo_section),
    ("Site safety", safety.demo_section),
)
