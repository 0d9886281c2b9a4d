# The reference testbed without its scanning robot: R1 (MA2010 with the torch) and S1 (D500B) only, a
# weld-only cell. It plans the welds (move, approach, weld, retract, park) and exports open-loop jobs; what
# needs a scanner (`waamopt simulate`, `waamopt update`, closed-loop benchmark strategies) refuses it.
# Everything else (kinematics, limits, tools, obstacles) comes from the reference cell file.
extends: rpi_testbed.yaml
name: rpi_testbed_weld_only
description: >-
  MA2010 welding robot (R1) with torch and D500B tilt/rotate positioner (S1) with build plate; no scanning
  robot. World = R1 robot frame, z up, gravity -z.

groups:
  - {name: R2, remove: true}   # the MA1440 with the laser scanner, its links and its tool shapes

# The reference cell's pairs that may touch, without R2's (a list of pairs replaces the extended one).
allowed_collisions:
  - [R1.link_4, R1.link_6]
