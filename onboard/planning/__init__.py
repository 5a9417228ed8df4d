"""HOW FAST to fly through the viewpoints: pure math, no I/O.

``plan(problem)`` (pipeline) and ``verify(problem, trajectory)`` (verify) are the entry
points. They are loaded lazily so that importing ``onboard.planning.problem`` does not pay
for CasADi and Clarabel.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "plan": "onboard.planning.pipeline",
    "Plan": "onboard.planning.pipeline",
    "PlanningFailed": "onboard.planning.pipeline",
    "verify": "onboard.planning.verify",
    "verify_sampled": "onboard.planning.verify",
    "VerificationReport": "onboard.planning.verify",
    "PlanningProblem": "onboard.planning.problem",
    "make_problem": "onboard.planning.problem",
    "ProblemError": "onboard.planning.problem",
    "PiecewiseThrustTrajectory": "onboard.planning.trajectory",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'onboard.planning' has no attribute {name!r}")
