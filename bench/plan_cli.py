"""``onboard plan`` as a whole process: wall time for 15 viewpoints, imports included.

A user waits for the process, not for ``plan()``: interpreter start, imports, the plan and
writing PLAN.json. This runs the installed console script (``onboard`` next to this
interpreter, pyproject's ``[project.scripts]`` ``onboard.cli:main``; ``python -m onboard.cli``
where there is none) as a subprocess on a 15-viewpoint lawnmower it writes to a temp dir
(3 lanes of 5 viewpoints, 20 m apart, at 30 m; ``u_max`` 12, ``v_max`` 10, ``v_blur`` 3),
N times after one discarded warm-up run, and prints one line:

    case=plan-cli-15 N=15 runs=7 wall_median=... wall_min=... cpu_median=... import=...
        python=... plan_total=... target=0.6s

``wall_*`` the whole process, start to exit (``cpu`` its user + system time, the steadier
figure on a shared machine); ``import`` the median wall of ``onboard plan --help`` run the
same N times (interpreter start, the CLI and the plan command's module-level imports,
argparse, exit; no plan): what a plan pays before it plans, as long as the command imports
the planner at module level (should it ever defer that into ``run()``, read the
``-X importtime`` total below instead);
``python`` a bare interpreter start (``-c pass``) for scale; ``plan_total`` the median of the
planner's own ``timings_s.total`` from each PLAN.json. Then one real run under
``-X importtime`` (so imports made inside the command count too): the 10 imports with the
largest cumulative time, and self time summed per top-level package. ``-X importtime``
inflates what it measures; read its figures as shares, the wall figures as the truth.

Byte code: an installed package runs from compiled ``.pyc``; a source tree under
``PYTHONDONTWRITEBYTECODE`` compiles every module on every start (~45 ms for the planner
alone). So the children get a private byte-code cache (``PYTHONPYCACHEPREFIX`` in the temp
dir, filled by the warm-up run; nothing is written into the tree); ``--no-pyc`` runs them in
the inherited environment instead.

Prints figures and never asserts: a missed target prints ``MISSED``. Exits non-zero only
if a run fails. Run it with the tree to measure first on the path:

    PYTHONPATH=$PWD .venv/bin/python bench/plan_cli.py          # 7 runs of each kind
    PYTHONPATH=$PWD .venv/bin/python bench/plan_cli.py -n 15    # 15 runs
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

TARGET_WALL_S = 0.6  # the issue "The planner: the last percent and the last second"
PROBLEM_15 = {
    "waypoints_ned": [
        [0, 0, -30], [20, 0, -30], [40, 0, -30], [60, 0, -30], [80, 0, -30],
        [80, 20, -30], [60, 20, -30], [40, 20, -30], [20, 20, -30], [0, 20, -30],
        [0, 40, -30], [20, 40, -30], [40, 40, -30], [60, 40, -30], [80, 40, -30],
    ],
    "u_max": 12.0,
    "v_max": 10.0,
    "v_blur": 3.0,
}  # fmt: skip


@dataclass(frozen=True)
class ImportRow:
    """One line of ``-X importtime``: microseconds, and how deep the import was nested."""

    self_us: int
    cumulative_us: int
    depth: int
    name: str


def cli_command() -> list[str]:
    script = Path(sys.executable).parent / "onboard"
    if script.is_file():
        return [str(script)]
    return [sys.executable, "-m", "onboard.cli"]


@dataclass(frozen=True)
class Run:
    wall_s: float
    cpu_s: float
    stderr: str


def timed_run(argv: list[str], env: dict[str, str]) -> Run:
    """One process, start to exit; a failed run ends the benchmark."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    proc = subprocess.run(argv, capture_output=True, text=True, env=env, check=False)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        sys.exit(f"{' '.join(argv)} exited {proc.returncode}:\n{proc.stderr}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return Run(wall, cpu, proc.stderr)


