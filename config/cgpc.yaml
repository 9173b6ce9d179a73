# The constrained GPC (gpcd/cgpc.py): the paper's criterion (eq 5 with the terminal weight) solved
# each cycle as a QP with the torque limit as a hard bound on every predicted u(k+j), instead of
# the gain of eq (13) clamped afterwards. The sim default otherwise (safety.max_wheel_speed_rad_s
# 1500 still armed). Needs the cgpc extra: pip install 'gpcd[cgpc]'.
#   gpcd simulate --config config/cgpc.yaml
controller:
  kind: cgpc
  period_s: 0.01
  horizon: 100        # N
  control_horizon: 10 # Nu: the moves; at Nu = N = 100 a solve near the wheel bound takes up to
                      # ~400 iterations (~10 ms), at Nu = 10 under 0.1 ms (README)
  lambda: 40
  terminal_weight: [1, 1, 1]
  constraints:
    max_iterations: 1000         # past it a cycle applies the clamped gpc law (counted)
    # wheel_speed_rad_s: 400     # a soft bound on every predicted |theta2_dot| (a small motor)
