# waamopt cell file: the reference scan-n-print testbed (RPI), one Yaskawa DX200 controller.
#
# Units are in the keys: *_mm millimetres, *_deg degrees, *_deg_s deg/s, *_rad_s2 rad/s^2.
# Kinematics are products of exponentials: for a group with base pose X_WB,
#   X_W,flange(q) = X_WB * Trans(P0) * prod_i( Rot(h_i, q_i) * Trans(P_i) ) * X_flange
# with every axis h_i and offset P_i expressed in the group's base frame at q = 0.
# Joint signs follow the controller's pulse counts (not the teach pendant's degree display).
# Poses: `rotation` (3x3, rows) or `rpy_deg` (roll, pitch, yaw about fixed x, y, z), plus `translation_mm`.
# Frames are named `GROUP.name`; `parent` is a frame of the same group or a fixed frame of the cell.
#
# Collision geometry: each link lists primitives in the URDF-style link frame, whose origin is `origin_mm`
# (in the base frame at q = 0) and whose axes are parallel to the base frame at q = 0. Boxes are the
# bounding boxes of the manufacturer's collision meshes (reference: shared/reference/cell.md).

name: rpi_scan_n_print_testbed
description: >-
  MA2010 welding robot (R1) with torch, MA1440 scanning robot (R2) with laser line scanner, D500B
  tilt/rotate positioner (S1) with build plate. World = R1 robot frame, z up, gravity -z.

settings:
  speed_unit: mm/s           # unit of MOVL V= on this controller
  arc_condition_offset: 200  # ASF# = feed_ipm / 10 + offset (welder job number)

# Cell-side I/O written into the jobs (docs/export.md), each off unless given; e.g.
# export:
#   section_comments: true       # ' comment lines: layer, kind, commanded speed
#   interpass: {timer_s: 60.0}   # and / or wait_input: <n>  (TIMER / WAIT IN#(n)=ON between layers)
#   scanner_output: <n>          # DOUT OT#(n) ON at scan start, OFF at scan stop

fixed_frames:
  floor: {parent: world, translation_mm: [0, 0, -1267]}

