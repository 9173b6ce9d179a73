"""The daemon's machinery: the loop, its clock, the one wiring (cycle), the service (cycle,
slack) and its control requests, the daemon, telemetry and its live feed (publish), the control
socket, systemd notify, real-time settings, the pid file, the fault latch, paths, logs and safe
file opening."""
