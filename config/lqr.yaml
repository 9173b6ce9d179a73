# The baseline of README "Beyond the paper": an infinite-horizon discrete LQR on the same extended
# model, stage weight C'C + diag(terminal_weight, 0), R = lambda (gpcd/lqr.py). horizon is unused.
#   gpcd gain --config config/lqr.yaml
#   gpcd sweep --config config/lqr.yaml --x initial_tilt_deg=0:50:20 --y inertia_error=-0.5:1.5:20 --png lqr.png
controller:
  kind: lqr
  lambda: 40
  terminal_weight: [1, 1, 1]   # the wheel speed must be weighed, or no stabilising LQR exists
