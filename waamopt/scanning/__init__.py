"""Scanning: Scan (timestamped profiles + joint logs, on disk as .npz) -> registered points -> cleaned ->
HeightProfile along the weld path (edges flagged, metrics); the final part against its CAD model (ICP);
a chunk of a running scan -> HeightSamples along a curve (continuous mode's look-ahead)."""

from .clean import CleaningSettings, PublishedSettings, inliers, published_chain
from .icp import CadDistance, distance_to_cad
from .profile import HeightProfile, LayerMetrics, PathFrame, ScanSettings, height_profile, profile_from_points
from .register import RegisteredCloud, register
from .scan import JointLog, LaserSensor, Scan, read_ply, read_scan, write_ply, write_scan
from .stream import HeightSamples, chunk_heights

__all__ = [
    "CadDistance",
    "CleaningSettings",
    "HeightProfile",
    "HeightSamples",
    "JointLog",
    "LaserSensor",
    "LayerMetrics",
    "PathFrame",
    "PublishedSettings",
    "RegisteredCloud",
    "Scan",
    "ScanSettings",
    "chunk_heights",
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
