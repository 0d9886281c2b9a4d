"""Cell file (YAML) -> immutable `Cell`: parse safely, validate with the schema, resolve frame names."""

from __future__ import annotations

from pathlib import Path
from types import MappingProxyType
from typing import Optional, Union

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import CellFileError
from ..resources import data_path, resolve_file
from ..specfile import read_mapping, validate
from ..units import MM, frozen_array
from .model import WORLD, Cell, Frame, Group, Joint, JobIO, Shape
from .schema import CellSpec, GroupSpec, PoseSpec, ShapeSpec

REFERENCE_CELL = "rpi_testbed.yaml"


def load_cell(path: Union[str, Path, None] = None) -> Cell:
    """Load a cell file, or a bundled cell by name (e.g. 'rpi_testbed_weld_only'); None loads the bundled
    reference cell (R1 MA2010, R2 MA1440, S1 D500B).

    A file may start with `extends: OTHER.yaml` (relative to it) and give only what differs: mappings merge
    key by key, lists of named entries (groups, joints, links, obstacles) merge by `name` (an entry
    `{name: X, remove: true}` drops X), anything else replaces. E.g. a calibrated base pose, the positioner's
    multi-turn rotate axis, or the cell without its scanning robot (`groups: [{name: R2, remove: true}]`)."""
    path = resolve_file(path, "cell", error=CellFileError) if path is not None else data_path("cell", REFERENCE_CELL)
    data = _read_with_extends(path, seen=())
    return _CellBuilder(path, validate(CellSpec, data, path, CellFileError)).build()


def _read_with_extends(path: Path, seen: tuple) -> dict:
    data = read_mapping(path, CellFileError)
    parent = data.pop("extends", None)
    if parent is None:
        return data
    if not isinstance(parent, str):
        raise CellFileError(path, "extends", "must be the path of another cell file")
    base_path = (path.parent / parent).resolve()
    if base_path in seen or base_path == path.resolve():
        raise CellFileError(path, "extends", f"{parent!r} extends itself (directly or through others)")
    return _merge(_read_with_extends(base_path, seen + (path.resolve(),)), data, path, "")


def _merge(base, override, path: Path, key: str):
    """Deep merge: mappings by key, lists of named mappings by name, else the override wins."""
    if isinstance(base, dict) and isinstance(override, dict):
        out = dict(base)
        for k, v in override.items():
            out[k] = _merge(base[k], v, path, f"{key}.{k}" if key else k) if k in base else v
        return out
    named = lambda items: isinstance(items, list) and all(isinstance(i, dict) and "name" in i for i in items)
    if named(base) and named(override):
        out = [dict(i) for i in base]
        index = {item["name"]: n for n, item in enumerate(out)}
        for item in override:
            where = f"{key}[{item['name']}]"
            if "remove" in item:
                if item.get("remove") is not True or set(item) != {"name", "remove"}:
                    raise CellFileError(path, f"{where}.remove", "must be `true`, with `name` its only other key")
                if item["name"] not in index:
                    raise CellFileError(path, where, f"cannot remove {item['name']!r}: the extended file has no "
                                        f"such entry (entries: {list(index)})")
                del out[index.pop(item["name"])]
                index = {entry["name"]: n for n, entry in enumerate(out)}
            elif item["name"] in index:
                out[index[item["name"]]] = _merge(out[index[item["name"]]], item, path, where)
            else:
                out.append(item)
        return out
    return override


def rotation_matrix(pose: PoseSpec) -> np.ndarray:
    """Rotation of a pose spec, projected onto SO(3) (published values are rounded)."""
    if pose.rpy_deg is not None:
        return Rotation.from_euler("xyz", pose.rpy_deg, degrees=True).as_matrix()
    if pose.rotation is None:
        return np.eye(3)
    U, _, Vt = np.linalg.svd(np.asarray(pose.rotation, dtype=float))
    return U @ Vt


