# 316L stainless steel wire: deposition model ln(dh_mm) = a * ln(v_mm_s) + b (natural log), one entry per
# wire feed rate. dh: height one layer deposits (mm); v: torch travel speed relative to the part (mm/s).
# Coefficients from the published testbed data of Lu et al., "Multi-Robot Scan-n-Print for Wire Arc Additive
# Manufacturing" (RPI). The paper gives no fit RMSE for 316L.
material: 316L
description: austenitic stainless steel wire
source: Lu et al., Multi-Robot Scan-n-Print for WAAM (RPI), published testbed data
speed_range_mm_s: [2.0, 20.0]   # identified range: 20 down to 2 mm/s in steps of 2 mm/s
feed_rates:
  - {feed_ipm: 100, a: -0.27943327, b: 0.82598745}
  - {feed_ipm: 110, a: -0.27403046, b: 0.85567816}
  - {feed_ipm: 120, a: -0.19099690, b: 0.80205849}
  - {feed_ipm: 130, a: -0.33658666, b: 0.93355497}
  - {feed_ipm: 140, a: -0.35155543, b: 1.04383881}
  - {feed_ipm: 150, a: -0.36475561, b: 1.06087784}
  - {feed_ipm: 160, a: -0.31898775, b: 1.02420909}
  - {feed_ipm: 170, a: -0.31235952, b: 1.04687969}
  - {feed_ipm: 180, a: -0.30345950, b: 1.05420703}
  - {feed_ipm: 190, a: -0.33028289, b: 1.09923509}
  - {feed_ipm: 200, a: -0.37109996, b: 1.16727314}
  - {feed_ipm: 210, a: -0.36137087, b: 1.19725649}
  - {feed_ipm: 220, a: -0.32864204, b: 1.16586553}
  - {feed_ipm: 230, a: -0.35960441, b: 1.16413227}
  - {feed_ipm: 240, a: -0.43279062, b: 1.26611887}
  - {feed_ipm: 250, a: -0.36653101, b: 1.21254436}
