"""A part to print: the spec file (parts/*.yaml) -> `Part`, mesh repair, and placement on the build plate.

Part spec keys carry their units (``layer_height_mm``, ``yaw_deg``); a `Part` holds SI values (m, rad) and its
mesh in metres. `load_part` returns the part in its own (file) frame; `place` returns a new Part expressed in
the positioner TCP frame (top of the build plate, z up) and records the transform applied (`X_S_part`).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Literal, Optional, Union

import numpy as np
import shapely
import trimesh
from pydantic import Field, field_validator, model_validator
from shapely.geometry.polygon import orient

from .specfile import StrictModel, read_mapping, validate
from .errors import InvalidInput
from .resources import resolve_file
from .units import MM, frozen_array

MESH_UNITS = {"mm": 1e-3, "m": 1.0, "in": 0.0254}
_ISOTROPIC = 1e-3  # footprint second moments this close (relative): no principal axis, keep the file's yaw


class MeshRepairWarning(UserWarning):
    """A mesh was repaired on loading (the repairs are also listed in `Part.notes`)."""


# ----------------------------------------------------------------------------------------------- the value


@dataclass(frozen=True)
class PlanarSlicing:
    """Parallel planar layers. seam_angle (rad): where closed loops start, polar angle about the loop centre
    from +x. build_axis (3,): the layers' common normal in the part file's frame (unit; default +z,
    horizontal layers); a tilted axis slices a leaning part along its lean (slicing/planar.py)."""

    seam_angle: float = 0.0
    build_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    method: ClassVar[str] = "planar"


@dataclass(frozen=True)
class NonplanarSlicing:
    """A fan of planes from the (horizontal) base top to the part's sloped top face.

    top_face_max_angle (rad): faces whose normal is within this angle of +z form the top face the last layer
    follows.
    """

    seam_angle: float = 0.0
    top_face_max_angle: float = math.radians(60.0)
    method: ClassVar[str] = "nonplanar"


@dataclass(frozen=True)
class HelicalSlicing:
    """Planar base loops, then one helix climbing one layer height per turn (continuous mode)."""

    seam_angle: float = 0.0
    method: ClassVar[str] = "helical"


Slicing = Union[PlanarSlicing, NonplanarSlicing, HelicalSlicing]


@dataclass(frozen=True, eq=False)
class Part:
    """A part to print, SI units. The mesh (metres) must not be mutated; `place` makes a new Part.

    layer_height (m): desired layer height dh; base_layer_height (m, default layer_height) for the first
    `base_layers` layers; bead_width (m); point_spacing (m) of the weld curves; corner_deviation_ratio: how
    far (in bead widths) a weld curve may cut a sharp corner of the section (slicing/corners.py);
    stop_turn_deg: corners turning the travel direction by more than this (deg) are welded stop-turn-go, the
    pass ending at the corner and the next starting there (None: every corner blended); max_bead_offset_ratio: how far (in bead widths, across the build direction) a bead may sit off the bead it
    lands on (an overhang the positioner cannot turn into the build direction); stepover_ratio: distance
    between neighbouring bead centres of a multi-bead section, in bead widths; mode: "stepwise" or
    "continuous"; yaw (rad, None = automatic by PCA) and offset (m, x y) are the placement the spec asks for;
    X_S_part (4x4): the part (file) frame in the positioner TCP frame once placed, else None;
    notes: human-readable mesh repairs done on loading.
    """

    name: str
    mesh: trimesh.Trimesh
    layer_height: float
    bead_width: float
    base_layers: int = 2
    base_layer_height: Optional[float] = None
    slicing: Slicing = PlanarSlicing()
    point_spacing: float = 1e-3
    corner_deviation_ratio: float = 0.25
    stop_turn_deg: Optional[float] = None
    max_bead_offset_ratio: float = 0.5
    stepover_ratio: float = 0.7
    mode: str = "stepwise"
    material: str = "ER4043"
    feed_ipm: float = 100.0
    yaw: Optional[float] = None
    offset: tuple[float, float] = (0.0, 0.0)
    source: Optional[Path] = None
    mesh_source: Optional[Path] = None
    X_S_part: Optional[np.ndarray] = None
    notes: tuple[str, ...] = ()

    def __post_init__(self):
        where = f"part {self.name!r}"
        if not isinstance(self.mesh, trimesh.Trimesh) or not self.mesh.is_volume:
            raise InvalidInput(f"{where}: mesh must be a closed trimesh.Trimesh solid (is_volume)")
        if self.base_layer_height is None:
            object.__setattr__(self, "base_layer_height", self.layer_height)
        for key in ("layer_height", "base_layer_height", "bead_width", "point_spacing", "feed_ipm"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InvalidInput(f"{where}: {key} must be a positive number, got {value!r}")
        if not (math.isfinite(self.corner_deviation_ratio) and 0 <= self.corner_deviation_ratio <= 1):
            raise InvalidInput(f"{where}: corner_deviation_ratio must be in [0, 1] bead widths, got {self.corner_deviation_ratio!r}")
        if self.stop_turn_deg is not None and not (math.isfinite(self.stop_turn_deg) and 0 < self.stop_turn_deg <= 180):
            raise InvalidInput(f"{where}: stop_turn_deg must be in (0, 180] deg or null, got {self.stop_turn_deg!r}")
        if not (math.isfinite(self.stepover_ratio) and 0.3 <= self.stepover_ratio <= 1):
            raise InvalidInput(f"{where}: stepover_ratio must be in [0.3, 1] bead widths, got {self.stepover_ratio!r}")
        if not (math.isfinite(self.max_bead_offset_ratio) and 0 < self.max_bead_offset_ratio <= 1):
            raise InvalidInput(f"{where}: max_bead_offset_ratio must be in (0, 1] bead widths, got {self.max_bead_offset_ratio!r}")
        if not isinstance(self.base_layers, (int, np.integer)) or self.base_layers < 0:
            raise InvalidInput(f"{where}: base_layers must be an integer >= 0, got {self.base_layers!r}")
        if self.mode not in ("stepwise", "continuous"):
            raise InvalidInput(f"{where}: mode must be 'stepwise' or 'continuous', got {self.mode!r}")
        if (self.mode == "continuous") != isinstance(self.slicing, HelicalSlicing):
            raise InvalidInput(f"{where}: continuous mode goes with helical slicing (and only it), got "
                               f"mode {self.mode!r} with {self.slicing.method} slicing")
        object.__setattr__(self, "offset", (float(self.offset[0]), float(self.offset[1])))
        object.__setattr__(self, "notes", tuple(self.notes))
        if self.X_S_part is not None:
            X = frozen_array(self.X_S_part)
            if X.shape != (4, 4):
                raise InvalidInput(f"{where}: X_S_part must be 4x4, got {X.shape}")
            object.__setattr__(self, "X_S_part", X)

    @property
    def placed(self) -> bool:
        return self.X_S_part is not None

    @property
    def stop_turn(self) -> float:
        """The turn (rad) beyond which a corner is welded stop-turn-go (pi: none is)."""
        return math.pi if self.stop_turn_deg is None else math.radians(self.stop_turn_deg)

    @property
    def build_axis(self) -> np.ndarray:
        """The planar layers' normal (3,, unit) in the frame the mesh is in now (turned with the placement)."""
        axis = np.asarray(getattr(self.slicing, "build_axis", (0.0, 0.0, 1.0)), dtype=float)
        return axis if self.X_S_part is None else self.X_S_part[:3, :3] @ axis

    @property
    def height(self) -> float:
        """Height of the mesh (m), bottom to top."""
        return float(self.mesh.bounds[1, 2] - self.mesh.bounds[0, 2])


