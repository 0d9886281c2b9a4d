# two parallel walls 50 x 4 mm, 20 mm tall, 30 mm apart on one plate: two regions per layer: each layer welds and scans one wall, then the other (shortest travel); ER4043 at 100 ipm.
name: two_walls_er4043
part: ../parts/two_walls.yaml
mode: stepwise
process:
  scan_speed_mm_s: 10
  scan_standoff_mm: 95
planning:
  path_spacing_mm: 2.0
simulation:
  scenario: aluminium
