"""Compile once (issue 10, part 3): how soon a FRESH process can run a recursion and a closed loop.

A fresh Python process imports flexopt, builds the Table-1 model, runs one
backward recursion (quintic, t_f = 3 s) and one closed loop (2 ms, paper
gains), then the same work again.  Reported per process:

* ``import_s``: importing numpy, numba and flexopt;
* ``first_s`` / ``again_s``: the first and the second recursion + closed loop;
  ``ready_s = import_s + first_s - again_s`` is what the process pays before
  it computes: imports plus compiling or loading the kernels.

Wall and CPU time (the process's own, which a loaded machine does not inflate
by waiting) are both reported.  Three cases: ``cold`` (an empty temporary ``FLEXOPT_CACHE``), ``warm`` (the
same cache, now populated, in another fresh process) and, when the git
history has it, ``baseline``: the same script on the code before the
recursive model (``--baseline REF``, default the merge base with ``main``
when it differs from HEAD), whose per-structure closures every process
compiled again.  Also the 3-link preset (straight-line kernels) cold and warm.
The last line is one JSON object with ``fresh_process_ready_s`` (the warm
Table-1 case).  Target: <= 1 s.  On a loaded machine the figures grow with
the load; the ratios are the point.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_CHILD = r"""
import time
t_start = time.perf_counter()
c_start = time.process_time()
import json
import numpy as np
from flexopt.model import ArmModel, preset
from flexopt.trajectories import quintic
from flexopt.control import ConstantGain, backward_recursion
from flexopt.simulation import SimulationOptions, simulate
t_import = time.perf_counter()
c_import = time.process_time()
arm = preset(%(preset)r)
n = arm.n
thf = np.linspace(1.5707963267948966, 0.7853981633974483, n)
gain = ConstantGain.paper() if n == 2 else ConstantGain([8.0, 4.0, 1.0], [0.4, 0.15, 0.04])
opts = SimulationOptions(sample_period=0.002, t_after=0.2)

def work():
    model = ArmModel(arm)
    rec = backward_recursion(model, quintic(np.zeros(n), thf, 3.0))
    res = simulate(model, rec, gain, opts)
    assert rec.ok and res.ok, (rec.status, res.status)
    return rec.e2

t0, c0 = time.perf_counter(), time.process_time()
e2 = work()
t1, c1 = time.perf_counter(), time.process_time()
work()
t2, c2 = time.perf_counter(), time.process_time()
print(json.dumps({"import_s": t_import - t_start, "first_s": t1 - t0, "again_s": t2 - t1, "e2": e2,
                  "import_cpu_s": c_import - c_start, "first_cpu_s": c1 - c0, "again_cpu_s": c2 - c1}))
"""


def fresh(code_root: Path, cache: str | None, preset: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(code_root))
    if cache is not None:
        env["FLEXOPT_CACHE"] = cache
    t = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", _CHILD % {"preset": preset}], env=env, capture_output=True,
                         text=True, cwd=tempfile.gettempdir())
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-2000:])
    res = json.loads(out.stdout.strip().splitlines()[-1])
    res["process_s"] = time.perf_counter() - t
    res["ready_s"] = res["import_s"] + res["first_s"] - res["again_s"]
    res["ready_cpu_s"] = res["import_cpu_s"] + res["first_cpu_s"] - res["again_cpu_s"]
    return res


def baseline_ref(requested: str | None) -> str | None:
    """The commit to compare against: ``requested``, else the merge base with main when HEAD is past it."""
    def git(*a):
        return subprocess.run(["git", "-C", str(ROOT), *a], capture_output=True, text=True)

    if requested:
        return requested
    base = git("merge-base", "HEAD", "main").stdout.strip()
    head = git("rev-parse", "HEAD").stdout.strip()
    return base if base and base != head else None


def checkout_source(ref: str, dest: Path) -> bool:
    """``flexopt/`` of commit ``ref`` extracted under ``dest`` (False when git cannot archive it)."""
    arch = subprocess.run(["git", "-C", str(ROOT), "archive", ref, "flexopt"], capture_output=True)
    if arch.returncode != 0:
        return False
    dest.mkdir(parents=True, exist_ok=True)
    tar = dest / "src.tar"
    tar.write_bytes(arch.stdout)
    with tarfile.open(tar) as tf:
        tf.extractall(dest)
    return True


def line(name: str, r: dict) -> str:
    return (f"{name:28s} ready {r['ready_s']:7.2f} s wall, {r['ready_cpu_s']:7.2f} s CPU  (imports "
            f"{r['import_s']:5.2f} s, first {r['first_s']:6.2f} s, again {r['again_s']:5.2f} s, whole process "
            f"{r['process_s']:6.1f} s)")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default=None, help="git ref of the code to compare against")
    ap.add_argument("--no-baseline", action="store_true")
    args = ap.parse_args()
    results = {}
    with tempfile.TemporaryDirectory(prefix="flexopt-compile-") as tmp:
        cache = os.path.join(tmp, "cache")
        for preset in ("table1", "three_link"):
            results[f"{preset}_cold"] = fresh(ROOT, cache, preset)
            print(line(f"{preset}, cold cache", results[f"{preset}_cold"]), flush=True)
            results[f"{preset}_warm"] = fresh(ROOT, cache, preset)
            print(line(f"{preset}, warm cache", results[f"{preset}_warm"]), flush=True)
        ref = None if args.no_baseline else baseline_ref(args.baseline)
        if ref and checkout_source(ref, Path(tmp) / "baseline"):
            fresh(Path(tmp) / "baseline", None, "table1")  # its generated sources into the user cache once
            results["baseline_warm"] = fresh(Path(tmp) / "baseline", None, "table1")
            print(line(f"table1, baseline {ref[:10]}", results["baseline_warm"]), flush=True)
    warm = results["table1_warm"]["ready_s"]
    out = {
        "bench": "compile",
        "fresh_process_ready_s": round(warm, 3),
        "fresh_process_ready_cpu_s": round(results["table1_warm"]["ready_cpu_s"], 3),
        "fresh_process_ready_after_import_s": round(warm - results["table1_warm"]["import_s"], 3),
        "fresh_process_ready_s_cold": round(results["table1_cold"]["ready_s"], 3),
        "three_link_ready_s_warm": round(results["three_link_warm"]["ready_s"], 3),
        "three_link_ready_s_cold": round(results["three_link_cold"]["ready_s"], 3),
        "import_s": round(results["table1_warm"]["import_s"], 3),
        "target_s": 1.0,
        "meets_target": bool(warm <= 1.0),
    }
    if "baseline_warm" in results:
        out["baseline_ready_s"] = round(results["baseline_warm"]["ready_s"], 3)
        out["baseline_ready_cpu_s"] = round(results["baseline_warm"]["ready_cpu_s"], 3)
        out["baseline_over_warm"] = round(results["baseline_warm"]["ready_s"] / warm, 2)
    print(f"fresh process ready (warm cache): {warm:.2f} s; cold: {results['table1_cold']['ready_s']:.1f} s"
          + (f"; baseline: {out['baseline_ready_s']:.1f} s ({out['baseline_over_warm']}x)" if "baseline_warm" in results
             else ""))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
