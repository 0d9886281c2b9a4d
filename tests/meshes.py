"""Parametric meshes (trimesh, metres) of the three test parts: a straight wall, a fan blade, a thin tube
(and the benchmark's variants of them).

They stand on z = 0 with their footprint roughly centred at the origin and are closed solids (`is_volume`).
`write_bundled_meshes(directory)` writes the bundled parts/*.stl (in millimetres, as the part specs say);
``python tests/meshes.py parts`` regenerates them.
"""

from __future__ import annotations

import functools
import math
import sys
from pathlib import Path

import numpy as np
import shapely
import trimesh


def wall_mesh(length: float = 0.065, thickness: float = 0.004, height: float = 0.052, lean_deg: float = 0.0) -> trimesh.Trimesh:
    """A straight wall along x (m), base centred at the origin; `lean_deg` shears it towards +y as it rises."""
    mesh = trimesh.creation.box(extents=(length, thickness, height))
    mesh.apply_translation((0.0, 0.0, height / 2))
    if lean_deg:
        shear = np.eye(4)
        shear[1, 2] = math.tan(math.radians(lean_deg))
        mesh.apply_transform(shear)
    return mesh


def tube_mesh(radius: float = 0.035, wall: float = 0.004, height: float = 0.050, sections: int = 256) -> trimesh.Trimesh:
    """A thin vertical tube (m): `radius` is the centre-line radius of the wall, axis = z through the origin."""
    mesh = trimesh.creation.annulus(r_min=radius - wall / 2, r_max=radius + wall / 2, height=height, sections=sections)
    mesh.apply_translation((0.0, 0.0, height / 2))
    return mesh


def prism_mesh(outline, height: float) -> trimesh.Trimesh:
    """A vertical prism (m) of a shapely (multi)polygon `outline` (m, xy) from z = 0 to `height`."""
    polygons = list(getattr(outline, "geoms", [outline]))
    return trimesh.util.concatenate([trimesh.creation.extrude_polygon(p, height) for p in polygons])


def polygon_tube_mesh(sides: int = 4, width: float = 0.040, wall: float = 0.003, height: float = 0.020,
                      star_depth: float = 0.0) -> trimesh.Trimesh:
    """A tube (m) with a regular polygon of `sides` sides as its outline: `width` across the flats of the
    outside (a square tube 40 x 40 with sides = 4), `wall` thick, sharp corners; star_depth > 0 makes a star
    of 2 * sides points (the inner points at star_depth of the outer radius)."""
    outer = width / 2 / math.cos(math.pi / sides)  # corner radius of the outside
    if star_depth:
        angles = np.arange(2 * sides) * math.pi / sides
        radii = np.where(np.arange(2 * sides) % 2, outer * star_depth, outer)
    else:
        angles = np.arange(sides) * 2 * math.pi / sides + math.pi / sides
        radii = np.full(sides, outer)
    shape = shapely.Polygon(np.column_stack([radii * np.cos(angles), radii * np.sin(angles)]))
    ring = shape.difference(shape.buffer(-wall, join_style="mitre", mitre_limit=10.0))
    return prism_mesh(ring, height)


def polyline_wall_mesh(points_xy, thickness: float = 0.004, height: float = 0.030) -> trimesh.Trimesh:
    """A wall (m) of `thickness` along an open polyline (xy, m) with sharp (mitred) corners and square ends
    (an L, a zigzag)."""
    line = shapely.LineString(np.asarray(points_xy, dtype=float))
    return prism_mesh(line.buffer(thickness / 2, cap_style="flat", join_style="mitre", mitre_limit=10.0), height)


def walls_mesh(count: int = 2, length: float = 0.050, thickness: float = 0.004, height: float = 0.020,
               gap: float = 0.030) -> trimesh.Trimesh:
    """`count` parallel straight walls along x (m), `gap` apart (centre to centre) along y, centred at the
    origin: a part of several regions per layer."""
    walls = []
    for i in range(count):
        wall = wall_mesh(length, thickness, height)
        wall.apply_translation((0.0, (i - (count - 1) / 2) * gap, 0.0))
        walls.append(wall)
    return trimesh.util.concatenate(walls)


