"""A fast CLI (issue 25, item 6): how long the ``flexopt`` command takes to start, as whole processes.

Four commands, each a fresh process run from the repository root:

* ``help_s``: ``flexopt --help``;
* ``version_s``: ``flexopt --version``;
* ``validate_s``: ``flexopt validate studies/paper.toml`` (the schema and the resource estimates);
* ``import_s``: ``python -c "import flexopt.cli"``;
* ``validate_quick_s``: ``flexopt validate studies/quick.toml`` (a study without [robustness]: its estimate
  does not import the study layer's robustness runner, and so neither pandas).

``flexopt ...`` is run as the console script runs it (``from flexopt.cli import app; app()``) on this tree.
Each figure is the median over ``--runs`` runs (after one untimed warm-up run), wall time and CPU time (user +
system of the child, which a loaded machine does not inflate by waiting). The baseline is the same commands
on the code before the change, in the same process and interleaved with the new runs (so both see the same
load): ``--baseline REF``, by default the merge base with ``main`` when it differs from HEAD; without one,
the baseline is the import the old CLI paid (the CLI, the planners with Pyomo, the runner). The old CLI has
no ``--version`` (it exits 2 after the same imports): its figure is still the start-up cost.

Bytecode: by default the children write and read their ``.pyc`` files under a temporary
``PYTHONPYCACHEPREFIX`` (what an installed package has; the environment here sets PYTHONDONTWRITEBYTECODE,
which makes every process compile flexopt from source); ``--source`` keeps the environment as it is.
``FLEXOPT_CACHE`` is a temporary directory (nothing is written to the user's cache).

Target: help and validate at most 1 s wall on 2 cores. The last line is one JSON object with ``help_s``,
``version_s``, ``validate_s``, ``import_s`` (medians, wall), their ``*_cpu_s``, and ``baseline`` (the same
keys for the baseline, its ref) and ``baseline_over_new`` (ratios of the wall medians).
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
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from compile_bench import baseline_ref, checkout_source  # noqa: E402  (the same baseline as compile_bench)
TARGET_S = 1.0

_APP = "import sys; from flexopt.cli import app; sys.argv[0] = 'flexopt'; sys.exit(app())"
CASES = {  # key -> the child's arguments after the interpreter
    "help": ["-c", _APP, "--help"],
    "version": ["-c", _APP, "--version"],
    "validate": ["-c", _APP, "validate", "studies/paper.toml"],
    "import": ["-c", "import flexopt.cli"],
    "validate_quick": ["-c", _APP, "validate", "studies/quick.toml"],
}
FULL_IMPORT = ["-c", "import flexopt.cli, flexopt.planners.collocation, flexopt.studies.runner, pyomo.dae"]


def _env(code_root: Path, tmp: Path, source: bool) -> dict:
    env = dict(os.environ, PYTHONPATH=str(code_root), FLEXOPT_CACHE=str(tmp / "cache"))
    if not source:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = str(tmp / "pycache")
    return env


def run_once(args: list[str], env: dict) -> tuple[float, float, int]:
    """(wall s, CPU s, exit code) of one child process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    # -P: the working directory (the repository root, for studies/paper.toml) is not put on sys.path, so the
    # child imports flexopt from PYTHONPATH (this tree or the baseline's)
    proc = subprocess.run([sys.executable, "-P", *args], env=env, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, proc.returncode


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="timed runs per command (median), default 5")
    ap.add_argument("--baseline", default=None, help="git ref of the code to compare against")
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--source", action="store_true", help="keep PYTHONDONTWRITEBYTECODE (compile from source)")
    args = ap.parse_args()
    load0 = os.getloadavg()
    print(f"cli bench: {os.cpu_count()} CPUs, load average {load0[0]:.1f}, {args.runs} runs per command, "
          f"bytecode {'from source' if args.source else 'cached (PYTHONPYCACHEPREFIX)'}", flush=True)
    with tempfile.TemporaryDirectory(prefix="flexopt-cli-bench-") as tmpdir:
        tmp = Path(tmpdir)
        ref = None if args.no_baseline else baseline_ref(args.baseline)
        base_root = tmp / "baseline"
        if ref and not checkout_source(ref, base_root):
            print(f"baseline {ref}: git archive failed; using the full-import baseline", flush=True)
            ref = None
        new_env = _env(ROOT, tmp / "new", args.source)
        base_env = _env(base_root if ref else ROOT, tmp / "base", args.source)
        base_cases = dict(CASES) if ref else {"import": FULL_IMPORT}
        times: dict[str, dict[str, list[tuple[float, float, int]]]] = {"new": {}, "baseline": {}}
        for i in range(args.runs + 1):  # run 0: warm-up (bytecode, file cache), not counted
            for key, child in CASES.items():
                r = run_once(child, new_env)
                if i:
                    times["new"].setdefault(key, []).append(r)
                if key in base_cases:
                    b = run_once(base_cases[key], base_env)
                    if i:
                        times["baseline"].setdefault(key, []).append(b)
    load1 = os.getloadavg()

    def med(rows, j):
        return statistics.median(r[j] for r in rows)

    out: dict = {"bench": "cli", "runs": args.runs, "cpus": os.cpu_count(),
                 "loadavg": [round(load0[0], 2), round(load1[0], 2)], "bytecode": "source" if args.source else "cached",
                 "target_s": TARGET_S}
    base: dict = {"ref": ref or "full import: " + FULL_IMPORT[1]}
    ratios: dict = {}
    for key in CASES:
        rows = times["new"][key]
        codes = sorted({r[2] for r in rows})
        if codes != [0]:
            raise SystemExit(f"{key}: exit codes {codes} (expected 0)")
        out[f"{key}_s"] = round(med(rows, 0), 3)
        out[f"{key}_cpu_s"] = round(med(rows, 1), 3)
        line = (f"{key:14s} {out[f'{key}_s']:6.2f} s wall {out[f'{key}_cpu_s']:6.2f} s CPU  "
                f"(min {min(r[0] for r in rows):.2f}, max {max(r[0] for r in rows):.2f} s wall)")
        bkey = key if ref else ("import" if key == "import" else None)
        if bkey and bkey in times["baseline"]:
            brows = times["baseline"][bkey]
            base[f"{key}_s"] = round(med(brows, 0), 3)
            base[f"{key}_cpu_s"] = round(med(brows, 1), 3)
            base[f"{key}_exit"] = sorted({r[2] for r in brows})
            ratios[key] = round(base[f"{key}_s"] / out[f"{key}_s"], 2)
            line += (f" | baseline {base[f'{key}_s']:6.2f} s wall {base[f'{key}_cpu_s']:6.2f} s CPU"
                     f" (exit {','.join(map(str, base[f'{key}_exit']))}): {ratios[key]:.1f}x")
        print(line, flush=True)
    out["meets_target"] = {k: bool(out[f"{k}_s"] <= TARGET_S) for k in ("help", "version", "validate")}
    out["baseline"] = base
    out["baseline_over_new"] = ratios
    print(f"baseline: {base['ref']}; load average {load0[0]:.1f} -> {load1[0]:.1f} on {os.cpu_count()} CPUs "
          f"(wall figures grow with the load; the CPU figures and the ratios much less)")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
