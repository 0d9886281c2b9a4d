# straight wall 50 x 4 mm, 30 mm tall, leaning 30 deg from vertical, sliced along its axis (planar.build_axis in the part): the positioner tilts each layer's build direction up; ER4043 at 100 ipm, step-wise.
name: leaning_wall_er4043
part: ../parts/leaning_wall.yaml
mode: stepwise
process:
  scan_speed_mm_s: 10
  scan_standoff_mm: 95
planning:
  path_spacing_mm: 2.0
simulation:
  scenario: aluminium
