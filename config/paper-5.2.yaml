# Paper §5.2, scenario 2 as run on the rig: both disturbances combined — the added mass of
# Fig. 11 from 4 s on and the four pushes of Fig. 10 — with realistic sensors and drive.
#   gpcd simulate --config config/paper-5.2.yaml
motor:
  torque_per_volt: 0.0828   # 10 V = 0.828 N m, the drive's limit
  voltage_limit: 10.0
estimator:
  kind: difference
sim:
  duration_s: 30          # what gpcd simulate runs without --duration
  initial_tilt_deg: 2
  sensors: realistic
  seed: 3
  sensor_model:
    drive: {current_limit_a: 30, torque_constant_nm_per_a: 0.0276}
  disturbances:
    - {kind: mass, start_s: 4, mass_kg: 0.2, distance_m: 0.1, angle_deg: 45}
    - {kind: impulse, start_s: 8, duration_s: 0.1, torque_nm: 0.5}
    - {kind: impulse, start_s: 12, duration_s: 0.1, torque_nm: -0.5}
    - {kind: impulse, start_s: 17, duration_s: 0.1, torque_nm: 0.5}
    - {kind: impulse, start_s: 26, duration_s: 0.1, torque_nm: -0.5}