# ------------------------------------------------------------------------------------------ the spec file




MAX_AXIS_TILT_DEG = 75.0  # a build axis leans at most this far from vertical (the layer planes get too steep)


class _PlanarSpec(StrictModel):
    seam_angle_deg: float = 0.0
    build_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)

    @field_validator("build_axis")
    @classmethod
    def _upwards(cls, axis):
        v = np.asarray(axis, dtype=float)
        length = float(np.linalg.norm(v)) if np.all(np.isfinite(v)) else 0.0
        if length == 0.0:
            raise ValueError(f"planar.build_axis {list(axis)} must be a finite, non-zero direction [x, y, z]")
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, v[2] / length))))
        if tilt > MAX_AXIS_TILT_DEG:
            raise ValueError(f"planar.build_axis {list(axis)} leans {tilt:.1f} deg from vertical: at most "
                             f"{MAX_AXIS_TILT_DEG:g} deg (upwards, z > 0)")
        return tuple(float(c) for c in v / length)


class _NonplanarSpec(StrictModel):
    seam_angle_deg: float = 0.0
    top_face_max_angle_deg: float = Field(default=60.0, gt=0.0, lt=90.0)


class _HelicalSpec(StrictModel):
    seam_angle_deg: float = 0.0


class _PlacementSpec(StrictModel):
    yaw_deg: Optional[float] = None
    offset_mm: tuple[float, float] = (0.0, 0.0)


