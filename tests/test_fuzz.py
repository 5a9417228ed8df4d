"""Property-based fuzzing of everything that parses outside input (issue 7).

A survey request goes ``decode_request`` -> ``task_for_request`` in the daemon's
``on_survey``; a PROBLEM.json goes ``problem_from_json`` -> ``make_problem`` in
``onboard plan``. Whatever bytes arrive, the only way out is an accepted result or the one
clean error type of that path (``RequestError``, ``ProblemError``) with a
field and a message the reply can carry: any other exception would become an ``internal``
reply on Zenoh or a traceback on the CLI. Warnings are errors here, so a numpy or shapely
overflow on hostile numbers counts as a failure too.

The "ci" hypothesis profile (tests/conftest.py) is derandomized; the example counts below
add up to well over 2000 per run.
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Callable
from typing import Any

import msgspec
import numpy as np
import pytest
from hypothesis import currently_in_test_context, event, example, given, settings
from hypothesis import strategies as st

from onboard.cameras import load_camera_library
from onboard.comms.messages import (
    ERROR_CODES,
    SurveyReply,
    SurveyRequest,
)
from onboard.config import Config, load_config
from onboard.mission.request import RequestError, admit_request, decode_request, task_for_request
from onboard.planning.planfile import PROBLEM_FIELDS, problem_from_json
from onboard.planning.problem import (
    MERGE_TOLERANCE_M,
    PlanningProblem,
    ProblemError,
    make_problem,
)
from onboard.tasking import SurveyTask

pytestmark = [pytest.mark.filterwarnings("error"), pytest.mark.timeout(120)]

CONFIG: Config = load_config()
CAMERAS = load_camera_library()
HOME = (47.397742, 8.545594, 488.0)

#: A request the daemon accepts (checked below), the seed of every mutation.
VALID_REQUEST: dict[str, Any] = {
    "name": "fuzz",
    "area_ned": [[8.0, -10.0], [38.0, -10.0], [38.0, 10.0], [8.0, 10.0]],
    "holes_ned": [[[20.0, -2.0], [24.0, -2.0], [24.0, 2.0]]],
    "camera": "gopro-hero8-wide",
    "altitude_m": 10.0,
    "overlap_front": 0.3,
    "overlap_side": 0.3,
    "shutter_s": 0.001,
    "max_blur_px": 0.5,
    "sweep_angle_deg": 0.0,
    "limits": {"u_max": 11.0, "v_max": 5.0},
    "end_action": "land",
    "start": False,
}
VALID_WGS84: dict[str, Any] = {
    "area": [[47.3980, 8.5456], [47.3983, 8.5456], [47.3983, 8.5460], [47.3980, 8.5460]],
    "home": list(HOME),
    "camera": {
        "name": "fuzzcam",
        "image_width_px": 4000,
        "image_height_px": 3000,
        "sensor_width_mm": 6.17,
        "sensor_height_mm": 4.55,
        "focal_length_mm": 4.5,
        "shutter_s": 0.001,
    },
    "gsd_m": 0.01,
}
VALID_PROBLEM: dict[str, Any] = {
    "waypoints_ned": [[0.0, 0.0, -10.0], [20.0, 0.0, -10.0], [20.0, 10.0, -10.0]],
    "u_max": 12.0,
    "v_max": 8.0,
    "v_blur": 3.0,
    "switching_points": 3,
    "start": {"position_ned": [0.0, 0.0, -10.0], "velocity_ned": [0.0, 0.0, 0.0]},
    "end_velocity_ned": [0.0, 0.0, 0.0],
    "min_thrust_up": 0.0,
    "gravity_ned": [0.0, 0.0, 9.81],
}

REQUEST_FIELDS = tuple(SurveyRequest.__struct_fields__)

# ---- strategies -------------------------------------------------------------------------

#: Numbers that break naive code: zeros of both signs, denormals, the float edges, ints
#: that overflow a double, NaN and both infinities.
EXTREME_NUMBERS = st.sampled_from(
    [
        0,
        -0.0,
        1e-320,
        -1e-300,
        1e-9,
        0.95,
        1.0,
        9.81,
        1e6,
        1e154,
        1e300,
        -1e300,
        1.7976931348623157e308,
        -1.7976931348623157e308,
        2**63,
        -(2**63) - 1,
        10**400,
        math.nan,
        math.inf,
        -math.inf,
    ]
)
SCALARS = (
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats(allow_nan=True, allow_infinity=True)
    | EXTREME_NUMBERS
    | st.text(max_size=12)
)
JSONISH = st.recursive(
    SCALARS,
    lambda children: (
        st.lists(children, max_size=6) | st.dictionaries(st.text(max_size=8), children, max_size=6)
    ),
    max_leaves=30,
)
#: Key names a decoder might half-recognise: its own fields, near misses, and noise.
KEYS = st.sampled_from([*REQUEST_FIELDS, "Area", "altitude", "gsd", "u_max", ""]) | st.text(
    max_size=8
)


def to_json(value: Any) -> bytes:
    """Python's encoder writes NaN/Infinity/-Infinity literals and huge ints as digits:
    exactly what a careless ground station would send."""
    return json.dumps(value, allow_nan=True).encode()


def _paths(value: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every path into a JSON value (dict keys and list indices)."""
    out = [prefix]
    if isinstance(value, dict):
        for key, child in value.items():
            out.extend(_paths(child, (*prefix, key)))
    elif isinstance(value, list):
        for i, child in enumerate(value):
            out.extend(_paths(child, (*prefix, i)))
    return out


