"""The cell as a Drake MultibodyPlant + SceneGraph, built from the same frame tree as the numpy/CasADi FK.

Joint frames become rigid bodies on revolute joints, fixed frames become FixedOffsetFrames, shapes become
proximity geometry (on the world body: anchored). Adjacent links and the cell's allowed pairs are filtered.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import WORLD, Cell, Shape


@dataclass(frozen=True, eq=False)
class DrakeCell:
    """A built diagram with its plant, scene graph, one Drake frame per cell frame, and geometry names."""

    cell: Cell
    diagram: object
    plant: object
    scene_graph: object
    frames: dict          # cell frame name -> pydrake Frame
    drake_index: np.ndarray  # drake position index of each cell joint
    geometry_names: dict  # GeometryId -> shape name
    geometry_links: dict  # GeometryId -> link name

    def to_drake_positions(self, q: np.ndarray) -> np.ndarray:
        q_drake = np.empty(len(self.drake_index))
        q_drake[self.drake_index] = q
        return q_drake


def drake_shape(shape: Shape):
    from pydrake.geometry import Box, Capsule, Cylinder, Sphere

    make = {"box": Box, "cylinder": Cylinder, "capsule": Capsule, "sphere": Sphere}[shape.kind]
    return make(*shape.size)


def build_drake_cell(cell: Cell) -> DrakeCell:
    from pydrake.geometry import CollisionFilterDeclaration, GeometrySet, ProximityProperties
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.multibody.tree import FixedOffsetFrame, RevoluteJoint, SpatialInertia, UnitInertia
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
    instances = {g.name: plant.AddModelInstance(g.name) for g in cell.groups}
    joint_group = {j.index: j.group for j in cell.joints}
    frames = {WORLD: plant.world_frame()}
    joints = {}
    inertia = SpatialInertia(1.0, np.zeros(3), UnitInertia.SolidSphere(0.1))
    for name, spec in cell.frame_specs.items():
        parent = frames[spec.parent]
        X_PF = RigidTransform(spec.X_PF)
        if spec.joint is None:
            frames[name] = plant.AddFrame(FixedOffsetFrame(name, parent, X_PF))
            continue
        instance = instances[joint_group[spec.joint]]
        body = plant.AddRigidBody(name, instance, inertia)
        on_parent = plant.AddFrame(FixedOffsetFrame(f"{name}.joint_frame", parent, X_PF))
        joint = plant.AddJoint(RevoluteJoint(f"{name}.joint", on_parent, body.body_frame(), spec.axis))
        joint.set_position_limits([cell.joints[spec.joint].lower], [cell.joints[spec.joint].upper])
        joints[spec.joint] = joint
        frames[name] = body.body_frame()

    names, links, ids_by_link = {}, {}, {}
    for shape in cell.shapes:
        frame = frames[shape.frame]
        X_BG = frame.GetFixedPoseInBodyFrame().GetAsMatrix4() @ shape.X_FG
        gid = plant.RegisterCollisionGeometry(
            frame.body(), RigidTransform(X_BG), drake_shape(shape), shape.name, ProximityProperties()
        )
        names[gid], links[gid] = shape.name, shape.link
        ids_by_link.setdefault(shape.link, []).append(gid)
    plant.Finalize()

    # Adjacent links (by link); allowed pairs (by shape name, else by link name).
    manager = scene_graph.collision_filter_manager()
    ids_by_name = {n: [g] for g, n in names.items()}
    pairs = [(ids_by_link[a], ids_by_link.get(p, [])) for a, p in cell.link_parents.items() if p != WORLD and a in ids_by_link]
    pairs += [tuple(ids_by_name.get(n) or ids_by_link[n] for n in pair) for pair in cell.allowed_collisions]
    for ga, gb in pairs:
        if ga and gb:
            manager.Apply(CollisionFilterDeclaration().ExcludeBetween(GeometrySet(ga), GeometrySet(gb)))

    diagram = builder.Build()
    drake_index = np.array([joints[j.index].position_start() for j in cell.joints], dtype=int)
    return DrakeCell(cell, diagram, plant, scene_graph, frames, drake_index, names, links)
