"""The daemon's machinery: the loop, its clock, the daemon, telemetry, the control socket,
systemd notify, real-time settings, the pid file, the fault latch, paths and logs."""
