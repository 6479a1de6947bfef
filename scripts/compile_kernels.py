"""Compile the kernels of the shipped studies' arm structures into the on-disk cache (``bootstrap.sh setup``).

Usage: ``python scripts/compile_kernels.py [STUDY.toml ...]`` (default: every ``studies/*.toml``).  Each distinct
``[arm]`` is warmed once (:func:`flexopt.studies.warm.warm_studies`: a tiny backward recursion, a short closed loop
and the many-plant loop); with a warm cache this only loads the kernels.  Prints one line per arm and the total.
The cache is ``$FLEXOPT_CACHE`` (default ``~/.cache/flexopt``), the one the main job reads.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from flexopt.numerics.jitcache import numba_cache_dir
from flexopt.studies.warm import warm_studies

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str]) -> int:
    """Warm every arm of the given study files (default: the shipped ones); 0 on success."""
    paths = [Path(a) for a in argv] or sorted((ROOT / "studies").glob("*.toml"))
    start = time.perf_counter()
    timings = warm_studies(paths)
    for key, t in timings.items():
        arm = json.loads(key)
        name = arm.get("preset") or arm.get("name") or "arm"
        print(f"    {name}, modes {arm.get('modes')}: model {t['model_s']:.1f} s, recursion {t['recursion_s']:.1f} s, "
              f"closed loops {t['closed_loop_s']:.1f} s")
    print(f"    {len(timings)} arm structure(s) of {len(paths)} studies compiled into {numba_cache_dir()} in "
          f"{time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
