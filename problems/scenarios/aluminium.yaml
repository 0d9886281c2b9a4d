# Simulated plant and scanner for ER4043 aluminium (the paper's wall: 100 ipm, 5 mm/s, 2.34 mm layers).
# Units in the key names; keys documented in docs/simulation.md. arc_start_mm, arc_stop_mm and noise_mm are
# calibrated by benchmarks/calibrate_sim.py so that the open-loop wall (22 layers, 2 of them base) gives the
# published mean layer height STD: 1.38 mm with edges, 0.33 mm without (edges: 7.5 mm from arc on / off).
name: aluminium
description: ER4043 wall-like deposition; humps at arc on, deeper dips at arc off, heat build-up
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
  latency_ms: 5.0
  joint_rate_hz: 125
  joint_clock_offset_ms: 0.0
  joint_jitter_ms: 1.0
  joint_duplicates: 0.01
  margin_s: 0.05
