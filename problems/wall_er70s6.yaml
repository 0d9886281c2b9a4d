# The paper's steel wall: 65 mm long, 4 mm thick, ER70S-6 at 200 ipm, 7 mm/s for 1.35 mm layers, step-wise.
name: wall_er70s6
part: ../parts/wall_er70s6.yaml
mode: stepwise
process:
  scan_speed_mm_s: 10
  scan_standoff_mm: 95
planning:
  path_spacing_mm: 2.0
simulation:
  scenario: steel   # problems/scenarios/steel.yaml (ER70S-6)
