"""Offline work on the same controller step: simulate, bench, sweep, calibrate, plot, jog and
probe."""
