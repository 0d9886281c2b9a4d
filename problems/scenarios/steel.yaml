# Simulated plant and scanner for ER70S-6 steel (the paper's steel wall: 200 ipm, 7 mm/s, 1.35 mm layers).
# Units in the key names; keys documented in docs/simulation.md. arc_start_mm, arc_stop_mm and noise_mm are
# calibrated by benchmarks/calibrate_sim.py so that the open-loop wall (39 layers, 2 of them base) gives the
# published mean layer height STD: 0.74 mm with edges, 0.31 mm without (edges: 7.5 mm from arc on / off).
name: steel
description: ER70S-6 wall-like deposition; milder, more stable edges than aluminium
material: ER70S-6
seed: 16
plant:
  a_scale: 0.98
  b_offset: 0.01
  min_speed_mm_s: 1.0
  arc_start_mm: 0.4662          # calibrated
  arc_start_length_mm: 6.0
  arc_stop_mm: -0.9324          # calibrated (ratio to arc_start fixed)
  arc_stop_length_mm: 8.0
  drift_per_layer: -0.001
  drift_layers: 20
  noise_mm: 0.1814             # calibrated
  noise_correlation_mm: 5.0
  levelling: 0.08
  bead_crown_mm: 0.6
  grid_spacing_mm: 0.5
scanner:
  rate_hz: 100
  points_per_profile: 400
  range_noise_mm: 0.02
  spatter_fraction: 0.002
  spatter_range_mm: [1.0, 15.0]
  spatter_blobs_per_s: 2.0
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
