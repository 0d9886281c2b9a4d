# solid block 50 x 10 mm, 12 mm tall, welded with 4 mm beads 0.7 bead widths apart: a contour loop and a centre bead per layer; ER4043 at 100 ipm, step-wise (every bead welded and scanned).
name: thick_wall_er4043
part: ../parts/thick_wall.yaml
mode: stepwise
process:
  scan_speed_mm_s: 10
  scan_standoff_mm: 95
planning:
  path_spacing_mm: 2.0
simulation:
  scenario: aluminium
