# The paper's wall: 65 mm long, 4 mm thick, ER4043 aluminium at 100 ipm, step-wise scan-n-print.
name: wall_er4043
part: ../parts/wall.yaml
mode: stepwise
process:
  scan_speed_mm_s: 10
  scan_standoff_mm: 95
planning:
  path_spacing_mm: 2.0
simulation:
  scenario: aluminium   # problems/scenarios/aluminium.yaml (ER4043)
