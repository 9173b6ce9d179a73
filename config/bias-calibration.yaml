# A rig whose inclinometer is mounted 0.7 deg off: the body balances truly upright, the wheel
# spins steadily at about 114 rad/s per degree of bias. gpcd calibrate finds the bias from that:
#   gpcd calibrate --config config/bias-calibration.yaml          (simulates 20 s, then estimates)
#   gpcd simulate --config config/bias-calibration.yaml --out run.csv
#   gpcd calibrate --config config/bias-calibration.yaml run.csv  (the same, from telemetry)
motor: {torque_per_volt: 0.0828, voltage_limit: 10.0}   # 0.828 N m, the drive's limit
sim:
  duration_s: 20          # what gpcd simulate runs without --duration
  initial_tilt_deg: 0
  sensors: realistic
  seed: 4
  sensor_model:
    inclinometer: {bias_deg: 0.7}
