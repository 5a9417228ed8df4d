"""The aircraft, through MAVSDK only: the link, the 50 Hz setpoint streamer, camera triggers.

``protocol`` is the seam the daemon talks to (``Vehicle``, telemetry data, errors);
``link.MavsdkVehicle`` implements it over MAVSDK 4 for PX4 v1.16 (import it explicitly: it
loads the MAVSDK library); ``onboard.testing.fake_vehicle.FakeVehicle`` is a scripted stand-in for tests.
Nothing here knows planning math: a trajectory is anything with ``duration`` and
``sample(t)`` giving position, velocity and kinematic acceleration ``u + g``.
"""
