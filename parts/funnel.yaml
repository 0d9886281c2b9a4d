# A funnel: a thin conical tube whose wall leans outwards 30 deg from vertical (an overhang), 30 mm tall,
# centre-line radius 25 mm at the plate, ER4043 at 100 ipm, closed planar loops (step-wise). The planning
# scale benchmark: its loops grow every layer, so they never merge into one box per column.
name: funnel
description: conical thin tube, centre-line radius 25 mm at the bottom, wall 4 mm, 30 mm tall, 30 deg overhang, planar loops (step-wise)
mesh: funnel.stl
mesh_units: mm
material: ER4043
feed_ipm: 100
layer_height_mm: 2.34
base_layers: 2
bead_width_mm: 4.0
slicing: planar
planar:
  seam_angle_deg: 0
point_spacing_mm: 1.0
mode: stepwise
placement:
  yaw_deg: null        # a tube has no principal axis: kept as modelled
  offset_mm: [0, 0]
