"""What an arm's compiled model depends on, computed without compiling or importing a kernel.

The clamped modes of each link with its boundary loads (:func:`boundary_loads`, :func:`arm_mode_shapes`), the
terms backend of the structure (:func:`backend_for`: straight-line code up to a traced size, else the generic
loops) and its structure key (:func:`structure_key`), together :func:`arm_structure`.
:class:`~flexopt.model.dynamics.ArmModel` is built from the same functions; the study layer's resource
estimates read :func:`arm_structure` (``flexopt validate`` loads no numba).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from . import layout, unrolled
from .links import Arm
from .modes import ModeShapes, modes_for_link

__all__ = ["boundary_loads", "arm_mode_shapes", "backend_for", "structure_key", "ArmStructure", "arm_structure"]

_BACKEND_LOCK = threading.Lock()
_BACKEND: dict[tuple, str] = {}


def backend_for(p: np.ndarray, backend: str, budget: int) -> str:
    """unrolled.choose_backend, memoised per structure (a perturbed plant must not re-trace)."""
    n, modes = layout.structure(p)
    key = (n, modes, bool(p[1] != 0.0), backend, budget)
    with _BACKEND_LOCK:
        if key not in _BACKEND:
            _BACKEND[key] = unrolled.choose_backend(p, backend, budget)
        return _BACKEND[key]


def boundary_loads(arm: Arm, i: int) -> tuple[float, float]:
    """Tip mass and rotary inertia entering link i's clamped-mass boundary conditions."""
    link = arm.links[i]
    if arm.boundary_loads == "own":
        return link.m_tip, link.J_tip
    m, J, d = link.m_tip, link.J_tip, 0.0
    for other in arm.links[i + 1:]:
        L = other.length
        m += other.mass + other.m_tip
        J += other.J_hub + other.rho * ((d + L) ** 3 - d**3) / 3 + other.m_tip * (d + L) ** 2 + other.J_tip
        d += L
    return m, J


def arm_mode_shapes(arm: Arm) -> tuple[ModeShapes, ...]:
    """The clamped mode shapes of every link of ``arm``, each with its :func:`boundary_loads`."""
    shapes = []
    for i, link in enumerate(arm.links):
        m_bc, J_bc = boundary_loads(arm, i)
        shapes.append(modes_for_link(link, m_tip=m_bc, J_tip=J_bc))
    return tuple(shapes)


def structure_key(p: np.ndarray, backend: str) -> str:
    """What the compiled kernels of the parameter vector ``p`` on ``backend`` depend on: ``"generic"``, or the
    structure of the straight-line terms (:func:`flexopt.model.unrolled.structure_key`)."""
    return "generic" if backend == "generic" else unrolled.structure_key(p)


@dataclass(frozen=True)
class ArmStructure:
    """The compiled model of an arm, described: its terms backend, structure key and traced operations (0 for
    the generic backend)."""

    backend: str
    key: str
    operations: int


def arm_structure(arm: Arm, backend: str = "auto") -> ArmStructure:
    """The :class:`ArmStructure` of ``ArmModel(arm, backend)``, without building the model's matrices or
    compiling anything (mode shapes, parameter vector, a trace of small structures)."""
    p = layout.parameter_vector(arm, arm_mode_shapes(arm))
    chosen = backend_for(p, backend, unrolled.DEFAULT_BUDGET)
    ops = unrolled.program_size(p) if chosen == "unrolled" else 0
    return ArmStructure(chosen, structure_key(p, chosen), ops)