def _replace(value: Any, path: tuple[Any, ...], new: Any) -> Any:
    if not path:
        return new
    value[path[0]] = _replace(value[path[0]], path[1:], new)
    return value


def _delete(value: Any, path: tuple[Any, ...]) -> Any:
    parent = value
    for step in path[:-1]:
        parent = parent[step]
    del parent[path[-1]]
    return value


@st.composite
def mutated(draw: st.DrawFn, seed: dict[str, Any], extra_keys: st.SearchStrategy[str]) -> Any:
    """``seed`` with 1-4 mutations anywhere inside it: a value replaced by an extreme
    number or any JSON value, a key or list item dropped, an item duplicated, a key added."""
    value = copy.deepcopy(seed)
    for _ in range(draw(st.integers(1, 4))):
        paths = _paths(value)
        path = draw(st.sampled_from(paths))
        kind = draw(st.sampled_from(["extreme", "any", "drop", "dup", "add"]))
        if kind == "extreme":
            value = _replace(value, path, draw(EXTREME_NUMBERS))
        elif kind == "any":
            value = _replace(value, path, draw(JSONISH))
        elif kind == "drop" and path:
            value = _delete(value, path)
        elif kind == "dup" and path:
            parent = value
            for step in path[:-1]:
                parent = parent[step]
            if isinstance(parent, list):
                parent.insert(path[-1], copy.deepcopy(parent[path[-1]]))
        elif kind == "add":
            parent = value
            for step in path:
                parent = parent[step]
            if isinstance(parent, dict):
                parent[draw(extra_keys)] = draw(JSONISH)
            elif isinstance(parent, list):
                parent.append(draw(JSONISH))
    return value


def _sometimes_extreme(draw: st.DrawFn, plausible: st.SearchStrategy[Any]) -> Any:
    """Mostly a plausible value (so the request gets deep into the geometry), one time in
    sixteen an extreme number."""
    return draw(EXTREME_NUMBERS) if draw(st.integers(0, 15)) == 0 else draw(plausible)


def _ring(draw: st.DrawFn, low: float, high: float, spread: float) -> list[list[Any]]:
    """3-8 vertices near a random centre: convex, concave and self-intersecting alike."""
    centre = (draw(st.floats(low, high)), draw(st.floats(low, high)))
    ring = []
    for _ in range(draw(st.integers(3, 8) if draw(st.integers(0, 7)) else st.integers(0, 2))):
        ring.append(
            [
                _sometimes_extreme(draw, st.floats(centre[0] - spread, centre[0] + spread)),
                _sometimes_extreme(draw, st.floats(centre[1] - spread, centre[1] + spread)),
            ]
        )
    return ring


