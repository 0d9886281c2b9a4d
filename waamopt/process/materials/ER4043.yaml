# ER4043 aluminium wire: deposition model ln(dh_mm) = a * ln(v_mm_s) + b (natural log), one entry per wire
# feed rate. dh: height one layer deposits (mm); v: torch travel speed relative to the part (mm/s).
# Coefficients from the published testbed data of Lu et al., "Multi-Robot Scan-n-Print for Wire Arc Additive
# Manufacturing" (RPI); they reproduce the paper's operating points (100 ipm, 5 mm/s -> 2.34 mm).
# rmse_mm is the fit RMSE in height space where the paper's table gives it. The paper prints b = 1.630 for
# 130 ipm, a misprint against the data; the value from the data (1.29815246) is used here.
material: ER4043
description: aluminium (AlSi5) wire
source: Lu et al., Multi-Robot Scan-n-Print for WAAM (RPI), published testbed data
speed_range_mm_s: [2.0, 20.0]   # identified range: 20 down to 2 mm/s in steps of 2 mm/s
feed_rates:
  - {feed_ipm: 100, a: -0.62015, b: 1.84913, rmse_mm: 0.27}
  - {feed_ipm: 110, a: -0.43334211, b: 1.23605507, rmse_mm: 0.12}
  - {feed_ipm: 120, a: -0.4275129, b: 1.25877655}
  - {feed_ipm: 130, a: -0.42601101, b: 1.29815246, rmse_mm: 0.13}
  - {feed_ipm: 140, a: -0.5068, b: 1.643}
  - {feed_ipm: 150, a: -0.44358649, b: 1.37366127, rmse_mm: 0.18}
  - {feed_ipm: 160, a: -0.4619, b: 1.647}
  - {feed_ipm: 170, a: -0.44802126, b: 1.40999683, rmse_mm: 0.21}
  - {feed_ipm: 180, a: -0.3713, b: 1.506}
  - {feed_ipm: 190, a: -0.5784, b: 1.999}
  - {feed_ipm: 200, a: -0.5776, b: 2.007}
  - {feed_ipm: 210, a: -0.5702, b: 1.990}
  - {feed_ipm: 220, a: -0.5699, b: 1.985}
  - {feed_ipm: 230, a: -0.5374, b: 1.848}
  - {feed_ipm: 240, a: -0.46212367, b: 1.14990345, rmse_mm: 0.10}
