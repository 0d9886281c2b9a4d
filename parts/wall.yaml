# The paper's test wall: 65 mm long, 4 mm thick, 52 mm tall; aluminium, open-loop baseline 100 ipm at 5 mm/s.
name: wall
description: straight thin wall, 65 x 4 x 52 mm, planar layers (scan-n-print wall case)
mesh: wall.stl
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
  yaw_deg: null        # automatic: the wall's long axis along +x of the positioner TCP frame
  offset_mm: [0, 0]
