"""Offline work on the same controller step: simulate, bench, sweep, calibrate, identify, plot,
jog and probe, and runs (the one telemetry-CSV reader); monitor, the live view of a running
daemon."""
