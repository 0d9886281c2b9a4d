"""The simulated process: a plant with its own true deposition (edge effects, drift, correlated noise, a
bead cross-section, the surface carried layer to layer) and a laser scanner that produces real-format Scans;
scenarios (problems/scenarios/*.yaml) hold every parameter."""

from .plant import DepositedLayer, PartSurface, SimulatedPlant, TorchMotion, correlated_noise
from .scanner import JointSamples, SimulatedScanner
from .scenario import PlantSpec, ScannerSpec, ScenarioSpec, load_scenario, problem_scenario

__all__ = [
    "DepositedLayer",
    "JointSamples",
    "PartSurface",
    "PlantSpec",
    "ScannerSpec",
    "ScenarioSpec",
    "SimulatedPlant",
    "SimulatedScanner",
    "TorchMotion",
    "correlated_noise",
    "load_scenario",
    "problem_scenario",
]