def parse_importtime(stderr: str) -> list[ImportRow]:
    rows = []
    for line in stderr.splitlines():
        if not line.startswith("import time:") or "self [us]" in line:
            continue
        self_us, cumulative_us, name = line[len("import time:") :].split("|", 2)
        stripped = name.lstrip(" ")
        depth = (len(name) - len(stripped) - 1) // 2
        rows.append(ImportRow(int(self_us), int(cumulative_us), depth, stripped.strip()))
    return rows


def print_import_profile(rows: list[ImportRow]) -> None:
    total_us = sum(r.cumulative_us for r in rows if r.depth == 0)
    print(f"-X importtime of one run: {total_us / 1e6:.3f} s in {len(rows)} modules")
    print("top 10 by cumulative time (depth: how deep the import was nested):")
    for r in sorted(rows, key=lambda r: r.cumulative_us, reverse=True)[:10]:
        print(f"  {r.cumulative_us / 1e3:7.1f} ms  depth {r.depth:2d}  {r.name}")
    by_package: dict[str, int] = defaultdict(int)
    for r in rows:
        by_package[r.name.split(".")[0]] += r.self_us
    ranked = sorted(by_package.items(), key=lambda kv: kv[1], reverse=True)
    shown = ", ".join(f"{name} {us / 1e3:.1f}" for name, us in ranked[:10])
    rest = sum(us for _, us in ranked[10:])
    print(f"self time by package (ms): {shown}, other {rest / 1e3:.1f}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-n", type=int, default=7, help="timed runs of each kind (default 7)")
    parser.add_argument(
        "--no-pyc", action="store_true", help="no private byte-code cache: the inherited env"
    )
    args = parser.parse_args()
    cli = cli_command()
    with tempfile.TemporaryDirectory(prefix="plan_cli_bench_") as tmp:
        env = dict(os.environ)
        if not args.no_pyc:
            env.pop("PYTHONDONTWRITEBYTECODE", None)
            env["PYTHONPYCACHEPREFIX"] = str(Path(tmp) / "pycache")
        problem = Path(tmp) / "problem.json"
        problem.write_text(json.dumps(PROBLEM_15))
        out = Path(tmp) / "plan.json"
        plan_argv = [*cli, "plan", str(problem), "--out", str(out)]
        timed_run(plan_argv, env)  # warm-up (and byte code), discarded
        runs, plan_totals = [], []
        for _ in range(args.n):
            runs.append(timed_run(plan_argv, env))
            plan_totals.append(float(json.loads(out.read_text())["timings_s"]["total"]))
        imports = [timed_run([*cli, "plan", "--help"], env).wall_s for _ in range(args.n)]
        bare = [timed_run([sys.executable, "-c", "pass"], env).wall_s for _ in range(args.n)]
        profiled = timed_run(plan_argv, {**env, "PYTHONPROFILEIMPORTTIME": "1"})
    walls = [r.wall_s for r in runs]
    median = statistics.median(walls)
    verdict = "" if median <= TARGET_WALL_S else " MISSED"
    n_viewpoints = len(PROBLEM_15["waypoints_ned"])
    print(
        f"case=plan-cli-{n_viewpoints} N={n_viewpoints} runs={args.n}"
        f" wall_median={median:.3f}s wall_min={min(walls):.3f}s"
        f" cpu_median={statistics.median(r.cpu_s for r in runs):.3f}s"
        f" import={statistics.median(imports):.3f}s python={statistics.median(bare):.3f}s"
        f" plan_total={statistics.median(plan_totals):.3f}s"
        f" target={TARGET_WALL_S}s{verdict}"
    )
    pyc = "inherited env" if args.no_pyc else "private byte-code cache"
    print(f"command: {' '.join(cli)} plan PROBLEM.json --out PLAN.json ({pyc});")
    print(f"import = wall of {' '.join(cli)} plan --help")
    print_import_profile(parse_importtime(profiled.stderr))
    return 0


if __name__ == "__main__":
    sys.exit(main())
