"""sitepose: pose of excavators and workers on construction sites from cameras, AprilTags and LiDAR."""

__version__ = "0.1.0"