@st.composite
def request_shaped(draw: st.DrawFn) -> dict[str, Any]:
    """Requests with the right keys and plausible-to-hostile values: unlike random JSON,
    these get past the decoder and into the geometry, geodesy and geofence checks."""
    out: dict[str, Any] = {}
    if draw(st.booleans()):
        out["area_ned"] = _ring(draw, -2500.0, 2500.0, draw(st.sampled_from([5.0, 50.0, 400.0])))
        if draw(st.booleans()):
            out["holes_ned"] = [
                _ring(draw, -50.0, 50.0, 20.0) for _ in range(draw(st.integers(0, 2)))
            ]
    else:
        lat, lon = HOME[0], HOME[1]
        spread = draw(st.sampled_from([1e-4, 1e-3, 1e-2]))
        out["area"] = [
            [lat + p[0], lon + p[1]]
            for p in _ring(draw, -0.01, 0.01, spread)
            if all(isinstance(c, float) for c in p)
        ] or [[lat, lon]]
        if draw(st.booleans()):
            out["home"] = [lat, lon, _sometimes_extreme(draw, st.floats(-600.0, 11_000.0))]
        elif draw(st.booleans()):
            out["holes"] = [[[lat + 1e-5, lon], [lat, lon + 1e-5], [lat - 1e-5, lon]]]
    if draw(st.booleans()):
        out["gsd_m"] = _sometimes_extreme(draw, st.floats(0.001, 0.1))
    else:
        out["altitude_m"] = _sometimes_extreme(draw, st.floats(2.0, 150.0))
    ranges = {
        "overlap_front": (0.0, 0.9),
        "overlap_side": (0.0, 0.9),
        "max_blur_px": (0.1, 3.0),
        "shutter_s": (1e-4, 0.01),
        "sweep_angle_deg": (-720.0, 720.0),
    }
    for key, (low, high) in ranges.items():
        if draw(st.booleans()):
            out[key] = _sometimes_extreme(draw, st.floats(low, high))
    if draw(st.integers(0, 3)) == 0:
        optics = draw(
            st.sampled_from(
                [
                    ("sensor_width_mm", "sensor_height_mm", "focal_length_mm"),
                    ("hfov_deg", "vfov_deg"),
                ]
            )
        )
        out["camera"] = {
            "image_width_px": draw(st.integers(1, 20_000) | st.integers(-10, 200_000)),
            "image_height_px": draw(st.integers(1, 20_000) | st.integers(-10, 200_000)),
            **{key: _sometimes_extreme(draw, st.floats(1.0, 100.0)) for key in optics},
        }
        if draw(st.booleans()):
            out["camera"]["shutter_s"] = _sometimes_extreme(draw, st.floats(1e-4, 2.0))
    elif draw(st.booleans()):
        out["camera"] = draw(st.sampled_from([*sorted(CAMERAS), "", " ", "nikon"]))
    if draw(st.booleans()):
        out["limits"] = {
            key: _sometimes_extreme(draw, st.floats(low, high))
            for key, (low, high) in (("u_max", (9.0, 13.0)), ("v_max", (0.1, 12.0)))
            if draw(st.booleans())
        }
    return out


# ---- the survey path ----------------------------------------------------------------------


def _event(outcome: str) -> None:
    """Outcome statistics (``--hypothesis-show-statistics``) show the geometry is reached."""
    if currently_in_test_context():
        event(outcome)


def survey(payload: bytes, home: tuple[float, float, float] | None) -> SurveyTask | None:
    """What ``Daemon.on_survey`` does with a payload: the task, or None when refused with
    a clean, encodable error. Anything else propagates and fails the property."""
    try:
        request = decode_request(payload, CONFIG.zenoh.max_request_bytes)
        task = task_for_request(request, CONFIG, CAMERAS, home)
    except RequestError as error:
        assert error.code in ERROR_CODES
        assert isinstance(error.message, str) and error.message
        assert error.field is None or (isinstance(error.field, str) and error.field)
        reply = msgspec.json.encode(SurveyReply.refused(error.code, error.message, error.field))
        assert json.loads(reply)["accepted"] is False
        _event(f"RequestError {error.code}")
        return None
    # Accepted: the task must be something the planner can take as it is.
    _event("accepted")
    viewpoints = task.grid.viewpoints
    assert viewpoints.ndim == 2 and viewpoints.shape[1] == 3 and len(viewpoints) >= 1
    assert np.isfinite(viewpoints).all()
    assert np.hypot(viewpoints[:, 0], viewpoints[:, 1]).max() <= CONFIG.geofence.max_distance_m
    assert CONFIG.geofence.min_altitude_m <= task.grid.altitude_m <= CONFIG.geofence.max_altitude_m
    assert 9.81 < task.limits.u_max <= CONFIG.limits.u_max
    assert 0.0 < task.limits.v_max <= CONFIG.limits.v_max
    assert task.limits.v_blur is None or (
        math.isfinite(task.limits.v_blur) and task.limits.v_blur > 0
    )
    return task


HOMES = st.sampled_from([None, HOME])


def test_the_seeds_are_accepted() -> None:
    """The mutations start from requests that are valid, or they would test nothing."""
    assert survey(to_json(VALID_REQUEST), None) is not None
    assert survey(to_json(VALID_REQUEST), HOME) is not None
    assert survey(to_json(VALID_WGS84), None) is not None
    assert survey(to_json(VALID_WGS84), HOME) is not None
    assert isinstance(problem_from_json(to_json(VALID_PROBLEM)), PlanningProblem)


