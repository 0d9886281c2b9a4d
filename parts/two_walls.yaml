# two parallel walls 50 x 4 mm, 20 mm tall, 30 mm apart on one plate: two regions per layer.
# Mesh: meshes.walls_mesh(2) (python tests/meshes.py parts).
name: two_walls
description: "two parallel walls 50 x 4 mm, 20 mm tall, 30 mm apart on one plate, two regions per layer"
mesh: two_walls.stl
mesh_units: mm
material: ER4043
feed_ipm: 100
layer_height_mm: 2.34
base_layers: 1
bead_width_mm: 4.0
slicing: planar
point_spacing_mm: 1.0
mode: stepwise
placement:
  yaw_deg: null
  offset_mm: [0, 0]
