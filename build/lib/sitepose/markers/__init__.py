"""Marker-based arm monitoring: AprilTag pairs on the links, link inclinations, pins and tip depth.

The AprilTag bindings (``apriltag``, ``pupil_apriltags``) are imported only by :mod:`sitepose.markers.detect`,
and only when a detector is built.
"""

from sitepose.markers.angles import FrameAngles, LinkAngle, measure_links
from sitepose.markers.detect import DetectorConfig, TagDetection, TagDetector
from sitepose.markers.kinematics import GroundCalibration, calibrate_ground, pins_from_inclinations
from sitepose.markers.rig import Rig, load_rig, rig_from_dict
from sitepose.markers.track import MarkerTracker, RoiDetector

__all__ = ["DetectorConfig", "FrameAngles", "GroundCalibration", "LinkAngle", "MarkerTracker", "Rig", "RoiDetector",
           "TagDetection", "TagDetector", "calibrate_ground", "load_rig", "measure_links", "pins_from_inclinations",
           "rig_from_dict"]
