"""The mission room: the only place that knows the order of events (states.py), from a
survey request (daemon.py) through planning (planner.py), preflight and the flight
(flight.py, survey_run.py) to the end action, with its seams in ports.py."""
