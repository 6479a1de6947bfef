"""Compile once: the per-user kernel cache survives processes and is safe when two populate it at once.

Two fresh processes start together on the same EMPTY cache directory, each
building a small arm's straight-line kernels (generated source + numba
cache) and integrating its plant; both must succeed with identical results
and leave no partial file.  A third process then finds everything on disk:
its kernels load without a single compilation.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

from flexopt.numerics import jitcache

CHILD = r"""
import json, numpy as np
from flexopt.model import ArmModel, Arm, Link
model = ArmModel(Arm((Link(0.7, 1.0, 12.0, m_tip=0.3, J_tip=1e-3, J_hub=1e-3, n_modes=1),
                      Link(0.5, 0.6, 4.0, m_tip=0.1, J_tip=1e-4, J_hub=5e-4, n_modes=1))), backend="unrolled")
k = model.kernels
x = np.array([0.3, -0.2, 0.01, -0.02, 0.5, -0.4, 0.1, 0.2])
f = model.rhs(0.0, x, np.array([0.2, -0.1]))
assert np.allclose(f[4:], model.forward_dynamics(x[:4], x[4:], np.array([0.2, -0.1])))
stats = {name: [sum(getattr(k, name).stats.cache_hits.values()), sum(getattr(k, name).stats.cache_misses.values())]
         for name in ("plant_rhs", "forward_dynamics")}
print(json.dumps({"rhs": f.tolist(), "module": k.__name__, "stats": stats}))
"""


def _spawn(cache):
    env = dict(os.environ, FLEXOPT_CACHE=str(cache))
    return subprocess.Popen([sys.executable, "-c", CHILD], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _result(proc):
    out, err = proc.communicate(timeout=900)
    assert proc.returncode == 0, err[-3000:]
    return json.loads(out.strip().splitlines()[-1])


def test_two_processes_populate_one_cache_then_a_third_compiles_nothing(tmp_path):
    cache = tmp_path / "cache"
    a, b = _spawn(cache), _spawn(cache)  # at the same time, on an empty cache
    ra, rb = _result(a), _result(b)
    assert ra["rhs"] == rb["rhs"] and ra["module"] == rb["module"]
    files = [p for p in cache.rglob("*") if p.is_file()]
    assert any(p.suffix == ".nbc" for p in files) and any(p.suffix == ".py" for p in files)
    assert not [p for p in files if ".tmp" in p.name], "a partial file was left behind"
    third = _result(_spawn(cache))
    assert third["rhs"] == ra["rhs"]
    for name, (hits, misses) in third["stats"].items():
        assert misses == 0 and hits >= 1, (name, third["stats"])


def test_cache_lives_under_flexopt_cache_and_tracks_imported_sources(tmp_path, monkeypatch):
    monkeypatch.setenv("FLEXOPT_CACHE", str(tmp_path))
    assert jitcache.numba_cache_dir() == tmp_path / "numba"
    assert jitcache.LOCATOR_INSTALLED
    # the stamp of a kernel module covers what it builds on: the layout constants and the recursion
    from flexopt.model import kernels

    path = jitcache.Path(kernels.__file__).resolve()
    seen, todo = set(), [path]
    while todo:
        f = todo.pop()
        if f not in seen:
            seen.add(f)
            todo.extend(jitcache._imports(f, f.stat().st_mtime_ns))
    names = {p.name for p in seen}
    assert {"kernels.py", "layout.py", "recursive.py", "terms.py", "linalg.py"} <= names
    assert "dynamics.py" not in names  # but not the whole package
