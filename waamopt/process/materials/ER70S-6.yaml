# ER70S-6 mild steel wire: deposition model ln(dh_mm) = a * ln(v_mm_s) + b (natural log), one entry per
# wire feed rate. dh: height one layer deposits (mm); v: torch travel speed relative to the part (mm/s).
# Coefficients from the published testbed data of Lu et al., "Multi-Robot Scan-n-Print for Wire Arc Additive
# Manufacturing" (RPI); 200 ipm, 7 mm/s -> 1.35 mm as in the paper. The paper gives no fit RMSE for steel.
material: ER70S-6
description: mild steel wire
source: Lu et al., Multi-Robot Scan-n-Print for WAAM (RPI), published testbed data
speed_range_mm_s: [2.0, 20.0]   # identified range: 20 down to 2 mm/s in steps of 2 mm/s
feed_rates:
  - {feed_ipm: 100, a: -0.31828998, b: 0.68503243}
  - {feed_ipm: 110, a: -0.27499103, b: 0.63182495}
  - {feed_ipm: 120, a: -0.31950134, b: 0.69261567}
  - {feed_ipm: 130, a: -0.31630631, b: 0.70834374}
  - {feed_ipm: 140, a: -0.31654673, b: 0.74122273}
  - {feed_ipm: 150, a: -0.31903634, b: 0.78416199}
  - {feed_ipm: 160, a: -0.31421562, b: 0.81825734}
  - {feed_ipm: 170, a: -0.22845064, b: 0.77327933}
  - {feed_ipm: 180, a: -0.20186512, b: 0.78154183}
  - {feed_ipm: 190, a: -0.2810107, b: 0.88758474}
  - {feed_ipm: 200, a: -0.33326134, b: 0.95033665}
  - {feed_ipm: 210, a: -0.31767768, b: 0.94708744}
  - {feed_ipm: 220, a: -0.32122332, b: 0.97605575}
  - {feed_ipm: 230, a: -0.29245818, b: 0.99450003}
  - {feed_ipm: 240, a: -0.31196034, b: 1.03601865}
  - {feed_ipm: 250, a: -0.27141449, b: 1.03156706}
