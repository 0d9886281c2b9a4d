"""The simulated process: a plant with its own true deposition (edge effects varying layer to layer, drift,
correlated noise, a bead cross-section, the surface carried layer to layer), its helix counterpart for
continuous mode, and a laser scanner that produces real-format Scans (with latency and calibration errors);
scenarios (problems/scenarios/*.yaml) hold every parameter."""

from .helix import HelixPlant, LocalSurface
from .plant import (DepositedLayer, EdgeScales, PartSurface, SimulatedPlant, TorchMotion, correlated_noise, edge_profile,
                    edge_scales, edge_shape, travel_direction)
from ..paths import JointSamples
from .scanner import SimulatedScanner
from ..scenario import PlantSpec, PoseErrorSpec, ScannerSpec, ScenarioSpec, load_scenario, problem_scenario

__all__ = [
    "DepositedLayer",
    "EdgeScales",
    "HelixPlant",
    "JointSamples",
    "LocalSurface",
    "PartSurface",
    "PlantSpec",
    "PoseErrorSpec",
    "ScannerSpec",
    "ScenarioSpec",
    "SimulatedPlant",
    "SimulatedScanner",
    "TorchMotion",
    "correlated_noise",
    "edge_profile",
    "edge_scales",
    "edge_shape",
    "load_scenario",
    "problem_scenario",
    "travel_direction",
]
