"""The simulated rig: the nonlinear plant of eq (1) behind the same driver interfaces as the rig."""
