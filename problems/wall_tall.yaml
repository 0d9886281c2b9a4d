# Stress variant: a 120 mm tall wall (51 layers of ER4043 at 100 ipm): the scanner at 95 mm standoff and
# the torch work high above the plate, next to the part built so far.
name: wall_tall
part: ../parts/wall_tall.yaml
mode: stepwise
process:
  scan_speed_mm_s: 10
  scan_standoff_mm: 95
planning:
  path_spacing_mm: 2.0
simulation:
  scenario: aluminium
