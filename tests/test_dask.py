"""The Dask backend on a real LocalCluster (one per module): streaming, faults, warm workers, the CLI.

Most of this module's time is the numba compile of a fresh worker process (twice: the warm-up of the
two workers, in parallel, and of the one restarted after the kill); with the per-user compile cache it
is a cache load.

A worker process killed in the middle of a sweep loses no point; a task that
raises becomes an error record and the others go on; an unreachable scheduler
is bad input (exit 2, nothing written).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import threading
import time
from pathlib import Path

import pandas as pd
import pytest

distributed = pytest.importorskip("distributed")

from typer.testing import CliRunner  # noqa: E402

from flexopt.cli import app  # noqa: E402
from flexopt.studies import BACKENDS, DaskBackend, make_backend  # noqa: E402

QUICK = Path(__file__).resolve().parents[1] / "studies" / "quick.toml"


@pytest.fixture(scope="module")
def cluster():
    """One 2-worker LocalCluster (processes, 1 thread each) and a client of its own, for the whole module."""
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as lc:
        with distributed.Client(lc, set_as_default=False) as client:
            yield lc, client


def _raise_on_three(x: int) -> int:
    if x == 3:
        raise ValueError("three is not allowed")
    return x * x


def test_map_streams_in_completion_order_and_a_raising_task_is_an_error_record(cluster):
    lc, _ = cluster
    seen = []
    with make_backend(1, "dask", scheduler=lc.scheduler_address) as backend:
        assert isinstance(backend, DaskBackend) and "dask" in BACKENDS
        out = backend.map(_raise_on_three, list(range(8)), on_done=lambda i, r: seen.append(i))
        assert backend.map(_raise_on_three, []) == []
    assert [out[i] for i in (0, 1, 2, 4, 7)] == [0, 1, 4, 16, 49]
    assert out[3]["status"] == "error" and out[3]["message"] == "ValueError: three is not allowed"
    assert "_raise_on_three" in out[3]["traceback"] and "ValueError" in out[3]["traceback"]
    assert sorted(seen) == list(range(8))  # each index exactly once
    # equal items are separate tasks (pure=False): a Monte Carlo of identical draws is not collapsed
    with DaskBackend(scheduler=lc.scheduler_address, warm=False) as backend:
        pids = backend.map(_pid_after, [0.2] * 4)
    assert len(pids) == 4


def _pid_after(delay: float) -> int:
    time.sleep(delay)
    return os.getpid()


def _invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.mark.slow
def test_a_worker_killed_mid_sweep_loses_no_point(cluster, quick_results, tmp_path):
    """The quick study's sweep recomputed on the cluster while one worker process is SIGKILLed."""
    lc, client = cluster
    out = tmp_path / "quick"
    shutil.copytree(quick_results, out)
    points = out / "sweep" / "points"
    expected = {p.name for p in points.glob("*.json")}
    shutil.rmtree(points)
    killed: dict = {}

    def kill_one_busy_worker():
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline and not killed:
            if points.is_dir() and len(list(points.glob("*.json"))) >= 2:
                busy = {w: keys for w, keys in client.processing().items() if keys}
                if busy:
                    victim = max(busy, key=lambda w: len(busy[w]))
                    pid = client.run(os.getpid, workers=[victim])[victim]
                    os.kill(pid, signal.SIGKILL)
                    others = [w for w in client.scheduler_info()["workers"] if w != victim]
                    killed.update(worker=victim, pid=pid, keys=list(busy[victim]), done=len(list(points.glob("*"))),
                                  survivor=others[0] if others else None)
                    return
            time.sleep(0.05)

    watcher = threading.Thread(target=kill_one_busy_worker, daemon=True)
    watcher.start()
    r = _invoke("run", QUICK, "--out", out, "--scheduler", lc.scheduler_address, "--no-report", "--quiet")
    watcher.join(timeout=5)
    assert r.exit_code == 0, r.output
    print(f"killed {killed.get('worker')} (pid {killed.get('pid')}) holding {killed.get('keys')} "
          f"after {killed.get('done')} of {len(expected)} points")
    assert killed and killed["keys"], "the worker was killed while it held sweep tasks"
    assert killed["done"] < len(expected)  # mid-run
    assert killed["pid"] not in client.run(os.getpid).values()  # the nanny started a fresh process
    # every point is there, once: same file names (name + key) as the serial run, nothing extra
    assert {p.name for p in points.glob("*.json")} == expected
    assert not list(out.rglob("*.tmp"))
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["counts"]["sweep"] == {"computed": len(expected), "reused": 0, "total": len(expected)}
    assert meta["counts"]["plan"]["computed"] == 0 and meta["failures"] == []
    # the worker plugin warmed the survivor before its first task, and is registered on the restarted worker
    plugins = client.run(lambda dask_worker: {n: p.timings for n, p in dask_worker.plugins.items()
                                              if n.startswith("flexopt-warm-")})
    assert len(plugins) == 2 and all(len(p) == 1 for p in plugins.values())
    timings = next(iter(plugins[killed["survivor"]].values()))
    assert timings["total_s"] > 0 and timings["recursion_s"] > 0 and timings["closed_loop_s"] > 0
    # the numbers are those of the serial run
    a = pd.read_csv(quick_results / "sweep.csv").set_index(["tf_s", "series"]).sort_index()
    b = pd.read_csv(out / "sweep.csv").set_index(["tf_s", "series"]).sort_index()
    cols = [c for c in a.columns if "seconds" not in c and pd.api.types.is_numeric_dtype(a[c])]
    pd.testing.assert_frame_equal(a[cols], b.loc[a.index, cols])


def test_an_unreachable_scheduler_is_bad_input_and_writes_nothing(tmp_path):
    import dask

    out = tmp_path / "out"
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        r = _invoke("run", QUICK, "--out", out, "--scheduler", "tcp://127.0.0.1:9", "--quiet")
    assert r.exit_code == 2, r.output
    assert "cannot reach the Dask scheduler at 'tcp://127.0.0.1:9'" in r.output and "Traceback" not in r.output
    assert not out.exists()
    r = _invoke("run", QUICK, "--out", out, "--scheduler", "tcp://127.0.0.1:9", "--backend", "process")
    assert r.exit_code == 2 and "needs --backend dask" in r.output and not out.exists()


def test_the_scheduler_address_comes_from_the_environment(monkeypatch):
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", "tcp://10.0.0.1:8786")
    assert DaskBackend().scheduler == "tcp://10.0.0.1:8786"
    assert DaskBackend(scheduler="tcp://h:1").scheduler == "tcp://h:1"
    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS")
    assert DaskBackend().scheduler is None  # a LocalCluster
    with pytest.raises(ValueError, match="workers"):
        DaskBackend(workers=0)
    with pytest.raises(ValueError, match="resubmit"):
        DaskBackend(resubmit=-1)
