"""Warm a process for a study's tasks: build the arm model and compile (or load) its kernels once.

A fresh worker process pays for the numba kernels of an arm structure (the
backward recursion of Eq. (11), the plant right-hand side and the
zero-order-hold sample loop of Eq. (13)) on its first task.  :func:`warm_up`
pays it up front, with a tiny recursion and a short closed loop of the same
structure, so that the tasks that follow run at full speed; backends call it
when a worker starts (:class:`~flexopt.studies.backend_dask.DaskBackend`'s
worker plugin).  Once the kernels come from the per-user compile cache,
warming is loading them.

:func:`warm_studies` does it for the arms of study files: ``bash
scripts/bootstrap.sh setup`` runs it on the shipped studies
(``scripts/compile_kernels.py``), so that the main job finds every kernel of
their structures in the on-disk cache and compiles nothing.

This module does not determine any result (it is not part of the points'
cache key): what it computes is thrown away.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Iterable

import numpy as np

__all__ = ["warm_up", "study_warmups", "warm_studies"]


def warm_up(arm: dict, sample_period: float = 0.002) -> dict:
    """Compile what the tasks of an ``[arm]`` structure use, in this process; seconds per stage.

    Parameters
    ----------
    arm : dict
        ``[arm]`` data (:class:`~flexopt.studies.specs.ArmSpec` JSON), as the tasks carry it.
    sample_period : float
        The sampled controller's period for the closed loop (any value compiles the same code).

    Returns
    -------
    dict
        ``model_s``, ``recursion_s``, ``closed_loop_s`` (one run with series, then two plants through the
        many-plant loop of :meth:`~flexopt.simulation.prepared.ClosedLoop.summaries`), ``total_s``.
    """
    from ..control import ConstantGain, backward_recursion
    from ..simulation import ClosedLoop, Perturbation, SimulationOptions, simulate
    from ..trajectories import quintic
    from .tasks import model_of

    t0 = time.perf_counter()
    model = model_of(arm)  # memoised: the tasks of this process reuse it
    t1 = time.perf_counter()
    n = model.n
    traj = quintic(np.zeros(n), np.full(n, 0.05), tf=0.2)
    source = backward_recursion(model, traj)
    t2 = time.perf_counter()
    gain = ConstantGain(Kp=np.full(n, 1.0), Kd=np.full(n, 0.01))
    options = SimulationOptions(sample_period=sample_period, t_after=5 * sample_period)
    simulate(model, source, gain, options)
    ClosedLoop(source, gain, options).summaries(model, [Perturbation(), Perturbation(EI_scale=0.9)])
    t3 = time.perf_counter()
    return {"model_s": t1 - t0, "recursion_s": t2 - t1, "closed_loop_s": t3 - t2, "total_s": t3 - t0}


def _arm_key(arm: dict) -> str:
    return json.dumps(arm, sort_keys=True)


def study_warmups(items: Iterable[Any]) -> dict[str, dict]:
    """The distinct ``arm`` data among study task records (:mod:`flexopt.studies.records`): ``{key: arm}``
    (other items are ignored)."""
    out: dict[str, dict] = {}
    for item in items:
        arm = getattr(getattr(item, "setup", None), "arm", None)
        if isinstance(arm, dict):
            out.setdefault(_arm_key(arm), arm)
    return out


def warm_studies(paths: Iterable[str | Path]) -> dict[str, dict]:
    """:func:`warm_up` once per distinct ``[arm]`` among the study files ``paths``: ``{arm key: timings}``.

    Raises the study loader's error for a file that does not load (it names the file and the key).
    """
    from .schema import load_study

    arms: dict[str, dict] = {}
    for path in paths:
        arm = load_study(path).study.arm.model_dump(mode="json")
        arms.setdefault(_arm_key(arm), arm)
    return {key: warm_up(arm) for key, arm in arms.items()}
