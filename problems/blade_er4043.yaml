# A generic fan-blade-like part: twisted, cambered thin wall with a sloped top; non-planar layers. ER4043 at
# 100 ipm, 2.34 mm nominal layer height (the scan speed of the paper's blade case: 5 mm/s).
name: blade_er4043
part: ../parts/blade.yaml
mode: stepwise
process:
  scan_speed_mm_s: 5
planning:
  path_spacing_mm: 2.0
simulation:
  scenario: aluminium   # problems/scenarios/aluminium.yaml (ER4043)
