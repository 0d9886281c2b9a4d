# Stress variant: the paper's wall placed 110 mm off the plate centre (its end 142.5 mm out on the 150 mm
# plate). It plans: the closest approach of the arms is ~4 mm and the smallest joint-limit margin 62 deg
# (R2.T worked at its 2 deg limit margin before scans chose the half turn of their laser line; 2026-12-18).
# (Placed 130 mm out along -y instead, layer 16's move collides: R1 vs R2.)
name: wall_reach_limit
part: ../parts/wall.yaml
mode: stepwise
process:
  scan_speed_mm_s: 10
  scan_standoff_mm: 95
planning:
  path_spacing_mm: 2.0
placement:
  yaw_deg: null
  offset_mm: [110, 0]
simulation:
  scenario: aluminium