groups:
  - name: R1
    model: Yaskawa Motoman MA2010
    role: weld
    base: {parent: world, translation_mm: [0, 0, 0]}
    joints:
      - {name: S, axis: [0, 0, 1], lower_deg: -180, upper_deg: 180, max_vel_deg_s: 197, max_acc_rad_s2: 10, pulses_per_deg: 1341.380023}
      - {name: L, axis: [0, 1, 0], lower_deg: -105, upper_deg: 155, max_vel_deg_s: 190, max_acc_rad_s2: 15, pulses_per_deg: 1907.674052}
      - {name: U, axis: [0, -1, 0], lower_deg: -86, upper_deg: 160, max_vel_deg_s: 210, max_acc_rad_s2: 15, pulses_per_deg: 1592.888923}
      - {name: R, axis: [-1, 0, 0], lower_deg: -150, upper_deg: 150, max_vel_deg_s: 410, max_acc_rad_s2: 9.65, pulses_per_deg: 1022.862207}
      - {name: B, axis: [0, -1, 0], lower_deg: -135, upper_deg: 90, max_vel_deg_s: 410, max_acc_rad_s2: 8.94, pulses_per_deg: 980.2392898}
      - {name: T, axis: [-1, 0, 0], lower_deg: -210, upper_deg: 210, max_vel_deg_s: 610, max_acc_rad_s2: 24.11, pulses_per_deg: 454.754161}
    offsets_mm: [[0, 0, 0], [150, 0, 0], [0, 0, 760], [0, 0, 200], [1082, 0, 0], [100, 0, 0], [0, 0, 0]]
    flange: {rotation: [[0, 0, 1], [0, -1, 0], [1, 0, 0]]}
    home_deg: [45, 0, 0, 0, 0, 0]   # parked: arm turned away from the positioner and from R2's workspace
    tools:
      torch_body:   # the torch as mounted (tool 1 on the controller), on the flange
        parent: flange
        rotation: [[-0.92718385, 0, -0.37460659], [0, -1, 0], [-0.37460659, 0, 0.92718385]]
        translation_mm: [-44.3745, 0, 470]
        tool_number: 1
      torch:        # welding TCP: contact tip, 15 mm wire stick-out along the tool z axis
        parent: torch_body
        translation_mm: [0, 0, 15]
        tool_number: 1
    links:
      - name: base
        origin_mm: [0, 0, -505]
        collision:
          - {box: {min_mm: [-396, -200, 0], max_mm: [200, 195, 208]}}
          - {name: pedestal, box: {center_mm: [-98, 0, -381], size_mm: [550, 685.8, 762]}}
      - name: link_1
        origin_mm: [0, 0, 0]
        collision: [{box: {min_mm: [-240, -268, -356], max_mm: [281, 229, 160]}}]
      - name: link_2
        origin_mm: [150, 0, 0]
        collision: [{box: {min_mm: [-122, -265, -122], max_mm: [122, -71, 847]}}]
      - name: link_3
        origin_mm: [150, 0, 760]
        collision: [{box: {min_mm: [-114, -241, -137], max_mm: [295, 139, 281]}}]
      - name: link_4
        origin_mm: [150, 0, 960]
        collision: [{box: {min_mm: [295, -85, -77], max_mm: [1141, 95, 100]}}]
      - name: link_5
        origin_mm: [1232, 0, 960]
        collision: [{box: {min_mm: [-55, -64, -64], max_mm: [94, 64, 70]}}]
      - name: link_6
        origin_mm: [1232, 0, 960]
        collision: [{box: {min_mm: [87, -50, -50], max_mm: [100, 50, 50]}}]
    tool_collision:
      # The torch body in the flange frame. Its box ends about 26 mm above the contact tip, so the torch
      # can reach the part only through the wire: any contact of this box with the part is a collision.
      - {name: torch, frame: flange, box: {min_mm: [-19.9, -20.0, 0.0], max_mm: [56.9, 20.0, 467.9]}}

  - name: R2
    model: Yaskawa Motoman MA1440
    role: scan
    # Original survey; a later calibration gives rpy_deg [0, 0, 180], translation_mm [2703.65, -422.32, 76.34].
    base:
      parent: world
      rotation: [[-0.99985, 0.01709, -0.00164], [-0.01709, -0.99985, 0.00094], [-0.00162, 0.00096, 1.0]]
      translation_mm: [2670.56, -381.54, 77.885]
    joints:
      - {name: S, axis: [0, 0, 1], lower_deg: -170, upper_deg: 170, max_vel_deg_s: 230, max_acc_rad_s2: 10, pulses_per_deg: 1435.350459}
      - {name: L, axis: [0, 1, 0], lower_deg: -90, upper_deg: 155, max_vel_deg_s: 200, max_acc_rad_s2: 15, pulses_per_deg: 1300.317471}
      - {name: U, axis: [0, -1, 0], lower_deg: -85, upper_deg: 150, max_vel_deg_s: 230, max_acc_rad_s2: 15, pulses_per_deg: 1422.222174}
      - {name: R, axis: [-1, 0, 0], lower_deg: -150, upper_deg: 150, max_vel_deg_s: 430, max_acc_rad_s2: 20, pulses_per_deg: 969.9555508}
      - {name: B, axis: [0, -1, 0], lower_deg: -135, upper_deg: 90, max_vel_deg_s: 430, max_acc_rad_s2: 20, pulses_per_deg: 980.2392898}
      - {name: T, axis: [-1, 0, 0], lower_deg: -210, upper_deg: 210, max_vel_deg_s: 630, max_acc_rad_s2: 20, pulses_per_deg: 454.754161}
    offsets_mm: [[0, 0, 0], [155, 0, 0], [0, 0, 614], [0, 0, 200], [640, 0, 0], [100, 0, 0], [0, 0, 0]]
    flange: {rotation: [[0, 0, 1], [0, -1, 0], [1, 0, 0]]}
    home_deg: [0, 0, 0, 0, 0, 0]
    tools:
      scanner:      # laser line scanner: line along x, range along z; profile (X, Z) -> (-X, 0, Z)
        parent: flange
        rotation: [[0, 1, 0], [-1, 0, 0], [0, 0, 1]]
        translation_mm: [36.2, -58.5, 243]
        tool_number: 0
    links:
      - name: base
        origin_mm: [0, 0, -450]
        collision:
          - {box: {min_mm: [-285, -153, 0], max_mm: [153, 150, 175]}}
          - {name: pedestal, box: {center_mm: [0, 0, -454], size_mm: [865, 865, 908]}}
      - name: link_1
        origin_mm: [0, 0, 0]
        collision: [{box: {min_mm: [-223, -183, -297], max_mm: [243, 199, 114]}}]
      - name: link_2
        origin_mm: [155, 0, 0]
        collision: [{box: {min_mm: [-110, -190, -91], max_mm: [90, -43, 690]}}]
      - name: link_3
        origin_mm: [155, 0, 614]
        collision: [{box: {min_mm: [-75, -199, -111], max_mm: [265, 147, 281]}}]
      - name: link_4
        origin_mm: [795, 0, 814]
        collision: [{box: {min_mm: [-375, -86, -77], max_mm: [59, 94, 100]}}]
      - name: link_5
        origin_mm: [795, 0, 814]
        collision: [{box: {min_mm: [-55, -65, -64], max_mm: [95, 64, 64]}}]
      - name: link_6
        origin_mm: [795, 0, 814]
        collision: [{box: {min_mm: [87, -53, -52], max_mm: [100, 52, 52]}}]
    tool_collision:
      - {name: scanner, frame: flange, box: {min_mm: [-263, -80.5, 0], max_mm: [-20, 11.5, 80.5]}}

  - name: S1
    model: Yaskawa Motoman D500B
    role: positioner
    base:
      parent: world
      rotation: [[0.005695, 0.999980, -0.002703], [-0.966401, 0.006199, 0.256963], [0.256975, 0.001149, 0.966417]]
      translation_mm: [1653.054, -909.615, -799.626]
    joints:
      - {name: tilt, axis: [0, -1, 0], lower_deg: -95, upper_deg: 95, max_vel_deg_s: 80.2, max_acc_rad_s2: 10, pulses_per_deg: 1994.296925}
      - {name: rotate, axis: [0, 0, -1], lower_deg: -343.8, upper_deg: 343.8, max_vel_deg_s: 160.4, max_acc_rad_s2: 15, pulses_per_deg: 1376.711214}
    offsets_mm: [[0, 0, 380], [0, 0, 150], [0, 0, 0]]
    home_deg: [-15, 180]
    tools:
      tcp:          # top of the build plate (15.7 mm mounting plate + 13 mm aluminium plate, rounded)
        parent: flange
        translation_mm: [0, 0, 30]
        tool_number: 0
    links:
      - name: base
        origin_mm: [0, 0, 0]
        # The base's bounding box (-250, -557, 0)-(250, 378, 526) mm, split in two so it does not fill the
        # space the table and the part swing through: the low body under the tilt frame (up to its lowest
        # point, 380 - 270 = 110 mm) and the column on -y carrying the tilt axis, beyond the 250 mm table
        # radius. Tilting about y never moves the table rim into the column; at 95 deg tilt the rim stays
        # 130 mm above the base plate.
        collision:
          - {box: {min_mm: [-250, -557, 0], max_mm: [250, 378, 110]}}
          - {name: base_column, box: {min_mm: [-250, -557, 0], max_mm: [250, -260, 526]}}
      - name: tilt
        origin_mm: [0, 0, 380]
        collision: [{box: {min_mm: [-165, -225, -270], max_mm: [165, 289, 122]}}]
      - name: table
        origin_mm: [0, 0, 380]
        collision:
          - {cylinder: {center_mm: [0, 0, 81.5], radius_mm: 250, length_mm: 167}}
          # build plate (size assumed 300 x 300 mm), its top at the TCP
          - {name: plate, box: {min_mm: [-150, -150, 167], max_mm: [150, 150, 180]}}

