"""A Google Earth KML and a QGC plan submitted to a real daemon (simulator, MAVSDK, Zenoh).

The pilot's command is run as a process; the daemon must accept the request made of the
file and plan exactly the viewpoints of the equivalent JSON request about its own home.
"""

from __future__ import annotations

import asyncio
import json
import sys
from pathlib import Path

import numpy as np
import pymap3d
import pytest
from daemon_harness import running_daemon

from onboard.cameras import load_camera_library
from onboard.config import load_config
from onboard.mission.request import decode_request, task_for_request

pytestmark = pytest.mark.slow

DATA = Path(__file__).resolve().parent / "data"
# A 30 m x 20 m field 8-38 m north of the simulator's home (as SMALL_SURVEY), in WGS-84.
FIELD_NE = [(8.0, -10.0), (38.0, -10.0), (38.0, 10.0), (8.0, 10.0)]
SETTINGS = ["--camera", "gopro-hero8-wide", "--altitude", "8", "--overlap-front", "30"]
SETTINGS += ["--overlap-side", "30"]


async def _onboard(*args: str, timeout_s: float = 60.0) -> tuple[int, str, str]:
    process = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "onboard.cli",
        *args,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    out, err = await asyncio.wait_for(process.communicate(), timeout=timeout_s)
    assert process.returncode is not None
    return process.returncode, out.decode(), err.decode()


def _field_latlon(home: tuple[float, float, float]) -> list[list[float]]:
    ring = []
    for n, e in FIELD_NE:
        lat, lon, _ = pymap3d.ned2geodetic(n, e, 0.0, *home)
        ring.append([round(float(lat), 9), round(float(lon), 9)])  # as the KML writes them
    return ring


def _kml(ring: list[list[float]]) -> str:
    coords = " ".join(f"{lon:.9f},{lat:.9f},0" for lat, lon in [*ring, ring[0]])
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<kml xmlns="http://www.opengis.net/kml/2.2"><Document><name>Small field</name>'
        "<Placemark><name>field</name><Polygon><outerBoundaryIs><LinearRing><coordinates>"
        f"{coords}</coordinates></LinearRing></outerBoundaryIs></Polygon></Placemark>"
        "</Document></kml>"
    )


def _plan(ring: list[list[float]], home: tuple[float, float, float]) -> str:
    plan = json.loads((DATA / "field_survey.plan").read_text())
    survey = plan["mission"]["items"][1]
    survey["polygon"] = ring
    survey["angle"] = 0
    calc = survey["TransectStyleComplexItem"]["CameraCalc"]
    calc.update(ValueSetIsDistance=True, DistanceToSurface=8.0, FrontalOverlap=30, SideOverlap=30)
    plan["mission"]["plannedHomePosition"] = list(home)
    return json.dumps(plan, indent=4)


async def test_kml_and_plan_are_accepted_and_planned_like_json(tmp_path: Path) -> None:
    async with running_daemon(tmp_path) as flight:
        for _ in range(200):  # the autopilot's home arrives a moment after the link
            home = flight.daemon.home_lla()
            if home is not None:
                break
            await asyncio.sleep(0.05)
        assert home is not None
        ring = _field_latlon(home)
        kml = tmp_path / "field.kml"
        kml.write_text(_kml(ring))
        where = ("--connect", flight.zenoh_endpoint, "--vehicle", "test1")
        code, out, err = await _onboard("submit", str(kml), *SETTINGS, *where)
        assert code == 0, (out, err)
        assert out.splitlines()[0] == f"{kml}: KML"
        assert "accepted: mission " in out
        mission = flight.daemon.mission
        assert mission is not None
        equivalent = {
            "area": ring,
            "camera": "gopro-hero8-wide",
            "altitude_m": 8.0,
            "overlap_front": 0.3,
            "overlap_side": 0.3,
        }
        expected = task_for_request(
            decode_request(json.dumps(equivalent)), load_config(), load_camera_library(), home
        )
        np.testing.assert_allclose(
            mission.task.grid.viewpoints, expected.grid.viewpoints, atol=1e-6
        )
        assert mission.request.name == "Small field"  # the KML Document name
        await flight.wait_state("READY", timeout_s=60.0)
        code, out, err = await _onboard("abort", *where)
        assert code == 0, (out, err)
        await flight.wait_state("IDLE", timeout_s=30.0)

        # The same field as QGroundControl writes it, camera by sensor: the GoPro's FOV
        # entry has no sensor, so the plan's camera is the --camera the pilot gives.
        plan = tmp_path / "field.plan"
        plan.write_text(_plan(ring, home))
        code, out, err = await _onboard("submit", str(plan), "--camera", "gopro-hero8-wide", *where)
        assert code == 0, (out, err)
        assert "ignored: TurnAroundDistance" in out
        mission = flight.daemon.mission
        assert mission is not None and mission.request.name == "field.plan"
        expected_plan = task_for_request(
            decode_request(json.dumps({**equivalent, "sweep_angle_deg": 0.0})),
            load_config(),
            load_camera_library(),
            home,
        )
        np.testing.assert_allclose(
            mission.task.grid.viewpoints, expected_plan.grid.viewpoints, atol=1e-6
        )
