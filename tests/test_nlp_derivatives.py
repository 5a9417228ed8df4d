"""The NLP's Jacobian and Hessian assembled from one piece equal CasADi's own, everywhere.

Each case builds the solver twice (assembled and CasADi-derived) for one feature set and
compares ``nlp_grad_f``, ``nlp_jac_g`` and ``nlp_hess_l`` (sparsity and values) at a random
point with random multipliers.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from onboard.planning import nlp
from onboard.planning.legs import make_layout
from onboard.planning.problem import make_problem

WAYPOINTS = [[0.0, 0.0, -20.0], [30.0, 0.0, -20.0], [30.0, 25.0, -26.0], [0.0, 25.0, -20.0]]
AIRFRAME = {"drag_per_s": 1.0, "tilt_max_deg": 35.0, "v_max_horizontal": 12.0}
CASES = {
    "plain": {},
    "blur": {"v_blur": 4.0},
    "blur-vz": {"v_blur": 4.0, "v_max_up": 3.0, "v_max_down": 1.5},
    "airframe": dict(AIRFRAME),
    "airframe-blur-legs": dict(
        AIRFRAME, v_blur=5.0, v_max_horizontal_legs=[6.0, math.inf, 8.0, 7.0]
    ),
    "min-up": {"min_thrust_up": 2.0},
}


def _functions(
    problem: object, *, assembled: bool, monkeypatch: pytest.MonkeyPatch
) -> tuple[ca.Function, nlp.Features]:
    layout = make_layout(problem)
    features = nlp.solver_features(problem, layout)
    monkeypatch.setattr(nlp, "ASSEMBLED_DERIVATIVES", assembled)
    solver, _ = nlp._build(layout, features)
    return solver, features


@pytest.mark.parametrize("name", sorted(CASES))
def test_assembled_derivatives_equal_casadis(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    problem = make_problem(WAYPOINTS, u_max=14.0, v_max=10.0, **CASES[name])
    mine, features = _functions(problem, assembled=True, monkeypatch=monkeypatch)
    reference, _ = _functions(problem, assembled=False, monkeypatch=monkeypatch)
    if name.startswith("airframe"):
        assert features.drag and features.tilt
    if name == "airframe-blur-legs":
        assert features.blur and features.horizontal_legs
    rng = np.random.default_rng(7)
    n_x, n_p = mine.size_in("x0")[0], mine.size_in("p")[0]
    n_g = mine.size_out("g")[0]
    x = rng.uniform(0.2, 2.0, n_x)
    p = rng.uniform(0.5, 2.0, n_p)
    lam_g = rng.normal(size=n_g)
    for function, args in (
        ("nlp_grad_f", [x, p]),
        ("nlp_jac_g", [x, p]),
        ("nlp_hess_l", [x, p, 0.7, lam_g]),
    ):
        ours = mine.get_function(function)(*args)
        theirs = reference.get_function(function)(*args)
        ours = ours[-1] if isinstance(ours, list | tuple) else ours
        theirs = theirs[-1] if isinstance(theirs, list | tuple) else theirs
        assert ours.sparsity() == theirs.sparsity(), function
        scale = float(ca.norm_inf(theirs))
        assert scale > 0.0, function
        assert float(ca.norm_inf(ours - theirs)) <= 1e-12 * scale, function