@settings(max_examples=300)
@given(payload=st.binary(max_size=200), home=HOMES)
@example(payload=b"\xef\xbb\xbf{}", home=None)  # UTF-8 byte order mark
@example(payload=b"[" * 100_000, home=None)  # nesting far beyond any parser's recursion
@example(payload=b'{"area_ned":' + b"[" * 50_000, home=None)
@example(payload=b"\x00" * 10, home=None)
@example(payload=b'{"altitude_m": 1' + b"0" * 5000 + b"}", home=None)
def test_arbitrary_bytes_are_refused_cleanly(payload: bytes, home: Any) -> None:
    survey(payload, home)


@settings(max_examples=400)
@given(value=JSONISH, home=HOMES)
def test_arbitrary_json_is_refused_cleanly(value: Any, home: Any) -> None:
    assert survey(to_json(value), home) is None  # nothing random is a whole valid request


@settings(max_examples=300)
@given(value=st.dictionaries(KEYS, JSONISH, max_size=8), home=HOMES)
def test_objects_with_request_keys_are_refused_cleanly(value: dict[str, Any], home: Any) -> None:
    survey(to_json(value), home)


@settings(max_examples=500)
@given(value=mutated(VALID_REQUEST, KEYS), home=HOMES)
@example(value={**VALID_REQUEST, "area_ned": [[1e300, 0], [0, 1e300], [0, 0]]}, home=None)
@example(
    value={**VALID_REQUEST, "area_ned": [[1.7e308, -1.7e308], [-1.7e308, 1.7e308], [0, 1]]},
    home=HOME,
)
@example(value={**VALID_REQUEST, "home": [47.0, 8.0, 400.0]}, home=HOME)  # area_ned shifted
@example(
    value={
        **VALID_REQUEST,
        "home": [47.0, 8.0, 400.0],
        "area_ned": [[1e300, 0], [0, 1e300], [0, 0]],
    },
    home=HOME,
)
def test_mutated_local_requests(value: Any, home: Any) -> None:
    survey(to_json(value), home)


@settings(max_examples=300)
@given(value=mutated(VALID_WGS84, KEYS), home=HOMES)
def test_mutated_wgs84_requests(value: Any, home: Any) -> None:
    survey(to_json(value), home)


@settings(max_examples=300)
@given(value=request_shaped(), home=HOMES)
def test_request_shaped_values_through_the_geometry(value: dict[str, Any], home: Any) -> None:
    survey(to_json(value), home)


def _outcome(admit: Callable[[], object]) -> tuple[str, str | None, str] | None:
    try:
        admit()
    except RequestError as error:
        return error.code, error.field, error.message
    return None


def survey_for_grid(payload: bytes, home: tuple[float, float, float] | None) -> None:
    """``onboard grid`` runs ``admit_request``; the daemon decodes, then resolves the task.
    Whatever the bytes, the two must agree: the same refusal (code, field, message) or both
    accept."""
    ground = _outcome(lambda: admit_request(payload, CONFIG, CAMERAS, home))
    air = _outcome(
        lambda: task_for_request(
            decode_request(payload, CONFIG.zenoh.max_request_bytes), CONFIG, CAMERAS, home
        )
    )
    assert ground == air
    _event("accepted" if ground is None else f"RequestError {ground[0]}")


@settings(max_examples=300)
@given(
    value=mutated(VALID_REQUEST, KEYS)
    | mutated(VALID_WGS84, KEYS)
    | request_shaped()
    | st.binary(max_size=100),
    home=HOMES,
)
@example(value={**VALID_REQUEST, "area_ned": [[0, 0], [1, 1]]}, home=None)
@example(value={**VALID_WGS84, "area": [[95.0, 8.5], [47.0, 8.5], [47.0, 8.6]]}, home=None)
@example(value={**VALID_WGS84, "home": [47.0, 8.5, 1e300]}, home=None)
@example(value=b"[" * 100_000, home=None)
def test_the_grid_command_path(value: Any, home: Any) -> None:
    survey_for_grid(value if isinstance(value, bytes) else to_json(value), home)


# ---- the planning problem -----------------------------------------------------------------


def problem(data: Any) -> PlanningProblem | None:
    """``problem_from_json``: a problem satisfying the planner's assumptions, or None for a
    clean ProblemError; anything else propagates."""
    try:
        result = problem_from_json(data)
    except ProblemError as error:
        assert isinstance(error.field, str) and error.field
        assert isinstance(error.message, str) and error.message
        return None
    check_problem(result)
    return result


