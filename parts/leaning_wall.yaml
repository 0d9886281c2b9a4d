# straight wall 50 x 4 mm, 30 mm tall, leaning 30 deg from vertical, sliced along its lean: planar layers
# normal to the wall's axis (planar.build_axis), each bead square on the one below; the positioner tilts
# the axis up.
# Mesh: meshes.wall_mesh(length=0.050, height=0.030, lean_deg=30.0) (python tests/meshes.py parts).
name: leaning_wall
description: straight wall 50 x 4 mm, 30 mm tall, leaning 30 deg from vertical (planar layers normal to its axis)
mesh: leaning_wall.stl
mesh_units: mm
material: ER4043
feed_ipm: 100
layer_height_mm: 2.34
base_layers: 1
bead_width_mm: 4.0
slicing: planar
planar:
  build_axis: [0, 0.5, 0.8660254]   # the wall's axis: 30 deg from vertical towards +y (file frame)
point_spacing_mm: 1.0
max_bead_offset_ratio: 0.5   # a bead may sit at most half a bead width off the one below
mode: stepwise
placement:
  yaw_deg: null
  offset_mm: [0, 0]
