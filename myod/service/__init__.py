"""Running as a service: systemd notify, journald-friendly logs, real-time priority."""
