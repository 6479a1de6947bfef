"""The parameter vector of the recursive arm model: structure and link data in one float64 vector.

The compiled kernels are the same for every arm: what differs between arms
(number of links, modes per link, lengths, modal integrals, actuators) is data
in ``p``, so one compilation serves all structures and is cached on disk.

Layout::

    p[0]                 n, number of links
    p[1]                 g, gravitational acceleration along -y of the base frame (0: horizontal arm)
    p[2 : 2+n]           m_i, modes of link i
    p[2+n : 2+2n]        o_i, offset of link i's block in p
    link block at o_i:   LINK_SCALARS scalars (below), then
                         e_j = int rho phi_j          (m_i)
                         f_j = int rho x phi_j        (m_i)
                         pL_j = phi_j(L)              (m_i)
                         dL_j = phi_j'(L)             (m_i)
                         Mb_jk = int rho phi_j phi_k  (m_i x m_i, row-major)

Link scalars (offsets in the block): length ``L``, beam mass ``m = rho L``,
``s1 = int rho x``, ``s2 = int rho x^2``, tip mass, tip rotary inertia, hub
inertia, reflected rotor inertia ``J_m N^2`` (on the joint coordinate), viscous
joint friction ``b`` (N m s/rad), Coulomb friction torque ``tau_c`` (N m) and its
smoothing velocity ``v_c`` (rad/s; ``tau_c tanh(theta'/v_c)``).  The last three
act only in the plant's forward dynamics (never in the planning equations
10-11).
"""

from __future__ import annotations

import numpy as np

LINK_L = 0
LINK_M = 1
LINK_S1 = 2
LINK_S2 = 3
LINK_M_TIP = 4
LINK_J_TIP = 5
LINK_J_HUB = 6
LINK_J_ROTOR = 7
LINK_VISCOUS = 8
LINK_COULOMB = 9
LINK_COULOMB_VELOCITY = 10
LINK_SCALARS = 11

_SCALAR_NAMES = ("L", "m", "s1", "s2", "m_tip", "J_tip", "J_hub", "J_rotor", "viscous", "coulomb",
                 "coulomb_velocity")


def link_block_size(m: int) -> int:
    """Entries of one link block with ``m`` modes."""
    return LINK_SCALARS + 4 * m + m * m


def parameter_vector(arm, mode_shapes) -> np.ndarray:
    """``p`` for an :class:`~flexopt.model.links.Arm` and its clamped modes (one ModeShapes per link)."""
    n = arm.n
    modes = [ms.n_modes for ms in mode_shapes]
    head = [float(n), float(arm.gravity)] + [float(m) for m in modes]
    offsets = []
    o = len(head) + n
    for m in modes:
        offsets.append(float(o))
        o += link_block_size(m)
    vals = head + offsets
    actuators = arm.actuators or (None,) * n
    for link, ms, act in zip(arm.links, mode_shapes, actuators):
        L, rho = link.length, link.rho
        J_rotor = act.reflected_inertia if act is not None else 0.0
        visc = act.viscous if act is not None else 0.0
        coul = act.coulomb if act is not None else 0.0
        v_c = act.coulomb_velocity if act is not None else 1.0
        vals += [L, rho * L, rho * L**2 / 2, rho * L**3 / 3, link.m_tip, link.J_tip, link.J_hub,
                 J_rotor, visc, coul, v_c]
        vals += list(ms.int_phi) + list(ms.int_x_phi) + list(ms.tip) + list(ms.tip_slope)
        vals += list(np.asarray(ms.mass, float).ravel())
    p = np.asarray(vals, dtype=np.float64)
    assert p.size == o
    return p


def structure(p) -> tuple[int, tuple[int, ...]]:
    """(n, modes) read back from ``p``."""
    n = int(p[0])
    return n, tuple(int(v) for v in p[2:2 + n])


def parameter_names(p) -> list[str]:
    """A name for every entry of ``p`` (for messages and docs)."""
    n, modes = structure(p)
    names = ["n", "g"] + [f"modes[{i}]" for i in range(n)] + [f"offset[{i}]" for i in range(n)]
    for i, m in enumerate(modes):
        names += [f"{s}[{i}]" for s in _SCALAR_NAMES]
        for key in ("e", "f", "pL", "dL"):
            names += [f"{key}[{i}][{j}]" for j in range(m)]
        names += [f"Mb[{i}][{j}][{k}]" for j in range(m) for k in range(m)]
    return names
