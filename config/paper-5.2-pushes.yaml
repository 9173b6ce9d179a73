# Paper §5.2, the punctual disturbances (Fig. 10): four pushes on the body at about 8, 12, 17 and
# 26 s, with realistic sensors and a realistic drive. Run:
#   gpcd simulate --config config/paper-5.2-pushes.yaml
# Keys not written here keep the defaults of config/sim.yaml (Table 1 and 2, T = 10 ms, N = 40).
motor:
  torque_per_volt: 0.0828   # [N m / V]: 10 V = 0.828 N m, the drive's limit below, so the
  voltage_limit: 10.0       # controller clamps where the drive does and u(k-1) is what was applied
estimator:
  kind: difference          # the paper's (§5.1)
safety:
  engage_tilt_deg: 20
sim:
  duration_s: 30          # what gpcd simulate runs without --duration
  initial_tilt_deg: 2
  sensors: realistic
  seed: 1
  sensor_model:
    inclinometer: {rate_hz: 100, noise_deg: 0.05, resolution_deg: 0.01, bandwidth_hz: 30,
                   latency_s: 0.005, bias_deg: 0.0}
    encoder: {counts_per_rev: 2000, rate_hz: 1000}
    drive: {current_limit_a: 30, torque_constant_nm_per_a: 0.0276}   # 0.828 N m peak
  disturbances:             # a push: 0.5 N m for 0.1 s = 0.05 N m s, about 1 rad/s on the body
    - {kind: impulse, start_s: 8, duration_s: 0.1, torque_nm: 0.5}
    - {kind: impulse, start_s: 12, duration_s: 0.1, torque_nm: -0.5}
    - {kind: impulse, start_s: 17, duration_s: 0.1, torque_nm: 0.5}
    - {kind: impulse, start_s: 26, duration_s: 0.1, torque_nm: -0.5}
