# The cylinder printed step-wise: the same tube (r = 35 mm, ER4043 at 160 ipm, 1.8 mm layers) as closed
# planar loops, one scan per layer, to compare with the continuous helix of cylinder.yaml.
name: cylinder_stepwise
description: thin tube, centre-line radius 35 mm, wall 4 mm, 50 mm tall, closed planar layers (step-wise)
mesh: cylinder.stl
mesh_units: mm
material: ER4043
feed_ipm: 160
layer_height_mm: 1.8
base_layers: 2
bead_width_mm: 4.0
slicing: planar
planar:
  seam_angle_deg: 0
point_spacing_mm: 1.0
mode: stepwise
placement:
  yaw_deg: null
  offset_mm: [0, 0]
