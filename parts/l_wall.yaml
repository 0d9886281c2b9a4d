# L-shaped open wall, legs 60 and 50 mm, 4 mm thick, 30 mm tall, a sharp 90 deg corner, planar layers.
# Mesh: meshes.polyline_wall_mesh([[-0.03, -0.02], [0.03, -0.02], [0.03, 0.03]], thickness=0.004, height=0.030) (python tests/meshes.py parts).
name: l_wall
description: L-shaped open wall, legs 60 and 50 mm, 4 mm thick, 30 mm tall, a sharp 90 deg corner, planar layers
mesh: l_wall.stl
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
