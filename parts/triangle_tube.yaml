# triangular tube (the outside's incircle 40 mm across), 4 mm wall, 12 mm tall: its 120 deg
# corners welded stop-turn-go (stop_turn_deg), planar layers.
# Mesh: meshes.polygon_tube_mesh(3, width=0.040, wall=0.004, height=0.012) (python tests/meshes.py parts).
name: triangle_tube
description: triangular tube, 4 mm wall, 12 mm tall, 120 deg corners welded stop-turn-go, planar layers
mesh: triangle_tube.stl
mesh_units: mm
material: ER4043
feed_ipm: 100
layer_height_mm: 2.34
base_layers: 1
bead_width_mm: 4.0
slicing: planar
point_spacing_mm: 1.0
corner_deviation_ratio: 0.25   # corners up to stop_turn_deg are blended within a quarter bead width
stop_turn_deg: 100             # sharper ones (the 120 deg tips) end one pass and start the next
mode: stepwise
placement:
  yaw_deg: null
  offset_mm: [0, 0]
