# The paper's wall (as wall_er4043) on the weld-only cell: R1 and S1, no scanning robot. It plans the welds
# and exports open-loop jobs; closed-loop runs need a scanner and refuse it (the benchmark runs it plan-only
# or open loop).
name: wall_er4043_weld_only
part: ../parts/wall.yaml
cell: ../cell/rpi_testbed_weld_only.yaml
mode: stepwise
planning:
  path_spacing_mm: 2.0
simulation:
  scenario: aluminium   # problems/scenarios/aluminium.yaml (ER4043): the simulated plant of open-loop runs
