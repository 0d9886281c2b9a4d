# hexagonal tube 50 mm across the flats, 4 mm wall, 20 mm tall, sharp corners, planar layers.
# Mesh: meshes.polygon_tube_mesh(6, width=0.050, wall=0.004, height=0.020) (python tests/meshes.py parts).
name: hex_tube
description: hexagonal tube 50 mm across the flats, 4 mm wall, 20 mm tall, sharp corners, planar layers
mesh: hex_tube.stl
mesh_units: mm
material: ER4043
feed_ipm: 100
layer_height_mm: 2.34
base_layers: 1
bead_width_mm: 4.0
slicing: planar
point_spacing_mm: 1.0
corner_deviation_ratio: 0.25   # a blended corner stays within a quarter bead width of the sharp one
mode: stepwise
placement:
  yaw_deg: null
  offset_mm: [0, 0]
