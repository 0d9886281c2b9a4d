"""Scanning: Scan (timestamped profiles + joint logs, on disk as .npz) -> registered points -> cleaned ->
HeightProfile along the weld path (edges flagged, metrics); the final part against its CAD model (ICP)."""

from .clean import CleaningSettings, PublishedSettings, inliers, published_chain
from .icp import CadDistance, distance_to_cad
from .profile import HeightProfile, LayerMetrics, PathFrame, ScanSettings, height_profile, profile_from_points
from .register import RegisteredCloud, register
from .scan import JointLog, LaserSensor, Scan, read_ply, read_scan, write_ply, write_scan

__all__ = [
    "CadDistance",
    "CleaningSettings",
    "HeightProfile",
    "JointLog",
    "LaserSensor",
    "LayerMetrics",
    "PathFrame",
    "PublishedSettings",
    "RegisteredCloud",
    "Scan",
    "ScanSettings",
    "distance_to_cad",
    "height_profile",
    "inliers",
    "profile_from_points",
    "published_chain",
    "read_ply",
    "read_scan",
    "register",
    "write_ply",
    "write_scan",
]
