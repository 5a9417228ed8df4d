"""``onboard plan``: the PROBLEM.json -> PLAN.json contract and its error lines."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from planner_cases import paper_grid_points

from onboard.cli import main
from onboard.planning.planfile import problem_from_json, trajectory_from_plan_json
from onboard.planning.problem import ProblemError

GRID = {
    "waypoints_ned": paper_grid_points().tolist(),
    "u_max": 12.0,
    "v_max": 10.0,
    "v_blur": None,
    "switching_points": 3,
}
CONTRACT = {
    "duration_s",
    "method",
    "status",
    "gravity_ned",
    "start",
    "pieces",
    "waypoint_piece_index",
    "waypoint_times_s",
    "timings_s",
    "verification",
}


def _write(tmp_path, obj, name="problem.json"):
    path = tmp_path / name
    path.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return path


def test_plan_json_contract(tmp_path, capsys):
    out = tmp_path / "plan.json"
    assert main(["plan", str(_write(tmp_path, GRID)), "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert set(data) >= CONTRACT
    assert data["method"] == "nlp-ball" and data["status"] == "optimal"
    assert data["verification"]["ok"] is True
    assert data["gravity_ned"] == [0.0, 0.0, 9.81]
    assert set(data["timings_s"]) >= {"socp", "nlp", "total"}
    assert data["waypoint_piece_index"][0] == -1
    assert len(data["waypoint_times_s"]) == 12
    assert math.isclose(sum(p["dt"] for p in data["pieces"]), data["duration_s"], rel_tol=1e-12)
    # waypoint i is reached at the end of piece waypoint_piece_index[i]
    traj = trajectory_from_plan_json(out.read_bytes())
    ends = np.cumsum([p["dt"] for p in data["pieces"]])
    times = [0.0 if i < 0 else ends[i] for i in data["waypoint_piece_index"]]
    assert np.allclose(times, data["waypoint_times_s"])
    assert np.allclose(traj.sample(np.array(times)).position, GRID["waypoints_ned"], atol=0.01)
    assert "nlp-ball" in capsys.readouterr().out


def test_plot_smooth_and_method(tmp_path, capsys):
    out = tmp_path / "plan.json"
    png = tmp_path / "plan.png"
    rc = main(
        [
            "plan",
            str(_write(tmp_path, GRID)),
            "--out",
            str(out),
            "--plot",
            str(png),
            "--method",
            "socp",
            "--smooth",
        ]
    )
    assert rc == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    data = json.loads(out.read_text())
    assert data["method"] == "socp"
    assert data["smoothing"]["thrust_needed_ratio"] > 0.5
    # what the smoothing needs is said, not only buried in PLAN.json
    smoothed = [line for line in capsys.readouterr().out.splitlines() if "smoothed:" in line]
    ratio = data["smoothing"]["thrust_needed_ratio"]
    within = "within" if data["smoothing"]["verification"]["ok"] else "NOT within"
    assert smoothed == [
        f"smoothed: {within} the limits, thrust {ratio:.2f} x u_max (the pieces, not the "
        "polynomials, are the plan)"
    ]


def test_optional_fields_and_merged_duplicates(tmp_path, capsys):
    problem = {
        "waypoints_ned": [[0, 0, -10], [0, 0, -10], [20, 0, -10], [20, 10, -10]],
        "u_max": 12.0,
        "v_max": 8.0,
        "v_blur": 4.0,
        "start": {"position_ned": [-5, 0, -10], "velocity_ned": [1, 0, 0]},
        "end_velocity_ned": [0, 0, 0],
    }
    out = tmp_path / "plan.json"
    assert main(["plan", str(_write(tmp_path, problem)), "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["start"]["velocity_ned"] == [1.0, 0.0, 0.0]
    assert len(data["waypoint_times_s"]) == 3
    assert data["waypoint_piece_index"][0] >= 0  # the start is not on the first waypoint
    assert any("merged" in n for n in data["notes"])
    assert "merged" in capsys.readouterr().out


BAD = [
    ({**GRID, "u_max": 9.0}, "u_max"),
    ({**GRID, "u_max": 9.81}, "u_max"),
    ({**GRID, "v_max": 0.0}, "v_max"),
    ({**GRID, "v_blur": 0.0}, "v_blur"),
    ({**GRID, "v_blur": -2.0}, "v_blur"),
    ({**GRID, "u_max": "12"}, "u_max"),
    ({**GRID, "switching_points": 2.5}, "switching_points"),
    ({**GRID, "waypoints_ned": [[0, 0, 0]]}, "waypoints_ned"),
    ({**GRID, "waypoints_ned": [[0, 0, 0], [0, 0, 0]]}, "waypoints_ned"),
    ({**GRID, "waypoints_ned": [[0, 0, 0], [1, "2", 3]]}, "waypoints_ned[1]"),
    ({**GRID, "waypoints_ned": [[0, 0, 0], [1, 2]]}, "waypoints_ned[1]"),
    ({**GRID, "start": {"velocity_ned": [11.0, 0.0, 0.0]}}, "start.velocity_ned"),
    ({**GRID, "start": {"speed": 1}}, "start.speed"),
    ({**GRID, "end_velocity_ned": [0, 0, 20]}, "end_velocity_ned"),
    ({**GRID, "vmax": 10}, "vmax"),
    ({k: v for k, v in GRID.items() if k != "u_max"}, "u_max"),
]


@pytest.mark.parametrize(("problem", "field"), BAD, ids=[f for _, f in BAD])
def test_bad_input_names_the_field(tmp_path, capsys, problem, field):
    out = tmp_path / "plan.json"
    assert main(["plan", str(_write(tmp_path, problem)), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"error: {field}:" in err[0]
    assert not out.exists()


@pytest.mark.parametrize(
    "text",
    [
        '{"waypoints_ned": [[0,0,NaN],[1,1,1]], "u_max": 12, "v_max": 5}',
        '{"waypoints_ned": [[0,0,0],[1,1,1]], "u_max": Infinity, "v_max": 5}',
        '{"waypoints_ned": [[0,0,0],[1,1,1]], "u_max": 12, "v_max": 5, "v_blur": NaN}',
    ],
)
def test_nan_and_inf_are_refused(tmp_path, capsys, text):
    assert main(["plan", str(_write(tmp_path, text)), "--out", str(tmp_path / "p.json")]) == 2
    assert "finite" in capsys.readouterr().err


def test_unreadable_and_invalid_files(tmp_path, capsys):
    assert main(["plan", str(tmp_path / "missing.json"), "--out", str(tmp_path / "p.json")]) == 2
    assert "problem: cannot read" in capsys.readouterr().err
    assert (
        main(["plan", str(_write(tmp_path, "{not json")), "--out", str(tmp_path / "p.json")]) == 2
    )
    assert "problem: not valid JSON" in capsys.readouterr().err
    assert main(["plan", str(_write(tmp_path, "[1, 2]")), "--out", str(tmp_path / "p.json")]) == 2


def test_problem_from_json_accepts_bytes_and_dicts():
    assert problem_from_json(json.dumps(GRID).encode()).n_waypoints == 12
    assert problem_from_json(GRID).u_max == 12.0
    with pytest.raises(ProblemError) as info:
        problem_from_json({**GRID, "extra": 1})
    assert info.value.field == "extra"


def test_trajectory_from_plan_json_refuses_broken_plans():
    with pytest.raises(ProblemError, match=r"pieces\[0\].dt"):
        trajectory_from_plan_json(
            {
                "start": {"position_ned": [0, 0, 0], "velocity_ned": [0, 0, 0]},
                "pieces": [{"dt": -1.0, "thrust_ned": [0, 0, -9.81]}],
                "waypoint_piece_index": [-1, 0],
            }
        )


def test_the_installed_entry_point(tmp_path):
    out = tmp_path / "plan.json"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "onboard.cli",
            "plan",
            str(_write(tmp_path, GRID)),
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(out.read_text())["verification"]["ok"] is True


SIH_GRID = {
    **GRID,
    "u_max": 16.0,
    "v_max": 12.0,
    "drag_per_s": 1.0,
    "tilt_max_deg": 45.0,
    "v_max_horizontal": 12.0,
    "v_blur": [4.0] * 5 + [1.5] + [4.0] * 6,
}


def test_airframe_fields_round_trip_and_plan_json_echoes_the_model(tmp_path):
    out = tmp_path / "plan.json"
    assert main(["plan", str(_write(tmp_path, SIH_GRID)), "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["drag_per_s"] == 1.0 and data["verification"]["ok"] is True
    echo = data["problem"]
    assert (echo["drag_per_s"], echo["tilt_max_deg"], echo["v_max_horizontal"]) == (1.0, 45.0, 12.0)
    assert echo["v_blur"] == SIH_GRID["v_blur"]
    assert data["verification"]["max_tilt_deg"] <= 45.0 + 1e-4
    traj = trajectory_from_plan_json(out.read_bytes())
    assert traj.drag_per_s == 1.0
    at = traj.sample(np.array(data["waypoint_times_s"]))
    assert np.allclose(at.position, SIH_GRID["waypoints_ned"], atol=0.01)
    assert np.linalg.norm(at.velocity[5]) <= 1.5 * (1 + 1e-6)
    # the echo decodes to the same problem; an old PROBLEM.json is today's problem
    again = problem_from_json(echo)
    assert again.drag_per_s == 1.0 and list(again.waypoint_v_blur) == SIH_GRID["v_blur"]
    old = problem_from_json(GRID)
    assert (old.drag_per_s, old.tilt_max_deg, old.v_max_horizontal) == (0.0, None, None)
    # a PLAN.json from before the airframe model (no drag_per_s) integrates without drag
    del data["drag_per_s"]
    assert trajectory_from_plan_json(data).drag_per_s == 0.0


def test_per_leg_bounds_are_planned_and_echoed(tmp_path):
    """A lane leg bounded at 2 m/s horizontally and held level: the plan keeps both, and the
    echoed problem decodes back to the same per-leg bounds (null: a leg's own bound absent)."""
    n = len(GRID["waypoints_ned"])
    horizontal = [None] * n
    horizontal[4] = 2.0
    vertical = [None] * n
    vertical[4] = 0.0
    problem = {**GRID, "v_max_horizontal_legs": horizontal, "v_max_vertical_legs": vertical}
    out = tmp_path / "plan.json"
    assert main(["plan", str(_write(tmp_path, problem)), "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["verification"]["ok"] is True
    echo = data["problem"]
    assert echo["v_max_horizontal_legs"] == horizontal
    assert echo["v_max_vertical_legs"] == vertical
    again = problem_from_json(echo)
    assert again.v_max_horizontal_legs[4] == 2.0 and math.isinf(again.v_max_horizontal_legs[3])
    traj = trajectory_from_plan_json(out.read_bytes())
    t_in, t_out = data["waypoint_times_s"][3], data["waypoint_times_s"][4]
    leg = traj.sample(np.linspace(t_in, t_out, 200))
    assert np.max(np.hypot(leg.velocity[:, 0], leg.velocity[:, 1])) <= 2.0 * (1 + 1e-6)
    assert np.max(np.abs(leg.velocity[:, 2])) <= 1e-6
    # without them the same leg is flown faster: the bound is what slowed it
    free = tmp_path / "free.json"
    assert main(["plan", str(_write(tmp_path, GRID, "free_problem.json")), "--out", str(free)]) == 0
    free_times = json.loads(free.read_text())["waypoint_times_s"]
    assert free_times[4] - free_times[3] < t_out - t_in
    assert json.loads(free.read_text())["problem"]["v_max_horizontal_legs"] is None


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ([2.0, 2.0], "v_max_horizontal_legs: must be a list of 12 numbers or nulls"),
        ("fast", "v_max_horizontal_legs: must be a list of 12 numbers or nulls"),
        ([None] * 11 + ["x"], "v_max_horizontal_legs[11]: must be a number or null"),
        ([None] * 11 + [-1.0], "v_max_horizontal_legs[11]: must be > 0 m/s"),
    ],
)
def test_cli_refuses_bad_leg_bounds(tmp_path, capsys, value, message):
    out = tmp_path / "plan.json"
    path = _write(tmp_path, {**GRID, "v_max_horizontal_legs": value})
    assert main(["plan", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"error: {message}" in err[0]
    assert not out.exists()


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("drag_per_s", -1.0, "drag_per_s: must be in [0, 10]"),
        ("drag_per_s", "lots", "drag_per_s: must be a number"),
        ("tilt_max_deg", 90.0, "tilt_max_deg: must be in (0, 90)"),
        ("tilt_max_deg", 60.0, "tilt_max_deg: u_max = 16 N/kg cannot hover at the tilt limit"),
        ("v_max_horizontal", -2.0, "v_max_horizontal: must be > 0"),
        ("v_blur", [3.0, 3.0], "v_blur: has 2 entries for 12 waypoints"),
        ("v_blur", [3.0] * 11 + ["x"], "v_blur[11]: must be a number"),
    ],
)
def test_cli_refuses_bad_airframe_fields(tmp_path, capsys, field, value, message):
    out = tmp_path / "plan.json"
    path = _write(tmp_path, {**SIH_GRID, field: value})
    assert main(["plan", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"error: {message}" in err[0]
    assert not out.exists()


def test_bad_drag_in_a_plan_json_is_refused():
    with pytest.raises(ProblemError, match="drag_per_s"):
        trajectory_from_plan_json(
            {
                "start": {"position_ned": [0, 0, 0], "velocity_ned": [0, 0, 0]},
                "pieces": [],
                "waypoint_piece_index": [],
                "drag_per_s": -1.0,
            }
        )


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        # u_max**2 overflowed in the SOCP's time estimate: a traceback, not a refusal
        ({"u_max": 1e155}, "u_max: must be <= 1000 N/kg"),
        # the SOCP and stop-and-go lost the path: exit 1, "waypoint missed by 22.36 m"
        ({"v_max": 1e20}, "v_max: must be in [0.001, 1000] m/s"),
        # stop-and-go's durations overflowed: exit 1 with NaN in every failure
        ({"v_max": 1e-200}, "v_max: must be in [0.001, 1000] m/s"),
        ({"v_max_up": 1e-200}, "v_max_up: must be in [0.001, 1000] m/s"),
        ({"v_max_horizontal": 1e-200}, "v_max_horizontal: must be in [0.001, 1000] m/s"),
        (
            {"v_max_horizontal_legs": [None] * 11 + [1e-200]},
            "v_max_horizontal_legs[11]: must be in [0.001, 1000] m/s",
        ),
        # zero gravity was refused as "min_thrust_up: must be in [0, 0.00)", a field not given
        ({"gravity_ned": [0, 0, 0]}, "gravity_ned: must point down"),
        # ENU's gravity (a frame mix-up) was planned as if the vehicle hung from the ceiling
        ({"gravity_ned": [0, 0, -9.81]}, "gravity_ned: must point down"),
        ({"gravity_ned": [9.81, 0, 0]}, "gravity_ned: must point down"),
        # another overflow traceback, and a 300-digit "u_max: must be > 1000000...0.00"
        ({"gravity_ned": [0, 0, 1e200], "u_max": 1e201}, "gravity_ned: must point down"),
        ({"gravity_ned": [0, 0, 1e300]}, "gravity_ned: must point down"),
        # the NLP's Jacobian overflowed to inf (CasADi warnings on stderr, exit 0)
        ({"v_blur": 1e-300}, "v_blur: must be >= 0.001 m/s"),
        ({"v_blur": [1.0] * 5 + [1e-6] + [1.0] * 6}, "v_blur[5]: must be >= 0.001 m/s"),
    ],
)
def test_implausible_magnitudes_are_refused_before_the_solvers(tmp_path, capsys, changes, message):
    """Finite numbers beyond any multicopter are typos; each once crashed a solver, lost the
    path or was refused under another field's name."""
    out = tmp_path / "plan.json"
    assert main(["plan", str(_write(tmp_path, {**GRID, **changes})), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"error: {message}" in err[0], err
    assert not out.exists()


def test_a_problem_of_more_waypoints_than_the_cap_is_refused(tmp_path, capsys):
    from onboard.planning.planfile import MAX_PROBLEM_WAYPOINTS

    points = [[float(i), 0.0, -10.0] for i in range(MAX_PROBLEM_WAYPOINTS + 1)]
    out = tmp_path / "plan.json"
    problem = {"waypoints_ned": points, "u_max": 12.0, "v_max": 8.0}
    assert main(["plan", str(_write(tmp_path, problem)), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"onboard plan: error: waypoints_ned: {MAX_PROBLEM_WAYPOINTS + 1} waypoints, "
        f"more than {MAX_PROBLEM_WAYPOINTS}: split the survey"
    ]
    assert not out.exists()


def test_the_plausible_extremes_still_plan():
    """The ends of the ranges plan and verify: a 1 km/s, 1000 N/kg vehicle, a 1 mm/s climb,
    Mars' gravity; v_blur has no upper end (a short shutter makes it huge and harmless:
    above V_BLUR_CAP_M_S it is taken as that, where Clarabel failed on 1e12 and fell back)."""
    from onboard.planning.pipeline import plan

    points = [[0.0, 0.0, -10.0], [20.0, 0.0, -12.0], [20.0, 10.0, -10.0]]
    for changes in (
        {"u_max": 1000.0, "v_max": 1000.0, "v_blur": 1e6},
        {"u_max": 12.0, "v_max": 8.0, "v_max_up": 1e-3},
        {"u_max": 5.0, "v_max": 8.0, "gravity_ned": [0.0, 0.0, 3.71]},
    ):
        result = plan(problem_from_json({"waypoints_ned": points, **changes}))
        assert result.verification.ok, changes
    huge = problem_from_json({"waypoints_ned": points, "u_max": 12.0, "v_max": 8.0, "v_blur": 1e12})
    assert huge.v_blur == 1e4 and any("cannot bind" in note for note in huge.notes)
    unbound = plan(problem_from_json({"waypoints_ned": points, "u_max": 12.0, "v_max": 8.0}))
    assert plan(huge).method == unbound.method == "nlp-ball"
    assert plan(huge).duration_s == pytest.approx(unbound.duration_s, rel=1e-4)


@pytest.mark.parametrize("where", ["missing-parent", "a-directory", "read-only"])
def test_an_unwritable_out_is_one_line_and_no_plan(tmp_path, capsys, where):
    """A PLAN.json that cannot be written was a Python traceback (FileNotFoundError,
    IsADirectoryError, PermissionError) after the whole solve."""
    if where == "missing-parent":
        blocker = tmp_path / "file"
        blocker.write_text("")
        out = blocker / "plan.json"  # a parent that is a file: mkdir and mkstemp fail
    elif where == "a-directory":
        out = tmp_path / "plans"
        out.mkdir()
    else:
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o500)
        out = locked / "plan.json"
        if os.access(locked, os.W_OK):  # root writes anywhere
            pytest.skip("running as root: no directory is read-only")
    problem = _write(tmp_path, GRID)
    assert main(["plan", str(problem), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"onboard plan: error: --out: cannot write {out}")
    assert not out.is_file()
    if out.parent.is_dir():  # no temporary file left behind either
        assert [p.name for p in out.parent.iterdir() if p.name.endswith(".tmp")] == []


def test_an_unwritable_plot_is_one_line_and_no_plan(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    out = tmp_path / "plan.json"
    args = [
        "plan",
        str(_write(tmp_path, GRID)),
        "--out",
        str(out),
        "--plot",
        str(blocker / "p.png"),
    ]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error: --plot: cannot write" in err[0], err
    assert not out.exists()


@pytest.mark.parametrize("plot", ["p.xyz", "noext", "", "a-directory"])
def test_a_plot_name_matplotlib_cannot_write_is_refused_before_planning(tmp_path, capsys, plot):
    """``--plot p.xyz`` was a 21-line ValueError traceback from savefig after the solve; a
    directory or a name without a suffix silently became ``NAME.png`` beside it."""
    (tmp_path / "a-directory").mkdir()
    out = tmp_path / "plan.json"
    target = str(tmp_path / plot) if plot else ""
    args = ["plan", str(_write(tmp_path, GRID)), "--out", str(out), "--plot", target]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("onboard plan: error: --plot: cannot write"), err
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-directory", "problem.json"]


def test_out_keeps_its_mode_writes_through_a_symlink_and_refuses_a_fifo(tmp_path, capsys):
    problem = str(_write(tmp_path, GRID))
    existing = tmp_path / "plan.json"
    existing.write_text("{}")
    existing.chmod(0o644)
    assert main(["plan", problem, "--out", str(existing)]) == 0
    assert existing.stat().st_mode & 0o777 == 0o644  # mkstemp's 0600 was kept before
    assert json.loads(existing.read_text())["verification"]["ok"] is True
    link = tmp_path / "latest.json"
    link.symlink_to(existing)
    existing.write_text("{}")
    assert main(["plan", problem, "--out", str(link)]) == 0
    assert link.is_symlink() and "verification" in json.loads(existing.read_text())
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    capsys.readouterr()
    assert main(["plan", problem, "--out", str(fifo)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"onboard plan: error: --out: cannot write {fifo}: it is not a regular file"]
    assert fifo.exists() and not fifo.is_file()


def test_an_end_velocity_drag_forbids_is_refused_before_planning(tmp_path, capsys):
    """From a start the thrust can hold, an end velocity it cannot hold against drag is
    never reached (the velocity only moves towards holdable ones): it was planned, and
    failed with exit 1 after the SOCP had searched its whole time scale."""
    out = tmp_path / "plan.json"
    problem = {**GRID, "drag_per_s": 5.0, "end_velocity_ned": [8.0, 0.0, 0.0]}
    assert main(["plan", str(_write(tmp_path, problem)), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "onboard plan: error: end_velocity_ned: unreachable from the start against drag 5 /s:"
        " it needs 41.2 N/kg of thrust to hold, more than u_max = 12"
    ]
    tilted = {**GRID, "drag_per_s": 1.0, "tilt_max_deg": 30.0, "end_velocity_ned": [6, 0, 0]}
    assert main(["plan", str(_write(tmp_path, tilted)), "--out", str(out)]) == 2
    assert "needs more tilt than tilt_max_deg = 30 to hold" in capsys.readouterr().err
    assert not out.exists()
    # the planner's set without a tilt cone has downward thrust too: a descent drag holds
    # with it is not refused (it was, as "needs less upward thrust than min_thrust_up = 0";
    # whether the solvers then find it is theirs to say: here exit 1, no verified trajectory)
    sinking = {**GRID, "drag_per_s": 10.0, "end_velocity_ned": [0.0, 0.0, 1.0]}
    assert main(["plan", str(_write(tmp_path, sinking)), "--out", str(out)]) != 2
    assert "end_velocity_ned: unreachable" not in capsys.readouterr().err


def test_no_verified_trajectory_is_said_once(tmp_path, capsys):
    """Exit 1, one line, the reason said once (it was "no verified trajectory: no verified
    trajectory: ..."): an end speed the thrust cannot hold against this much drag, from a
    start that it cannot hold either (which the refusal above cannot judge)."""
    problem = {
        **GRID,
        "drag_per_s": 5.0,
        "start": {"velocity_ned": [8.0, 0.0, 0.0]},
        "end_velocity_ned": [8.0, 0.0, 0.0],
    }
    out = tmp_path / "plan.json"
    assert main(["plan", str(_write(tmp_path, problem)), "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("onboard plan: no verified trajectory: "), err
    assert err[0].count("no verified trajectory") == 1 and "end_velocity_ned" in err[0]
    assert not out.exists()


@pytest.mark.parametrize(
    ("text", "line"),
    [
        (
            '{"waypoints_ned": [[0,0,-10],[20,0,-10]], "u_max": 12, "v_max": 8, "v_max": 2}',
            "onboard plan: error: v_max: field 'v_max' given twice (say it once)",
        ),
        (
            '{"waypoints_ned": [[0,0,-10],[20,0,-10]], "u_max": 12, "v_max": 8,'
            ' "start": {"velocity_ned": [0,0,0], "velocity_ned": [1,0,0]}}',
            "onboard plan: error: velocity_ned: field 'velocity_ned' given twice (say it once)",
        ),
    ],
)
def test_a_field_given_twice_is_refused(tmp_path, capsys, text, line):
    """json keeps the last of a repeated key: the first v_max was dropped without a word."""
    out = tmp_path / "plan.json"
    assert main(["plan", str(_write(tmp_path, text)), "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip() == line
    assert not out.exists()


def test_an_endless_problem_file_is_refused_not_swallowed(tmp_path, capsys):
    """/dev/zero was read until a MemoryError traceback (or the OOM killer)."""
    out = tmp_path / "plan.json"
    assert main(["plan", "/dev/zero", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "onboard plan: error: problem: cannot read /dev/zero: more than 67108864 bytes (64 MiB)"
    ]
    assert not out.exists()


def test_a_plan_of_days_plots_and_smooths_in_bounded_memory(tmp_path):
    """10 km at 1 cm/s (1e6 s): --plot asked for 5e7 samples (1.1 GiB, a MemoryError
    traceback), --smooth for 2e8."""
    problem = {"waypoints_ned": [[0, 0, -10], [10000, 0, -10]], "u_max": 12.0, "v_max": 0.01}
    out, png = tmp_path / "plan.json", tmp_path / "plan.png"
    args = ["plan", str(_write(tmp_path, problem)), "--out", str(out), "--plot", str(png)]
    assert main([*args, "--smooth"]) == 0
    data = json.loads(out.read_text())
    assert data["duration_s"] > 9.9e5 and data["verification"]["ok"] is True
    assert math.isfinite(data["smoothing"]["thrust_needed_ratio"])  # a fit, reported, not flown
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
