# gpcd's embedded default: the paper's simulation (Chemori & Touati 2013, §4 scenario 1).
# Every key is optional; the values below are the defaults, written out to be read.
plant:              # Table 1
  m1: 3.30810       # body mass [kg]
  m2: 3.33081       # wheel mass [kg]
  l1: 0.06          # pivot to body centre of mass [m]
  l2: 0.044         # pivot to wheel centre [m]
  i1: 0.0314683     # body inertia [kg m^2]
  i2: 0.0004176     # wheel inertia [kg m^2]
  g: 9.81           # [m/s^2]
controller:         # Table 2, with N1 = 1 (see README, errata)
  period_s: 0.01    # sampling period T [s]; the paper gives none
  horizon: 40       # N = Np = Nu
  lambda: 40        # control-increment weight
  terminal_weight: [1, 1, 1]   # Q on [theta1, theta1_dot, theta2_dot] (a 4th entry weighs u(k-1))
estimator:
  kind: difference  # backward differences (paper §5.1)
motor:
  torque_per_volt: 0.25   # [N m / V] of the drive's command input
  voltage_limit: 10.0     # [V]; torque limit = 2.5 N m
  sign: 1
safety:
  arming: auto            # sim only; a rig config defaults to manual (gpcd arm)
  engage_tilt_deg: 20
  max_tilt_deg: 35
  max_wheel_speed_rad_s: 1500
  sensor_timeout_s: 0.05
  max_overruns: 10
drivers:
  inclinometer: {kind: sim}
  encoder: {kind: sim}
  motor: {kind: sim}
sim:
  initial_tilt_deg: 18    # paper §4.1
  inertia_error: 0.0      # Delta I of eq (14), a fraction: 0.45 is 45 %
  sensors: ideal
