# Paper §5.2, the persistent disturbance (Fig. 11): a mass fixed on the body from 5 s on, off its
# axis, with realistic sensors and a realistic drive. The body settles leaning against the load and
# the wheel keeps turning at a constant speed (README: the wheel's drift under a persistent load).
#   gpcd simulate --config config/paper-5.2-mass.yaml
motor:
  torque_per_volt: 0.0828   # 10 V = 0.828 N m, the drive's limit
  voltage_limit: 10.0
estimator:
  kind: difference
sim:
  duration_s: 20          # what gpcd simulate runs without --duration
  initial_tilt_deg: 2
  sensors: realistic
  seed: 2
  sensor_model:
    drive: {current_limit_a: 30, torque_constant_nm_per_a: 0.0276}
  disturbances:             # 0.2 kg, 0.1 m from the pivot, 45 deg off the body's axis:
    - {kind: mass, start_s: 5, mass_kg: 0.2, distance_m: 0.1, angle_deg: 45}   # 0.139 N m upright
