# solid block 50 x 10 mm, 12 mm tall, welded with 4 mm beads 0.7 bead widths apart: a contour loop and a centre bead per layer.
# Mesh: meshes.wall_mesh(length=0.050, thickness=0.010, height=0.012) (python tests/meshes.py parts).
name: thick_wall
description: "solid block 50 x 10 mm, 12 mm tall, welded with 4 mm beads 0.7 bead widths apart: a contour loop and a centre bead per layer"
mesh: thick_wall.stl
mesh_units: mm
material: ER4043
feed_ipm: 100
layer_height_mm: 2.34
base_layers: 1
bead_width_mm: 4.0
stepover_ratio: 0.7   # bead centres 0.7 bead widths apart in a section wider than 1.5 beads
slicing: planar
point_spacing_mm: 1.0
mode: stepwise
placement:
  yaw_deg: null
  offset_mm: [0, 0]