class PartSpec(StrictModel):
    """The part spec file (YAML). Only the parameter block of the chosen slicing method may be given."""

    name: str = Field(min_length=1)
    description: str = ""
    mesh: str = Field(min_length=1)
    mesh_units: Literal["mm", "m", "in"] = "mm"
    material: str = Field(min_length=1)
    # bounds of a wire-arc process (a bead 1-30 mm wide and 0.2-10 mm high, points 0.1-10 mm apart): beyond
    # them a value is a typo or a unit slip, and a planner fed one runs out of memory or never ends
    feed_ipm: float = Field(gt=0, le=2000)
    layer_height_mm: float = Field(ge=0.2, le=10.0)
    base_layers: int = Field(ge=0)
    base_layer_height_mm: Optional[float] = Field(default=None, ge=0.2, le=10.0)
    bead_width_mm: float = Field(ge=1.0, le=30.0)
    slicing: Literal["planar", "nonplanar", "helical"]
    planar: Optional[_PlanarSpec] = None
    nonplanar: Optional[_NonplanarSpec] = None
    helical: Optional[_HelicalSpec] = None
    point_spacing_mm: float = Field(default=1.0, ge=0.1, le=10.0)
    corner_deviation_ratio: float = Field(default=0.25, ge=0.0, le=1.0)  # bead widths a blended corner may cut
    stop_turn_deg: Optional[float] = Field(default=None, gt=0.0, le=180.0)  # sharper corners: stop-turn-go
    max_bead_offset_ratio: float = Field(default=0.5, gt=0.0, le=1.0)  # bead widths a bead may sit off the one below
    stepover_ratio: float = Field(default=0.7, ge=0.3, le=1.0)  # bead centre distance in a multi-bead section
    mode: Literal["stepwise", "continuous"]
    placement: _PlacementSpec = _PlacementSpec()

    @model_validator(mode="after")
    def _consistent(self):
        for method in ("planar", "nonplanar", "helical"):
            if method != self.slicing and getattr(self, method) is not None:
                raise ValueError(f"block {method!r} given but slicing is {self.slicing!r}")
        if (self.mode == "continuous") != (self.slicing == "helical"):
            raise ValueError(f"mode {self.mode!r} does not go with slicing {self.slicing!r} "
                             "(continuous mode needs helical slicing and helical slicing needs continuous mode)")
        return self

    def slicing_settings(self) -> Slicing:
        if self.slicing == "planar":
            block = self.planar or _PlanarSpec()
            return PlanarSlicing(seam_angle=math.radians(block.seam_angle_deg), build_axis=block.build_axis)
        if self.slicing == "nonplanar":
            block = self.nonplanar or _NonplanarSpec()
            return NonplanarSlicing(seam_angle=math.radians(block.seam_angle_deg),
                                    top_face_max_angle=math.radians(block.top_face_max_angle_deg))
        block = self.helical or _HelicalSpec()
        return HelicalSlicing(seam_angle=math.radians(block.seam_angle_deg))