# Static obstacles of the cell, in the floor frame.
obstacles:
  - {name: ground, frame: floor, box: {size_mm: [4953, 6400, 10], center_mm: [1346.2, 0, -5]}}
  - {name: wall, frame: floor, box: {size_mm: [609.6, 1066.8, 5000], center_mm: [-90.8, 2057.4, 2500]}}
  - {name: table_1, frame: floor, box: {size_mm: [760, 1220, 1300], center_mm: [-89.1, -2058.4, 650]}}
  - {name: table_2, frame: floor, box: {size_mm: [600, 1200, 870], center_mm: [2915.9, -2138.4, 435]}}
  - {name: welder, frame: floor, box: {size_mm: [940, 320, 1244.6], center_mm: [-195, -680.7, 622.3]}}
  - {name: shelf, frame: floor, box: {size_mm: [812.8, 469.9, 820], center_mm: [1690, 1771.65, 410]}}
  - {name: cabinet, frame: floor, box: {size_mm: [450, 410, 950], center_mm: [1661, 1204.7, 475]}}
  - {name: control_panel, frame: floor, box: {size_mm: [460, 460, 1110], center_mm: [1053.6, 1653.97, 555]}}
  - {name: controller, frame: floor, box: {size_mm: [1970, 950, 1390], center_mm: [-1420, -160, 695]}}

# Pairs that may touch besides adjacent links.
# The forearm boxes (link_4) include the wrist yoke around link_5, which the flange plate (link_6) overlaps
# as soon as the wrist bends; the robots' wrists are designed clear of it over the joint range (the torch
# and the scanner on the flange are still checked against the forearm).
allowed_collisions:
  - [R1.link_4, R1.link_6]
  - [R2.link_4, R2.link_6]
