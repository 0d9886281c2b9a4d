# A 30 mm funnel with a 30 deg overhang (parts/funnel.yaml: ER4043 at 100 ipm, closed planar loops growing
# outwards), step-wise on the multi-turn cell: the table turns the loops. The planning-scale benchmark.
name: funnel_er4043
part: ../parts/funnel.yaml
cell: ../cell/rpi_testbed_multiturn.yaml
mode: stepwise
process:
  scan_standoff_mm: 95
planning:
  path_spacing_mm: 2.0
simulation:
  scenario: aluminium
