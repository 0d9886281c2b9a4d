# Stress variant: the fan blade with a 45 deg twist (20 deg in blade_er4043), non-planar layers of ER4043 at
# 100 ipm; the scan speed of the paper's blade case (5 mm/s).
name: blade_twist
part: ../parts/blade_twist.yaml
mode: stepwise
process:
  scan_speed_mm_s: 5
planning:
  path_spacing_mm: 2.0
simulation:
  scenario: aluminium