def load_part(path: Union[str, Path]) -> Part:
    """Read a part spec (YAML), or a bundled part by name (e.g. 'wall'), and its mesh; repairs are warned
    about and listed in `Part.notes`."""
    path = resolve_file(path, "part")
    spec = _read_spec(path)
    mesh_path = (path.parent / spec.mesh).resolve()
    mesh, notes = load_mesh(mesh_path, spec.mesh_units, where=f"{path}: mesh ({spec.mesh})")
    return Part(
        name=spec.name,
        mesh=mesh,
        layer_height=spec.layer_height_mm * MM,
        bead_width=spec.bead_width_mm * MM,
        base_layers=spec.base_layers,
        base_layer_height=None if spec.base_layer_height_mm is None else spec.base_layer_height_mm * MM,
        slicing=spec.slicing_settings(),
        point_spacing=spec.point_spacing_mm * MM,
        corner_deviation_ratio=spec.corner_deviation_ratio,
        stop_turn_deg=spec.stop_turn_deg,
        max_bead_offset_ratio=spec.max_bead_offset_ratio,
        stepover_ratio=spec.stepover_ratio,
        mode=spec.mode,
        material=spec.material,
        feed_ipm=spec.feed_ipm,
        yaw=None if spec.placement.yaw_deg is None else math.radians(spec.placement.yaw_deg),
        offset=tuple(np.asarray(spec.placement.offset_mm) * MM),
        source=path,
        mesh_source=mesh_path,
        notes=notes,
    )


def _read_spec(path: Path) -> PartSpec:
    return validate(PartSpec, read_mapping(path), path)


# ------------------------------------------------------------------------------------------------ meshes


def load_mesh(path: Union[str, Path], units: str = "mm", where: Optional[str] = None) -> tuple[trimesh.Trimesh, tuple[str, ...]]:
    """Load an STL/OBJ mesh, scale it to metres and repair it; returns (mesh, notes of the repairs)."""
    path = Path(path)
    where = where or str(path)
    if units not in MESH_UNITS:
        raise InvalidInput(f"{where}: unknown mesh units {units!r} (known: {sorted(MESH_UNITS)})")
    if not path.is_file():
        raise InvalidInput(f"{where}: no such mesh file {path}")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many kinds on a corrupt file
        raise InvalidInput(f"{where}: cannot read the mesh: {exc}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InvalidInput(f"{where}: the file holds no triangles")
    mesh.apply_scale(MESH_UNITS[units])
    return repair_mesh(mesh, where, indexed=path.suffix.lower() != ".stl")


def repair_mesh(mesh: trimesh.Trimesh, where: str, indexed: bool = True) -> tuple[trimesh.Trimesh, tuple[str, ...]]:
    """Repair a copy of `mesh` where trimesh can; raise InvalidInput if it is still not a closed solid.

    `indexed`: the source shares vertices between faces (OBJ), so merging vertices is a repair worth noting;
    STL stores every triangle on its own, so merging is routine there.
    """
    mesh = mesh.copy()
    notes = []
    finite = np.all(np.isfinite(mesh.vertices), axis=1)
    if not finite.all():
        mesh.update_faces(np.all(finite[mesh.faces], axis=1))
        mesh.remove_unreferenced_vertices()
        notes.append(f"dropped faces on {int((~finite).sum())} non-finite vertices")
    n_vertices = len(mesh.vertices)
    mesh.merge_vertices()
    if indexed and len(mesh.vertices) < n_vertices:
        notes.append(f"merged {n_vertices - len(mesh.vertices)} duplicate vertices")
    for what, keep in (("degenerate", trimesh.Trimesh.nondegenerate_faces), ("duplicate", trimesh.Trimesh.unique_faces)):
        mask = keep(mesh)
        if not mask.all():
            mesh.update_faces(mask)
            notes.append(f"dropped {int((~mask).sum())} {what} faces")
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) and not mesh.is_watertight:
        open_edges = _open_edge_count(mesh)
        mesh.fill_holes()
        if _open_edge_count(mesh) < open_edges:
            notes.append(f"filled holes ({open_edges - _open_edge_count(mesh)} of {open_edges} open edges closed)")
    if len(mesh.faces) and mesh.is_watertight and (not mesh.is_winding_consistent or mesh.volume < 0):
        reason = "inconsistent face winding" if not mesh.is_winding_consistent else "inward-facing normals"
        mesh.fix_normals()
        notes.append(f"fixed {reason}")
    for note in notes:
        warnings.warn(f"{where}: {note}", MeshRepairWarning, stacklevel=3)
    if len(mesh.faces) == 0 or not mesh.is_watertight:
        problem = f"{_open_edge_count(mesh)} open edges" if len(mesh.faces) else "no faces left"
    elif not mesh.is_winding_consistent:
        problem = "inconsistent face winding"
    elif not mesh.is_volume:
        problem = f"volume {mesh.volume * 1e9:.3g} mm^3"
    else:
        problem = None
    if problem:
        raise InvalidInput(f"{where}: not a closed solid even after repair ({problem}); fix the mesh in a CAD tool")
    return mesh, tuple(notes)


