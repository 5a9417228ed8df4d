"""Recorder cost on the event loop: write() time per message at flight rates, file size.

Prints figures; no pass/fail (the daemon's budget is the 20 ms setpoint period).
"""

from __future__ import annotations

import statistics
import tempfile
import time

from onboard.comms import messages as m
from onboard.record.reader import read_recording
from onboard.record.writer import McapRecorder


def main() -> None:
    with tempfile.TemporaryDirectory() as directory:
        recorder = McapRecorder(directory, "bench", flush_interval_s=0.5)
        costs: list[float] = []
        n, rate_hz = 5000, 1000.0
        start = time.perf_counter()
        for i in range(n):
            message = m.SetpointRecord(
                t=i / 50,
                position_ned=(i * 0.1, 2.0, -40.0),
                velocity_ned=(5.0, 0.1, 0.0),
                acceleration_ned=(0.2, 0.0, 9.81),
                send_time=time.time(),
                late_s=0.0002,
            )
            t0 = time.perf_counter()
            recorder.write("/setpoint", message)
            costs.append(time.perf_counter() - t0)
            while time.perf_counter() < start + (i + 1) / rate_hz:
                pass
        t0 = time.perf_counter()
        summary = recorder.close()
        close_s = time.perf_counter() - t0
        assert summary.path is not None
        size = summary.path.stat().st_size
        recording = read_recording(summary.path)
    costs.sort()
    print(f"write() at {rate_hz:.0f} msg/s, {n} messages:")
    print(
        f"  median {statistics.median(costs) * 1e6:.1f} us, p99 {costs[int(0.99 * n)] * 1e6:.1f} us,"
        f" max {costs[-1] * 1e6:.1f} us"
    )
    print(
        f"  close() {close_s * 1e3:.1f} ms, chunks {summary.chunks_flushed}, dropped {summary.dropped}"
    )
    print(
        f"  file {size} bytes = {size / n:.1f} bytes/message (zstd), read back {len(recording.messages)}"
    )


if __name__ == "__main__":
    main()
