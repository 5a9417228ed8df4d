"""Stop-and-go: rest-to-rest straight lines between waypoints, in closed form.

Slow, but it needs no solver and is feasible for every valid problem, so the planner always
has a verified trajectory to return when the solvers fail or the time limit runs out. With
drag the phases are the exact exponential ones of :mod:`onboard.planning.lines`.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from onboard.planning.leg_speed import leg_bound
from onboard.planning.legs import axis_acceleration, cruise_speed_cap, make_layout
from onboard.planning.lines import phase_distance, ramp_time, rest_to_rest
from onboard.planning.problem import FloatArray, PlanningProblem
from onboard.planning.trajectory import PiecewiseThrustTrajectory


def _rest_to_rest(
    problem: PlanningProblem, start: FloatArray, end: FloatArray
) -> list[tuple[float, FloatArray]]:
    g = problem.gravity
    delta = end - start
    length = float(np.linalg.norm(delta))
    if length < 1e-12:
        return []
    unit = delta / length
    a = axis_acceleration(problem, unit)
    cap = cruise_speed_cap(problem, unit, a)
    return [
        (t, along * unit - g) for t, along, _ in rest_to_rest(length, cap, a, problem.drag_per_s)
    ]


def stop_and_go(problem: PlanningProblem) -> PiecewiseThrustTrajectory:
    """Brake to rest, then fly each leg rest to rest; reach the end velocity on the last.

    Raises ValueError only if drag makes the end velocity unreachable along its direction.
    """
    g = problem.gravity
    k = problem.drag_per_s
    layout = make_layout(problem, 0)
    points = layout.path_points
    pieces: list[tuple[float, FloatArray]] = []
    index: list[int] = [-1] if layout.starts_on_first_waypoint else []
    position = problem.r0.astype(float).copy()
    speed0 = float(np.linalg.norm(problem.v0))
    if speed0 > 0.0:
        unit = problem.v0 / speed0
        a = axis_acceleration(problem, unit)
        t = ramp_time(k, speed0, 0.0, -a)
        pieces.append((t, -a * unit - g))
        position = position + unit * phase_distance(k, speed0, -a, t)
    speed_end = float(np.linalg.norm(problem.v_end))
    first = 1 if layout.starts_on_first_waypoint else 0
    for leg in range(layout.n_legs):
        # each leg under its own bounds (v_max_horizontal_legs, v_max_vertical_legs)
        leg_problem = replace(problem, v_max_horizontal=leg_bound(problem, first + leg))
        if problem.v_max_vertical_legs is not None:
            vertical = float(problem.v_max_vertical_legs[first + leg])
            leg_problem = replace(
                leg_problem,
                v_max_up=min(problem.v_up, vertical),
                v_max_down=min(problem.v_down, vertical),
            )
        target = points[leg + 1]
        last = leg == layout.n_legs - 1
        before = len(pieces)
        if last and speed_end > 0.0:
            unit = problem.v_end / speed_end
            a = axis_acceleration(leg_problem, unit)
            if k > 0.0 and not speed_end < a / k:
                raise ValueError("end_velocity_ned: faster than the thrust can hold against drag")
            t = ramp_time(k, 0.0, speed_end, a)
            pre = target - unit * phase_distance(k, 0.0, a, t)
            pieces.extend(_rest_to_rest(leg_problem, position, pre))
            pieces.append((t, a * unit - g))
        else:
            pieces.extend(_rest_to_rest(leg_problem, position, target))
        if len(pieces) == before:  # already there: a zero-length piece marks the waypoint
            pieces.append((0.0, -g.copy()))
        position = target.copy()
        index.append(len(pieces) - 1)
    dt = np.array([p[0] for p in pieces])
    thrust = np.array([p[1] for p in pieces]).reshape(-1, 3)
    return PiecewiseThrustTrajectory(
        problem.r0, problem.v0, dt, thrust, tuple(index), g, drag_per_s=k
    )
