"""Where the pictures must be taken: pure survey geometry, no time, no I/O.

``camera`` (GSD, footprint, v_blur), ``coverage`` (area -> ordered viewpoints), ``geo``
(WGS-84 <-> local NED). Nothing here imports another room.
"""

from onboard.survey.camera import Camera, v_blur
from onboard.survey.coverage import SurveyGrid, area_polygon, footprint_polygon, survey_grid
from onboard.survey.errors import GeofenceError, SurveyError
from onboard.survey.geo import geodetic_to_ned, ned_to_geodetic

__all__ = [
    "Camera",
    "GeofenceError",
    "SurveyError",
    "SurveyGrid",
    "area_polygon",
    "footprint_polygon",
    "geodetic_to_ned",
    "ned_to_geodetic",
    "survey_grid",
    "v_blur",
]
