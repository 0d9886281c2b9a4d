# The cylinder of cylinder_er4043 (ER4043 at 160 ipm, 1.8 mm layers) printed step-wise: closed planar loops,
# one scan after each, to compare with the continuous helix. The multi-turn cell: the table turns the loops.
name: cylinder_er4043_stepwise
part: ../parts/cylinder_stepwise.yaml
cell: ../cell/rpi_testbed_multiturn.yaml
mode: stepwise
process:
  scan_standoff_mm: 95
planning:
  path_spacing_mm: 2.0
simulation:
  scenario: aluminium
