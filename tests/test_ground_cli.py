"""The ground-station commands a pilot types: submit --wait, status, abort.

They run as real processes against a real daemon (simulator, MAVSDK, Zenoh, MCAP).
"""

from __future__ import annotations

import asyncio
import sys
from pathlib import Path

import pytest
from daemon_harness import request_json, running_daemon

pytestmark = pytest.mark.slow


async def _onboard(*args: str, timeout_s: float = 120.0) -> tuple[int, str, str]:
    process = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "onboard.cli", *args,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
    )
    out, err = await asyncio.wait_for(process.communicate(), timeout=timeout_s)
    assert process.returncode is not None
    return process.returncode, out.decode(), err.decode()


async def test_submit_wait_follows_the_mission_and_prints_the_recording(tmp_path: Path) -> None:
    request = tmp_path / "request.json"
    request.write_text(request_json(start=False))
    async with running_daemon(tmp_path) as flight:
        where = ("--connect", flight.zenoh_endpoint, "--vehicle", "test1")
        code, out, err = await _onboard("status", *where)
        assert code == 0, err
        assert out.startswith("IDLE")
        code, out, err = await _onboard("abort", *where)
        assert code == 1 and "refused (not_ready): no mission to abort" in err
        code, out, err = await _onboard("submit", str(request), *where, "--start", "--wait",
                                        timeout_s=150.0)
        assert code == 0, (out, err)
        lines = out.splitlines()
        assert lines[0].startswith("accepted: mission ")
        mission_id = lines[0].split()[-1]
        progress = "\n".join(lines[1:])
        assert "SURVEY" in progress and "viewpoint" in progress and "ETA" in progress
        assert lines[-1].startswith("recording: ") and lines[-1].endswith(f"_{mission_id}.mcap")
        assert Path(lines[-1].removeprefix("recording: ")).is_file()
        code, out, err = await _onboard("status", *where, "--json")
        assert code == 0 and '"state":"IDLE"' in out and mission_id in out


async def test_unreachable_drone_and_bad_request_are_clear_errors(tmp_path: Path) -> None:
    request = tmp_path / "bad.json"
    request.write_text(request_json(overlap_front=1.5))
    code, _out, err = await _onboard("status", "--connect", "tcp/127.0.0.1:9", "--timeout", "1")
    assert code == 1 and "onboard status:" in err
    async with running_daemon(tmp_path) as flight:
        code, _out, err = await _onboard(
            "submit", str(request), "--connect", flight.zenoh_endpoint, "--vehicle", "test1"
        )
        assert code == 1
        assert "refused (invalid) [overlap_front]" in err