def transform(rotation: Optional[np.ndarray] = None, translation_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    X = np.eye(4)
    if rotation is not None:
        X[:3, :3] = rotation
    X[:3, 3] = translation_m
    return X


def pose_matrix(pose: PoseSpec) -> np.ndarray:
    return transform(rotation_matrix(pose), np.asarray(pose.translation_mm) * MM)


def _z_to(axis) -> np.ndarray:
    """A rotation taking +z onto the unit vector `axis`."""
    axis = np.asarray(axis, dtype=float)
    rotation, _ = Rotation.align_vectors([axis], [[0.0, 0.0, 1.0]])
    return rotation.as_matrix()


class _CellBuilder:
    """Resolves names and builds the frame tree, joints and shapes; errors name the file and the key."""

    def __init__(self, path: Path, spec: CellSpec):
        self.path, self.spec = path, spec
        self.frames: dict[str, Frame] = {}
        self.joints: list[Joint] = []
        self.groups: list[Group] = []
        self.shapes: list[Shape] = []
        self.link_parents: dict[str, str] = {}

    def fail(self, key: str, problem: str):
        raise CellFileError(self.path, key, problem)

    def add_frame(self, key: str, frame: Frame):
        if frame.name in self.frames or frame.name == WORLD:
            self.fail(key, f"frame {frame.name!r} is defined twice")
        self.frames[frame.name] = frame

    def build(self) -> Cell:
        for name, pose in self.spec.fixed_frames.items():
            parent = self.resolve(f"fixed_frames.{name}.parent", pose.parent, group=None)
            self.add_frame(f"fixed_frames.{name}", Frame(name, parent, frozen_array(pose_matrix(pose)), WORLD))
        for gi, group in enumerate(self.spec.groups):
            self.build_group(f"groups[{gi}]", group)
        for oi, shape in enumerate(self.spec.obstacles):
            key = f"obstacles[{oi}]"
            if shape.name is None:
                self.fail(f"{key}.name", "an obstacle needs a name")
            frame = self.resolve(f"{key}.frame", shape.frame or WORLD, group=None)
            self.add_shape(key, shape, f"obstacle.{shape.name}", frame, np.eye(4))
        names = {s.name for s in self.shapes} | {s.link for s in self.shapes}
        for ai, pair in enumerate(self.spec.allowed_collisions):
            for name in pair:
                if name not in names:
                    self.fail(f"allowed_collisions[{ai}]", f"unknown shape or link {name!r}")
        return Cell(
            name=self.spec.name,
            source=str(self.path),
            groups=tuple(self.groups),
            joints=tuple(self.joints),
            frame_specs=MappingProxyType(dict(self.frames)),
            shapes=tuple(self.shapes),
            link_parents=MappingProxyType(dict(self.link_parents)),
            allowed_collisions=tuple(tuple(p) for p in self.spec.allowed_collisions),
            settings=MappingProxyType(dict(self.spec.settings)),
            job_io=self.job_io(),
        )

    def job_io(self) -> JobIO:
        export, interpass = self.spec.export, self.spec.export.interpass
        return JobIO(export.section_comments, interpass.timer_s if interpass else None,
                     interpass.wait_input if interpass else None, export.scanner_output)

    def resolve(self, key: str, name: str, group: Optional[str]) -> str:
        """A frame name as written in the file -> its full name ('flange' in group R1 -> 'R1.flange')."""
        candidates = ([f"{group}.{name}"] if group else []) + [name]
        for candidate in candidates:
            if candidate == WORLD or candidate in self.frames:
                return candidate
        known = [n for n in self.frames if group is None or n.startswith(f"{group}.") or "." not in n]
        self.fail(key, f"unknown frame {name!r} (known here: {['world'] + known})")

    def build_group(self, key: str, g: GroupSpec):
        n = len(g.joints)
        start = len(self.joints)
        offsets = np.asarray(g.offsets_mm, dtype=float) * MM
        link_names = [link.name for link in g.links] or ["base"] + [f"link_{i}" for i in range(1, n + 1)]
        if len(set(link_names)) != len(link_names):
            self.fail(f"{key}.links", f"link names must be unique, got {link_names}")
        base = f"{g.name}.{link_names[0]}"
        parent = self.resolve(f"{key}.base.parent", g.base.parent, group=None)
        self.add_frame(f"{key}.base", Frame(base, parent, frozen_array(pose_matrix(g.base)), base))
        self.link_parents[base] = WORLD
        for i, joint in enumerate(g.joints):
            jkey = f"{key}.joints[{i}]"
            self.joints.append(
                Joint(
                    group=g.name,
                    name=joint.name,
                    index=start + i,
                    lower=np.radians(joint.lower_deg),
                    upper=np.radians(joint.upper_deg),
                    max_velocity=np.radians(joint.max_vel_deg_s),
                    max_acceleration=joint.max_acc_rad_s2,
                    pulses_per_deg=joint.pulses_per_deg,
                )
            )
            name = f"{g.name}.{link_names[i + 1]}"
            parent = base if i == 0 else f"{g.name}.{link_names[i]}"
            frame = Frame(name, parent, frozen_array(transform(None, offsets[i])), name, start + i, frozen_array(joint.axis))
            self.add_frame(jkey, frame)
            self.link_parents[name] = parent
        last = f"{g.name}.{link_names[n]}"
        flange = transform(None, offsets[n]) @ pose_matrix(g.flange)
        self.add_frame(f"{key}.flange", Frame(f"{g.name}.flange", last, frozen_array(flange), last))
        self.build_tools(key, g)

        home = np.radians(g.home_deg) if g.home_deg is not None else np.zeros(n)
        lower = np.array([j.lower for j in self.joints[start:]])
        upper = np.array([j.upper for j in self.joints[start:]])
        if np.any(home < lower) or np.any(home > upper):
            self.fail(f"{key}.home_deg", f"home {list(g.home_deg)} deg is outside the joint limits")
        self.groups.append(Group(g.name, g.model, g.role, start, start + n, frozen_array(home)))

        joint_points = np.concatenate([np.zeros((1, 3)), np.cumsum(offsets[:n], axis=0)])  # c_0 = base origin
        for li, link in enumerate(g.links):
            frame_name = f"{g.name}.{link.name}"
            origin = np.asarray(link.origin_mm) * MM if link.origin_mm is not None else joint_points[li]
            X_link = transform(None, origin - joint_points[li])  # URDF-style link frame in the joint frame
            for si, shape in enumerate(link.collision):
                skey = f"{key}.links[{li}].collision[{si}]"
                if shape.frame is not None:
                    frame, X_FS = self.resolve(f"{skey}.frame", shape.frame, g.name), np.eye(4)
                else:
                    frame, X_FS = frame_name, X_link
                self.add_shape(skey, shape, f"{g.name}.{shape.name or link.name}", frame, X_FS)
        for si, shape in enumerate(g.tool_collision):
            skey = f"{key}.tool_collision[{si}]"
            if shape.name is None:
                self.fail(f"{skey}.name", "a tool shape needs a name")
            frame = self.resolve(f"{skey}.frame", shape.frame or "flange", g.name)
            self.add_shape(skey, shape, f"{g.name}.{shape.name}", frame, np.eye(4))

    def build_tools(self, key: str, g: GroupSpec):
        pending = dict(g.tools)
        while pending:
            progressed = False
            for name, tool in list(pending.items()):
                local = f"{g.name}.{tool.parent}"
                if tool.parent in pending and local not in self.frames:
                    continue  # its parent tool comes first
                parent = self.resolve(f"{key}.tools.{name}.parent", tool.parent, g.name)
                link = self.frames[parent].link if parent != WORLD else WORLD
                frame = Frame(f"{g.name}.{name}", parent, frozen_array(pose_matrix(tool)), link, tool_number=tool.tool_number)
                self.add_frame(f"{key}.tools.{name}", frame)
                del pending[name]
                progressed = True
            if not progressed:
                self.fail(f"{key}.tools", f"tool frames refer to each other in a cycle: {sorted(pending)}")

    def add_shape(self, key: str, spec: ShapeSpec, name: str, frame: str, X_FS: np.ndarray):
        if any(s.name == name for s in self.shapes):
            self.fail(key, f"shape name {name!r} is used twice (give the shape a `name`)")
        kind = spec.kind
        if kind == "box":
            center, size = spec.box.center_and_size_mm()
            X_SG, dims = transform(None, center * MM), tuple(size * MM)
        elif kind == "sphere":
            X_SG, dims = transform(None, np.asarray(spec.sphere.center_mm) * MM), (spec.sphere.radius_mm * MM,)
        else:
            round_ = getattr(spec, kind)
            X_SG = transform(_z_to(round_.axis), np.asarray(round_.center_mm) * MM)
            dims = (round_.radius_mm * MM, round_.length_mm * MM)
        link = self.frames[frame].link if frame != WORLD else WORLD
        self.shapes.append(Shape(name, link, frame, kind, dims, frozen_array(X_FS @ X_SG)))
