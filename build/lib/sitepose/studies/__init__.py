"""Reproductions of the papers' tables and figures, and the simulators and truth they are measured on.

A study reads the estimators (``markers``, ``keypoints``, ``imu``, ``lidar``, ``ergonomics``, ``safety``) together
with ``synthetic``; no estimator reads a study. See ``docs/architecture.md``.
"""
