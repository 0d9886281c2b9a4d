# The paper's continuous-mode case: a thin tube r = 35 mm printed as one helix at 160 ipm, 1.8 mm per turn.
name: cylinder
description: thin tube, centre-line radius 35 mm, wall 4 mm, 50 mm tall, helical path (continuous mode)
mesh: cylinder.stl
mesh_units: mm
material: ER4043
feed_ipm: 160
layer_height_mm: 1.8
base_layers: 2
bead_width_mm: 4.0
slicing: helical
helical:
  seam_angle_deg: 0    # base loops and the helix start at +x of the part frame
point_spacing_mm: 1.0
mode: continuous
placement:
  yaw_deg: null        # a tube has no principal axis: kept as modelled
  offset_mm: [0, 0]
