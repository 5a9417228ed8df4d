"""Long surveys planned lane by lane against the whole NLP, side by side in one run.

    .venv/bin/python bench/lanes.py              # every case (about 2 minutes)
    .venv/bin/python bench/lanes.py --only sih-km2-80m-noblur

One line per case: the survey time and compute of ``plan()`` as it is (``nlp-lanes`` where
the survey has enough mid-lane viewpoints) and with the lanes switched off (the whole NLP),
their ratio, and that both verify. The ``-noblur`` and ``-vb20`` cases are lanes that drag
holds under their speed cap (PX4's SIH airframe where ``v_blur`` does not bind: an RGB camera
with a fast shutter), cut just under their terminal speed (``lanes.DRAG_CRUISE_FRACTION``).
Figures only; the tests assert.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent
sys.path[:0] = [str(ROOT.parent), str(ROOT)]

from planner import KM2_80M, SIH, SIH_LIMITS, Case, _survey_case, cases  # noqa: E402

from onboard.planning import lane_plan  # noqa: E402
from onboard.planning.pipeline import Plan, plan  # noqa: E402


def lane_cases() -> list[Case]:
    airframe = {"airframe": SIH, "large": True, **SIH_LIMITS}
    drag_held = [
        _survey_case("sih-km2-80m-noblur", *KM2_80M, v_blur=None, note="", **airframe),
        _survey_case("sih-km2-80m-vb20", *KM2_80M, v_blur=20.0, note="", **airframe),
    ]
    named = {"km2-80m", "daemon-800", "km2-80m-noblur", "sih-km2-80m"}
    return [case for case in cases() if case.name in named] + drag_held


def _timed(case: Case, min_cuts: int) -> tuple[Plan, float]:
    lane_plan.LANES_MIN_CUTS = min_cuts
    started = time.perf_counter()
    result = plan(case.problem, method="nlp", time_limit_s=600.0)
    return result, time.perf_counter() - started


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default="", help="comma-separated case names")
    args = parser.parse_args(argv)
    only = {name for name in args.only.split(",") if name}
    default_min_cuts = lane_plan.LANES_MIN_CUTS
    ok = True
    for case in lane_cases():
        if only and case.name not in only:
            continue
        lanes, lanes_s = _timed(case, default_min_cuts)
        whole, whole_s = _timed(case, 10**9)
        lane_plan.LANES_MIN_CUTS = default_min_cuts
        verified = lanes.verification.ok and whole.verification.ok
        ok = ok and verified
        print(
            f"case={case.name} N={case.problem.n_waypoints} "
            f"ours={lanes.duration_s:.2f}s method={lanes.method} compute={lanes_s:.3f}s | "
            f"whole={whole.duration_s:.2f}s method={whole.method} compute={whole_s:.3f}s | "
            f"ratio={lanes.duration_s / whole.duration_s:.5f} "
            f"speedup={whole_s / lanes_s:.1f}x verified={'ok' if verified else 'FAILED'}",
            flush=True,
        )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
