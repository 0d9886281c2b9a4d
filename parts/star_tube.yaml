# five-pointed star tube (inner points at 0.6 of the outer radius), 4 mm wall, 20 mm tall, planar layers.
# Mesh: meshes.polygon_tube_mesh(5, width=0.070, wall=0.004, height=0.020, star_depth=0.6) (python tests/meshes.py parts).
name: star_tube
description: five-pointed star tube (inner points at 0.6 of the outer radius), 4 mm wall, 20 mm tall, planar layers
mesh: star_tube.stl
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
