"""Mesh refinement of a collocation plan, driven by the independent numeric re-run.

A collocation solution is only as good as its mesh: Eq. (11) holds at the
collocation points, the path constraints at the mesh points.  The re-run
(backward recursion of the returned joint trajectory, Eq. 11-12, and the
Eq. (10) feedforward on a fine grid) measures what the mesh missed:

* the rest-to-rest error ``J_recursion`` (Eq. 14 at t0 of the re-run; the
  collocation claims J = 0, or its own J), and
* the fine-grid constraint violations (``result.constraints``).

:func:`refine_mesh` solves on ``nfe`` elements, re-runs, and multiplies
``nfe`` by ``factor`` (> 1, rounded up; warm-starting each mesh from the previous solution)
until both meet their tolerances or ``max_nfe`` is reached.  Every mesh is
recorded (:class:`MeshStep`) with the change of the result against the
previous mesh (t_f for a minimum-time plan, J otherwise): the nfe vs 2 nfe
error estimate.

Back-off: when the re-run is rest-to-rest (the dynamics are resolved) but a
limit is exceeded between mesh points (the torque rate is only a
difference quotient in the NLP, the torque only holds at collocation
points), refining would not help much; instead that kind's NLP limit is
tightened (``PathConstraints.margin[kind] += backoff_gain x violation``) and
the same mesh is solved again, at most ``max_backoff`` times.  The check
always uses the declared limits.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .constraints import DEFAULT_CONSTRAINT_RTOL

__all__ = ["MeshStep", "MeshRefinement", "refine_mesh"]


@dataclass(frozen=True)
class MeshStep:
    """One mesh of a refinement: its size, the solve's status, the re-run's errors and the change of the result.

    ``value`` is the result's t_f (minimum-time plans) or its collocation J;
    ``change`` = |value - value on the previous mesh| (NaN on the first);
    ``margins`` the non-zero back-offs ((kind, margin), ...) of that solve.
    """

    nfe: int
    ncp: int
    status: str
    value: float
    change: float
    J_recursion: float
    worst_violation: float
    accepted: bool
    seconds: float
    margins: tuple = ()


@dataclass(frozen=True)
class MeshRefinement:
    """Outcome of :func:`refine_mesh`: the result on the last mesh, every mesh tried, and whether it converged.

    ``nfe``, ``ncp``, ``scheme`` are the mesh of ``result`` (the mesh used).
    """

    result: object
    steps: tuple[MeshStep, ...]
    converged: bool
    J_tol: float
    constraint_rtol: float
    seconds: float

    @property
    def nfe(self) -> int:
        """Finite elements of the final mesh."""
        return self.steps[-1].nfe

    @property
    def ncp(self) -> int:
        """Collocation points per element of the final mesh."""
        return self.steps[-1].ncp

    @property
    def scheme(self) -> str:
        """Collocation scheme of the final mesh."""
        return getattr(self.result, "scheme", "")

    @property
    def mesh(self) -> str:
        """The mesh used, as text: ``nfe x ncp scheme``."""
        return f"{self.nfe} x {self.ncp} {self.scheme}".strip()


def _value(res) -> float:
    v = getattr(res, "tf", None)
    if v is None:
        v = getattr(res, "J", np.nan)
    return float(v)


def refine_mesh(make_problem: Callable[[int], object], nfe: int = 10, J_tol: float = 1e-6,
                constraint_rtol: float = DEFAULT_CONSTRAINT_RTOL, max_nfe: int = 160, factor: float = 2.0,
                init=None, on_step: Callable[[MeshStep], None] | None = None, max_backoff: int = 3,
                backoff_gain: float = 1.5) -> MeshRefinement:
    """Solve on meshes nfe, factor nfe, ... until the re-run vouches for the plan (module docstring).

    ``make_problem(nfe)`` returns a collocation problem whose ``solve(init)``
    gives a result with ``success``, ``J_recursion``, ``constraints`` (a
    ConstraintReport or None) and ``ncp``; each mesh starts from the previous
    result (the first from ``init``).  A mesh is accepted when the solve is
    optimal, ``J_recursion <= J_tol`` and the fine-grid violations are <=
    ``constraint_rtol``.  A failed solve on a finer mesh keeps the previous
    result as the warm start of the next one.  Back-off (module docstring):
    needs a problem with a ``constraints`` attribute; ``max_backoff = 0``
    turns it off.
    """
    if int(nfe) < 1 or int(max_nfe) < int(nfe) or not factor > 1:
        raise ValueError(f"need 1 <= nfe <= max_nfe and factor >= 2, got nfe={nfe}, max_nfe={max_nfe}, factor={factor}")
    start = time.perf_counter()
    steps: list[MeshStep] = []
    k = int(nfe)
    prev_value = np.nan
    res = None
    warm = init
    override = None  # PathConstraints with back-off, once a back-off happened
    backoffs = 0
    while True:
        t = time.perf_counter()
        prob = make_problem(k)
        if override is not None:
            prob.constraints = override
        cons = getattr(prob, "constraints", None)
        res = prob.solve(warm)
        chk = getattr(res, "constraints", None)
        worst = chk.worst_violation if chk is not None else 0.0
        Jr = float(res.J_recursion)
        resolved = bool(res.success and Jr <= J_tol)
        ok = resolved and worst <= constraint_rtol
        v = _value(res)
        margins = tuple((kd, mg) for kd, mg in cons.margin.items() if mg > 0) if cons is not None else ()
        step = MeshStep(k, int(res.ncp), res.status, v, abs(v - prev_value) if np.isfinite(prev_value) else np.nan,
                        Jr, worst, ok, time.perf_counter() - t, margins)
        steps.append(step)
        if on_step is not None:
            on_step(step)
        if ok:
            break
        if resolved and cons is not None and backoffs < max_backoff:
            for kind, viol in chk.max_violation.items():
                if viol > constraint_rtol:
                    cons = cons.with_margin(min(cons.margin[kind] + backoff_gain * viol, 0.45), kind)
            override, warm, prev_value = cons, res, v
            backoffs += 1
            continue  # same mesh, tighter NLP limits
        k_next = int(np.ceil(k * factor))
        if k_next > max_nfe:
            break
        if res.success:
            warm, prev_value = res, v
        k = k_next
    return MeshRefinement(res, tuple(steps), steps[-1].accepted, float(J_tol), float(constraint_rtol),
                          time.perf_counter() - start)
