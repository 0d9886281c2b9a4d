# A benchmark variant: the paper's wall, 120 mm tall instead of 52 (51 layers of ER4043 at 100 ipm), so the
# scanner at its 95 mm standoff and the torch work high above the positioner and close to the part built so far.
name: wall_tall
description: straight thin wall, 65 x 4 x 120 mm, planar layers (tall, the scanner and torch near the part)
mesh: wall_tall.stl
mesh_units: mm
material: ER4043
feed_ipm: 100
layer_height_mm: 2.34
base_layers: 2
bead_width_mm: 4.0
slicing: planar
point_spacing_mm: 1.0
mode: stepwise
placement:
  yaw_deg: null
  offset_mm: [0, 0]
