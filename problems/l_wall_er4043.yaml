# L-shaped open wall, legs 60 and 50 mm, 4 mm thick, 30 mm tall, a sharp 90 deg corner, planar layers: ER4043 at 100 ipm, step-wise scan-n-print.
name: l_wall_er4043
part: ../parts/l_wall.yaml
mode: stepwise
process:
  scan_speed_mm_s: 10
  scan_standoff_mm: 95
planning:
  path_spacing_mm: 2.0
simulation:
  scenario: aluminium
