# hexagonal tube 50 mm across the flats, 4 mm wall, 20 mm tall, sharp corners, planar layers: ER4043 at 100 ipm, step-wise scan-n-print.
name: hex_tube_er4043
part: ../parts/hex_tube.yaml
mode: stepwise
process:
  scan_speed_mm_s: 10
  scan_standoff_mm: 95
planning:
  path_spacing_mm: 2.0
simulation:
  scenario: aluminium
