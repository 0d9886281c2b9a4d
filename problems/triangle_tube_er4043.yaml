# triangular tube, 4 mm wall, 12 mm tall, its 120 deg corners welded stop-turn-go (three passes a level, each
# side a region): ER4043 at 100 ipm, step-wise scan-n-print.
name: triangle_tube_er4043
part: ../parts/triangle_tube.yaml
mode: stepwise
process:
  scan_speed_mm_s: 10
  scan_standoff_mm: 95
planning:
  path_spacing_mm: 2.0
simulation:
  scenario: aluminium
