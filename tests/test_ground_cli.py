"""The ground-station commands a pilot types: submit --wait, status, abort.

They run as real processes against a real daemon (simulator, MAVSDK, Zenoh, MCAP).
"""

from __future__ import annotations

import asyncio
import io
import os
import re
import sys
import threading
from collections.abc import Callable
from pathlib import Path

import pytest
from daemon_harness import request_json, running_daemon
from rich.console import Console

from onboard.commands._ground import PlainLines, ProgressBar, follow, status_table, status_view
from onboard.comms.messages import Status

ZENOH_INTERNALS = re.compile(r"\.rs:\d+|/\.cargo/|Single\(")


async def _onboard(
    *args: str, timeout_s: float = 120.0, stdin: bytes | None = None
) -> tuple[int, str, str]:
    process = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "onboard.cli",
        *args,
        stdin=asyncio.subprocess.PIPE if stdin is not None else asyncio.subprocess.DEVNULL,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    out, err = await asyncio.wait_for(process.communicate(stdin), timeout=timeout_s)
    assert process.returncode is not None
    return process.returncode, out.decode(), err.decode()


@pytest.mark.slow
async def test_submit_wait_follows_the_mission_and_prints_the_recording(tmp_path: Path) -> None:
    request = tmp_path / "request.json"
    request.write_text(request_json(start=False))
    async with running_daemon(tmp_path) as flight:
        where = ("--connect", flight.zenoh_endpoint, "--vehicle", "test1")
        code, out, err = await _onboard("status", *where)
        assert code == 0, err
        table = dict(re.split(r"\s{2,}", line, maxsplit=1) for line in out.splitlines())
        assert table["vehicle"] == "test1" and table["state"] == "IDLE"
        assert table["mission"] == "-" and table["viewpoint"] == "-"
        assert list(table) == [
            "vehicle",
            "state",
            "mission",
            "viewpoint",
            "progress",
            "ETA",
            "recording",
            "message",
            "last error",
            "as of",
        ]
        code, out, err = await _onboard("abort", *where)
        assert code == 1 and "refused (not_ready): no mission to abort" in err
        code, out, err = await _onboard(
            "submit", str(request), *where, "--start", "--wait", timeout_s=150.0
        )
        assert code == 0, (out, err)
        lines = out.splitlines()
        assert lines[0].startswith("accepted: mission ")
        mission_id = lines[0].split()[-1]
        progress = "\n".join(lines[1:])
        assert "SURVEY" in progress and "viewpoint" in progress and "ETA" in progress
        assert "\x1b" not in out and "\r" not in out  # a pipe gets plain lines, no bar
        assert len(lines) == len(set(lines))  # a line only when something changed
        assert lines[-1].startswith("recording: ") and lines[-1].endswith(f"_{mission_id}.mcap")
        assert Path(lines[-1].removeprefix("recording: ")).is_file()
        code, out, err = await _onboard("status", *where, "--json")
        assert code == 0 and '"state":"IDLE"' in out and mission_id in out
        code, out, err = await _onboard("status", *where)
        table = dict(re.split(r"\s{2,}", line, maxsplit=1) for line in out.splitlines())
        assert table["mission"] == mission_id and table["recording"].endswith(".mcap")


async def test_an_unreachable_drone_names_the_endpoint_and_what_to_check() -> None:
    code, out, err = await _onboard("status", "--connect", "tcp/127.0.0.1:9", "--timeout", "1")
    assert code == 1 and out == ""
    assert err.startswith("onboard status: cannot reach the drone at tcp/127.0.0.1:9: ")
    assert "zenoh.listen" in err and "--credentials" in err and "systemctl status onboard" in err
    assert ZENOH_INTERNALS.search(err) is None, err
    code, _out, err = await _onboard(
        "submit",
        "-",
        "--connect",
        "tcp/127.0.0.1:9",
        "--connect",
        "tcp/127.0.0.1:10",
        "--timeout",
        "1",
        stdin=request_json().encode(),
    )
    assert code == 1 and "cannot reach the drone at tcp/127.0.0.1:9, tcp/127.0.0.1:10" in err
    assert ZENOH_INTERNALS.search(err) is None, err


@pytest.mark.slow
async def test_a_bad_request_is_a_clear_error(tmp_path: Path) -> None:
    request = tmp_path / "bad.json"
    request.write_text(request_json(overlap_front=1.5))
    async with running_daemon(tmp_path) as flight:
        code, _out, err = await _onboard(
            "submit", str(request), "--connect", flight.zenoh_endpoint, "--vehicle", "test1"
        )
        assert code == 1
        assert "refused (invalid) [overlap_front]" in err
        code, _out, err = await _onboard(
            "status",
            "--connect",
            flight.zenoh_endpoint,
            "--vehicle",
            "nosuchdrone",
            "--timeout",
            "1",
        )
        assert code == 1
        assert f"no answer on onboard/nosuchdrone/command via {flight.zenoh_endpoint}" in err
        assert "--vehicle nosuchdrone is its vehicle_id" in err