def check_problem(result: PlanningProblem) -> None:
    """What "validated once at the door" promises everything downstream."""
    assert isinstance(result, PlanningProblem)
    points = result.waypoints
    assert points.ndim == 2 and points.shape[1] == 3 and points.shape[0] >= 1
    # a leg to fly: two waypoints, or one away from the start (an area under one picture)
    assert points.shape[0] >= 2 or np.linalg.norm(points[0] - result.r0) >= MERGE_TOLERANCE_M
    assert np.isfinite(points).all()
    legs = np.linalg.norm(np.diff(points, axis=0), axis=1)
    assert (legs >= MERGE_TOLERANCE_M).all()
    g = float(np.linalg.norm(result.gravity))
    assert math.isfinite(result.u_max) and result.u_max > g
    assert math.isfinite(result.v_max) and result.v_max > 0.0
    assert result.v_blur is None or (math.isfinite(result.v_blur) and result.v_blur > 0.0)
    assert 1 <= result.switching_points <= 32
    for vector in (result.r0, result.v0, result.v_end, result.gravity):
        assert vector.shape == (3,) and np.isfinite(vector).all()
    assert np.abs(result.v0).max() <= result.v_max + 1e-9
    assert 0.0 <= result.min_thrust_up < g


PROBLEM_KEYS = st.sampled_from([*PROBLEM_FIELDS, "waypoints", "vmax", ""]) | st.text(max_size=8)


@settings(max_examples=200)
@given(data=st.binary(max_size=200) | st.text(max_size=200))
@example(data=b"[" * 100_000)
@example(data="{" + '"a":{' * 5_000 + "}" * 5_001)
@example(data=b'{"u_max": 1' + b"0" * 400 + b"}")
@example(data=b'{"u_max": 1' + b"0" * 5000 + b"}")  # beyond Python's int-parsing digit limit
def test_problem_json_bytes(data: bytes | str) -> None:
    problem(data)


@settings(max_examples=300)
@given(value=st.dictionaries(PROBLEM_KEYS, JSONISH, max_size=9) | JSONISH)
def test_problem_json_objects(value: Any) -> None:
    problem(value)
    problem(to_json(value))


@settings(max_examples=400)
@given(value=mutated(VALID_PROBLEM, PROBLEM_KEYS))
@example(value={**VALID_PROBLEM, "u_max": 10**400})
@example(value={**VALID_PROBLEM, "waypoints_ned": [[0, 0, 10**400], [1, 0, 0]]})
@example(value={**VALID_PROBLEM, "gravity_ned": [0.0, 0.0, 1e300]})
@example(value={**VALID_PROBLEM, "gravity_ned": [1e200, 1e200, 1e200]})
def test_mutated_problem_json(value: Any) -> None:
    problem(value)
    problem(to_json(value))


NUMBERISH = (
    st.floats(allow_nan=True, allow_infinity=True)
    | st.integers(-(10**6), 10**6)
    | EXTREME_NUMBERS
    | st.sampled_from([True, None, "12", [12.0], np.float64(12.0), np.int64(3)])
)
TRIPLE = st.lists(st.floats(-1e3, 1e3) | EXTREME_NUMBERS, min_size=0, max_size=4)


@settings(max_examples=400)
@given(
    waypoints=st.lists(TRIPLE, max_size=8) | JSONISH,
    u_max=st.floats(9.0, 30.0) | NUMBERISH,
    v_max=st.floats(-1.0, 20.0) | NUMBERISH,
    v_blur=st.none() | st.floats(-1.0, 10.0) | NUMBERISH,
    switching_points=st.integers(-2, 40) | NUMBERISH,
    start_position=st.none() | TRIPLE,
    start_velocity=st.none() | TRIPLE,
    end_velocity=st.none() | TRIPLE,
    min_thrust_up=st.floats(-1.0, 12.0) | NUMBERISH,
    gravity=st.just([0.0, 0.0, 9.81]) | TRIPLE,
)
@example(
    waypoints=[[0, 0, 0], [1, 0, 0]],
    u_max=12.0,
    v_max=5.0,
    v_blur=None,
    switching_points=3,
    start_position=None,
    start_velocity=None,
    end_velocity=None,
    min_thrust_up=0.0,
    gravity=[1e200, 1e200, 1e200],
)
@example(
    waypoints=[[0, 0, 10**400], [1, 0, 0]],
    u_max=12.0,
    v_max=5.0,
    v_blur=None,
    switching_points=3,
    start_position=None,
    start_velocity=None,
    end_velocity=None,
    min_thrust_up=0.0,
    gravity=[0.0, 0.0, 9.81],
)
def test_make_problem_numbers(**inputs: Any) -> None:
    try:
        result = make_problem(inputs.pop("waypoints"), **inputs)
    except ProblemError as error:
        assert error.field and error.message
        return
    check_problem(result)
