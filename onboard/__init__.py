"""onboard: fly photogrammetry and thermal surveys in minimum time on PX4 quadrotors."""

__version__ = "0.1.0"
