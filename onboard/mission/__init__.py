"""The mission room: the one place that knows the order of events."""
