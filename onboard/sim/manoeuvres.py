"""The twin manoeuvres: setpoint profiles flown on PX4 SITL and on ``onboard sim``, and
their tracking figures (pure, no I/O).

Each manoeuvre is a path (a polyline from the hover point) and a speed profile along it.
Speed changes use raised-cosine acceleration ramps, ``a(t) = a_pk (1 - cos(2 pi t / T)) / 2``,
so the acceleration setpoint is continuous, as a planner's would be; an "abrupt" end
instead jumps the setpoint to rest at the end point, which is what a stop-and-go plan or
an aborted line hands the autopilot. After the path the setpoint holds the end point for
``hold_s`` so overshoot and settling are part of what is measured.

The same object is a ``Trajectory`` (``duration`` + ``sample(t)``) for the project's
``SetpointStreamer``, so PX4 and the simulator receive exactly the same 50 Hz stream.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Sample:
    position: Vec3
    velocity: Vec3
    acceleration: Vec3


@dataclass(frozen=True)
class SpeedProfile:
    """Distance, speed and acceleration along the path: ramp up, cruise, brake or stop."""

    length_m: float
    speed_m_s: float
    accel_peak_m_s2: float
    smooth_stop: bool = True

    def __post_init__(self) -> None:
        for name in ("length_m", "speed_m_s", "accel_peak_m_s2"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"SpeedProfile.{name} must be > 0")
        ramps = (2 if self.smooth_stop else 1) * self.ramp_length_m
        if ramps > self.length_m:
            raise ValueError("SpeedProfile: the ramps are longer than the path")

    @property
    def ramp_s(self) -> float:
        """Duration of one raised-cosine ramp (its mean acceleration is a_pk / 2)."""
        return 2.0 * self.speed_m_s / self.accel_peak_m_s2

    @property
    def ramp_length_m(self) -> float:
        return 0.5 * self.speed_m_s * self.ramp_s

    @property
    def end_s(self) -> float:
        """When the setpoint reaches the end of the path."""
        ramps = 2 if self.smooth_stop else 1
        cruise = self.length_m - ramps * self.ramp_length_m
        return ramps * self.ramp_s + cruise / self.speed_m_s

    def _ramp_up(self, t: float) -> tuple[float, float, float]:
        a_pk, w = self.accel_peak_m_s2, 2.0 * math.pi / self.ramp_s
        a = 0.5 * a_pk * (1.0 - math.cos(w * t))
        v = 0.5 * a_pk * (t - math.sin(w * t) / w)
        s = 0.5 * a_pk * (0.5 * t * t - (1.0 - math.cos(w * t)) / (w * w))
        return s, v, a

    def along(self, t: float) -> tuple[float, float, float]:
        """(distance, speed, acceleration) at ``t`` s after the start."""
        if t <= 0.0:
            return (0.0, 0.0, 0.0)
        if t >= self.end_s:
            return (self.length_m, 0.0, 0.0)
        if t < self.ramp_s:
            return self._ramp_up(t)
        brake_start = self.end_s - self.ramp_s if self.smooth_stop else self.end_s
        if t < brake_start:
            return (self.ramp_length_m + self.speed_m_s * (t - self.ramp_s), self.speed_m_s, 0.0)
        s_rev, v, a = self._ramp_up(self.end_s - t)  # braking mirrors the ramp up in time
        return (self.length_m - s_rev, v, -a)


@dataclass(frozen=True)
class Manoeuvre:
    """A speed profile along a polyline of legs from ``origin`` (NED), then a hold."""

    name: str
    legs: tuple[Vec3, ...]  # displacement of each leg (m, NED)
    profile: SpeedProfile
    origin: Vec3 = (0.0, 0.0, 0.0)
    hold_s: float = 10.0

    @property
    def duration(self) -> float:
        return self.profile.end_s + self.hold_s

    @property
    def end_point(self) -> Vec3:
        x, y, z = self.origin
        for leg in self.legs:
            x, y, z = x + leg[0], y + leg[1], z + leg[2]
        return (x, y, z)

    @property
    def final_direction(self) -> Vec3:
        leg = self.legs[-1]
        n = math.sqrt(sum(c * c for c in leg))
        return (leg[0] / n, leg[1] / n, leg[2] / n)

    def at_origin(self, origin: Sequence[float]) -> Manoeuvre:
        o = (float(origin[0]), float(origin[1]), float(origin[2]))
        return Manoeuvre(self.name, self.legs, self.profile, o, self.hold_s)

    def sample(self, t: float) -> Sample:
        s, v, a = self.profile.along(t)
        x, y, z = self.origin
        for i, leg in enumerate(self.legs):
            n = math.sqrt(sum(c * c for c in leg))
            d = (leg[0] / n, leg[1] / n, leg[2] / n)
            if s <= n or i == len(self.legs) - 1:
                k = min(s, n)
                return Sample(
                    (x + d[0] * k, y + d[1] * k, z + d[2] * k),
                    (d[0] * v, d[1] * v, d[2] * v),
                    (d[0] * a, d[1] * a, d[2] * a),
                )
            s -= n
            x, y, z = x + leg[0], y + leg[1], z + leg[2]
        raise AssertionError("unreachable: a manoeuvre has at least one leg")


def twin_manoeuvres() -> tuple[Manoeuvre, ...]:
    """The four manoeuvres of the twin tests (issue 10), from the hover point."""
    return (
        Manoeuvre("line_3ms_smooth", ((30.0, 0.0, 0.0),), SpeedProfile(30.0, 3.0, 3.0)),
        Manoeuvre(
            "line_3ms_abrupt",
            ((30.0, 0.0, 0.0),),
            SpeedProfile(30.0, 3.0, 3.0, smooth_stop=False),
        ),
        Manoeuvre("dash_10ms", ((100.0, 0.0, 0.0),), SpeedProfile(100.0, 10.0, 4.0)),
        Manoeuvre(
            "corner_5ms",
            ((25.0, 0.0, 0.0), (0.0, 25.0, 0.0)),
            SpeedProfile(50.0, 5.0, 3.0),
        ),
    )


FIGURE_NAMES = (
    "rms_h_m",
    "p95_h_m",
    "max_h_m",
    "rms_3d_m",
    "p95_3d_m",
    "max_3d_m",
    "overshoot_m",
    "flown_time_s",
)


def _percentile(sorted_values: Sequence[float], q: float) -> float:
    idx = min(len(sorted_values) - 1, max(0, math.ceil(q * len(sorted_values)) - 1))
    return sorted_values[idx]


def tracking_figures(
    manoeuvre: Manoeuvre, samples: Sequence[tuple[float, Vec3]], settle_m: float = 0.5
) -> dict[str, float]:
    """Figures of a flight: ``samples`` are (t since the trajectory's t = 0, position NED).

    Errors compare the vehicle with the setpoint at the same instant over the whole
    manoeuvre including the hold. Overshoot is how far the vehicle went past the end
    point along the last leg. Flown time is when the vehicle came within ``settle_m``
    (horizontally) of the end point for good.
    """
    window = [(t, p) for t, p in samples if 0.0 <= t <= manoeuvre.duration]
    if len(window) < 20:
        raise ValueError(f"tracking_figures: only {len(window)} samples in the manoeuvre")
    eh: list[float] = []
    e3: list[float] = []
    for t, p in window:
        r = manoeuvre.sample(t).position
        dx, dy, dz = p[0] - r[0], p[1] - r[1], p[2] - r[2]
        eh.append(math.hypot(dx, dy))
        e3.append(math.sqrt(dx * dx + dy * dy + dz * dz))
    end, d = manoeuvre.end_point, manoeuvre.final_direction
    past = [sum((p[i] - end[i]) * d[i] for i in range(3)) for _, p in window]
    far = [t for t, p in window if math.hypot(p[0] - end[0], p[1] - end[1]) > settle_m]
    figures: dict[str, float] = {}
    for tag, errs in (("h", eh), ("3d", e3)):
        ordered = sorted(errs)
        figures[f"rms_{tag}_m"] = math.sqrt(sum(e * e for e in errs) / len(errs))
        figures[f"p95_{tag}_m"] = _percentile(ordered, 0.95)
        figures[f"max_{tag}_m"] = ordered[-1]
    figures["overshoot_m"] = max(0.0, max(past))
    figures["flown_time_s"] = max(far) if far else 0.0
    return {name: figures[name] for name in FIGURE_NAMES}


def within_band(sim: float, px4: float, rel: float = 0.25, floor_m: float = 0.2) -> bool:
    """Issue 10's band: within ``rel`` of PX4, or within ``floor_m`` where PX4 < 0.8."""
    if px4 < 0.8:
        return abs(sim - px4) <= floor_m
    return abs(sim - px4) <= rel * abs(px4)


# PX4 v1.16.0 SITL (SIH quadrotor, default parameters) flown by the twin client through
# MAVSDK on this project's 2-core machine (load average 6-10 from other work), horizontal
# RMS / p95 / max (m) and flown time (s). The reference below is run 2; all runs:
#   smooth line  run1* 0.945/1.605/1.664  run2 0.867/1.410/1.455/20.7
#                run3 0.836/1.381/1.682/18.7  run4 0.915/1.447/1.850/21.1
#   abrupt stop  run1* 0.933/1.456/1.503  run2 0.956/1.544/1.605/21.0
#                run3 0.904/1.613/1.674/19.0  run4 1.014/1.594/1.663/21.0
#   10 m/s dash  run1* 4.313/7.351/7.544  run2 4.401/8.490/8.774/24.0
#                run3 4.821/9.071/10.011/23.5  run5 5.300/10.504/10.968/25.0
#   corner 5 m/s run1* 1.694/3.243/3.413  run2 1.611/3.298/3.691/19.3
#                run3 1.807/3.836/4.300/18.8
# (* 5 s hold: flown time not comparable.) PX4 ran at 0.983-0.988x real time (lockstep).
# Later runs (same build, sim2): run6 smooth 0.886/1.345/1.378/20.1, dash 5.216/9.990/
#   10.287/25.0; run7 smooth 0.915/1.505/1.543/21.1, abrupt 1.048/1.733/1.810/21.0,
#   dash 4.368/8.326/8.676/24.3, corner 1.692/3.543/4.552/19.8 (0.983-0.988x);
#   run8 smooth 0.905/1.445/1.474/21.2, dash 4.357/8.392/8.732/24.2; run9 smooth
#   0.897/1.343/1.375/20.2, abrupt 0.955/1.646/1.857/21.0, dash 3.588/6.522/6.832/24.1,
#   corner 1.856/3.738/3.990/19.5. The simulator on seed 1234 (through MAVSDK): smooth
#   0.671/1.090/1.165/16.3, abrupt 0.913/1.397/1.485/21.0, dash 3.687/6.414/6.491/25.0,
#   corner 1.455/3.204/3.550/23.3: the smooth line stays ~0.23 m RMS under PX4 (PX4's
#   cross-track wander during the line and the hold is larger than the model's).
# 16 Dec (twin branch; the simulator with PX4's control-allocation desaturation):
#   run10 smooth 0.886/1.318/1.342/20.2, abrupt 0.911/1.562/1.611/21.0, dash 3.560/
#   6.492/6.799/23.9, corner 1.829/3.748/4.025/19.2; run11 smooth 0.829/1.476/1.522/17.5,
#   abrupt 1.018/1.540/1.618/20.2, dash 5.043/9.744/10.060/25.0, corner 1.964/3.747/
#   3.979/19.1; run12 (under SCHED_RR, as the twin test now flies) smooth 0.891/1.346/
#   1.363/20.3, abrupt 0.917/1.569/1.611/21.0, dash 3.548/6.494/6.799/23.8, corner 1.827/
#   3.804/4.115/19.0 (0.984-0.989x). The simulator in run12's test (seed 1234): smooth
#   0.672/1.099/1.165/16.3, abrupt 0.915/1.395/1.485/21.0, dash 3.681/6.402/6.482/25.0,
#   corner 1.430/3.108/3.423/23.3; run13 (SCHED_RR) smooth 0.829/1.489/1.534/17.5, abrupt
#   1.049/1.544/1.841/21.0, dash 4.482/8.663/8.953/25.0, corner 1.735/3.207/3.481/20.3
#   (0.986x), the simulator in that test smooth 0.674/1.099/1.167/16.3, abrupt 0.915/
#   1.396/1.489/21.0, dash 3.678/6.397/6.484/25.0, corner 1.423/3.090/3.412/23.3: PX4's
#   own spread from run to run is wider than the bands on the smooth line's p95 and the
#   dash (dash RMS 3.55-5.30 m over 13 runs); the simulator sits at its low end. Along the track the two agree (smooth line along-track
#   RMS PX4 0.75-0.76 m, model 0.70-0.80 m); across it PX4 wanders more (0.29-0.56 m
#   against 0.21-0.26 m): EKF2's heading error (onboard.sim.estimator's notes). On the
#   dash the true speed at the tilt limit follows EKF2's pitch error: 9.2-9.8 m/s in
#   run10, 9.0-9.5 m/s in run11 at the same estimated 45 deg.
# 16 Dec, later (twin branch, SCHED_RR, 0.985-0.989x): run14 smooth 0.933/1.449/1.487/
#   21.2, abrupt 1.011/1.617/1.681/21.0, dash 4.430/8.574/8.928/24.4, corner 1.654/3.443/
#   3.784/19.9; run15 smooth 0.894/1.383/1.437/20.0, abrupt 0.903/1.560/1.634/21.0, dash
#   3.741/6.952/7.176/23.6, corner 1.819/3.811/4.140/18.9; run16 smooth 0.893/1.343/
#   1.375/20.2, abrupt 0.907/1.552/1.596/21.0, dash 3.470/6.295/6.607/23.7, corner 1.831/
#   3.817/4.133/19.1; run17 (in the twin test) smooth 0.909/1.442/1.483/21.1, abrupt
#   1.004/1.601/1.669/21.0, dash 4.294/8.193/8.513/24.3, corner 1.648/3.446/3.819/19.8.
#   The simulator with EKF2's heading error (onboard.sim.ins_filter) in that test
#   (seed 1234): smooth 0.872/1.373/1.441/20.2, abrupt 0.819/1.521/1.631/16.7, dash
#   3.692/6.539/6.673/25.0, corner 1.549/3.273/3.591/23.3: the smooth line's cross-track
#   wander now comes out (RMS 0.67 -> 0.87 m). run18 (test, with the accelerometer bias
#   states) PX4 smooth 0.888/1.425/1.473/20.9, abrupt 0.987/1.556/1.626/21.0, dash 4.415/
#   8.295/8.622/24.7, corner 1.682/3.313/3.618/20.1, simulator 0.877/1.386/1.452/20.2,
#   0.818/1.514/1.619/16.7, 3.908/7.146/7.359/25.0, 1.565/3.282/3.585/23.3; run19 (test,
#   onboard.sim.ins_filter) PX4 0.943/1.436/1.478/20.7, 0.928/1.556/1.614/21.0, 3.586/
#   6.549/6.851/24.1, 1.821/3.666/3.910/19.6, simulator 0.883/1.404/1.472/20.4, 0.809/
#   1.493/1.600/16.7, 4.115/7.748/8.000/25.0, 1.555/3.291/3.608/23.3. The same simulator
#   on other seeds (through MAVSDK): seed 1 0.847/1.345/1.366, 0.824/1.487/1.572, 3.832/
#   7.151/7.399, 1.659/3.480/3.835; seed 2 0.589/1.048/1.118, 0.854/1.456/1.578, 3.939/
#   7.427/7.675, 1.377/2.661/3.060: seed 2's smooth line is outside the band against all
#   six PX4 runs of the day (onboard.sim.estimator: the heading error PX4 builds up in the
#   hover after take-off is not modelled).
# Run 6's ulog: the client's figures equal PX4's own (trajectory_setpoint against
# vehicle_local_position in PX4's clock: smooth 0.883/1.342/1.362, dash 5.194/9.965/
# 10.213), the client's telemetry stamps trail PX4's samples by 3-4 ms: the link and
# the telemetry streams add nothing; the spread and the late settling are EKF2's
# (onboard.sim.estimator).
PX4_V116_MEASURED: dict[str, dict[str, float]] = {
    "line_3ms_smooth": {
        "rms_h_m": 0.867,
        "p95_h_m": 1.41,
        "max_h_m": 1.455,
        "flown_time_s": 20.722,
    },
    "line_3ms_abrupt": {
        "rms_h_m": 0.956,
        "p95_h_m": 1.544,
        "max_h_m": 1.605,
        "flown_time_s": 20.972,
    },
    "dash_10ms": {"rms_h_m": 4.401, "p95_h_m": 8.49, "max_h_m": 8.774, "flown_time_s": 24.042},
    "corner_5ms": {"rms_h_m": 1.611, "p95_h_m": 3.298, "max_h_m": 3.691, "flown_time_s": 19.288},
}