def blade_mesh(
    chord: float = 0.080,
    thickness: float = 0.004,
    height_short: float = 0.036,
    height_tall: float = 0.058,
    camber: float = 0.008,
    twist_deg: float = 20.0,
    n_chord: int = 81,
    n_span: int = 30,
) -> trimesh.Trimesh:
    """A fan-blade-like thin wall (m): a cambered (parabolic) centre line of the given chord along x, offset by
    +-thickness/2 along its normal, swept up to a sloped top edge (height_short at the x = -chord/2 end,
    height_tall at the +chord/2 end), twisted about the vertical axis through the origin by
    twist_deg * z / height_tall (so twist_deg at the tallest tip)."""
    u = np.linspace(0.0, 1.0, n_chord)
    x = (u - 0.5) * chord
    y = 4 * camber * u * (1 - u) - 2 * camber / 3  # mean of the camber line at y = 0
    dy_dx = 4 * camber * (1 - 2 * u) / chord
    normal = np.column_stack([-dy_dx, np.ones_like(u)]) / np.hypot(dy_dx, 1.0)[:, None]
    top = height_short + (height_tall - height_short) * u
    h = np.linspace(0.0, 1.0, n_span)
    grid = np.empty((n_chord, 2, n_span, 3))
    for j, side in enumerate((-0.5, 0.5)):
        xy = np.column_stack([x, y]) + side * thickness * normal
        z = top[:, None] * h[None, :]  # (n_chord, n_span)
        angle = math.radians(twist_deg) * z / height_tall
        c, s = np.cos(angle), np.sin(angle)
        grid[:, j, :, 0] = c * xy[:, :1] - s * xy[:, 1:]
        grid[:, j, :, 1] = s * xy[:, :1] + c * xy[:, 1:]
        grid[:, j, :, 2] = z
    return _grid_solid(grid)


