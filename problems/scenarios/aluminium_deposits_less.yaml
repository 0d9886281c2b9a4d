# A harder ER4043 aluminium plant: it deposits about 20 % less than the library model (at 5 mm/s: 0.82x) and
# its edges vary from layer to layer, at random and with the weld direction, with an exponential edge shape
# (a sharp peak with a tail: the edge length is three e-folding lengths) instead of the raised cosine.
# Everything else is the calibrated aluminium scenario (aluminium.yaml). Variation magnitudes as in
# aluminium_deposits_more.yaml (25 % height STD, 15 % length STD, +-20 % by direction): plausible bead to
# bead scatter of WAAM arc-start humps and arc-stop craters. The exponential edge holds less metal than the
# raised cosine of the same length and height (0.32 vs 0.5 of height x length), so the open-loop edges are
# milder here (mean layer STD about 1.0 mm with edges, 0.29 without). Keys documented in docs/simulation.md.
name: aluminium_deposits_less
description: ER4043 plant depositing ~20 % less than the model; exponential edges varying at random and with the weld direction
material: ER4043
seed: 1
plant:
  a_scale: 1.1                # a' = 1.1 a ...
  b_offset: -0.1              # ... b' = b - 0.1: about 18 % less height at 5 mm/s
  min_speed_mm_s: 1.0
  arc_start_mm: 0.7419          # calibrated
  arc_start_length_mm: 8.0
  arc_stop_mm: -1.6692          # calibrated (ratio to arc_start fixed)
  arc_stop_length_mm: 10.0
  edge_shape: exponential        # decays as exp(-3 s / length): sharper, with a tail
  edge_amplitude_variation: 0.25   # each layer's arc on / off heights x a lognormal factor, 25 % STD (beads differ)
  edge_length_variation: 0.15      # each layer's arc on / off lengths x a lognormal factor, 15 % STD
  edge_direction_asymmetry: 0.2    # edges x 1.2 on layers welded the way of the first, x 0.8 the other way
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
