# The paper's continuous-mode case: a thin tube r = 35 mm as one helix, ER4043 at 160 ipm, 1.8 mm per turn.
# Needs the positioner's rotate axis configured multi-turn (the part turns under the torch).
name: cylinder_er4043
part: ../parts/cylinder.yaml
cell: ../cell/rpi_testbed_multiturn.yaml
mode: continuous
process:
  scan_standoff_mm: 95
planning:
  path_spacing_mm: 2.0
simulation:
  scenario: aluminium   # problems/scenarios/aluminium.yaml (ER4043)
