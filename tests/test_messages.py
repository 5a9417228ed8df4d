"""Request decoding at the Zenoh boundary: every refusal names its code and field."""

from __future__ import annotations

import json

import jsonschema
import msgspec
import pytest
from hypothesis import given
from hypothesis import strategies as st

from onboard.comms.messages import (
    ERROR_CODES,
    Command,
    CommandReply,
    ErrorInfo,
    Status,
    SurveyReply,
    SurveyRequest,
    new_mission_id,
)
from onboard.mission.request import (
    MAX_POLYGON_VERTICES,
    RequestError,
    check_request,
    decode_command,
    decode_request,
)
from onboard.record.channels import struct_schema

AREA = [[47.0, 8.0], [47.001, 8.0], [47.001, 8.002], [47.0, 8.002]]
GOOD = {"area": AREA, "camera": "dji-mavic3e-wide", "gsd_m": 0.02, "overlap_front": 0.8}


def encode(obj: object) -> bytes:
    return json.dumps(obj).encode()


def refused(payload: bytes, **kw: int) -> RequestError:
    with pytest.raises(RequestError) as info:
        decode_request(payload, **kw)
    assert info.value.code in ERROR_CODES
    return info.value


def test_a_good_request() -> None:
    request = decode_request(encode({**GOOD, "limits": {"u_max": 11.0}, "end_action": "rtl"}))
    assert request.area == [tuple(p) for p in AREA]
    assert request.limits is not None and request.limits.u_max == 11.0
    assert request.end_action == "rtl" and request.start is False


def test_a_full_camera_spec() -> None:
    camera = {"image_width_px": 640, "image_height_px": 512, "hfov_deg": 50.0, "vfov_deg": 40.0}
    request = decode_request(encode({**GOOD, "camera": camera}))
    assert not isinstance(request.camera, str) and request.camera is not None
    assert request.camera.hfov_deg == 50.0
    error = refused(encode({**GOOD, "camera": {**camera, "vfov_deg": None}}))
    assert (error.code, error.field) == ("invalid", "camera")
    error = refused(
        encode({**GOOD, "camera": {"image_height_px": 512, "hfov_deg": 5, "vfov_deg": 4}})
    )
    assert (error.code, error.field) == ("malformed", "camera.image_width_px")


@pytest.mark.parametrize(
    ("payload", "code", "field", "words"),
    [
        (b"\xc3\x28", "malformed", None, "UTF-8"),
        (b"{area:", "malformed", None, "not JSON"),
        (b'{"area": [[NaN, 8.0]]}', "malformed", None, "not JSON"),
        (b'{"area": [[1e999, 8.0]]}', "invalid", "area[0][0]", "range"),
        (b"[1, 2]", "malformed", None, "object"),
        (encode({**GOOD, "gsd": 0.02}), "malformed", "gsd", "unknown"),
        (encode({**GOOD, "limits": {"umax": 1}}), "malformed", "limits.umax", "unknown"),
        (encode({**GOOD, "area": [[47, "8"], [1, 2], [3, 4]]}), "malformed", "area[0][1]", "float"),
        (encode({**GOOD, "area": [[47, 8, 0], [1, 2], [3, 4]]}), "malformed", "area[0]", "length"),
        (encode({**GOOD, "end_action": "crash"}), "malformed", "end_action", "enum"),
        (encode({**GOOD, "area_ned": [[0, 0], [1, 0], [1, 1]]}), "invalid", "area", "exactly one"),
        (encode({k: v for k, v in GOOD.items() if k != "area"}), "invalid", "area", "exactly one"),
        (encode({**GOOD, "area": AREA[:2]}), "invalid", "area", "3 vertices"),
        (encode({**GOOD, "area": [[91, 8], *AREA]}), "invalid", "area[0][0]", "latitude"),
        (encode({**GOOD, "altitude_m": 40}), "invalid", "gsd_m", "exactly one"),
        (encode({**GOOD, "gsd_m": -1}), "invalid", "gsd_m", "> 0"),
        (encode({**GOOD, "overlap_side": 1.2}), "invalid", "overlap_side", "0.95"),
        (encode({**GOOD, "max_blur_px": 0}), "invalid", "max_blur_px", "> 0"),
        (encode({**GOOD, "limits": {"v_max": -3}}), "invalid", "limits.v_max", "> 0"),
        (encode({**GOOD, "camera": " "}), "invalid", "camera", "name"),
        (encode({**GOOD, "start": "yes"}), "malformed", "start", "bool"),
    ],
)
def test_refusals(payload: bytes, code: str, field: str | None, words: str) -> None:
    error = refused(payload)
    assert (error.code, error.field) == (code, field), error
    assert words.lower() in error.message.lower()
    info = error.info()
    assert info == ErrorInfo(code=code, field=field, message=error.message)  # type: ignore[arg-type]