# ---- the display, without a daemon -----------------------------------------------------------


def _status(state: str, viewpoint: int = 0, eta: float | None = None, **kw: object) -> Status:
    return Status(
        vehicle_id="d1",
        state=state,
        mission_id="m1",
        viewpoint=viewpoint,
        viewpoints=10,
        eta_s=eta,
        time=1000.0,
        **kw,
    )  # type: ignore[arg-type]


def test_the_status_table() -> None:
    status = _status("SURVEY", 3, 42.0, progress=0.25, recording="/r/x.mcap")
    lines = status_table(status, now=1002.5).splitlines()
    assert lines == [
        "vehicle     d1",
        "state       SURVEY",
        "mission     m1",
        "viewpoint   3/10",
        "progress    25 %",
        "ETA         42 s",
        "recording   /r/x.mcap",
        "message     -",
        "last error  -",
        "as of       2.5 s ago",
    ]


def test_a_terminal_gets_a_progress_bar_with_viewpoint_eta_and_state() -> None:
    screen = io.StringIO()
    bar = ProgressBar(Console(file=screen, force_terminal=True, width=100))
    for status in (
        _status("PLANNING"),
        _status("SURVEY", 3, 42.0),
        _status("SURVEY", 7, 12.0),
        _status("IDLE", 10),
    ):
        bar.update(status)
    bar.close()
    text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", screen.getvalue())
    assert "viewpoint 7/10" in text and "ETA 12 s" in text and "SURVEY" in text
    assert "viewpoint 10/10" in text
    # each state change is printed once above the bar
    assert [
        line.split()[0]
        for line in text.splitlines()
        if line.startswith(("PLAN", "SURV", "IDLE")) and "m1" in line
    ][:3] == ["PLANNING", "SURVEY", "IDLE"]


def test_the_view_follows_the_output() -> None:
    assert isinstance(status_view(io.StringIO()), PlainLines)
    leader, follower = os.openpty()
    try:
        with open(follower, "w", closefd=False) as terminal:
            view = status_view(terminal)
            assert isinstance(view, ProgressBar)
            view.close()
    finally:
        os.close(leader)
        os.close(follower)


class _HandshakeLines(PlainLines):
    """PlainLines that says when ``follow`` has taken a status, so the feed sends the next
    one only then (no sleep decides what ``follow`` sees)."""

    def __init__(self, out: list[str]) -> None:
        super().__init__(out.append)
        self.taken = threading.Event()

    def update(self, status: Status) -> None:
        super().update(status)
        self.taken.set()


def test_follow_shows_this_mission_until_it_is_over() -> None:
    shown: list[str] = []
    view = _HandshakeLines(shown)
    statuses = [
        _status("PLANNING"),
        _status("SURVEY", 3, 40.0),
        _status("SURVEY", 3, 40.0),
        Status(vehicle_id="d1", state="IDLE", mission_id="m1", time=1.0),
    ]

    def subscribe(callback: Callable[[Status], None]) -> None:
        def feed() -> None:
            for status in statuses:
                view.taken.clear()
                callback(status)
                view.taken.wait(timeout=5.0)

        threading.Thread(target=feed, daemon=True).start()

    final = follow(subscribe, "m1", timeout_s=10.0, view=view)
    assert final is not None and final.state == "IDLE"
    assert [line.split()[0] for line in shown] == ["PLANNING", "SURVEY", "IDLE"]


def test_zenohs_source_location_is_dropped_from_its_errors() -> None:
    from onboard.comms.client import zenoh_reason

    raw = (
        "Unable to connect to any of [Single(tcp/10.0.0.2:7447)]!  at /root/.cargo/git/"
        "checkouts/zenoh-9c599d5ef3e0480e/cc83980/zenoh/src/net/runtime/orchestrator.rs:447."
    )
    assert zenoh_reason(RuntimeError(raw)) == "Unable to connect to any of [tcp/10.0.0.2:7447]"
    assert zenoh_reason(RuntimeError("")) == "RuntimeError"


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["status", "--timeout", "-1"], "argument --timeout: must be a finite number of seconds"),
        (["submit", "x.plan", "--max-wait", "nan"], "argument --max-wait: must be a finite"),
        (["status", "--connect", "garbage"], "argument --connect: 'garbage' is not a Zenoh"),
        (["abort", "--connect", "tcp/127.0.0.1:7447", "--timeout", "abc"], "is not a number"),
    ],
)
def test_bad_ground_options_are_one_line_not_a_traceback(capsys, argv, message):
    """``--timeout -1`` was zenoh's ValueError traceback ("negative timeout"), ``--connect
    garbage`` its Json5Err; argparse's own errors printed the whole usage first."""
    from onboard.cli import main

    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"onboard {argv[0]}: error: "), err
    assert message in err[0], err