def _open_edge_count(mesh: trimesh.Trimesh) -> int:
    return int(len(trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1)))


# --------------------------------------------------------------------------------------------- placement


def footprint(mesh: trimesh.Trimesh) -> shapely.Polygon:
    """The outline of the mesh projected on the xy plane (shapely, m)."""
    return trimesh.path.polygons.projected(mesh, normal=[0.0, 0.0, 1.0])


def principal_yaw(part: Part) -> float:
    """Yaw (rad) about z that turns the principal axis of the part's footprint (file frame) onto +x.

    The axis is the major axis of the footprint's second area moment; its sign points from the middle of the
    footprint's extent along the axis towards the volume centroid (the heavier, e.g. taller, end), or +x-ish
    for symmetric parts. An isotropic footprint (a tube) has no principal axis: yaw 0.
    """
    mesh = _file_frame_mesh(part)
    area, _, cov = _area_moments(footprint(mesh))
    eigenvalues, eigenvectors = np.linalg.eigh(cov)
    if eigenvalues[1] - eigenvalues[0] <= _ISOTROPIC * eigenvalues.sum():
        return 0.0
    axis = eigenvectors[:, 1]
    along = mesh.vertices[:, :2] @ axis
    lean = float(mesh.center_mass[:2] @ axis - (along.min() + along.max()) / 2)
    if abs(lean) > 1e-6 * math.sqrt(area):
        axis = axis if lean > 0 else -axis
    elif axis[0] < 0 or (axis[0] == 0 and axis[1] < 0):
        axis = -axis
    return -math.atan2(axis[1], axis[0])


def placement_candidates(part: Part) -> tuple[float, ...]:
    """Alternative yaws (deg) for the planner: the PCA yaw + 0, 180, 90, 270 deg, each in (-180, 180]."""
    base = math.degrees(principal_yaw(part))
    return tuple(_wrap_deg(base + extra) for extra in (0.0, 180.0, 90.0, 270.0))


