"""``onboard sim``: run the PX4-like simulated autopilot until SIGINT/SIGTERM.

Real time only (the product's timing is what is being tested). Prints one ``ready`` line
with the ports once the first heartbeat is out, so a parent process can wait for it.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from types import FrameType

from onboard.sim.autopilot import SimulatedAutopilot
from onboard.sim.control import ControlServer
from onboard.sim.params import SimParams, parse_param_assignment

# PX4 SITL always flies on EKF2's estimate from noisy sensors, and that estimate's error is
# much of its tracking error. The demo survey flown by the daemon, `onboard analyze`'s
# tracking RMS / largest picture error across the lane / worst blur: PX4 v1.16 SITL 0.65 m /
# 0.70 m / 0.47 px at 4.73 m/s; this simulator on its true state 0.25 m / 0.34 m / 0.45 px at
# 4.46 m/s, on its estimate (seed 1) 0.41 m / 0.62 m / 0.47 px at 4.73 m/s, and 0.47 m /
# 0.64 m / 0.46 px at 4.65 m/s once PX4's hover-thrust estimator was modelled too. So
# ``onboard sim`` (and ``make demo``) flies on the estimate unless told otherwise, seeded so
# that a run can be flown again.
DEFAULT_SENSOR_NOISE_SEED = 1


def _host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    try:
        value = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"port {port!r} is not an integer") from None
    if not 0 < value < 65536:
        raise argparse.ArgumentTypeError(f"port {value} is outside 1..65535")
    return host, value


def _param(text: str) -> tuple[str, float]:
    try:
        return parse_param_assignment(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--target",
        type=_host_port,
        default=("127.0.0.1", 14540),
        help="where MAVSDK listens (udpin), HOST:PORT (default 127.0.0.1:14540)",
    )
    parser.add_argument(
        "--local-port", type=int, default=14580, help="UDP port the autopilot sends from"
    )
    parser.add_argument(
        "--param",
        type=_param,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="PX4 parameter in force from boot (repeatable), e.g. TRIG_MODE=1, SIH_KDV=0 "
        "(no drag), MPC_XY_VEL_P_ACC=2.5: the airframe is SIH's (SIH_*), the controller "
        "PX4 v1.16's (MPC_*, MC_*)",
    )
    parser.add_argument(
        "--control-port",
        type=int,
        default=None,
        help="loopback UDP port for JSON fault-injection requests (0 = pick one)",
    )
    parser.add_argument("--home", type=str, default=None, help="home LAT,LON,ALT_M")
    state = parser.add_mutually_exclusive_group()
    state.add_argument(
        "--sensor-noise",
        type=int,
        default=DEFAULT_SENSOR_NOISE_SEED,
        metavar="SEED",
        help="the seed of SIH's noisy IMU and GPS under EKF2's estimate, which the vehicle "
        f"flies on, as PX4 SITL does (default {DEFAULT_SENSOR_NOISE_SEED})",
    )
    state.add_argument(
        "--true-state",
        action="store_true",
        help="fly on the true state instead: no sensor noise, no estimate error (tracks "
        "about 2.5x better than PX4 SITL does)",
    )


def sensor_noise_seed(args: argparse.Namespace) -> int | None:
    """The seed the vehicle's estimate is flown with; None flies on the true state."""
    return None if args.true_state else int(args.sensor_noise)


def run(args: argparse.Namespace) -> int:
    seed = sensor_noise_seed(args)
    params = SimParams(sensor_noise_seed=seed)
    if args.home:
        try:
            lat, lon, alt = (float(x) for x in args.home.split(","))
            params = SimParams(
                home_lat_deg=lat, home_lon_deg=lon, home_alt_m=alt, sensor_noise_seed=seed
            )
        except ValueError as exc:
            print(f"onboard sim: --home: {exc}", file=sys.stderr)
            return 2
    if not 0 <= args.local_port < 65536:
        print(f"onboard sim: --local-port {args.local_port} outside 0..65535", file=sys.stderr)
        return 2
    try:
        sim = SimulatedAutopilot(
            params,
            local_port=args.local_port,
            target=args.target,
            boot_params=dict(args.param),
        )
    except OSError as exc:
        print(f"onboard sim: cannot bind UDP {args.local_port}: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:  # e.g. an airframe that cannot fly: --param SIH_T_MAX=1
        print(f"onboard sim: --param: {exc}", file=sys.stderr)
        return 2
    control: ControlServer | None = None
    if args.control_port is not None:
        control = ControlServer(sim, port=args.control_port).start()

    done = threading.Event()

    def _on_signal(_signum: int, _frame: FrameType | None) -> None:
        done.set()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    sim.start()
    ready = {
        "ready": True,
        "local_port": sim.local_port,
        "target": f"{sim.target[0]}:{sim.target[1]}",
        "mavsdk_url": sim.mavsdk_url,
        "control_port": control.port if control else None,
        "boot_params": dict(args.param),
        "sensor_noise_seed": sim.params.sensor_noise_seed,
    }
    print(json.dumps(ready), flush=True)
    try:
        while not done.wait(0.5):
            pass
    finally:
        if control is not None:
            control.stop()
        sim.stop()
    return 0
