# Paper §4.2, scenario 2: the plant's inertia is I' = I + ΔI·I (eq 14) with ΔI = 10 %;
# the gain is still designed on the nominal I. Everything else as config/sim.yaml.
sim:
  initial_tilt_deg: 18
  inertia_error: 0.10
