# The paper's steel wall: the same 65 x 4 x 52 mm wall in ER70S-6 mild steel at 200 ipm, 1.35 mm layers
# (the deposition model gives 7 mm/s for 1.35 mm at 200 ipm, as in the paper).
name: wall_er70s6
description: straight thin wall, 65 x 4 x 52 mm, ER70S-6 steel, planar layers (scan-n-print steel wall case)
mesh: wall.stl
mesh_units: mm
material: ER70S-6
feed_ipm: 200
layer_height_mm: 1.35
base_layers: 2
bead_width_mm: 4.0
slicing: planar
point_spacing_mm: 1.0
mode: stepwise
placement:
  yaw_deg: null
  offset_mm: [0, 0]