def test_size_cap_is_checked_before_parsing() -> None:
    payload = encode({**GOOD, "name": "x" * 5000})
    error = refused(payload, max_bytes=4096)
    assert error.code == "too_large" and str(len(payload)) in error.message


def test_vertex_cap() -> None:
    ring = [[0.0, float(i)] for i in range(MAX_POLYGON_VERTICES + 1)]
    error = refused(encode({"area_ned": ring, "altitude_m": 30}), max_bytes=10_000_000)
    assert (error.code, error.field) == ("too_large", "area_ned")
    ok = decode_request(
        encode({"area_ned": ring[:MAX_POLYGON_VERTICES], "altitude_m": 30}), max_bytes=10_000_000
    )
    assert ok.area_ned is not None and len(ok.area_ned) == MAX_POLYGON_VERTICES


def test_nan_given_from_python_is_refused() -> None:
    request = SurveyRequest(area_ned=[(0.0, 0.0), (1.0, float("nan")), (2.0, 2.0)], altitude_m=3.0)
    with pytest.raises(RequestError) as info:
        check_request(request)
    assert (info.value.code, info.value.field) == ("invalid", "area_ned[1][1]")


@given(st.binary(max_size=300))
def test_arbitrary_bytes_only_ever_raise_request_error(payload: bytes) -> None:
    try:
        decode_request(payload)
    except RequestError as error:
        assert error.code in ERROR_CODES


@given(
    st.recursive(
        st.none() | st.booleans() | st.floats() | st.text(max_size=5),
        lambda inner: (
            st.lists(inner, max_size=4)
            | st.dictionaries(
                st.sampled_from(
                    ["area", "area_ned", "gsd_m", "altitude_m", "camera", "limits", "u_max", "x"]
                ),
                inner,
                max_size=4,
            )
        ),
        max_leaves=20,
    )
)
def test_arbitrary_json_only_ever_raises_request_error(document: object) -> None:
    try:
        decode_request(json.dumps(document).encode())
    except RequestError as error:
        assert error.code in ERROR_CODES


def test_commands() -> None:
    assert decode_command(b'{"command": "start", "mission_id": "m1"}') == Command(
        command="start", mission_id="m1"
    )
    with pytest.raises(RequestError) as info:
        decode_command(b'{"command": "explode"}')
    assert (info.value.code, info.value.field) == ("unknown_command", "command")
    with pytest.raises(RequestError) as info:
        decode_command(b'{"command": 3}')
    assert (info.value.code, info.value.field) == ("malformed", "command")
    with pytest.raises(RequestError) as info:
        decode_command(b'{"command": "abort", "now": true}')
    assert (info.value.code, info.value.field) == ("malformed", "now")


def test_reply_wire_forms() -> None:
    assert msgspec.json.encode(SurveyReply.ok("m1")) == b'{"accepted":true,"mission_id":"m1"}'
    refusal = json.loads(msgspec.json.encode(SurveyReply.refused("invalid", "bad", "gsd_m")))
    assert refusal == {
        "accepted": False,
        "error": {"code": "invalid", "field": "gsd_m", "message": "bad"},
    }
    reply = CommandReply.refused("start", "not_ready", "nothing planned")
    assert msgspec.json.decode(msgspec.json.encode(reply), type=CommandReply) == reply


def test_outbound_messages_tolerate_newer_fields() -> None:
    """An older ground station keeps working against a newer daemon."""
    newer = b'{"vehicle_id":"d1","state":"SURVEY","time":1.0,"wind_mps":3.0}'
    assert msgspec.json.decode(newer, type=Status).state == "SURVEY"


def test_status_schema_validates_nullable_fields() -> None:
    schema = struct_schema(Status)
    status = Status(vehicle_id="d1", state="IDLE", eta_s=float("nan"), time=1.0)
    document = json.loads(msgspec.json.encode(status))
    assert document["eta_s"] is None and document["mission_id"] is None
    jsonschema.validate(document, schema)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({**document, "viewpoint": None}, schema)  # integers are never null


def test_mission_ids_are_unique_and_key_safe() -> None:
    ids = {new_mission_id(0.0) for _ in range(50)}
    assert len(ids) == 50
    assert all(i.startswith("19700101T000000Z-") and "/" not in i for i in ids)
