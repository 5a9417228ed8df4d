"""The systemd unit: what the service promises, checked by systemd's own verifier."""

from __future__ import annotations

import configparser
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parent.parent / "systemd" / "onboard.service"


def _service() -> configparser.SectionProxy:
    parser = configparser.ConfigParser(strict=False, interpolation=None)
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    parser.read_string(UNIT.read_text())
    return parser["Service"]


def test_unit_promises_notify_watchdog_restart_and_a_dedicated_user() -> None:
    service = _service()
    assert service["Type"] == "notify"
    assert service["WatchdogSec"].rstrip("s").isdigit()
    assert service["Restart"] == "on-failure"
    assert service["User"] == "onboard" and service["User"] != "root"
    assert service["StateDirectory"] == "onboard"
    assert service["ConfigurationDirectory"] == "onboard"
    assert service["KillSignal"] == "SIGTERM"
    # Long enough to hold, end the mission and close the recording (daemon grace is 30 s).
    assert int(service["TimeoutStopSec"].rstrip("s")) >= 45
    assert "daemon --config /etc/onboard/onboard.toml" in service["ExecStart"]
    # Hardening that would break the serial port or Zenoh must stay off.
    assert "PrivateDevices" not in service
    assert "AF_INET" in service["RestrictAddressFamilies"]
    assert "dialout" in service["SupplementaryGroups"]


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_analyze_verify_accepts_the_unit(tmp_path: Path) -> None:
    # Point ExecStart at this checkout's entry point: verify checks it is executable.
    onboard = Path(sys.executable).with_name("onboard")
    assert onboard.exists(), "the package's console script is not installed"
    unit = tmp_path / "onboard.service"
    unit.write_text(UNIT.read_text().replace("/opt/onboard/.venv/bin/onboard", str(onboard)))
    result = subprocess.run(
        ["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    assert "onboard.service" not in result.stderr, result.stderr
