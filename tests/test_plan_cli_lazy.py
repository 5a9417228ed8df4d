"""``onboard plan`` loads only what a plan needs (issue 12: the whole process in <= 0.6 s).

The figures are ``bench/plan_cli.py``'s; these tests guard the behaviour behind them: a fresh
interpreter that runs ``onboard plan`` has not imported the flight stack, the plotting or the
reference solver, and loaded numpy with one OpenBLAS thread.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from onboard import cli

# Loaded by other subcommands, or by ``plan`` only on request (--plot, --smooth,
# --method bangbang); an eager import of any of them puts it back into every plan.
NOT_FOR_A_PLAN = (
    "matplotlib",
    "zenoh",
    "mavsdk",
    "mcap",
    "msgspec",
    "pymavlink",
    "zstandard",
    "foxglove",
    "shapely",
    "pymap3d",
    "fastkml",
    "lxml",
    "geojson",
    "rich",
    "onboard.analysis",
    "onboard.comms",
    "onboard.vehicle",
    "onboard.record",
    "onboard.mission",
    "onboard.sim",
    "onboard.survey",
    "onboard.service",
    "onboard.intake",
    "onboard.config",
    "onboard.planning.reference",
    "onboard.planning.baselines",
    "onboard.planning.smoothing",
)

# Runs the entry point in a fresh interpreter; an audit hook notes the OpenBLAS setting at
# the moment numpy is first imported.
RUN_PLAN = """
import json, os, sys
seen = {}
def hook(event, args):
    if event == "import" and args[0] == "numpy" and "numpy" not in seen:
        seen["numpy"] = os.environ.get("OPENBLAS_NUM_THREADS")
sys.addaudithook(hook)
from onboard.cli import main
rc = main(["plan", sys.argv[1], "--out", sys.argv[2]])
print(json.dumps({
    "rc": rc,
    "modules": sorted(sys.modules),
    "blas_at_numpy_import": seen.get("numpy", "numpy never imported"),
    "blas_after": os.environ.get("OPENBLAS_NUM_THREADS"),
}))
"""

TINY = {"waypoints_ned": [[0, 0, -30], [20, 0, -30], [20, 20, -30]], "u_max": 12.0, "v_max": 10.0}


def _clean_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in cli._OPENBLAS_THREAD_ENV}


def test_a_plan_loads_neither_the_flight_stack_nor_the_plotting(tmp_path):
    problem, out = tmp_path / "problem.json", tmp_path / "plan.json"
    problem.write_text(json.dumps(TINY))
    proc = subprocess.run(
        [sys.executable, "-c", RUN_PLAN, str(problem), str(out)],
        capture_output=True,
        text=True,
        env=_clean_env(),
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout.splitlines()[-1])
    assert report["rc"] == 0
    assert json.loads(out.read_text())["verification"]["ok"] is True
    modules = set(report["modules"])
    assert {"casadi", "clarabel", "onboard.planning.nlp", "onboard.planning.socp"} <= modules
    loaded = [m for m in NOT_FOR_A_PLAN if any(x == m or x.startswith(m + ".") for x in modules)]
    assert loaded == []
    assert report["blas_at_numpy_import"] == "1"
    assert report["blas_after"] is None  # nothing the command starts afterwards inherits it


@pytest.mark.parametrize("name", ["OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"])
def test_a_users_blas_setting_wins(monkeypatch, name):
    for key in cli._OPENBLAS_THREAD_ENV:
        monkeypatch.delenv(key, raising=False)
    monkeypatch.setenv(name, "2")
    with cli._blas_threads("plan"):
        assert os.environ[name] == "2"
        assert name == "OPENBLAS_NUM_THREADS" or "OPENBLAS_NUM_THREADS" not in os.environ
    assert os.environ[name] == "2"


def test_only_plan_gets_one_blas_thread_and_the_env_is_restored(monkeypatch):
    for key in cli._OPENBLAS_THREAD_ENV:
        monkeypatch.delenv(key, raising=False)
    with cli._blas_threads("daemon"):
        assert "OPENBLAS_NUM_THREADS" not in os.environ
    with pytest.raises(RuntimeError), cli._blas_threads("plan"):
        assert os.environ["OPENBLAS_NUM_THREADS"] == "1"
        raise RuntimeError("the command failed")
    assert "OPENBLAS_NUM_THREADS" not in os.environ