def place(part: Part, yaw_deg: Optional[float] = None, offset_mm=(0.0, 0.0), plate_radius: float = 0.15) -> Part:
    """A new Part expressed in the positioner TCP frame (top of the build plate, z up, m).

    The part (its file frame, whatever was applied before) is turned about z by yaw_deg (None: the PCA yaw,
    see `principal_yaw`), its bottom put at z = 0 and its footprint's bounding box centred at the origin, then
    shifted by offset_mm (x, y). Raises InvalidInput if the footprint reaches beyond plate_radius (m).
    """
    mesh = _file_frame_mesh(part)
    yaw = principal_yaw(part) if yaw_deg is None else math.radians(yaw_deg)
    X = np.eye(4)
    X[:3, :3] = trimesh.transformations.rotation_matrix(yaw, [0.0, 0.0, 1.0])[:3, :3]
    turned = trimesh.transform_points(mesh.vertices, X)
    lo, hi = turned.min(axis=0), turned.max(axis=0)
    offset = np.asarray(offset_mm, dtype=float) * MM
    X[:3, 3] = [-(lo[0] + hi[0]) / 2 + offset[0], -(lo[1] + hi[1]) / 2 + offset[1], -lo[2]]
    placed = mesh.copy()
    placed.apply_transform(X)
    reach = float(np.max(np.linalg.norm(placed.vertices[:, :2], axis=1)))
    if reach > plate_radius:
        units = (f"; the part is {np.max(mesh.extents) / MM:.0f} mm across: is the part file's mesh_units "
                 "right?") if reach > 10 * plate_radius else ""
        d = _decimals((reach - plate_radius) / MM)  # enough to show by how much (0.04 mm, not 0.0)
        raise InvalidInput(
            f"part {part.name!r}: the footprint reaches {reach / MM:.{d}f} mm from the plate centre, "
            f"{(reach - plate_radius) / MM:.{d}f} mm beyond the plate radius {plate_radius / MM:.1f} mm "
            f"(yaw {math.degrees(yaw):.1f} deg, offset [{offset[0] / MM:.3f}, {offset[1] / MM:.3f}] mm){units}"
        )
    return dataclasses.replace(part, mesh=placed, X_S_part=X)


def _decimals(value: float, least: int = 1, most: int = 6) -> int:
    """Decimals that show the first significant digit of a positive value: 12.3 -> 1, 0.04 -> 2, 0.004 -> 3."""
    return least if value <= 0 else min(most, max(least, -math.floor(math.log10(value))))


def place_as_specified(part: Part, plate_radius: float = 0.15) -> Part:
    """`place` with the yaw and offset the part spec asks for (placement.yaw_deg, placement.offset_mm)."""
    yaw_deg = None if part.yaw is None else math.degrees(part.yaw)
    return place(part, yaw_deg, np.asarray(part.offset) / MM, plate_radius)


def _file_frame_mesh(part: Part) -> trimesh.Trimesh:
    """The part's mesh in its own (file) frame, undoing an earlier placement."""
    if part.X_S_part is None:
        return part.mesh
    mesh = part.mesh.copy()
    mesh.apply_transform(np.linalg.inv(part.X_S_part))
    return mesh


def _area_moments(region) -> tuple[float, np.ndarray, np.ndarray]:
    """Area, centroid (2,) and central second moment matrix (2, 2) / area of a (multi)polygon, via its rings."""
    polygons = getattr(region, "geoms", [region])
    rings = []
    for polygon in polygons:
        polygon = orient(polygon, sign=1.0)  # exterior counter-clockwise, holes clockwise: signed sums add up
        rings += [np.asarray(polygon.exterior.coords)] + [np.asarray(r.coords) for r in polygon.interiors]
    area = sx = sy = sxx = syy = sxy = 0.0
    for ring in rings:
        x0, y0, x1, y1 = ring[:-1, 0], ring[:-1, 1], ring[1:, 0], ring[1:, 1]
        cross = x0 * y1 - x1 * y0
        area += cross.sum() / 2
        sx += ((x0 + x1) * cross).sum() / 6
        sy += ((y0 + y1) * cross).sum() / 6
        sxx += ((x0 * x0 + x0 * x1 + x1 * x1) * cross).sum() / 12
        syy += ((y0 * y0 + y0 * y1 + y1 * y1) * cross).sum() / 12
        sxy += ((x0 * y1 + 2 * x0 * y0 + 2 * x1 * y1 + x1 * y0) * cross).sum() / 24
    centroid = np.array([sx, sy]) / area
    cov = np.array([[sxx, sxy], [sxy, syy]]) / area - np.outer(centroid, centroid)
    return area, centroid, cov


def _wrap_deg(angle: float) -> float:
    wrapped = math.fmod(angle, 360.0)
    if wrapped <= -180.0:
        wrapped += 360.0
    elif wrapped > 180.0:
        wrapped -= 360.0
    return wrapped
