"""A simulation scenario: every parameter of the simulated plant and laser scanner, from a YAML file.

A problem's `simulation:` mapping is either empty (the bundled scenario of the part's material:
problems/scenarios/aluminium.yaml for ER4043, steel.yaml for ER70S-6), `{scenario: <file or bundled name>,
...overrides}` (the overrides are merged key by key into the file's), or a whole scenario inline. Units are
in the key names (mm, mm/s, ms, Hz); `Scenario` hands out SI values. The keys are documented in
docs/simulation.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar, Literal, Optional, Union

from pydantic import Field, field_validator, model_serializer

from .errors import InvalidInput
from .resources import resolve_file
from .specfile import StrictModel, read_mapping, validate

BUNDLED = {"ER4043": "aluminium", "ER70S-6": "steel"}
EDGE_SHAPES = ("raised_cosine", "linear", "exponential")  # sim.plant.edge_shape defines them
MAX_BASE_TRANSLATION_MM = 20.0  # a base pose error beyond these is a wrong cell file, not a calibration error
MAX_BASE_ROTATION_DEG = 5.0


class _Strict(StrictModel):
    # keys added after runs were first stored: left out of a dump while at their default, so that the record
    # of a run (run.json, compared key by key on resume) of a scenario without them stays as it was
    LATER_KEYS: ClassVar[tuple[str, ...]] = ()

    @model_serializer(mode="wrap")
    def _without_later_keys_at_default(self, handler):
        data = handler(self)
        for key in self.LATER_KEYS:
            if getattr(self, key) == type(self).model_fields[key].default:
                data.pop(key, None)
        return data


class PlantSpec(_Strict):
    """The simulated deposition: true model, edge effects, drift, noise, levelling, bead shape."""

    LATER_KEYS = ("edge_shape", "edge_amplitude_variation", "edge_length_variation", "edge_direction_asymmetry")

    a_scale: float = Field(default=1.0, gt=0)  # a_true = a * a_scale
    b_offset: float = 0.0  # b_true = b + b_offset (ln mm)
    min_speed_mm_s: float = Field(default=1.0, gt=0)  # the true model sees at least this speed (arc start)
    arc_start_mm: float = 0.0  # extra height at arc on (> 0: a hump), decaying over arc_start_length_mm
    arc_start_length_mm: float = Field(default=8.0, gt=0)
    arc_stop_mm: float = 0.0  # extra height at arc off (< 0: a dip), decaying over arc_stop_length_mm
    arc_stop_length_mm: float = Field(default=8.0, gt=0)
    edge_shape: Literal[EDGE_SHAPES] = "raised_cosine"  # how an edge decays over its length (sim.plant.edge_shape)
    edge_amplitude_variation: float = Field(default=0.0, ge=0, le=1)  # relative STD of each layer's edge heights
    edge_length_variation: float = Field(default=0.0, ge=0, le=1)  # relative STD of each layer's edge lengths
    edge_direction_asymmetry: float = Field(default=0.0, ge=-0.9, le=0.9)  # edges x (1 +- this) by weld direction
    drift_per_layer: float = 0.0  # relative change of the deposited height per layer (heat build-up)
    drift_layers: Optional[int] = Field(default=None, ge=1)  # the drift saturates after this many layers
    noise_mm: float = Field(default=0.0, ge=0)  # STD of the per-layer deposition noise
    noise_correlation_mm: float = Field(default=5.0, gt=0)  # its correlation length along the path
    levelling: float = Field(default=0.0, ge=0, le=1)  # fraction of the previous top's deviation the bead fills in
    bead_width_mm: Optional[float] = Field(default=None, gt=0)  # default: the part's bead width
    bead_crown_mm: float = Field(default=0.8, ge=0)  # crest above the bead's sides (parabolic cap)
    grid_spacing_mm: float = Field(default=0.5, gt=0.01, le=5.0)  # resolution of the surface state


class PoseErrorSpec(_Strict):
    """A base pose's calibration error, in its parent frame's axes: the true base is translated by
    translation_mm and rotated about its own origin by rotation_deg (x-y-z angles, as a cell file's rpy_deg)."""

    translation_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @field_validator("translation_mm", "rotation_deg")
    @classmethod
    def _small(cls, value, info):
        limit, unit = (MAX_BASE_TRANSLATION_MM, "mm") if info.field_name == "translation_mm" else (MAX_BASE_ROTATION_DEG, "deg")
        if max(abs(v) for v in value) > limit:
            raise ValueError(f"{list(value)} {unit}: a calibration error is at most {limit:g} {unit} an axis")
        return value


class ScannerSpec(_Strict):
    """The simulated laser scanner and the joint feedback logged with it."""

    LATER_KEYS = ("latency_error_ms", "base_pose_error")

    rate_hz: float = Field(default=100.0, gt=0)
    points_per_profile: int = Field(default=400, ge=2)
    range_noise_mm: float = Field(default=0.02, ge=0)
    spatter_fraction: float = Field(default=0.002, ge=0, le=0.5)  # isolated samples read far off the surface
    spatter_range_mm: tuple[float, float] = (1.0, 15.0)  # how far (towards the scanner) they read
    spatter_blobs_per_s: float = Field(default=2.0, ge=0)  # small clusters of spatter
    dropout_fraction: float = Field(default=0.01, ge=0, le=1)  # samples with no return
    profile_dropout: float = Field(default=0.005, ge=0, le=1)  # whole profiles lost
    occlusion: bool = True
    camera_offset_mm: tuple[float, float, float] = (0.0, 40.0, 0.0)  # triangulation camera, scanner frame
    latency_ms: float = 5.0  # profile timestamps lag the capture by this much (as the Scan declares it)
    latency_error_ms: float = Field(default=0.0, ge=-200, le=200)  # the true lag is latency_ms + this
    joint_rate_hz: float = Field(default=125.0, gt=0)
    joint_clock_offset_ms: float = 0.0  # joint log clock error (constant)
    joint_jitter_ms: float = Field(default=1.0, ge=0)  # joint timestamp jitter (STD)
    joint_duplicates: float = Field(default=0.01, ge=0, le=0.5)  # fraction of joint samples logged twice
    margin_s: float = Field(default=0.05, ge=0)  # the joint log starts this much before and ends after the scan
    base_pose_error: dict[str, PoseErrorSpec] = {}  # group -> its true base pose's error (the scan sees it)


class ScenarioSpec(_Strict):
    name: str
    description: str = ""
    material: Optional[str] = None
    calibration: dict = {}  # what calibration found (recorded by benchmarks/calibrate_sim.py), free data
    seed: int = 0
    plant: PlantSpec = PlantSpec()
    scanner: ScannerSpec = ScannerSpec()


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for key, value in over.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def load_scenario(source: Union[str, Path, dict, None] = None, material: Optional[str] = None,
                  base: Optional[Path] = None, where: str = "simulation") -> ScenarioSpec:
    """A scenario from a file (path or bundled name), a mapping (a problem's `simulation:` block), or
    None / {} (the bundled scenario of `material`). `base`: folder that relative file names start from."""
    if source is None or source == {}:
        if material is None or material.upper() not in {k.upper() for k in BUNDLED}:
            raise InvalidInput(f"{where}: no scenario given and no bundled scenario for material {material!r} "
                               f"(bundled: {', '.join(f'{k} -> {v}' for k, v in BUNDLED.items())})")
        source = next(v for k, v in BUNDLED.items() if k.upper() == material.upper())
    if isinstance(source, (str, Path)):
        path = resolve_file(str(source), "scenario", base)
        return validate(ScenarioSpec, read_mapping(path), path)
    if not isinstance(source, dict):
        raise InvalidInput(f"{where}: expected a mapping, got {type(source).__name__}")
    data, origin = dict(source), where
    if "scenario" in data:
        path = resolve_file(str(data.pop("scenario")), "scenario", base, where=(where, "scenario"))
        data, origin = _merge(read_mapping(path), data), f"{where} (over {path})"
    return validate(ScenarioSpec, data, Path(origin))


def problem_scenario(problem) -> ScenarioSpec:
    """The scenario of a loaded Problem: its `simulation:` block, by default the bundled scenario of the
    part's material."""
    block = dict(problem.spec.simulation)
    material = None if block else read_mapping(problem.part_path).get("material")
    return load_scenario(block or None, material, problem.source.parent, f"{problem.source}: simulation")
