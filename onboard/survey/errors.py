"""The one error type of the survey room.

Every refusal names the request field it is about (``overlap_front``, ``area_ned``,
``camera.focal_length_mm``), so the ground station can point the pilot at the exact input.
"""

from __future__ import annotations

from onboard.decoding import FieldError


class SurveyError(FieldError):
    """A survey input is unusable; ``field`` is its name as in the ``SurveyRequest``."""


class GeofenceError(SurveyError):
    """The survey would leave the configured geofence (altitude band or distance from home).

    A type of its own so the daemon can answer ``geofence`` without searching the message,
    which may quote user text (an unknown camera named "geofence-cam").
    """
