"""The service on the drone: the real parts wired to the mission (MAVSDK, Zenoh, MCAP, the
camera library, the live view) and systemd's notify protocol and watchdog."""
