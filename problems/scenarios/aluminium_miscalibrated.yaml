# The calibrated ER4043 aluminium plant (aluminium.yaml, unchanged) seen by a miscalibrated scanner: the
# profiles really lag their capture by 20 ms while the scans declare 5 ms (a 15 ms latency error, e.g. an
# unmodelled network or exposure delay), and the scanning robot R2 stands about 0.5 mm and 0.1 deg off its
# calibrated base pose (what a base calibration by touching points typically leaves; 0.1 deg about z moves
# the laser line by about 2 mm at the scanner, 1.1 m from R2's base). The processing chain registers with
# the nominal cell and the declared latency. The plant deposits on the planned path: the errors affect the
# scans only. Keys documented in docs/simulation.md.
name: aluminium_miscalibrated
description: the calibrated ER4043 plant scanned with a 15 ms latency error and an R2 base pose error of ~0.5 mm / 0.1 deg
material: ER4043
seed: 1
plant:
  a_scale: 1.02              # the true model is not the library's: a' = 1.02 a
  b_offset: 0.0            # b' = b  (about 2 % less height at 5 mm/s)
  min_speed_mm_s: 1.0
  arc_start_mm: 0.7419          # calibrated
  arc_start_length_mm: 8.0
  arc_stop_mm: -1.6692          # calibrated (ratio to arc_start fixed)
  arc_stop_length_mm: 10.0
  drift_per_layer: -0.001    # heat build-up: beads get flatter by 0.1 % per layer ...
  drift_layers: 15           # ... for the first 15 layers
  noise_mm: 0.1277             # calibrated
  noise_correlation_mm: 6.0
  levelling: 0.05            # a bead fills in 5 % of the previous top's deviation from its mean
  bead_crown_mm: 0.9
  grid_spacing_mm: 0.5
scanner:
  rate_hz: 100
  points_per_profile: 400
  range_noise_mm: 0.02
  spatter_fraction: 0.003
  spatter_range_mm: [1.0, 15.0]
  spatter_blobs_per_s: 3.0
  dropout_fraction: 0.01
  profile_dropout: 0.005
  occlusion: true
  camera_offset_mm: [0.0, 40.0, 0.0]
  latency_ms: 5.0                # what the scans declare ...
  latency_error_ms: 15.0         # ... the profiles really lag by 20 ms
  joint_rate_hz: 125
  joint_clock_offset_ms: 0.0
  joint_jitter_ms: 1.0
  joint_duplicates: 0.01
  margin_s: 0.05
  base_pose_error:               # R2's true base pose against the cell file's (parent = world axes)
    R2:
      translation_mm: [0.3, -0.3, 0.3]   # 0.52 mm
      rotation_deg: [0.05, 0.05, 0.1]    # about its own origin
