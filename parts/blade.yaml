# A generic fan blade: cambered centre line (80 mm chord), one bead thick, 20 deg twist, sloped top edge
# (36 mm at one end of the chord, 58 mm at the other), so the layers above the base fan out (non-planar).
name: blade
description: twisted cambered thin blade with a sloped tip, non-planar (fan) layers
mesh: blade.stl
mesh_units: mm
material: ER4043
feed_ipm: 100
layer_height_mm: 2.34
base_layers: 2
bead_width_mm: 4.0
slicing: nonplanar
nonplanar:
  top_face_max_angle_deg: 60   # faces within 60 deg of +z form the top face the last layer follows
  seam_angle_deg: 0
point_spacing_mm: 1.0
mode: stepwise
placement:
  yaw_deg: null        # automatic: chord along +x, tall end towards +x
  offset_mm: [0, 0]