def _grid_solid(grid: np.ndarray) -> trimesh.Trimesh:
    """The closed surface of a deformed box sampled as grid[i, j, k] (n_i, 2, n_k, 3): all six faces."""
    ni, nj, nk, _ = grid.shape
    index = np.arange(ni * nj * nk).reshape(ni, nj, nk)
    quads = []

    def sheet(idx: np.ndarray, flip: bool):
        a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
        q = np.stack([a, b, c, d], axis=-1).reshape(-1, 4)
        quads.append(q[:, ::-1] if flip else q)

    # outward for a right-handed (i, j, k) -> (x, y, z) map: the first sheet of each pair faces -axis
    sheet(index[:, 0, :], False)
    sheet(index[:, -1, :], True)
    sheet(index[:, :, 0], True)
    sheet(index[:, :, -1], False)
    sheet(index[0, :, :], True)
    sheet(index[-1, :, :], False)
    q = np.vstack(quads)
    faces = np.vstack([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    mesh = trimesh.Trimesh(grid.reshape(-1, 3), faces, process=True)
    if mesh.volume < 0:  # the map reverses orientation: turn every face
        mesh.invert()
    return mesh


BUNDLED = {
    "wall": wall_mesh,
    "blade": blade_mesh,
    "cylinder": tube_mesh,
    # variants of the benchmark suite that stress the planners (problems/wall_tall.yaml, blade_twist.yaml)
    "wall_tall": functools.partial(wall_mesh, height=0.120),
    "blade_twist": functools.partial(blade_mesh, twist_deg=45.0),
    # parts with sharp corners (problems/*_tube_er4043.yaml, l_wall_er4043.yaml)
    "square_tube": functools.partial(polygon_tube_mesh, 4, width=0.040, wall=0.004, height=0.020),
    "hex_tube": functools.partial(polygon_tube_mesh, 6, width=0.050, wall=0.004, height=0.020),
    "star_tube": functools.partial(polygon_tube_mesh, 5, width=0.070, wall=0.004, height=0.020, star_depth=0.6),
    "triangle_tube": functools.partial(polygon_tube_mesh, 3, width=0.040, wall=0.004, height=0.012),
    "two_walls": walls_mesh,
    "thick_wall": functools.partial(wall_mesh, length=0.050, thickness=0.010, height=0.012),
    "leaning_wall": functools.partial(wall_mesh, length=0.050, height=0.030, lean_deg=30.0),
    "l_wall": functools.partial(polyline_wall_mesh, [[-0.03, -0.02], [0.03, -0.02], [0.03, 0.03]], thickness=0.004,
                                height=0.030),
}


def write_bundled_meshes(directory) -> list[Path]:
    """Write the bundled parts/*.stl (binary STL, millimetres): wall, blade, cylinder with default parameters
    and the benchmark variants (a 120 mm wall, a blade twisted by 45 deg)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for name, make in BUNDLED.items():
        mesh = make()
        mesh.apply_scale(1000.0)
        path = directory / f"{name}.stl"
        mesh.export(path, file_type="stl")
        written.append(path)
    return written


def funnel_mesh(radius: float = 0.025, wall: float = 0.004, height: float = 0.030, overhang_deg: float = 30.0,
                sections: int = 256) -> trimesh.Trimesh:
    """A thin conical tube (m) whose wall leans outwards by `overhang_deg` from vertical: `radius` is the
    wall's centre-line radius at z = 0, growing by tan(overhang_deg) per metre of height; `wall` is the
    horizontal wall thickness (what a planar slice cuts). Axis = z through the origin. The tube of
    `tube_mesh` with every vertex moved radially by z tan(overhang_deg): the side faces stay on the cones."""
    mesh = tube_mesh(radius=radius, wall=wall, height=height, sections=sections)
    v = mesh.vertices.copy()
    r = np.hypot(v[:, 0], v[:, 1])
    grow = 1.0 + v[:, 2] * math.tan(math.radians(overhang_deg)) / r
    v[:, :2] *= grow[:, None]
    return trimesh.Trimesh(v, mesh.faces, process=True)


BUNDLED["funnel"] = funnel_mesh  # parts/funnel.yaml: 30 mm tall, 30 deg overhang (the planning-scale benchmark)


# ----- shapes the loop benchmark checks beyond the bundled parts (benchmarks/bench_loop.py) ---------------------


def rect_tube_mesh(width: float = 0.040, depth: float = 0.030, wall: float = 0.003, height: float = 0.014) -> trimesh.Trimesh:
    """A rectangular tube (m), `width` x `depth` outside, `wall` thick, sharp corners, centred at the origin."""
    outer = shapely.box(-width / 2, -depth / 2, width / 2, depth / 2)
    return prism_mesh(outer.difference(outer.buffer(-wall, join_style="mitre", mitre_limit=10.0)), height)


def branched_wall_mesh(bar: float = 0.050, stem: float = 0.030, thickness: float = 0.004,
                       height: float = 0.014) -> trimesh.Trimesh:
    """A T-shaped wall (m): a bar `bar` long along x and a stem `stem` long along -y from its middle, both
    `thickness` thick (a section that branches)."""
    t = thickness / 2
    return prism_mesh(shapely.box(-bar / 2, -t, bar / 2, t).union(shapely.box(-t, -stem, t, 0.0)), height)


def vase_mesh(radius: float = 0.022, wall: float = 0.004, height: float = 0.016, bulge: float = 0.004,
              sections: int = 256) -> trimesh.Trimesh:
    """A thin wall of revolution (m) whose centre-line radius swells from `radius` at the plate and the top to
    `radius` + `bulge` half way up (a vase): every vertex of `tube_mesh` moved radially."""
    mesh = tube_mesh(radius=radius, wall=wall, height=height, sections=sections)
    v = mesh.vertices.copy()
    r = np.hypot(v[:, 0], v[:, 1])
    v[:, :2] *= (1.0 + bulge * np.sin(np.pi * v[:, 2] / height) / r)[:, None]
    return trimesh.Trimesh(v, mesh.faces, process=True)


if __name__ == "__main__":
    for written_path in write_bundled_meshes(sys.argv[1] if len(sys.argv) > 1 else "parts"):
        print(written_path)
